//! The `drape` command line (contract in DESIGN.md). Thin: parse flags,
//! call the library, print. Exit code 2 with one line on bad input.
//!
//! This file holds the clap types and the dispatch; each subcommand lives in
//! its own file, and every `--json` output is a `Serialize` struct printed by
//! [`print_json`].

mod bench;
mod oscillator;
mod report;
mod run;
mod scenes;
mod serve;
mod spectrum;
mod stress;
mod sweep;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use serde::Serialize;

use crate::scene;
use crate::scene::builtin::{Catalog, SceneRef};
use crate::sim::integrate::Scheme;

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
    /// List the scenes built into this binary, with their descriptions.
    Scenes(ScenesArgs),
    /// Parameter studies: expand a sweep file into variants, run them, collect a table.
    Sweep(sweep::SweepArgs),
}

/// How a scene argument reads (see `scene::builtin::SceneRef::parse`).
const SCENE_HELP: &str = "Scene: a built-in name (`drape scenes` lists them), or a scene file \
     (an argument with a '/' or ending in .json)";

#[derive(clap::Args, Debug)]
struct SpectrumArgs {
    #[arg(help = SCENE_HELP)]
    scene: String,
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
    #[arg(help = SCENE_HELP)]
    scene: String,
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
    /// Every shipped scene headless: real-time factor, spring evaluations
    /// per second, the stages its step runs, and whether it keeps real time.
    Live(bench::LiveArgs),
}

#[derive(clap::Args, Debug)]
struct WpArgs {
    #[arg(help = SCENE_HELP)]
    scene: String,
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
    /// Scene to start with: a built-in name or a scene file (the scenes of
    /// that file's folder then load by name too, unless --scenes is given).
    #[arg(default_value = "drum")]
    scene: String,
    /// A folder of scene files that load by name besides the built-in ones
    /// (a file there wins over a built-in scene of the same name).
    #[arg(long)]
    scenes: Option<PathBuf>,
    /// Address to listen on (port 0: any free port; the chosen one is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// Record the session into this Rerun file from the start.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Folder for `POST /api/record`, created when first needed.
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
    /// Serve the web client from this folder, read on every request (for
    /// development: a reload shows an edit); default: the client built in.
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
    /// Control token for POST/PATCH (default: the DRAPE_TOKEN environment
    /// variable; off loopback without either, one is generated and printed).
    #[arg(long)]
    token: Option<String>,
    /// Whether watching (GET, /ws) needs the token too: open or token.
    #[arg(long, default_value = "open", value_parser = ["open", "token"])]
    viewers: String,
    /// A host name besides the bound address that requests may use (Host
    /// and Origin checks); repeat for several.
    #[arg(long = "allow-host")]
    allow_host: Vec<String>,
    /// Behind a reverse proxy: honour X-Forwarded-Host/-For and require a token.
    #[arg(long)]
    behind_proxy: bool,
    /// Largest recording file, MB.
    #[arg(long, default_value_t = 1024)]
    max_recording_mb: u64,
    /// Largest total of the recordings folder, MB.
    #[arg(long, default_value_t = 10240)]
    max_recordings_total_mb: u64,
    /// Most vertices of a scene loaded over the network.
    #[arg(long, default_value_t = 250_000)]
    max_scene_verts: usize,
    /// Most WebSocket clients at once.
    #[arg(long, default_value_t = 64)]
    max_clients: usize,
    /// Also stream to a running Rerun viewer: HOST:PORT of its gRPC port
    /// (a viewer listens on 9876) or rerun+http://HOST:PORT/proxy. A new
    /// recording per scene; a viewer that is not there is reported once.
    #[arg(long, value_name = "ADDR")]
    rerun_connect: Option<String>,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    #[arg(help = SCENE_HELP)]
    scene: String,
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
    /// Also stream to a running Rerun viewer: HOST:PORT of its gRPC port
    /// (a viewer listens on 9876) or rerun+http://HOST:PORT/proxy. A viewer
    /// that is not there is reported once; the run goes on.
    #[arg(long, value_name = "ADDR")]
    rerun_connect: Option<String>,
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

#[derive(clap::Args, Debug)]
struct ScenesArgs {
    /// Print a JSON array of `{"name", "description"}` on stdout.
    #[arg(long)]
    json: bool,
}

/// A user error (bad flag, bad scene): printed as one line, exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInputError(String);

fn bad(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInputError(msg.into()))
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
        Cmd::Run(a) => run::cmd_run(a),
        Cmd::Oscillator(a) => oscillator::cmd_oscillator(a),
        Cmd::Serve(a) => serve::cmd_serve(a),
        Cmd::Spectrum(a) => spectrum::cmd_spectrum(a),
        Cmd::Stress(a) => stress::cmd_stress(a),
        Cmd::Bench(a) => match a.what {
            BenchCmd::WorkPrecision(w) => bench::cmd_work_precision(w),
            BenchCmd::Live(l) => bench::cmd_live(l),
        },
        Cmd::Scenes(a) => scenes::cmd_scenes(a),
        Cmd::Sweep(a) => sweep::cmd_sweep(a),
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

/// Prints a `--json` report as one line. It goes through `serde_json::Value`,
/// whose maps keep their keys sorted: every report has printed its keys in
/// alphabetical order since the first release, whatever order the struct
/// declares them in, and scripts diff these lines.
fn print_json(report: &impl Serialize) -> anyhow::Result<()> {
    let value = serde_json::to_value(report)?;
    println!("{value}");
    Ok(())
}

/// A number in a `--json` report that may be infinite or NaN: printed as the
/// number when finite, else as the string `"inf"` (JSON has no infinity).
#[derive(Debug, Clone, Copy, Serialize)]
#[serde(untagged)]
enum MaybeInf {
    Finite(f64),
    Inf(&'static str),
}

impl From<f64> for MaybeInf {
    fn from(v: f64) -> Self {
        if v.is_finite() {
            MaybeInf::Finite(v)
        } else {
            MaybeInf::Inf("inf")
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

/// Loads the scene an argument names (a built-in name or a file), turning
/// its error into a one-line bad-input error.
fn load_scene(arg: &str) -> anyhow::Result<scene::Scene> {
    Catalog::default()
        .load_ref(&SceneRef::parse(arg))
        .map_err(|e| bad(e.to_string()))
}

fn parse_scheme(s: &str, flag: &str) -> anyhow::Result<Scheme> {
    Scheme::from_name(s).ok_or_else(|| {
        bad(format!(
            "{flag}: unknown scheme '{s}' (expected {})",
            Scheme::names()
        ))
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
