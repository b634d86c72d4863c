//! Explicit one-step schemes of the paper's analysis (SPEC §6): forward
//! Euler and Heun's predictor–corrector.

use super::{Dynamics, Integrator, StepInfo};

impl Integrator {
    pub(super) fn euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        Self::vel(sys, t, x, v, &mut self.kx);
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            xo[i] = x[i] + dt * self.kx[i];
            vo[i] = v[i] + dt * self.kv[i];
        }
        StepInfo {
            evals: 1,
            substeps: 1,
            ..StepInfo::default()
        }
    }

    /// Predictor–corrector: y* = y + Δt f(y); y' = y + Δt/2 (f(y) + f(y*)).
    pub(super) fn heun<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        Self::vel(sys, t, x, v, &mut self.kx);
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            self.xt[i] = x[i] + dt * self.kx[i];
            self.vt[i] = v[i] + dt * self.kv[i];
        }
        Self::vel(sys, t + dt, &self.xt, &self.vt, &mut self.ax);
        sys.acceleration(t + dt, &self.xt, &self.vt, &mut self.av);
        let h = 0.5 * dt;
        for i in 0..self.n {
            xo[i] = x[i] + h * (self.kx[i] + self.ax[i]);
            vo[i] = v[i] + h * (self.kv[i] + self.av[i]);
        }
        StepInfo {
            evals: 2,
            substeps: 1,
            ..StepInfo::default()
        }
    }
}
