//! `drape bench work-precision`: error vs wall time per scheme over a Δt
//! sweep; CSV + log–log PNG + a table or one JSON object.

use std::path::Path;

use serde::Serialize;

use super::{MaybeInf, WpArgs, bad, create_dir, load_scene, parse_schemes, print_json, set_threads};
use crate::io::plot::{Series, plot_lines};
use crate::sim::integrate::Scheme;
use crate::study::work_precision::{self, WorkPrecision, WpPoint};

/// The error the "cheapest" line is quoted at.
const TOL: f64 = 1e-6;

/// `drape bench work-precision --json`.
#[derive(Debug, Serialize)]
struct WpReport<'a> {
    scene: &'a str,
    /// Simulated end time of every run, s.
    t_end: f64,
    /// rad/s.
    omega_max: f64,
    reference_omega_dt: f64,
    reference_wall_s: f64,
    points: Vec<PointReport>,
    fits: Vec<FitReport>,
    #[serde(rename = "cheapest_1e-6")]
    cheapest: Option<CheapestReport>,
    csv: String,
    png: String,
}

#[derive(Debug, Serialize)]
struct PointReport {
    scheme: &'static str,
    omega_dt: f64,
    dt: f64,
    steps: u64,
    error: MaybeInf,
    energy_error: MaybeInf,
    wall_s: f64,
    evals: u64,
    stable: bool,
}

/// error ≈ c (ωΔt)^order, fitted per scheme.
#[derive(Debug, Serialize)]
struct FitReport {
    scheme: &'static str,
    c: f64,
    order: f64,
}

#[derive(Debug, Serialize)]
struct CheapestReport {
    scheme: &'static str,
    omega_dt: f64,
    evals: u64,
    wall_s: f64,
    error: f64,
}

impl From<&WpPoint> for PointReport {
    fn from(p: &WpPoint) -> Self {
        Self {
            scheme: p.scheme.name(),
            omega_dt: p.omega_dt,
            dt: p.dt,
            steps: p.steps,
            error: p.error.into(),
            energy_error: p.energy_error.into(),
            wall_s: p.wall_s,
            evals: p.evals,
            stable: p.stable,
        }
    }
}

/// The sweep's flags, checked: (schemes, ωΔt values).
fn sweep_args(a: &WpArgs) -> anyhow::Result<(Vec<Scheme>, Vec<f64>)> {
    if !(a.t_end.is_finite() && a.t_end > 0.0) {
        return Err(bad(format!(
            "--t-end: must be a finite number > 0 (got {})",
            a.t_end
        )));
    }
    if let Some(h) = a.omega_dt.iter().find(|h| !(h.is_finite() && **h > 0.0)) {
        return Err(bad(format!(
            "--omega-dt: each must be a finite number > 0 (got {h})"
        )));
    }
    let schemes = parse_schemes(&a.schemes, "--schemes")?;
    let sweep: Vec<f64> = if a.omega_dt.is_empty() {
        work_precision::SWEEP.to_vec()
    } else {
        a.omega_dt.clone()
    };
    Ok((schemes, sweep))
}

pub(super) fn cmd_work_precision(a: WpArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    let (schemes, sweep) = sweep_args(&a)?;
    let scene = load_scene(&a.scene)?;
    create_dir(&a.out, "--out")?;
    let wp = WorkPrecision::new(&scene, a.t_end);
    let pts = wp.sweep(&schemes, &sweep);
    let name = &scene.name;
    let csv = a.out.join(format!("{name}_work_precision.csv"));
    let png = a.out.join(format!("{name}_work_precision.png"));
    write_csv(&csv, &pts)?;
    plot(
        &png,
        &format!("{name}: work-precision to t = {} s", a.t_end),
        &schemes,
        &pts,
    )?;
    let best = work_precision::cheapest(&pts, TOL);
    let fits: Vec<_> = schemes
        .iter()
        .filter_map(|&s| work_precision::fit_order(&pts, s).map(|(c, p)| (s, c, p)))
        .collect();
    if a.json {
        return print_json(&WpReport {
            scene: name,
            t_end: a.t_end,
            omega_max: wp.omega_max,
            reference_omega_dt: work_precision::REFERENCE_OMEGA_DT,
            reference_wall_s: wp.reference_wall_s,
            points: pts.iter().map(PointReport::from).collect(),
            fits: fits
                .iter()
                .map(|&(s, c, order)| FitReport {
                    scheme: s.name(),
                    c,
                    order,
                })
                .collect(),
            cheapest: best.map(|b| CheapestReport {
                scheme: b.scheme.name(),
                omega_dt: b.omega_dt,
                evals: b.evals,
                wall_s: b.wall_s,
                error: b.error,
            }),
            csv: csv.display().to_string(),
            png: png.display().to_string(),
        });
    }
    println!(
        "{name}: to t = {} s, ω_max = {:.4e} rad/s, reference RK4 ωΔt = {} ({:.2} s wall)",
        a.t_end,
        wp.omega_max,
        work_precision::REFERENCE_OMEGA_DT,
        wp.reference_wall_s
    );
    print_table(&pts, &fits, best);
    println!("  wrote {} and {}", csv.display(), png.display());
    Ok(())
}

