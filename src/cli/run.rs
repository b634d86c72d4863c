//! `drape run`: a scene headless, with its optional sinks (probe and series
//! CSV, series PNGs, Rerun, OBJ), then the report.

use std::io::IsTerminal;
use std::path::Path;

use super::{RunArgs, bad, load_scene, parse_scheme, set_threads};
use crate::io::probe_csv::ProbeCsvSink;
use crate::run::headless;
use crate::run::session::Session;
use crate::run::sink::FrameSink;
use crate::scene;
use crate::sim::Params;

pub(super) fn cmd_run(a: RunArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    let scene = load_scene(&a.scene)?;
    let mut session = Session::new(scene);
    session
        .world
        .check_damping_limit()
        .map_err(|e| bad(format!("{}: material.{}: {}", a.scene, e.field, e.reason)))?;
    let p = apply_overrides(&mut session, &a)?;
    let steps = match (a.steps, a.duration) {
        (Some(n), _) => n,
        (None, Some(d)) => {
            if !(d.is_finite() && d > 0.0) {
                return Err(bad(format!("--duration: must be a finite number > 0 (got {d})")));
            }
            headless::steps_for(d, p.dt)
        }
        (None, None) => headless::steps_for(session.scene.duration, p.dt),
    };
    let mut sinks = open_sinks(&session, &a, steps as f64 * p.dt)?;
    // Check the OBJ path is writable before a long run.
    if let Some(path) = &a.obj {
        std::fs::File::create(path)
            .map_err(|e| bad(format!("--obj: {}: cannot create: {e}", path.display())))?;
    }

    let bar = progress_bar(steps);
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
    super::report::report_run(&session, &summary, a.json)
}

/// `step_policy` of `drape run --json`: the scheme and ωΔt the run stepped
/// with and why (the scene file's policy, or the `--scheme`/`--dt` flags).
#[derive(Debug, serde::Serialize)]
pub(super) struct StepPolicyReport {
    pub scheme: &'static str,
    pub omega_dt: f64,
    pub reason: String,
    pub tolerance: Option<f64>,
    pub source: &'static str,
}

impl StepPolicyReport {
    pub fn of(session: &Session) -> Self {
        let w = &session.world;
        let p = w.params();
        let sp = scene::StepPolicy::current(&session.scene, p.scheme, p.dt, w.omega_max(), "command line");
        Self::from(&sp)
    }
}

impl From<&scene::StepPolicy> for StepPolicyReport {
    fn from(sp: &scene::StepPolicy) -> Self {
        StepPolicyReport {
            scheme: sp.scheme.name(),
            omega_dt: sp.omega_dt,
            reason: sp.reason.clone(),
            tolerance: sp.tolerance,
            source: sp.source,
        }
    }
}

/// `--scheme` and `--dt` over the scene's integrator; returns the parameters
/// the run uses.
fn apply_overrides(session: &mut Session, a: &RunArgs) -> anyhow::Result<Params> {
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
    Ok(p)
}

/// The sinks the flags ask for, each opened (and its path checked) before
/// the run. `duration` is the simulated time the run will cover.
fn open_sinks(session: &Session, a: &RunArgs, duration: f64) -> anyhow::Result<Vec<Box<dyn FrameSink>>> {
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
        sinks.push(Box::new(
            crate::io::series::SeriesPngSink::create(dir, duration, 6).map_err(|e| bad(e.to_string()))?,
        ));
    }
    if let Some(path) = &a.rrd {
        sinks.push(open_rrd(session, path)?);
    }
    if let Some(addr) = &a.rerun_connect {
        sinks.push(open_live(session, addr)?);
    }
    Ok(sinks)
}

/// A progress bar on stderr for runs long enough to want one, when stderr is a TTY.
fn progress_bar(steps: u64) -> Option<indicatif::ProgressBar> {
    if !(std::io::stderr().is_terminal() && steps >= 1000) {
        return None;
    }
    let b = indicatif::ProgressBar::new(steps);
    b.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {per_sec}  eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    Some(b)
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

/// Opens the live Rerun stream for `--rerun-connect` (a malformed ADDR is
/// bad input, exit code 2). An unreachable viewer is no error: the stream
/// says so once on stderr and the run goes on.
#[cfg(feature = "rerun")]
fn open_live(session: &Session, addr: &str) -> anyhow::Result<Box<dyn FrameSink>> {
    use crate::io::rerun::{LiveStatus, LiveTarget, RerunSink};
    let target = LiveTarget::parse(addr).map_err(|e| bad(format!("--rerun-connect: {e}")))?;
    let status = std::sync::Arc::new(LiveStatus::new(&target, |msg| eprintln!("warning: {msg}")));
    let sink =
        RerunSink::connect(&target, status, session).map_err(|e| bad(format!("--rerun-connect: {e}")))?;
    Ok(Box::new(sink))
}

/// Without the `rerun` feature there is no live stream either.
#[cfg(not(feature = "rerun"))]
fn open_live(_session: &Session, addr: &str) -> anyhow::Result<Box<dyn FrameSink>> {
    Err(bad(format!(
        "--rerun-connect {addr}: this drape was built without Rerun support (rebuild with the default cargo feature `rerun`)"
    )))
}
