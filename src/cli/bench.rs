//! `drape bench work-precision`: error vs wall time per scheme over a Δt
//! sweep; CSV + log–log PNG + a table or one JSON object.
//! `drape bench live`: every shipped scene headless, its real-time factor
//! and the stages it runs (`study::live`); a table or one JSON array.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{MaybeInf, WpArgs, bad, create_dir, load_scene, parse_schemes, print_json, set_threads};
use crate::io::plot::{Series, plot_lines};
use crate::sim::integrate::Scheme;
use crate::study::live::{self, LiveRow, StepChoice};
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

// ------------------------------------------------------------ bench live

/// `drape bench live`: each shipped scene headless, its real-time factor
/// and the stages it runs.
#[derive(clap::Args, Debug)]
pub(super) struct LiveArgs {
    /// Simulated time of every scene's run, s (default: the scene's own
    /// duration up to 2 s; scenes with a fluid 0.05 s).
    #[arg(long)]
    duration: Option<f64>,
    /// Scene names (comma-separated; default: every scene in the folder).
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<String>,
    /// Read the scenes from this folder instead of the ones built into the
    /// binary.
    #[arg(long)]
    scene_dir: Option<PathBuf>,
    /// Worker threads for the force kernel (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON array (one object per scene) on stdout.
    #[arg(long)]
    json: bool,
}

/// One element of `drape bench live --json`.
#[derive(Debug, Serialize)]
struct LiveReport {
    scene: String,
    file: String,
    vertices: usize,
    springs: usize,
    scheme: &'static str,
    /// How Δt was chosen: `dt`, `omega_dt` or `tolerance`.
    step_choice: &'static str,
    /// The tolerance of scheme "auto".
    tolerance: Option<f64>,
    /// Why the run uses its scheme and Δt, in words.
    why: String,
    /// The step policy as `drape run --json` reports it.
    step_policy: super::run::StepPolicyReport,
    omega_dt: f64,
    /// s.
    dt: f64,
    /// Simulated time asked for, s.
    duration: f64,
    /// Set when the default duration was shortened from the scene's own.
    duration_note: Option<String>,
    fps: f64,
    steps: u64,
    frames: u64,
    /// Simulated time reached, s.
    sim_time: f64,
    /// Wall time of the run (frames at output rate included), s.
    wall_s: f64,
    /// Real-time factor sim_time / wall_s.
    rtf: MaybeInf,
    spring_evals_per_s: f64,
    stages: Vec<String>,
    /// Wall time of the obstacle passes and of the self-collision, s
    /// (scenes with a collision block).
    #[serde(skip_serializing_if = "Option::is_none")]
    obstacle_wall_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    self_collision_wall_s: Option<f64>,
    fluid: bool,
    /// Headless real-time factor wanted (cloth scenes only).
    target_rtf: Option<f64>,
    meets_target: Option<bool>,
    stable: bool,
    /// `release` or `debug` (the numbers of a debug build are not the product's).
    build: &'static str,
    threads: usize,
}

fn build_kind() -> &'static str {
    if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    }
}

impl From<&LiveRow> for LiveReport {
    fn from(r: &LiveRow) -> Self {
        Self {
            scene: r.scene.clone(),
            file: r.path.display().to_string(),
            vertices: r.vertices,
            springs: r.springs,
            scheme: r.scheme.name(),
            step_choice: r.step_choice.name(),
            tolerance: match r.step_choice {
                StepChoice::Tolerance(t) => Some(t),
                _ => None,
            },
            why: r.step_choice.why(r.scheme, r.omega_dt),
            step_policy: super::run::StepPolicyReport::from(&r.step_policy),
            omega_dt: r.omega_dt,
            dt: r.dt,
            duration: r.length.duration,
            duration_note: r.length.note.clone(),
            fps: r.fps,
            steps: r.steps,
            frames: r.frames,
            sim_time: r.sim_time,
            wall_s: r.wall_s,
            rtf: r.rtf().into(),
            spring_evals_per_s: r.spring_evals_per_s,
            stages: r.stages.clone(),
            obstacle_wall_s: r.obstacle_wall_s,
            self_collision_wall_s: r.self_collision_wall_s,
            fluid: r.fluid,
            target_rtf: r.target(),
            meets_target: r.meets_target(),
            stable: r.stable,
            build: build_kind(),
            threads: rayon::current_num_threads(),
        }
    }
}