fn write_csv(csv: &Path, pts: &[WpPoint]) -> anyhow::Result<()> {
    let mut text = String::from("scheme,omega_dt,dt,steps,error,energy_error,wall_s,evals,stable\n");
    for p in pts {
        text.push_str(&format!(
            "{},{},{:e},{},{:e},{:e},{:e},{},{}\n",
            p.scheme.name(),
            p.omega_dt,
            p.dt,
            p.steps,
            p.error,
            p.energy_error,
            p.wall_s,
            p.evals,
            p.stable
        ));
    }
    std::fs::write(csv, text).map_err(|e| anyhow::anyhow!("{}: {e}", csv.display()))
}

/// log10 error against log10 wall time, one line per scheme (stable runs
/// with an error in (0, 10] only).
fn plot(png: &Path, title: &str, schemes: &[Scheme], pts: &[WpPoint]) -> anyhow::Result<()> {
    const COLORS: [(u8, u8, u8); 8] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
    ];
    let series: Vec<Series> = schemes
        .iter()
        .enumerate()
        .map(|(i, &s)| Series {
            name: s.name().into(),
            rgb: COLORS[i % COLORS.len()],
            points: pts
                .iter()
                .filter(|p| p.scheme == s && p.stable && p.error > 0.0 && p.error <= 10.0)
                .map(|p| (p.wall_s.max(1e-6).log10(), p.error.log10()))
                .collect(),
        })
        .collect();
    plot_lines(
        png,
        (720, 480),
        title,
        "log10 wall time (s)",
        "log10 relative position error",
        &series,
        &[],
    )
    .map_err(|e| anyhow::anyhow!(e))
}

fn print_table(pts: &[WpPoint], fits: &[(Scheme, f64, f64)], best: Option<WpPoint>) {
    println!(
        "{:<18} {:>7} {:>9} {:>11} {:>11} {:>9} {:>10}",
        "scheme", "ωΔt", "steps", "error", "energy err", "wall s", "evals"
    );
    for p in pts {
        println!(
            "{:<18} {:>7} {:>9} {:>11.3e} {:>11.3e} {:>9.3} {:>10}",
            p.scheme.name(),
            p.omega_dt,
            p.steps,
            p.error,
            p.energy_error,
            p.wall_s,
            p.evals
        );
    }
    for (s, c, p) in fits {
        println!("  fit {:<18} error ≈ {c:.3e} (ωΔt)^{p:.2}", s.name());
    }
    let Some(b) = best else {
        println!("  no run reached error <= {TOL:e}");
        return;
    };
    print!(
        "  cheapest at error <= {TOL:e}: {} at ωΔt = {} ({} evals, {:.3} s)",
        b.scheme.name(),
        b.omega_dt,
        b.evals,
        b.wall_s
    );
    let rk4_01 = pts
        .iter()
        .find(|p| p.scheme == Scheme::Rk4 && (p.omega_dt - 0.1).abs() < 1e-12);
    if let Some(r) = rk4_01 {
        print!(
            "; RK4 at ωΔt = 0.1: {} evals, {:.3} s, error {:.2e} → {:.2}x fewer evals",
            r.evals,
            r.wall_s,
            r.error,
            r.evals as f64 / b.evals.max(1) as f64
        );
    }
    println!();
}
