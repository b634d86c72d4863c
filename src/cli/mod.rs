//! The `drape` command line (contract in DESIGN.md). Thin: parse flags,
//! call the library, print. Exit code 2 with one line on bad input.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use serde_json::json;

use crate::io::probe_csv::ProbeCsvSink;
use crate::run::headless::{self, RunSummary};
use crate::run::session::Session;
use crate::run::sink::FrameSink;
use crate::scene;
use crate::sim::integrate::{self, Scheme};

#[derive(Parser, Debug)]
#[command(
    name = "drape",
    version,
    about = "Spring-mass fabric simulator with a live web visualizer"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run a scene headless and report energies, ω_max, area and stability.
    Run(RunArgs),
    /// The scalar test y' = iωy: relative energy change after N steps.
    Oscillator(OscArgs),
    /// Serve the live simulation: REST API, WebSocket stream and the web client.
    Serve(ServeArgs),
    /// FFT of a probe's tangential and normal displacement; CSV + PNG with ν_c.
    Spectrum(SpectrumArgs),
    /// Largest stable and energy-accurate ωΔt per scheme, by bisection, and
    /// the blow-up stress cases.
    Stress(StressArgs),
    /// Benchmarks.
    Bench(BenchArgs),
}

#[derive(clap::Args, Debug)]
struct SpectrumArgs {
    /// Scene file (JSON).
    scene: PathBuf,
    /// Probe: a vertex index, or the name of one of the scene's probes.
    #[arg(long)]
    probe: String,
    /// Output folder for `<scene>_spectrum.csv` and `.png`.
    #[arg(long, default_value = ".")]
    out: PathBuf,
    /// Simulated time to record, s (default: the scene's duration).
    #[arg(long)]
    duration: Option<f64>,
    /// Worker threads for the force kernel (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct StressArgs {
    /// Scene file (JSON).
    scene: PathBuf,
    /// Trial length in periods 2π/ω_max of the fastest mode.
    #[arg(long, default_value_t = 200.0)]
    periods: f64,
    /// Schemes to test (comma-separated; default all).
    #[arg(long, value_delimiter = ',')]
    schemes: Vec<String>,
    /// Steps per stress case (mid-run changes happen half-way).
    #[arg(long, default_value_t = 2000)]
    case_steps: u64,
    /// Skip the stress cases (bisection only).
    #[arg(long)]
    no_cases: bool,
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct BenchArgs {
    #[command(subcommand)]
    what: BenchCmd,
}

#[derive(Subcommand, Debug)]
enum BenchCmd {
    /// Error vs wall time per scheme over a Δt sweep; CSV + log–log PNG.
    WorkPrecision(WpArgs),
}

#[derive(clap::Args, Debug)]
struct WpArgs {
    /// Scene file (JSON).
    scene: PathBuf,
    /// Output folder for `<scene>_work_precision.csv` and `.png`.
    #[arg(long, default_value = ".")]
    out: PathBuf,
    /// Simulated end time of every run, s.
    #[arg(long, default_value_t = 1.0)]
    t_end: f64,
    /// Schemes (comma-separated; default all).
    #[arg(long, value_delimiter = ',')]
    schemes: Vec<String>,
    /// ωΔt values of the sweep (comma-separated).
    #[arg(long, value_delimiter = ',')]
    omega_dt: Vec<f64>,
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct ServeArgs {
    /// Scene file to start with; the scenes its folder holds load by name.
    #[arg(default_value = "scenes/drum.json")]
    scene: PathBuf,
    /// Address to listen on (port 0: any free port; the chosen one is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// Record the session into this Rerun file from the start.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Folder for `POST /api/record` (default: `recordings/` next to the scenes folder).
    #[arg(long)]
    recordings: Option<PathBuf>,
    /// The web client's folder (default: `web/`).
    #[arg(long)]
    web: Option<PathBuf>,
    /// Start paused (manual stepping) instead of playing in real time.
    #[arg(long)]
    paused: bool,
    /// Play as fast as possible instead of in real time.
    #[arg(long)]
    fast: bool,
    /// Allow cross-origin requests from this origin (CORS is off by default).
    #[arg(long)]
    cors_origin: Option<String>,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Scene file (JSON).
    scene: PathBuf,
    /// Simulated time to run, s (default: the scene's duration).
    #[arg(long, conflicts_with = "steps")]
    duration: Option<f64>,
    /// Number of steps to run.
    #[arg(long)]
    steps: Option<u64>,
    /// Override the scene's scheme.
    #[arg(long)]
    scheme: Option<String>,
    /// Override Δt, s.
    #[arg(long)]
    dt: Option<f64>,
    /// Worker threads for the force kernel (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Record to a Rerun file.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Write the probes' time series as CSV.
    #[arg(long)]
    probe_csv: Option<PathBuf>,
    /// Write the final state as Wavefront OBJ.
    #[arg(long)]
    obj: Option<PathBuf>,
    /// Parachute / fluid scenes: write projected area, drag, payload
    /// velocity, line tension (and the fluid step's figures) per frame as CSV.
    #[arg(long)]
    series_csv: Option<PathBuf>,
    /// Parachute / fluid scenes: write snapshot and time-series PNGs into this folder.
    #[arg(long)]
    series_png: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
struct OscArgs {
    /// Scheme name, or "all" for every scheme.
    #[arg(long, default_value = "all")]
    scheme: String,
    /// ωΔt.
    #[arg(long, default_value_t = 0.1)]
    omega_dt: f64,
    /// Number of steps (repeat or comma-separate for several).
    #[arg(long, value_delimiter = ',', default_values_t = vec![400u64, 4000, 40000])]
    steps: Vec<u64>,
    #[arg(long)]
    json: bool,
}

/// A user error: printed as one line, exit code 2.
#[derive(Debug)]
struct BadInput(String);

fn bad(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInputError(msg.into()))
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInputError(String);

impl From<BadInput> for anyhow::Error {
    fn from(b: BadInput) -> Self {
        bad(b.0)
    }
}

/// Parses the command line, runs the command, and maps its outcome to an exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let res = match cli.cmd {
        Cmd::Run(a) => cmd_run(a),
        Cmd::Oscillator(a) => cmd_oscillator(a),
        Cmd::Serve(a) => cmd_serve(a),
        Cmd::Spectrum(a) => cmd_spectrum(a),
        Cmd::Stress(a) => cmd_stress(a),
        Cmd::Bench(a) => match a.what {
            BenchCmd::WorkPrecision(w) => cmd_work_precision(w),
        },
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let line = e.to_string().replace('\n', " ");
            eprintln!("error: {line}");
            if e.downcast_ref::<BadInputError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn set_threads(threads: Option<usize>) -> anyhow::Result<()> {
    if let Some(t) = threads {
        if t == 0 || t > 1024 {
            return Err(bad(format!("--threads: must be between 1 and 1024 (got {t})")));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .map_err(|e| bad(format!("--threads: {e}")))?;
    }
    Ok(())
}

/// Loads a scene, turning its error into a one-line bad-input error.
fn load_scene(path: &Path) -> anyhow::Result<scene::Scene> {
    scene::load(path).map_err(|e| bad(e.to_string()))
}

fn parse_scheme(s: &str, flag: &str) -> anyhow::Result<Scheme> {
    Scheme::from_name(s).ok_or_else(|| {
        bad(format!(
            "{flag}: unknown scheme '{s}' (expected {})",
            Scheme::names()
        ))
    })
}

fn cmd_run(a: RunArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    let scene = load_scene(&a.scene)?;
    let mut session = Session::new(scene);
    let mut p = session.world.params();
    if let Some(s) = &a.scheme {
        p.scheme = parse_scheme(s, "--scheme")?;
        if a.dt.is_none() {
            // Re-derive Δt for the new scheme when the scene asked for auto.
            if let scene::DtChoice::Auto { .. } = session.scene.dt {
                p.dt = crate::sim::analysis::default_omega_dt(p.scheme) / session.world.omega_max();
            }
        }
    }
    if let Some(dt) = a.dt {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad(format!("--dt: must be a finite number > 0 (got {dt})")));
        }
        p.dt = dt;
    }
    session.world.set_params_unchecked(p);
    let steps = match (a.steps, a.duration) {
        (Some(n), _) => n,
        (None, Some(d)) => {
            if !(d.is_finite() && d > 0.0) {
                return Err(bad(format!("--duration: must be a finite number > 0 (got {d})")));
            }
            (d / p.dt).round().max(1.0) as u64
        }
        (None, None) => (session.scene.duration / p.dt).round().max(1.0) as u64,
    };

    let mut sinks: Vec<Box<dyn FrameSink>> = Vec::new();
    if let Some(path) = &a.probe_csv {
        if session.scene.probes.is_empty() {
            return Err(bad(format!(
                "--probe-csv: scene '{}' defines no probes",
                session.scene.name
            )));
        }
        sinks.push(Box::new(
            ProbeCsvSink::create(&path.display().to_string()).map_err(|e| bad(e.to_string()))?,
        ));
    }
    if (a.series_csv.is_some() || a.series_png.is_some())
        && session.coupling.is_none()
        && session.scene.canopy.is_none()
    {
        let flag = if a.series_csv.is_some() {
            "--series-csv"
        } else {
            "--series-png"
        };
        return Err(bad(format!(
            "{flag}: scene '{}' has no fluid block and no canopy mesh",
            session.scene.name
        )));
    }
    if let Some(path) = &a.series_csv {
        sinks.push(Box::new(
            crate::io::series::SeriesCsvSink::create(&path.display().to_string())
                .map_err(|e| bad(e.to_string()))?,
        ));
    }
    if let Some(dir) = &a.series_png {
        let duration = steps as f64 * p.dt;
        sinks.push(Box::new(
            crate::io::series::SeriesPngSink::create(dir, duration, 6).map_err(|e| bad(e.to_string()))?,
        ));
    }
    if let Some(path) = &a.rrd {
        sinks.push(open_rrd(&session, path)?);
    }
    // Check the OBJ path is writable before a long run.
    if let Some(path) = &a.obj {
        std::fs::File::create(path)
            .map_err(|e| bad(format!("--obj: {}: cannot create: {e}", path.display())))?;
    }

    let bar = if std::io::stderr().is_terminal() && steps >= 1000 {
        let b = indicatif::ProgressBar::new(steps);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {per_sec}  eta {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(b)
    } else {
        None
    };
    let mut refs: Vec<&mut dyn FrameSink> = sinks
        .iter_mut()
        .map(|b| b.as_mut() as &mut dyn FrameSink)
        .collect();
    let summary = headless::run(&mut session, steps, &mut refs, |done| {
        if let Some(b) = &bar {
            b.set_position(done);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(path) = &a.obj {
        let mut s = String::new();
        crate::sim::mesh::write_obj(&session.world.topo.mesh, &session.world.state.x, &mut s)?;
        std::fs::write(path, s).map_err(|e| bad(format!("--obj: {}: {e}", path.display())))?;
    }
    report_run(&session, &summary, a.json);
    Ok(())
}

/// Opens the Rerun sink for `--rrd` (owned by the Rerun integration). An
/// unwritable path is bad input (exit code 2), reported before the run.
#[cfg(feature = "rerun")]
fn open_rrd(session: &Session, path: &Path) -> anyhow::Result<Box<dyn FrameSink>> {
    let sink = crate::io::rerun::RerunSink::create(path, session).map_err(|e| bad(format!("--rrd: {e}")))?;
    Ok(Box::new(sink))
}

/// Without the `rerun` feature there is no recorder: say how to get one.
#[cfg(not(feature = "rerun"))]
fn open_rrd(_session: &Session, path: &Path) -> anyhow::Result<Box<dyn FrameSink>> {
    Err(bad(format!(
        "--rrd {}: this drape was built without Rerun support (rebuild with the default cargo feature `rerun`)",
        path.display()
    )))
}

fn report_run(session: &Session, s: &RunSummary, as_json: bool) {
    let w = &session.world;
    let p = w.params();
    let omega = w.omega_max();
    let evals_per_s = if s.wall_s > 0.0 {
        s.evals as f64 * w.topo.springs.len() as f64 / s.wall_s
    } else {
        0.0
    };
    let v = json!({
        "scene": session.scene.name,
        "scheme": p.scheme.name(),
        "model": p.model.name(),
        "dt": p.dt,
        "steps": s.steps,
        "frames": s.frames,
        "sim_time": w.state.t,
        "wall_s": s.wall_s,
        "vertices": w.n_verts(),
        "springs": w.topo.springs.len(),
        "triangles": w.topo.mesh.triangles.len(),
        "max_valence": w.topo.max_valence,
        "energy_initial": s.initial.total,
        "energy_final": s.last.total,
        "energy_rel_drift": s.last.energy_rel_drift,
        "energy_max_abs_drift": s.max_abs_drift,
        "kinetic_final": s.last.kinetic,
        "potential_final": s.last.potential,
        "omega_max": omega,
        "omega_bound_gershgorin": w.omega_bound_gershgorin(),
        "omega_bound_sharp": w.omega_bound_sharp(),
        "omega_dt": omega * p.dt,
        "dt_limit": w.dt_limit(),
        "area_initial": s.initial.area,
        "area_final": s.last.area,
        "max_strain_final": s.last.max_strain,
        "relax_residual": session.relax_residual,
        "stages": session.stages(),
        "stable": w.stable,
        "trip": s.trip.map(|t| t.to_string()),
        "spring_evals_per_s": evals_per_s,
        "force_evals": s.evals,
    });
    let mut v = v;
    if let Some(c) = &s.chute {
        v["projected_area_initial"] = json!(c.initial.projected_area);
        v["projected_area_final"] = json!(c.last.projected_area);
        v["projected_area_max"] = json!(c.area_max);
        v["drag_final"] = json!(c.last.drag);
        v["drag_max"] = json!(c.drag_max);
        v["drag_max_time"] = json!(c.drag_max_time);
        if session.scene.canopy.is_some() {
            v["payload_velocity_initial"] = json!(c.initial.payload_velocity);
            v["payload_velocity_final"] = json!(c.last.payload_velocity);
            v["payload_airspeed_initial"] = json!(c.initial.payload_airspeed);
            v["payload_airspeed_final"] = json!(c.last.payload_airspeed);
            v["line_tension_mean_final"] = json!(c.last.line_tension_mean);
            v["line_tension_max_final"] = json!(c.last.line_tension_max);
            v["line_tension_max"] = json!(c.line_tension_max);
            v["lines_taut_initial"] = json!(c.initial.lines_taut);
            v["lines_taut_final"] = json!(c.last.lines_taut);
        }
    }
    if let Some(cp) = &session.coupling {
        let t = &cp.totals;
        let bal: Vec<f64> = (0..3)
            .map(|c| t.impulse_on_points[c] + t.fluid_momentum_change[c])
            .collect();
        v["fluid"] = json!({
            "cells": cp.fluid.cells(),
            "cell_size": cp.fluid.cell_size(),
            "fluid_steps": t.fluid_steps,
            "substeps": cp.last.substeps,
            "dt_fluid": cp.last.dt_fluid,
            "max_div_after": t.max_div_after,
            "max_div_ratio": t.max_div_ratio,
            "unconverged_projections": t.unconverged,
            "pressure_iters_per_step": if t.fluid_steps > 0 { t.pressure_iters as f64 / t.fluid_steps as f64 } else { 0.0 },
            "impulse_on_points": t.impulse_on_points,
            "fluid_momentum_change": t.fluid_momentum_change,
            "momentum_balance_rel": if t.impulse_abs > 0.0 { bal.iter().map(|b| b.abs()).fold(0.0, f64::max) / t.impulse_abs } else { 0.0 },
            "fluid_wall_s": t.fluid_wall_s,
            "frame_velocity": cp.frame_velocity,
        });
    }
    if let Some(y) = crate::study::measure::youngs_modulus(session) {
        v["youngs_modulus"] = json!({
            "force": y.force, "length": y.length, "width": y.width, "elongation": y.elongation,
            "modulus": y.modulus, "ratio_to_k": y.ratio_to_k, "mid_width_ratio": y.mid_width_ratio,
        });
    }
    if as_json {
        println!("{v}");
    } else {
        println!(
            "{}: {} steps of {} at dt = {:.4e} s (ωΔt = {:.4}), t = {:.4} s in {:.3} s wall",
            session.scene.name,
            s.steps,
            p.scheme.name(),
            p.dt,
            omega * p.dt,
            w.state.t,
            s.wall_s
        );
        println!(
            "  {} vertices, {} springs, M = {}; ω_max = {:.4e} rad/s (Gershgorin {:.4e}, sharp {:.4e})",
            w.n_verts(),
            w.topo.springs.len(),
            w.topo.max_valence,
            omega,
            w.omega_bound_gershgorin(),
            w.omega_bound_sharp()
        );
        println!(
            "  energy {:.6e} -> {:.6e} J (rel. drift {:.3e}); area {:.6} -> {:.6} m²; max strain {:.3e}",
            s.initial.total,
            s.last.total,
            s.last.energy_rel_drift,
            s.initial.area,
            s.last.area,
            s.last.max_strain
        );
        println!("  stages: {}", session.stages().join(", "));
        if let Some(c) = &s.chute {
            println!(
                "  projected area {:.4} -> {:.4} m² (max {:.4}); drag {:.4} N (max {:.4} N at t = {:.3} s)",
                c.initial.projected_area,
                c.last.projected_area,
                c.area_max,
                c.last.drag,
                c.drag_max,
                c.drag_max_time
            );
            if session.scene.canopy.is_some() {
                println!(
                    "  payload airspeed {:.4} -> {:.4} m/s; line tension mean {:.4} N, max {:.4} N; lines taut {:.0} %",
                    c.initial.payload_airspeed,
                    c.last.payload_airspeed,
                    c.last.line_tension_mean,
                    c.line_tension_max,
                    100.0 * c.last.lines_taut
                );
            }
        }
        if let Some(cp) = &session.coupling {
            let t = &cp.totals;
            println!(
                "  fluid {:?} cells of {} m: {} steps of {:.4e} s ({} fabric sub-steps), max |div u| {:.3e} 1/s, {:.1} s wall",
                cp.fluid.cells(),
                cp.fluid.cell_size(),
                t.fluid_steps,
                cp.last.dt_fluid,
                cp.last.substeps,
                t.max_div_after,
                t.fluid_wall_s
            );
        }
        println!("  {:.3e} spring evaluations/s", evals_per_s);
        if let Some(y) = crate::study::measure::youngs_modulus(session) {
            println!(
                "  Young's surface modulus E_s = F l / (D Δl) = {:.4e} N/m = {:.4} k (Δl = {:.4e} m); mid width {:.4} of rest",
                y.modulus, y.ratio_to_k, y.elongation, y.mid_width_ratio
            );
        }
        match s.trip {
            None => println!("  stable"),
            Some(t) => println!("  UNSTABLE: {t}; last good state kept (t = {:.4} s)", w.state.t),
        }
    }
}

fn cmd_oscillator(a: OscArgs) -> anyhow::Result<()> {
    if !(a.omega_dt.is_finite() && a.omega_dt > 0.0) {
        return Err(bad(format!(
            "--omega-dt: must be a finite number > 0 (got {})",
            a.omega_dt
        )));
    }
    let schemes: Vec<Scheme> = if a.scheme == "all" {
        Scheme::ALL.to_vec()
    } else {
        vec![parse_scheme(&a.scheme, "--scheme")?]
    };
    if a.steps.iter().any(|&n| n == 0 || n > 100_000_000) {
        return Err(bad("--steps: each must be between 1 and 100000000"));
    }
    let mut rows = Vec::new();
    for &s in &schemes {
        for &n in &a.steps {
            let change = integrate::oscillator_energy_change(s, a.omega_dt, n);
            let analytic = integrate::analytic_growth_factor(s, a.omega_dt).map(|g| g.powf(n as f64) - 1.0);
            rows.push((s, n, change, analytic));
        }
    }
    if a.json {
        let j = |v: f64| if v.is_finite() { json!(v) } else { json!("inf") };
        let out: Vec<_> = rows
            .iter()
            .map(|(s, n, c, an)| {
                json!({"scheme": s.name(), "omega_dt": a.omega_dt, "steps": n, "energy_rel_change": j(*c),
                       "analytic": an.map(j)})
            })
            .collect();
        if out.len() == 1 {
            println!("{}", out[0]);
        } else {
            println!("{}", serde_json::Value::Array(out));
        }
    } else {
        println!(
            "scalar test y' = iωy, ωΔt = {}: relative energy change ΔE/E0",
            a.omega_dt
        );
        println!(
            "{:<18} {:>10} {:>14} {:>14}",
            "scheme", "steps", "measured", "analytic χ²ᴺ−1"
        );
        for (s, n, c, an) in rows {
            let an = an
                .map(|v| format!("{v:>14.4e}"))
                .unwrap_or_else(|| format!("{:>14}", "-"));
            println!("{:<18} {:>10} {:>14.4e} {}", s.name(), n, c, an);
        }
    }
    Ok(())
}

fn cmd_serve(a: ServeArgs) -> anyhow::Result<()> {
    use std::io::Write;
    use tracing_subscriber::EnvFilter;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,tower_http=info")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    if !a.scene.is_file() {
        return Err(bad(format!("{}: (file): no such scene file", a.scene.display())));
    }
    let scene_dir = match a.scene.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut config = crate::serve::Config::new(scene_dir, a.scene.clone());
    config.addr = a.addr;
    config.rrd = a.rrd;
    config.cors_origin = a.cors_origin;
    if let Some(r) = a.recordings {
        config.recordings_dir = r;
    }
    if let Some(w) = a.web {
        config.web_dir = w;
    }
    config.runner.running = !a.paused;
    if a.fast {
        config.runner.pacing = crate::serve::sim_thread::Pacing::Fast;
    }
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let server = crate::serve::spawn(config).await.map_err(|e| match e {
            crate::serve::ServerError::Bind { .. } => anyhow::Error::new(e),
            other => bad(other.to_string()),
        })?;
        // Tests and scripts read this line to learn the port.
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on http://{}", server.addr)?;
        out.flush()?;
        drop(out);
        tokio::signal::ctrl_c().await?;
        tracing::info!("Ctrl-C: shutting down");
        server.shutdown().await?;
        Ok(())
    })
}

fn parse_schemes(list: &[String], flag: &str) -> anyhow::Result<Vec<Scheme>> {
    if list.is_empty() {
        return Ok(Scheme::ALL.to_vec());
    }
    list.iter().map(|s| parse_scheme(s, flag)).collect()
}

fn create_dir(dir: &Path, flag: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("{flag}: {}: cannot create: {e}", dir.display())))
}

fn cmd_spectrum(a: SpectrumArgs) -> anyhow::Result<()> {
    use crate::study::spectrum;
    set_threads(a.threads)?;
    let mut scene = load_scene(&a.scene)?;
    let probe = if let Some(i) = scene.probes.iter().position(|p| p.name == a.probe) {
        i
    } else {
        let v: usize = a.probe.parse().map_err(|_| {
            let names: Vec<&str> = scene.probes.iter().map(|p| p.name.as_str()).collect();
            bad(format!(
                "--probe: '{}' is neither a vertex index nor a probe of the scene ({})",
                a.probe,
                names.join(", ")
            ))
        })?;
        if v >= scene.mesh.n_verts() {
            return Err(bad(format!(
                "--probe: vertex {v} out of range (mesh has {} vertices)",
                scene.mesh.n_verts()
            )));
        }
        scene.probes.push(scene::Probe {
            name: format!("v{v}"),
            vertex: v as u32,
        });
        scene.probes.len() - 1
    };
    let duration = match a.duration {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(d) => return Err(bad(format!("--duration: must be a finite number > 0 (got {d})"))),
        None => scene.duration,
    };
    create_dir(&a.out, "--out")?;
    let mut session = Session::new(scene);
    let dt = session.world.params().dt;
    let steps = (duration / dt).round().max(2.0) as u64;
    // At most 2^18 samples: sample every few steps on very long runs.
    let every = steps.div_ceil(1 << 18).max(1);
    let series = spectrum::record(&mut session, probe, steps, every);
    let s = spectrum::analyse(&session, &series);
    let name = &session.scene.name;
    let csv = a.out.join(format!("{name}_spectrum.csv"));
    let png = a.out.join(format!("{name}_spectrum.png"));
    spectrum::write_csv(&csv, &s).map_err(|e| anyhow::anyhow!("{}: {e}", csv.display()))?;
    let title = format!(
        "{name}: probe '{}' (k/m = {:.0})",
        session.scene.probes[probe].name,
        session.world.params().k / session.world.params().m
    );
    spectrum::plot_spectrum(&png, &title, &s).map_err(|e| anyhow::anyhow!(e))?;
    let normal_slower = s.peak_normal < s.peak_tangential;
    if a.json {
        println!(
            "{}",
            json!({
                "scene": name, "probe": session.scene.probes[probe].name,
                "vertex": session.scene.probes[probe].vertex, "samples": s.samples, "df_hz": s.df,
                "nu_c_hz": s.nu_c, "lanczos_hz": s.lanczos_hz,
                "highest_tangential_hz": s.highest_tangential, "highest_normal_hz": s.highest_normal,
                "peak_tangential_hz": s.peak_tangential, "peak_normal_hz": s.peak_normal,
                "normal_slower": normal_slower, "stable": s.stable,
                "csv": csv.display().to_string(), "png": png.display().to_string(),
            })
        );
    } else {
        println!(
            "{name}: {} samples at {:.4e} s, resolution {:.4} Hz{}",
            s.samples,
            series.dt,
            s.df,
            if s.stable {
                ""
            } else {
                " (UNSTABLE: stopped early)"
            }
        );
        println!(
            "  ν_c = sqrt(M k/m)/2π = {:.3} Hz; Lanczos ω_max/2π = {:.3} Hz",
            s.nu_c, s.lanczos_hz
        );
        println!(
            "  highest frequency > {:.0} % of peak: tangential {:.3} Hz, normal {:.3} Hz",
            100.0 * spectrum::CARRIED,
            s.highest_tangential,
            s.highest_normal
        );
        println!(
            "  peak: tangential {:.3} Hz, normal {:.3} Hz (normal {} slower)",
            s.peak_tangential,
            s.peak_normal,
            if normal_slower { "is" } else { "is not" }
        );
        println!("  wrote {} and {}", csv.display(), png.display());
    }
    Ok(())
}

fn limit_json(l: &crate::study::stress::Limit) -> serde_json::Value {
    json!({"omega_dt": l.value, "capped": l.capped, "none": l.none})
}

fn limit_text(l: &crate::study::stress::Limit) -> String {
    if l.none {
        format!("< {:.3}", l.value)
    } else if l.capped {
        format!(">= {:.3}", l.value)
    } else {
        format!("{:.4}", l.value)
    }
}

fn cmd_stress(a: StressArgs) -> anyhow::Result<()> {
    use crate::study::stress::{self, Case, StressOptions};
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
        let lim: Vec<_> = limits
            .iter()
            .map(|l| {
                json!({"scheme": l.scheme.name(), "theory": if l.theory.is_finite() { json!(l.theory) } else { json!("inf") },
                       "stable": limit_json(&l.stable), "energy_1e-3": limit_json(&l.energy)})
            })
            .collect();
        let cs: Vec<_> = cases
            .iter()
            .map(|c| {
                json!({"case": c.case.name(), "scheme": c.scheme.name(), "stable": c.stable, "trip": c.trip,
                       "steps": c.steps, "frames": c.frames, "finite_state": c.finite_state,
                       "finite_outputs": c.finite_outputs})
            })
            .collect();
        println!(
            "{}",
            json!({"scene": scene.name, "omega_max": bench.omega_max, "periods": a.periods,
                   "energy_tol": stress::ENERGY_TOL, "schemes": lim, "cases": cs})
        );
    } else {
        println!(
            "{}: ω_max = {:.4e} rad/s; trials of {} periods of ω_max",
            scene.name, bench.omega_max, a.periods
        );
        println!(
            "{:<18} {:>12} {:>14} {:>16}",
            "scheme", "theory ωΔt", "stable ωΔt", "|ΔE|<1e-3 ωΔt"
        );
        for l in &limits {
            println!(
                "{:<18} {:>12.4} {:>14} {:>16}",
                l.scheme.name(),
                l.theory,
                limit_text(&l.stable),
                limit_text(&l.energy)
            );
        }
        if !cases.is_empty() {
            println!(
                "{:<22} {:<18} {:>7} {:>7} {:>8} trip",
                "case", "scheme", "stable", "steps", "finite"
            );
            for c in &cases {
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
    }
    if cases.iter().any(|c| !(c.finite_state && c.finite_outputs)) {
        anyhow::bail!("a stress case let a non-finite value through the guard");
    }
    Ok(())
}

fn cmd_work_precision(a: WpArgs) -> anyhow::Result<()> {
    use crate::io::plot::{Series, plot_lines};
    use crate::study::work_precision::{self, WorkPrecision};
    set_threads(a.threads)?;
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
    let scene = load_scene(&a.scene)?;
    create_dir(&a.out, "--out")?;
    let wp = WorkPrecision::new(&scene, a.t_end);
    let pts = wp.sweep(&schemes, &sweep);
    let name = &scene.name;
    let csv = a.out.join(format!("{name}_work_precision.csv"));
    let png = a.out.join(format!("{name}_work_precision.png"));
    let mut text = String::from("scheme,omega_dt,dt,steps,error,energy_error,wall_s,evals,stable\n");
    for p in &pts {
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
    std::fs::write(&csv, text).map_err(|e| anyhow::anyhow!("{}: {e}", csv.display()))?;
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
        &png,
        (720, 480),
        &format!("{name}: work-precision to t = {} s", a.t_end),
        "log10 wall time (s)",
        "log10 relative position error",
        &series,
        &[],
    )
    .map_err(|e| anyhow::anyhow!(e))?;
    let tol = 1e-6;
    let best = work_precision::cheapest(&pts, tol);
    let rk4_01 = pts
        .iter()
        .find(|p| p.scheme == Scheme::Rk4 && (p.omega_dt - 0.1).abs() < 1e-12)
        .copied();
    let fits: Vec<_> = schemes
        .iter()
        .filter_map(|&s| work_precision::fit_order(&pts, s).map(|(c, p)| (s, c, p)))
        .collect();
    if a.json {
        let rows: Vec<_> = pts
            .iter()
            .map(|p| {
                let f = |v: f64| if v.is_finite() { json!(v) } else { json!("inf") };
                json!({"scheme": p.scheme.name(), "omega_dt": p.omega_dt, "dt": p.dt, "steps": p.steps,
                       "error": f(p.error), "energy_error": f(p.energy_error), "wall_s": p.wall_s,
                       "evals": p.evals, "stable": p.stable})
            })
            .collect();
        let fj: Vec<_> = fits
            .iter()
            .map(|(s, c, p)| json!({"scheme": s.name(), "c": c, "order": p}))
            .collect();
        println!(
            "{}",
            json!({"scene": name, "t_end": a.t_end, "omega_max": wp.omega_max,
                   "reference_omega_dt": work_precision::REFERENCE_OMEGA_DT, "reference_wall_s": wp.reference_wall_s,
                   "points": rows, "fits": fj,
                   "cheapest_1e-6": best.map(|b| json!({"scheme": b.scheme.name(), "omega_dt": b.omega_dt,
                        "evals": b.evals, "wall_s": b.wall_s, "error": b.error})),
                   "csv": csv.display().to_string(), "png": png.display().to_string()})
        );
    } else {
        println!(
            "{name}: to t = {} s, ω_max = {:.4e} rad/s, reference RK4 ωΔt = {} ({:.2} s wall)",
            a.t_end,
            wp.omega_max,
            work_precision::REFERENCE_OMEGA_DT,
            wp.reference_wall_s
        );
        println!(
            "{:<18} {:>7} {:>9} {:>11} {:>11} {:>9} {:>10}",
            "scheme", "ωΔt", "steps", "error", "energy err", "wall s", "evals"
        );
        for p in &pts {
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
        for (s, c, p) in &fits {
            println!("  fit {:<18} error ≈ {c:.3e} (ωΔt)^{p:.2}", s.name());
        }
        match best {
            Some(b) => {
                print!(
                    "  cheapest at error <= {tol:e}: {} at ωΔt = {} ({} evals, {:.3} s)",
                    b.scheme.name(),
                    b.omega_dt,
                    b.evals,
                    b.wall_s
                );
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
            None => println!("  no run reached error <= {tol:e}"),
        }
        println!("  wrote {} and {}", csv.display(), png.display());
    }
    Ok(())
}
