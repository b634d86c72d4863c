//! Symplectic schemes: semi-implicit Euler, velocity Verlet and Yoshida's
//! 4th-order composition of Verlet steps.

use super::{Dynamics, Integrator, StepInfo, par_blocks2};

impl Integrator {
    /// v' = v + Δt a(x, v); x' = x + Δt vel(x, v').
    pub(super) fn symplectic_euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            vo[i] = v[i] + dt * self.kv[i];
        }
        if sys.velocity_is_v() {
            for i in 0..self.n {
                xo[i] = x[i] + dt * vo[i];
            }
        } else {
            sys.velocity(t, x, vo, &mut self.kx);
            for i in 0..self.n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        StepInfo {
            evals: 1,
            substeps: 1,
            ..StepInfo::default()
        }
    }

    /// Velocity Verlet (kick–drift–kick). Returns the force evaluations made.
    pub(super) fn verlet<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> u32 {
        let n = self.n;
        let reuse = self.verlet_cache_valid && sys.acceleration_depends_on_x_only();
        let mut evals = 0;
        let mut cache = self.verlet_cache.take().unwrap_or_else(|| vec![0.0; n]);
        if !reuse {
            sys.acceleration(t, x, v, &mut cache);
            evals += 1;
        }
        let half = 0.5 * dt;
        if sys.velocity_is_v() {
            // Kick and drift fused into one parallel pass.
            let a = &cache;
            par_blocks2(&mut self.vt, xo, |o, vt, xo| {
                let n = vt.len();
                let (x, v, a, xo) = (&x[o..o + n], &v[o..o + n], &a[o..o + n], &mut xo[..n]);
                for l in 0..n {
                    vt[l] = v[l] + half * a[l];
                    xo[l] = x[l] + dt * vt[l];
                }
            });
        } else {
            for i in 0..n {
                self.vt[i] = v[i] + half * cache[i];
            }
            sys.velocity(t + 0.5 * dt, x, &self.vt, &mut self.kx);
            for i in 0..n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        if sys.acceleration_depends_on_x_only() {
            // The closing kick fused into the force pass where the system
            // allows it (same arithmetic, same bits).
            let vt = &self.vt;
            let kick = |o: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| {
                let n = a.len();
                let (vt, vo) = (&vt[o..o + n], &mut b[0][..n]);
                for l in 0..n {
                    vo[l] = vt[l] + half * a[l];
                }
            };
            let mut outs: [&mut [f64]; 4] = [&mut *vo, &mut [], &mut [], &mut []];
            if sys.acceleration_fused(t + dt, xo, vt, &mut cache, &mut outs, &kick) {
                self.verlet_cache = Some(cache);
                self.verlet_cache_valid = true;
                return evals + 1;
            }
            sys.acceleration(t + dt, xo, &self.vt, &mut cache);
        } else {
            // Velocity-dependent forces (damping on v − u(t)): evaluate the
            // closing kick at the predicted end velocity v + Δt a(x, v), not at
            // the half-step velocity, which would lag by Δt/2 · a and damp a
            // freely falling cloth.
            for i in 0..n {
                self.kv[i] = v[i] + dt * cache[i];
            }
            sys.acceleration(t + dt, xo, &self.kv, &mut cache);
        }
        evals += 1;
        let (a, vt) = (&cache, &self.vt);
        par_blocks2(vo, &mut [], |o, vo, _| {
            let n = vo.len();
            let (vt, a) = (&vt[o..o + n], &a[o..o + n]);
            for l in 0..n {
                vo[l] = vt[l] + half * a[l];
            }
        });
        self.verlet_cache = Some(cache);
        self.verlet_cache_valid = true;
        evals
    }

    /// Yoshida (1990) 4th-order composition: Verlet steps of w1 Δt, w0 Δt, w1 Δt.
    pub(super) fn yoshida4<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        let cbrt2 = 2f64.cbrt();
        let w1 = 1.0 / (2.0 - cbrt2);
        let w0 = -cbrt2 / (2.0 - cbrt2);
        let mut evals = 0;
        let mut xa = std::mem::take(&mut self.ax);
        let mut va = std::mem::take(&mut self.av);
        evals += self.verlet(sys, t, w1 * dt, x, v, &mut xa, &mut va);
        evals += self.verlet(sys, t + w1 * dt, w0 * dt, &xa, &va, xo, vo);
        xa.copy_from_slice(xo);
        va.copy_from_slice(vo);
        evals += self.verlet(sys, t + (w1 + w0) * dt, w1 * dt, &xa, &va, xo, vo);
        self.ax = xa;
        self.av = va;
        StepInfo {
            evals,
            substeps: 3,
            ..StepInfo::default()
        }
    }
}
