//! The `drape` command line (contract in DESIGN.md). Thin: parse flags,
//! call the library, print. Exit code 2 with one line on bad input.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use serde_json::json;

use drape::integrate::{self, Scheme};
use drape::scene;
use drape::session::{RunSummary, Session};
use drape::sink::{FrameSink, ProbeCsvSink};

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

fn main() -> ExitCode {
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
    let mut p = session.world.params;
    if let Some(s) = &a.scheme {
        p.scheme = parse_scheme(s, "--scheme")?;
        if a.dt.is_none() {
            // Re-derive Δt for the new scheme when the scene asked for auto.
            if let scene::DtChoice::Auto { .. } = session.scene.dt {
                p.dt = drape::analysis::default_omega_dt(p.scheme) / session.world.omega_max();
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
    let summary = session.run(steps, &mut refs, |done| {
        if let Some(b) = &bar {
            b.set_position(done);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(path) = &a.obj {
        let mut s = String::new();
        drape::mesh::write_obj(&session.world.topo.mesh, &session.world.state.x, &mut s)?;
        std::fs::write(path, s).map_err(|e| bad(format!("--obj: {}: {e}", path.display())))?;
    }
    report_run(&session, &summary, a.json);
    Ok(())
}

/// Opens the Rerun sink for `--rrd` (owned by the Rerun integration). An
/// unwritable path is bad input (exit code 2), reported before the run.
#[cfg(feature = "rerun")]
fn open_rrd(session: &Session, path: &Path) -> anyhow::Result<Box<dyn FrameSink>> {
    let sink = drape::rerun_sink::RerunSink::create(path, session).map_err(|e| bad(format!("--rrd: {e}")))?;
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
    let p = w.params;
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
    if let Some(y) = drape::measure::youngs_modulus(session) {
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
        println!("  {:.3e} spring evaluations/s", evals_per_s);
        if let Some(y) = drape::measure::youngs_modulus(session) {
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
    let mut config = drape::server::Config::new(scene_dir, a.scene.clone());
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
        config.runner.pacing = drape::runner::Pacing::Fast;
    }
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let server = drape::server::spawn(config).await.map_err(|e| match e {
            drape::server::ServerError::Bind { .. } => anyhow::Error::new(e),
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
