//! Linearly implicit backward Euler (Baraff & Witkin 1998).

use super::{Dynamics, Integrator, StepInfo};

impl Integrator {
    /// Linearly implicit backward Euler (Baraff & Witkin 1998):
    /// (I − Δt ∂a/∂v − Δt² ∂a/∂x) Δv = Δt (a₀ + Δt ∂a/∂x v), v' = v + Δv,
    /// x' = x + Δt vel(x, v'). The Jacobian products are directional finite
    /// differences of `acceleration`, so the solver needs nothing but the
    /// right-hand side; the system is solved by conjugate gradients.
    pub(super) fn implicit_euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        let n = self.n;
        let t1 = t + dt;
        let mut evals = 0u32;
        // a0 = a(x, v)
        sys.acceleration(t1, x, v, &mut self.kv);
        evals += 1;
        let norm = |a: &[f64]| a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let xscale = 1.0 + norm(x) / (n.max(1) as f64).sqrt();
        // Directional derivative of a along (dx, dv) = (Δt² p, Δt p): J p.
        // Writes (a(x + ε dx, v + ε dv) − a0) / ε into `out`.
        let [r, p, ap, z, _] = &mut self.cg;
        let (xt, vt, a0, tmp) = (&mut self.xt, &mut self.vt, &self.kv, &mut self.av);
        let mut jvp = |sys: &mut D, dirx: f64, dirv: f64, dir: &[f64], out: &mut [f64]| {
            let dn = norm(dir);
            if dn == 0.0 {
                out.fill(0.0);
                return;
            }
            let eps = 1e-7 * xscale / (dn * dirx.abs().max(dirv.abs()).max(1e-300));
            for i in 0..n {
                xt[i] = x[i] + eps * dirx * dir[i];
                vt[i] = v[i] + eps * dirv * dir[i];
            }
            sys.acceleration(t1, xt, vt, tmp);
            for i in 0..n {
                out[i] = (tmp[i] - a0[i]) / eps;
            }
        };
        // rhs b = Δt a0 + Δt² ∂a/∂x v  (stored in r; Δv starts at 0, so r = b).
        jvp(sys, dt * dt, 0.0, v, z);
        evals += 1;
        for i in 0..n {
            r[i] = dt * a0[i] + z[i];
        }
        let dvel = &mut self.ax;
        dvel.fill(0.0);
        p.copy_from_slice(r);
        let b_norm = norm(r);
        let mut rr = r.iter().map(|v| v * v).sum::<f64>();
        let mut iters = 0;
        if b_norm > 0.0 {
            while iters < self.options.cg_max_iters {
                // ap = (I − J) p
                jvp(sys, dt * dt, dt, p, z);
                evals += 1;
                for i in 0..n {
                    ap[i] = p[i] - z[i];
                }
                let pap: f64 = p.iter().zip(ap.iter()).map(|(a, b)| a * b).sum();
                if pap <= 0.0 || !pap.is_finite() {
                    break;
                }
                let alpha = rr / pap;
                for i in 0..n {
                    dvel[i] += alpha * p[i];
                    r[i] -= alpha * ap[i];
                }
                iters += 1;
                let rr_new = r.iter().map(|v| v * v).sum::<f64>();
                if rr_new.sqrt() <= self.options.cg_tolerance * b_norm {
                    break;
                }
                let beta = rr_new / rr;
                rr = rr_new;
                for i in 0..n {
                    p[i] = r[i] + beta * p[i];
                }
            }
        }
        for i in 0..n {
            vo[i] = v[i] + dvel[i];
        }
        if sys.velocity_is_v() {
            for i in 0..n {
                xo[i] = x[i] + dt * vo[i];
            }
        } else {
            sys.velocity(t1, x, vo, &mut self.kx);
            for i in 0..n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        StepInfo {
            evals,
            substeps: 1,
            linear_iters: iters,
        }
    }
}
