//! Adaptive Dormand–Prince 5(4) with step-size control inside one Δt.

use super::{Dynamics, Integrator, StepInfo};

/// Dormand–Prince nodes c_s.
const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
/// Dormand–Prince stage coefficients a_sr (row 6 = the 5th-order weights b5).
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
/// Error weights E = b5 − b4.
const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

impl Integrator {
    /// Dormand–Prince 5(4) with step-size control inside [t, t + Δt].
    pub(super) fn rk45<D: Dynamics + ?Sized>(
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
        let m = 2 * n;
        if self.dp.len() != 9 {
            // 7 stage slopes, the trial state and the current state (each 2n).
            self.dp = (0..9).map(|_| vec![0.0; m]).collect();
        }
        let tol = self.options.rk45_tolerance;
        // Current state lives in dp[8] = [x | v].
        self.dp[8][..n].copy_from_slice(x);
        self.dp[8][n..].copy_from_slice(v);
        let (mut tc, t_end) = (t, t + dt);
        let mut h = if self.rk45_h > 0.0 {
            self.rk45_h.min(dt)
        } else {
            dt
        };
        let mut evals = 0;
        let mut substeps = 0;
        let eval = |sys: &mut D, tt: f64, y: &[f64], k: &mut [f64]| {
            let (yx, yv) = y.split_at(n);
            let (kx, kv) = k.split_at_mut(n);
            Self::vel(sys, tt, yx, yv, kx);
            sys.acceleration(tt, yx, yv, kv);
        };
        {
            let (head, tail) = self.dp.split_at_mut(8);
            eval(sys, tc, &tail[0], &mut head[0]);
        }
        evals += 1;
        let mut rejects = 0;
        while tc < t_end && substeps < 100_000 {
            if tc + h > t_end || (t_end - (tc + h)) < 1e-12 * dt {
                h = t_end - tc;
            }
            // Stages 2..7.
            for s in 1..7 {
                let (head, tail) = self.dp.split_at_mut(7);
                let (trial, cur) = tail.split_at_mut(1);
                let trial = &mut trial[0];
                let cur = &cur[0];
                for i in 0..m {
                    let mut acc = cur[i];
                    for (r, a) in A[s].iter().enumerate().take(s) {
                        if *a != 0.0 {
                            acc += h * a * head[r][i];
                        }
                    }
                    trial[i] = acc;
                }
                eval(sys, tc + C[s] * h, trial, &mut head[s]);
                evals += 1;
            }
            // trial (dp[7]) now holds the 5th-order solution (A[6] row = b5);
            // head[6] = f(trial) (FSAL).
            let mut err: f64 = 0.0;
            for i in 0..m {
                let mut e = 0.0;
                for s in 0..7 {
                    e += E[s] * self.dp[s][i];
                }
                let sc = tol * (1.0 + self.dp[8][i].abs().max(self.dp[7][i].abs()));
                err = err.max((h * e).abs() / sc);
            }
            if !err.is_finite() {
                err = 1e10;
            }
            if err <= 1.0 {
                tc += h;
                substeps += 1;
                let (head, tail) = self.dp.split_at_mut(8);
                tail[0].copy_from_slice(&head[7]);
                let (k0, rest) = head.split_at_mut(1);
                k0[0].copy_from_slice(&rest[5]);
                let grow = if err == 0.0 {
                    5.0
                } else {
                    (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
                };
                h *= grow;
                rejects = 0;
            } else {
                h *= (0.9 * err.powf(-0.2)).clamp(0.1, 0.9);
                rejects += 1;
                if rejects > 50 || h < 1e-14 * dt.abs().max(1e-300) {
                    // Give up: a non-finite result tells the guard.
                    xo.fill(f64::NAN);
                    vo.fill(f64::NAN);
                    return StepInfo {
                        evals,
                        substeps,
                        ..StepInfo::default()
                    };
                }
            }
        }
        self.rk45_h = h;
        xo.copy_from_slice(&self.dp[8][..n]);
        vo.copy_from_slice(&self.dp[8][n..]);
        StepInfo {
            evals,
            substeps,
            ..StepInfo::default()
        }
    }
}
