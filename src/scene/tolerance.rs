//! Scheme `"auto"`: the cheapest scheme and ωΔt for a tolerance, from
//! measured work–precision fits.

use crate::scene::typed::{DtChoice, Scene};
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
    let c = choice_for_tolerance(tolerance);
    (c.scheme, c.omega_dt)
}

/// What [`choose_for_tolerance`] chose, with the error the fits predict at
/// that step (the larger of the two scenes' C (ωΔt)^p; below the tolerance
/// when the stable range, not the tolerance, limited the step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToleranceChoice {
    pub scheme: Scheme,
    pub omega_dt: f64,
    pub predicted_error: f64,
}

/// [`choose_for_tolerance`] with the error the fits predict at its step.
pub fn choice_for_tolerance(tolerance: f64) -> ToleranceChoice {
    let tol = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        1e-6
    };
    let mut best = (&WP_FITS[1], 0.1, f64::INFINITY);
    for f in &WP_FITS {
        let h = f
            .fits
            .iter()
            .map(|&(c, p)| (tol / c).powf(1.0 / p))
            .fold(f64::INFINITY, f64::min)
            .clamp(1e-3, f.stable);
        let cost = f.evals_per_step / h;
        if cost < best.2 {
            best = (f, h, cost);
        }
    }
    let (f, h, _) = best;
    let predicted_error = f.fits.iter().map(|&(c, p)| c * h.powf(p)).fold(0.0, f64::max);
    ToleranceChoice {
        scheme: f.scheme,
        omega_dt: h,
        predicted_error,
    }
}

/// Which scheme and ωΔt a run steps with, and why: the scene file's
/// choice (a tolerance through the fits, or a fixed scheme and ωΔt or Δt),
/// or a change made since (a live `PATCH /api/params`, a `--scheme`/`--dt`
/// flag). Served as `step_policy` in the stats and params JSON and in
/// `drape run --json`.
#[derive(Debug, Clone, PartialEq)]
pub struct StepPolicy {
    pub scheme: Scheme,
    /// ω_max Δt of the step.
    pub omega_dt: f64,
    /// One line: where the choice came from and why.
    pub reason: String,
    /// The tolerance of scheme `"auto"` (None for a fixed scheme).
    pub tolerance: Option<f64>,
    /// What chose it: `"auto"`, `"scene"` or `"changed"`.
    pub source: &'static str,
}

/// The paper's step (Li et al. 2013, RK4 at ωΔt = 0.1).
pub const PAPER_OMEGA_DT: f64 = 0.1;

fn is_paper(scheme: Scheme, omega_dt: f64) -> bool {
    scheme == Scheme::Rk4 && (omega_dt - PAPER_OMEGA_DT).abs() < 5e-4
}

/// Short numbers for the reason line: 3 significant digits.
fn sig3(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    if v.abs() < 1e-3 || v.abs() >= 1e4 {
        // 1.00e-4 → 1e-4, 3.10e-5 → 3.1e-5.
        let e = format!("{v:.2e}");
        let (mantissa, exp) = e.split_once('e').unwrap_or((&e, "0"));
        let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
        format!("{mantissa}e{exp}")
    } else {
        // |v| in [1e-3, 1e4): log10 in [-3, 4), so 0..=5 decimals.
        let digits = (2 - v.abs().log10().floor() as i32).clamp(0, 5) as usize;
        format!("{v:.digits$}")
    }
}

impl StepPolicy {
    /// The scene file's choice, for a world whose ω_max is `omega_max`:
    /// the scheme and Δt [`crate::scene::build`] sets.
    pub fn of_scene(dt: DtChoice, scheme: Scheme, omega_max: f64) -> (Self, f64) {
        let auto = |h: f64| {
            if omega_max > 0.0 && omega_max.is_finite() {
                h / omega_max
            } else {
                1e-3
            }
        };
        match dt {
            DtChoice::Tolerance { tolerance } => {
                let c = choice_for_tolerance(tolerance);
                let policy = StepPolicy {
                    scheme: c.scheme,
                    omega_dt: c.omega_dt,
                    reason: format!(
                        "auto: tolerance {} → {} at ωΔt {} (work–precision fit, error ≈ {})",
                        sig3(tolerance),
                        c.scheme.name(),
                        sig3(c.omega_dt),
                        sig3(c.predicted_error)
                    ),
                    tolerance: Some(tolerance),
                    source: "auto",
                };
                (policy, auto(c.omega_dt))
            }
            DtChoice::Auto { omega_dt } => {
                let paper = if is_paper(scheme, omega_dt) {
                    " (paper)"
                } else {
                    ""
                };
                let policy = StepPolicy {
                    scheme,
                    omega_dt,
                    reason: format!("scene file: {} at ωΔt {}{paper}", scheme.name(), sig3(omega_dt)),
                    tolerance: None,
                    source: "scene",
                };
                (policy, auto(omega_dt))
            }
            DtChoice::Seconds(s) => {
                let policy = StepPolicy {
                    scheme,
                    omega_dt: s * omega_max,
                    reason: format!(
                        "scene file: {} at Δt {} s (ωΔt {})",
                        scheme.name(),
                        sig3(s),
                        sig3(s * omega_max)
                    ),
                    tolerance: None,
                    source: "scene",
                };
                (policy, s)
            }
        }
    }