pub(super) fn cmd_live(a: LiveArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(bad(format!("--duration: must be a finite number > 0 (got {d})")));
    }
    if let Some(n) = a.scenes.iter().find(|n| n.trim().is_empty()) {
        return Err(bad(format!("--scenes: empty scene name in the list ('{n}')")));
    }
    // Every scene is loaded (and so validated) before the first runs.
    let (paths, scenes) = live_scenes(&a)?;
    if !a.json {
        println!(
            "headless real time per scene ({} build, {} threads); target ≥ {}× for scenes without a fluid",
            build_kind(),
            rayon::current_num_threads(),
            live::TARGET_RTF
        );
        print_live_header();
    }
    let mut rows = Vec::with_capacity(scenes.len());
    for (path, scene) in paths.iter().zip(scenes) {
        let length = live::run_length(&scene, a.duration);
        let row = live::measure(path, scene, length)?;
        if !a.json {
            print_live_row(&row);
        }
        rows.push(row);
    }
    if a.json {
        return print_json(&rows.iter().map(LiveReport::from).collect::<Vec<_>>());
    }
    print_live_notes(&rows);
    Ok(())
}

/// The scenes `bench live` runs, each with the label its row shows: the
/// built-in ones by name, or the files of `--scene-dir`.
fn live_scenes(a: &LiveArgs) -> anyhow::Result<(Vec<PathBuf>, Vec<crate::scene::Scene>)> {
    if let Some(dir) = &a.scene_dir {
        let paths = live::scene_paths(dir, &a.scenes).map_err(|e| {
            let flag = match e {
                live::LiveError::UnknownScene { .. } => "--scenes",
                _ => "--scene-dir",
            };
            bad(format!("{flag}: {e}"))
        })?;
        let scenes = paths
            .iter()
            .map(|p| crate::scene::load(p).map_err(|e| bad(e.to_string())))
            .collect::<anyhow::Result<Vec<_>>>()?;
        return Ok((paths, scenes));
    }
    let catalog = crate::scene::builtin::Catalog::default();
    let names = if a.scenes.is_empty() {
        catalog.names()
    } else {
        a.scenes
            .iter()
            .map(|n| n.strip_suffix(".json").unwrap_or(n).to_string())
            .collect()
    };
    let scenes = names
        .iter()
        .map(|n| catalog.load(n).map_err(|e| bad(format!("--scenes: {e}"))))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let labels = names
        .iter()
        .map(|n| PathBuf::from(format!("{n} (built in)")))
        .collect();
    Ok((labels, scenes))
}

fn print_live_header() {
    println!(
        "{:<24} {:>6} {:<30} {:>10} {:>7} {:>7} {:>8} {:>7} {:>10} {:>9} {:<6} stages",
        "scene",
        "verts",
        "step policy",
        "Δt s",
        "steps",
        "sim s",
        "wall s",
        "RT ×",
        "springs/s",
        "contact %",
        "target"
    );
}

fn print_live_row(r: &LiveRow) {
    let target = match r.meets_target() {
        None => "-",
        Some(true) => "yes",
        Some(false) => "NO",
    };
    let contact = r
        .contact_share()
        .map_or("-".to_string(), |f| format!("{:.0}", 100.0 * f));
    println!(
        "{:<24} {:>6} {:<30} {:>10.3e} {:>7} {:>7.3} {:>8.3} {:>7.2} {:>10.2e} {:>9} {:<6} {}",
        r.scene,
        r.vertices,
        r.step_policy.short(),
        r.dt,
        r.steps,
        r.sim_time,
        r.wall_s,
        r.rtf(),
        r.spring_evals_per_s,
        contact,
        target,
        r.stages.join(",")
    );
    // Flush row by row: a full report takes minutes.
    let _ = std::io::Write::flush(&mut std::io::stdout());
}

/// Shortened durations, step choices other than the scene's ωΔt, unstable
/// runs, and the count of scenes meeting the target.
fn print_live_notes(rows: &[LiveRow]) {
    for r in rows {
        if let Some(n) = &r.length.note {
            println!("  {}: ran {n}", r.scene);
        }
        if r.step_choice != StepChoice::OmegaDt {
            println!("  {}: {}", r.scene, r.step_policy.reason);
        }
        if !r.stable {
            println!(
                "  {}: UNSTABLE, the guard stopped the run at t = {:.4} s",
                r.scene, r.sim_time
            );
        }
    }
    let with_target: Vec<_> = rows.iter().filter(|r| r.target().is_some()).collect();
    let met = with_target
        .iter()
        .filter(|r| r.meets_target() == Some(true))
        .count();
    println!(
        "  {met} of {} scenes without a fluid reach {}× real time headless",
        with_target.len(),
        live::TARGET_RTF
    );
}
