//! Scheme `"auto"`: the cheapest scheme and ωΔt for a tolerance, from
//! measured work–precision fits.

use crate::sim::integrate::Scheme;

/// Work–precision fits `error ≈ C (ωΔt)^p` of the fixed-step schemes, from
/// `drape bench work-precision` on the drum (t = 1 s) and the wrinkle
/// (t = 0.5 s) scenes (docs/analysis.md), with the largest ωΔt of the sweep
/// that was stable on the drum. Euler, symplectic Euler and implicit Euler are never
/// cheaper at any tolerance below 1e-2, and rk45's error is set by its own
/// tolerance rather than by Δt, so they are not candidates.
struct WpFit {
    scheme: Scheme,
    evals_per_step: f64,
    /// (C, p) on the drum and on the wrinkle.
    fits: [(f64, f64); 2],
    /// Largest ωΔt measured stable on the drum.
    stable: f64,
}

const WP_FITS: [WpFit; 4] = [
    WpFit {
        scheme: Scheme::Heun,
        evals_per_step: 2.0,
        fits: [(5.243e-2, 1.99), (2.468e-5, 2.29)],
        stable: 0.8,
    },
    WpFit {
        scheme: Scheme::Rk4,
        evals_per_step: 4.0,
        fits: [(8.437e-4, 3.69), (6.067e-8, 3.80)],
        stable: 2.4,
    },
    WpFit {
        scheme: Scheme::Verlet,
        evals_per_step: 1.0,
        fits: [(1.252e-2, 1.97), (1.295e-4, 1.00)],
        stable: 1.8,
    },
    WpFit {
        scheme: Scheme::Yoshida4,
        evals_per_step: 3.0,
        fits: [(9.142e-3, 3.81), (8.473e-4, 1.00)],
        stable: 1.2,
    },
];

/// Scheme `"auto"`: the cheapest scheme and ωΔt reaching `tolerance`
/// (relative position error over the run), from the work–precision
/// measurements (`WP_FITS`, docs/analysis.md). Per scheme the step is the
/// smaller of the two scenes' ωΔt = (tol / C)^(1/p), kept inside the
/// measured stable range; the cost is force evaluations per unit ωt,
/// evals_per_step / ωΔt. At 1e-6 this is RK4 at ωΔt ≈ 0.16.
pub fn choose_for_tolerance(tolerance: f64) -> (Scheme, f64) {
    let tol = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        1e-6
    };
    let mut best = (Scheme::Rk4, 0.1, f64::INFINITY);
    for f in &WP_FITS {
        let h = f
            .fits
            .iter()
            .map(|&(c, p)| (tol / c).powf(1.0 / p))
            .fold(f64::INFINITY, f64::min)
            .clamp(1e-3, f.stable);
        let cost = f.evals_per_step / h;
        if cost < best.2 {
            best = (f.scheme, h, cost);
        }
    }
    (best.0, best.1)
}
