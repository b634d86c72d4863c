//! `drape stress`: the largest stable and energy-accurate ωΔt per scheme,
//! by bisection, and the blow-up stress cases.

use serde::Serialize;

use super::{MaybeInf, StressArgs, bad, load_scene, parse_schemes, print_json, set_threads};
use crate::study::stress::{self, Case, CaseResult, Limit, SchemeStress, StressOptions};

/// `drape stress --json`.
#[derive(Debug, Serialize)]
struct StressReport<'a> {
    scene: &'a str,
    /// rad/s.
    omega_max: f64,
    periods: f64,
    energy_tol: f64,
    schemes: Vec<SchemeReport>,
    cases: Vec<CaseReport<'a>>,
}

#[derive(Debug, Serialize)]
struct SchemeReport {
    scheme: &'static str,
    /// Imaginary-axis limit of the stability function (`"inf"` when unbounded).
    theory: MaybeInf,
    stable: LimitReport,
    #[serde(rename = "energy_1e-3")]
    energy: LimitReport,
}

#[derive(Debug, Serialize)]
struct LimitReport {
    omega_dt: f64,
    capped: bool,
    none: bool,
}

#[derive(Debug, Serialize)]
struct CaseReport<'a> {
    case: &'static str,
    scheme: &'static str,
    stable: bool,
    trip: &'a Option<String>,
    steps: u64,
    frames: u64,
    finite_state: bool,
    finite_outputs: bool,
}

impl From<&Limit> for LimitReport {
    fn from(l: &Limit) -> Self {
        Self {
            omega_dt: l.value,
            capped: l.capped,
            none: l.none,
        }
    }
}

impl From<&SchemeStress> for SchemeReport {
    fn from(l: &SchemeStress) -> Self {
        Self {
            scheme: l.scheme.name(),
            theory: l.theory.into(),
            stable: (&l.stable).into(),
            energy: (&l.energy).into(),
        }
    }
}

impl<'a> From<&'a CaseResult> for CaseReport<'a> {
    fn from(c: &'a CaseResult) -> Self {
        Self {
            case: c.case.name(),
            scheme: c.scheme.name(),
            stable: c.stable,
            trip: &c.trip,
            steps: c.steps,
            frames: c.frames,
            finite_state: c.finite_state,
            finite_outputs: c.finite_outputs,
        }
    }
}

fn limit_text(l: &Limit) -> String {
    if l.none {
        format!("< {:.3}", l.value)
    } else if l.capped {
        format!(">= {:.3}", l.value)
    } else {
        format!("{:.4}", l.value)
    }
}

pub(super) fn cmd_stress(a: StressArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    if !(a.periods.is_finite() && a.periods > 0.0 && a.periods <= 1e5) {
        return Err(bad(format!("--periods: must be in (0, 1e5] (got {})", a.periods)));
    }
    if a.case_steps == 0 || a.case_steps > 10_000_000 {
        return Err(bad("--case-steps: must be between 1 and 10000000"));
    }
    let schemes = parse_schemes(&a.schemes, "--schemes")?;
    let scene = load_scene(&a.scene)?;
    let opts = StressOptions {
        periods: a.periods,
        ..Default::default()
    };
    let bench = stress::Bench::new(&scene);
    let limits: Vec<_> = schemes.iter().map(|&s| bench.scheme_stress(s, &opts)).collect();
    let cases: Vec<_> = if a.no_cases {
        Vec::new()
    } else {
        Case::ALL
            .iter()
            .flat_map(|&c| schemes.iter().map(move |&s| (c, s)))
            .map(|(c, s)| stress::run_case(&scene, c, s, a.case_steps))
            .collect()
    };
    if a.json {
        print_json(&StressReport {
            scene: &scene.name,
            omega_max: bench.omega_max,
            periods: a.periods,
            energy_tol: stress::ENERGY_TOL,
            schemes: limits.iter().map(SchemeReport::from).collect(),
            cases: cases.iter().map(CaseReport::from).collect(),
        })?;
    } else {
        println!(
            "{}: ω_max = {:.4e} rad/s; trials of {} periods of ω_max",
            scene.name, bench.omega_max, a.periods
        );
        print_text(&limits, &cases);
    }
    if cases.iter().any(|c| !(c.finite_state && c.finite_outputs)) {
        anyhow::bail!("a stress case let a non-finite value through the guard");
    }
    Ok(())
}

fn print_text(limits: &[SchemeStress], cases: &[CaseResult]) {
    println!(
        "{:<18} {:>12} {:>14} {:>16}",
        "scheme", "theory ωΔt", "stable ωΔt", "|ΔE|<1e-3 ωΔt"
    );
    for l in limits {
        println!(
            "{:<18} {:>12.4} {:>14} {:>16}",
            l.scheme.name(),
            l.theory,
            limit_text(&l.stable),
            limit_text(&l.energy)
        );
    }
    if cases.is_empty() {
        return;
    }
    println!(
        "{:<22} {:<18} {:>7} {:>7} {:>8} trip",
        "case", "scheme", "stable", "steps", "finite"
    );
    for c in cases {
        println!(
            "{:<22} {:<18} {:>7} {:>7} {:>8} {}",
            c.case.name(),
            c.scheme.name(),
            c.stable,
            c.steps,
            c.finite_state && c.finite_outputs,
            c.trip.clone().unwrap_or_default()
        );
    }
}