    /// The policy of a run now stepping with `scheme` and `dt` at
    /// `omega_max`: the scene file's when they are still the ones it chose,
    /// otherwise a change `changed_by` made (e.g. "changed live by PATCH").
    pub fn current(scene: &Scene, scheme: Scheme, dt: f64, omega_max: f64, changed_by: &str) -> Self {
        let (policy, scene_dt) = Self::of_scene(scene.dt, scene.scheme, omega_max);
        if policy.scheme == scheme && (dt - scene_dt).abs() <= 1e-9 * scene_dt.abs() {
            return policy;
        }
        let omega_dt = dt * omega_max;
        let paper = if is_paper(scheme, omega_dt) {
            " (paper)"
        } else {
            ""
        };
        StepPolicy {
            scheme,
            omega_dt,
            reason: format!("{changed_by}: {} at ωΔt {}{paper}", scheme.name(), sig3(omega_dt)),
            tolerance: None,
            source: "changed",
        }
    }

    /// The short form for tables: `rk4 ωΔt 0.56 auto 1e-4`.
    pub fn short(&self) -> String {
        let why = match (self.source, self.tolerance) {
            ("auto", Some(t)) => format!("auto {t:.0e}"),
            (s, _) => s.to_string(),
        };
        format!("{} ωΔt {} {why}", self.scheme.name(), sig3(self.omega_dt))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerance_policy_says_what_the_fits_chose_and_predict() {
        let omega = 1000.0;
        let (p, dt) = StepPolicy::of_scene(DtChoice::Tolerance { tolerance: 1e-4 }, Scheme::Rk4, omega);
        let (s, h) = choose_for_tolerance(1e-4);
        assert_eq!(
            (p.scheme, p.omega_dt, p.source, p.tolerance),
            (s, h, "auto", Some(1e-4))
        );
        assert!((dt - h / omega).abs() < 1e-18);
        let c = choice_for_tolerance(1e-4);
        assert!(c.predicted_error <= 1e-4 * (1.0 + 1e-9), "{c:?}");
        assert!(
            p.reason.starts_with("auto: tolerance 1e-4 → rk4 at ωΔt 0.56"),
            "{}",
            p.reason
        );
        assert!(
            p.reason.contains("work–precision fit, error ≈ 1e-4"),
            "{}",
            p.reason
        );
        assert_eq!(p.short(), "rk4 ωΔt 0.561 auto 1e-4");
    }

    #[test]
    fn fixed_steps_name_the_scene_file_and_the_paper() {
        let (p, dt) = StepPolicy::of_scene(DtChoice::Auto { omega_dt: 0.1 }, Scheme::Rk4, 50.0);
        assert_eq!(p.reason, "scene file: rk4 at ωΔt 0.100 (paper)");
        assert_eq!((p.source, p.tolerance, dt), ("scene", None, 0.1 / 50.0));
        let (p, dt) = StepPolicy::of_scene(DtChoice::Seconds(2e-4), Scheme::Verlet, 1000.0);
        assert_eq!(p.reason, "scene file: verlet at Δt 2e-4 s (ωΔt 0.200)");
        assert_eq!(dt, 2e-4);
        assert!((p.omega_dt - 0.2).abs() < 1e-15);
        // Nothing integrated (every vertex pinned): ω_max 0, or not finite.
        for omega in [0.0, f64::INFINITY, f64::NAN] {
            let (p, _) = StepPolicy::of_scene(DtChoice::Seconds(1e-4), Scheme::Rk4, omega);
            assert!(
                p.reason.starts_with("scene file: rk4 at Δt 1e-4 s (ωΔt "),
                "{}",
                p.reason
            );
        }
        assert_eq!(sig3(0.0), "0");
        assert_eq!(sig3(123.456), "123");
        assert_eq!(sig3(0.001234), "0.00123");
        assert_eq!(sig3(3.1e-5), "3.1e-5");
    }

    #[test]
    fn current_is_the_scene_policy_until_the_step_changes() {
        let json = r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
            "material": {"model": "fabric", "k": 1000, "m": 0.5}, "pin": {"boundary": true},
            "integrator": {"scheme": "auto", "tolerance": 1e-5}}"#;
        let scene = crate::scene::parse_str(json, "t", std::path::Path::new(".")).unwrap();
        let omega = 80.0;
        let (own, dt) = StepPolicy::of_scene(scene.dt, scene.scheme, omega);
        assert_eq!(StepPolicy::current(&scene, own.scheme, dt, omega, "x"), own);
        let paper = StepPolicy::current(&scene, Scheme::Rk4, 0.1 / omega, omega, "changed live by PATCH");
        assert_eq!(paper.reason, "changed live by PATCH: rk4 at ωΔt 0.100 (paper)");
        assert_eq!((paper.source, paper.tolerance), ("changed", None));
        // Same Δt but a stiffer world (ω_max up): no longer the policy.
        let stiff = StepPolicy::current(&scene, own.scheme, dt, 2.0 * omega, "changed live by PATCH");
        assert_eq!(stiff.source, "changed");
        assert!((stiff.omega_dt - 2.0 * own.omega_dt).abs() < 1e-12);
    }
}
