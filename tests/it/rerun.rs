//! Rerun recordings, checked with the official tools of the pinned version:
//! `rerun rrd verify` (the CLI of `rerun-sdk==0.36.3`) and the SDK's own
//! reader (`scripts/rerun_readback.py`, `rerun.experimental.RrdReader`).
//!
//! The CLI is found as `$RERUN_BIN`, else `<repo>/.venv/bin/rerun`, else
//! `rerun` on PATH; the Python that runs the read-back is `$RERUN_PYTHON`,
//! else the `python` next to that CLI (same venv), else `python3`. Missing
//! tools fail the tests: set up the venv with
//! `python3 -m venv .venv && .venv/bin/pip install rerun-sdk==0.36.3`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

use drape::io::rerun::RerunSink;
use drape::run::session::Session;
use drape::run::sink::FrameSink;
use drape::sim::ParamsUpdate;

const SETUP: &str = "run the setup: `python3 -m venv .venv && .venv/bin/pip install rerun-sdk==0.36.3` \
                     in the repository root, or set RERUN_BIN to the `rerun` CLI of rerun-sdk 0.36.3";

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("rerun-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create scratch dir");
    d
}

/// The official `rerun` CLI; panics (fails the test) with the setup hint.
fn rerun_cli() -> PathBuf {
    if let Some(p) = std::env::var_os("RERUN_BIN") {
        let p = PathBuf::from(p);
        assert!(p.is_file(), "RERUN_BIN={} is not a file; {SETUP}", p.display());
        return p;
    }
    let venv = repo().join(".venv/bin/rerun");
    if venv.is_file() {
        return venv;
    }
    let on_path = Command::new("rerun").arg("--version").output();
    match on_path {
        Ok(o) if o.status.success() => PathBuf::from("rerun"),
        _ => panic!("the Rerun CLI was not found ($RERUN_BIN, .venv/bin/rerun, PATH); {SETUP}"),
    }
}

/// The Python with `rerun-sdk` installed (see the module docs).
fn python(cli: &Path) -> PathBuf {
    if let Some(p) = std::env::var_os("RERUN_PYTHON") {
        return PathBuf::from(p);
    }
    if let Some(dir) = cli.parent() {
        for name in ["python", "python3"] {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    PathBuf::from("python3")
}

fn run(cmd: &mut Command) -> Output {
    cmd.output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}; {SETUP}"))
}

/// `rerun rrd verify FILE` must say the file verified. (It exits 0 even for
/// an empty file, so the output is what counts.)
fn verify(rrd: &Path) {
    let out = run(Command::new(rerun_cli()).args(["rrd", "verify"]).arg(rrd));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "rerun rrd verify failed: {text}");
    assert!(
        text.contains("1 file verified"),
        "rerun rrd verify did not verify the file: {text}"
    );
}

/// The read-back summary of `scripts/rerun_readback.py`.
fn read_back(rrd: &Path) -> Value {
    let cli = rerun_cli();
    let out = run(Command::new(python(&cli))
        .arg(repo().join("scripts/rerun_readback.py"))
        .arg(rrd));
    assert!(
        out.status.success(),
        "read-back failed: {}; {SETUP}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("read-back prints JSON")
}

/// `drape run SCENE --steps N --rrd FILE --json`: the run's JSON report.
fn drape_run(scene: &Path, steps: u64, rrd: &Path) -> Value {
    let out = run(Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("run")
        .arg(scene)
        .args(["--steps", &steps.to_string(), "--json", "--rrd"])
        .arg(rrd));
    assert!(
        out.status.success(),
        "drape run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("drape run --json prints JSON")
}

fn strings(v: &Value) -> Vec<&str> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|s| s.as_str().expect("string"))
        .collect()
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|s| s.as_u64().expect("integer"))
        .collect()
}

#[test]
fn drum_recording_verifies_and_reads_back_frame_by_frame() {
    let dir = scratch("drum");
    let rrd = dir.join("drum.rrd");
    let steps = 400;
    let report = drape_run(&repo().join("scenes/drum.json"), steps, &rrd);
    let frames = report["frames"].as_u64().unwrap();
    let n_verts = report["vertices"].as_u64().unwrap();
    assert!(frames > 10, "a short run still has many output frames ({frames})");

    verify(&rrd);
    let back = read_back(&rrd);
    assert_eq!(back["recordings"], 1);
    assert_eq!(back["application_id"], "drape");

    assert_eq!(strings(&back["static_entities"]), ["/", "/cloth"]);
    let temporal = strings(&back["temporal_entities"]);
    for e in [
        "/cloth",
        "/energy/kinetic",
        "/energy/potential",
        "/energy/total",
        "/params/k",
        "/params/m",
        "/params/kappa",
        "/params/dt",
        "/probes/sample/d_t1",
        "/probes/sample/d_t2",
        "/probes/sample/d_n",
    ] {
        assert!(temporal.contains(&e), "{e} missing from {temporal:?}");
    }
    // The drum is a surface: no curves, no obstacles.
    assert!(!temporal.contains(&"/lines"));
    for (e, t) in back["timelines"].as_object().unwrap() {
        assert_eq!(strings(t), ["sim_time", "step"], "timelines of {e}");
    }

    // One row per output frame, at the frames' steps: 0, then every
    // steps_per_frame, ending at the last step run.
    for e in ["/cloth", "/energy/total", "/probes/sample/d_n"] {
        assert_eq!(back["rows"][e].as_u64(), Some(frames), "rows of {e}");
    }
    let cloth_steps = u64s(&back["steps"]["/cloth"]);
    assert_eq!(cloth_steps.first(), Some(&0));
    assert_eq!(cloth_steps.last(), Some(&report["steps"].as_u64().unwrap()));
    assert!(
        cloth_steps.windows(2).all(|w| w[0] < w[1]),
        "steps increase: {cloth_steps:?}"
    );
    // Parameters never changed: logged once, at the first frame.
    assert_eq!(u64s(&back["steps"]["/params/k"]), [0]);

    let counts = u64s(&back["cloth_vertex_counts"]);
    assert_eq!(counts.len() as u64, frames);
    assert!(
        counts.iter().all(|&c| c == n_verts),
        "vertex counts {counts:?} != {n_verts}"
    );
    assert!(u64s(&back["cloth_normal_counts"]).iter().all(|&c| c == n_verts));
    assert_eq!(back["cloth_triangles"], report["triangles"]);
}

/// The collision stage's counters per output frame (`/collision/*`): one
/// row per frame, summing to the run's `collision` totals; the obstacle
/// ones only for a scene without self-collision, none for the drum.
#[test]
fn collision_counters_are_recorded_per_frame_and_sum_to_the_run() {
    let dir = scratch("collision");
    let rrd = dir.join("fold.rrd");
    // 150 steps: fold's bottom edge on the ground and the first self-contacts.
    let report = drape_run(&repo().join("scenes/fold.json"), 150, &rrd);
    verify(&rrd);
    let back = read_back(&rrd);
    let c = &report["collision"];
    assert!(c["obstacle_contacts"].as_u64().unwrap() > 0, "{c}");
    assert!(c["self_contacts"].as_u64().unwrap() > 0, "{c}");
    let temporal = strings(&back["temporal_entities"]);
    let sums = &back["scalar_sums"];
    for (entity, key) in [
        ("obstacle_contacts", "obstacle_contacts"),
        ("edge_contacts", "edge_contacts"),
        ("face_contacts", "face_contacts"),
        ("self_contacts", "self_contacts"),
        ("ccd_hits", "ccd_hits"),
        ("requery_hits", "requery_hits"),
        ("zones", "zones"),
    ] {
        let e = format!("/collision/{entity}");
        assert!(temporal.contains(&e.as_str()), "{e} missing from {temporal:?}");
        assert_eq!(back["rows"][&e], report["frames"], "rows of {e}");
        assert_eq!(
            sums[&e].as_f64(),
            c[key].as_u64().map(|n| n as f64),
            "Σ {e} over the frames against the run's {key}"
        );
    }
    for key in ["obstacle_wall_s", "self_wall_s"] {
        let e = format!("/collision/{key}");
        let (got, want) = (sums[&e].as_f64().unwrap(), c[key].as_f64().unwrap());
        assert!(
            want > 0.0 && (got - want).abs() <= 1e-9 * want,
            "Σ {e} = {got} vs {want}"
        );
        assert_eq!(back["rows"][&e], report["frames"], "rows of {e}");
    }
    // The frame steps of the counters are the cloth's.
    assert_eq!(back["steps"]["/collision/self_contacts"], back["steps"]["/cloth"]);

    // Obstacles only: no self-collision entities. No collision: none.
    let chain = drape_run(&chain_scene(&dir), 100, &dir.join("chain.rrd"));
    let back = read_back(&dir.join("chain.rrd"));
    let temporal = strings(&back["temporal_entities"]);
    assert!(temporal.contains(&"/collision/obstacle_contacts"), "{temporal:?}");
    assert!(!temporal.contains(&"/collision/self_contacts"), "{temporal:?}");
    assert_eq!(
        back["scalar_sums"]["/collision/obstacle_contacts"].as_f64(),
        chain["collision"]["obstacle_contacts"].as_u64().map(|n| n as f64)
    );
    drape_run(&repo().join("scenes/drum.json"), 20, &dir.join("drum.rrd"));
    let back = read_back(&dir.join("drum.rrd"));
    assert!(
        !strings(&back["temporal_entities"])
            .iter()
            .any(|e| e.starts_with("/collision")),
        "{}",
        back["temporal_entities"]
    );
}

/// Writes `DIR/chain.json`: a chain pinned at both ends falling onto a ball
/// above the ground (curves and obstacles in one scene).
fn chain_scene(dir: &Path) -> PathBuf {
    let scene = dir.join("chain.json");
    std::fs::write(
        &scene,
        r#"{
          "name": "chain_on_ball",
          "mesh": {"kind": "chain", "start": [-1, 0, 0], "end": [1, 0, 0], "segments": 20},
          "material": {"model": "fabric", "k": 1000, "m": 0.1, "kappa": 0.1},
          "pin": {"vertices": [0, 20]},
          "drive": {"gravity": [0, 0, -9.81]},
          "integrator": {"scheme": "rk4", "dt": "auto", "omega_dt": 0.1},
          "collision": {"obstacles": [
            {"kind": "sphere", "center": [0, 0, -0.4], "radius": 0.3},
            {"kind": "plane", "point": [0, 0, -1], "normal": [0, 0, 1]}
          ]},
          "duration": 0.2,
          "output": {"fps": 60}
        }"#,
    )
    .unwrap();
    scene
}

#[test]
fn curves_and_obstacles_are_recorded() {
    let dir = scratch("chain");
    let scene = chain_scene(&dir);
    let rrd = dir.join("chain.rrd");
    let report = drape_run(&scene, 200, &rrd);
    verify(&rrd);
    let back = read_back(&rrd);
    assert_eq!(
        strings(&back["static_entities"]),
        ["/", "/lines", "/obstacles/plane_1", "/obstacles/sphere_0"]
    );
    assert_eq!(back["rows"]["/lines"], report["frames"]);
    // No triangles: nothing to show as a mesh.
    assert!(!strings(&back["temporal_entities"]).contains(&"/cloth"));
}

#[test]
fn parameter_changes_appear_in_the_recording() {
    let dir = scratch("params");
    let rrd = dir.join("params.rrd");
    let scene = drape::scene::load(&repo().join("scenes/drum.json")).unwrap();
    let mut session = Session::new(scene);
    let mut sink = RerunSink::create(&rrd, &session).unwrap();
    let per = session.steps_per_frame();
    let mut frames = 0;
    for i in 0..6 {
        if i == 3 {
            // What the server does on an accepted PATCH.
            let k = session.world.params().k * 1.5;
            let p = session
                .world
                .apply_params(&ParamsUpdate {
                    k: Some(k),
                    ..Default::default()
                })
                .unwrap();
            let (t, step) = (session.world.state.t, session.world.state.step);
            sink.log_params(&p, t, step);
        }
        let f = session.frame();
        sink.frame(&session, &f).unwrap();
        frames += 1;
        session.step_n(per);
    }
    sink.finish(&session).unwrap();
    assert_eq!(sink.dropped_frames(), 0);

    verify(&rrd);
    let back = read_back(&rrd);
    assert_eq!(back["rows"]["/cloth"].as_u64(), Some(frames));
    // Logged at the first frame and at the change, not again at the next frame.
    assert_eq!(u64s(&back["steps"]["/params/k"]), [0, 3 * per]);
    assert_eq!(u64s(&back["steps"]["/params/m"]), [0, 3 * per]);
    // A finished sink refuses more frames with an error, not a panic.
    let f = session.frame();
    assert!(sink.frame(&session, &f).is_err());
}

#[test]
fn unwritable_path_is_a_clear_error_with_exit_code_2() {
    let dir = scratch("unwritable");
    for bad in [dir.join("no-such-dir/x.rrd"), dir.clone()] {
        let out = run(Command::new(env!("CARGO_BIN_EXE_drape"))
            .args(["run", "scenes/drum.json", "--steps", "10", "--rrd"])
            .arg(&bad)
            .current_dir(repo()));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "exit code for {}: {err}",
            bad.display()
        );
        assert!(
            err.starts_with("error: --rrd: ") && err.contains("cannot create"),
            "unclear error: {err}"
        );
        assert!(
            err.contains(&bad.display().to_string()),
            "error names the path: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert_eq!(err.lines().count(), 1, "one line: {err}");
    }

    // The library says the same without the CLI.
    let scene = drape::scene::load(&repo().join("scenes/drum.json")).unwrap();
    let session = Session::new(scene);
    let e = RerunSink::create(&dir.join("no-such-dir/y.rrd"), &session).unwrap_err();
    assert!(
        e.path.ends_with("y.rrd") && e.reason.starts_with("cannot create"),
        "{e}"
    );
}

/// `drape serve` stopped by SIGTERM while it records (`POST /api/record`)
/// exits 0 and leaves a file `rerun rrd verify` accepts.
#[test]
fn sigterm_during_a_recording_leaves_a_verified_file() {
    use std::io::{BufRead, BufReader};
    let dir = scratch("sigterm");
    let mut child = Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("serve")
        .arg(repo().join("scenes/drum.json"))
        .args(["--addr", "127.0.0.1:0", "--fast", "--recordings"])
        .arg(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("drape serve starts");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().expect("a line").expect("text");
    let addr = first
        .strip_prefix("listening on http://")
        .unwrap_or_else(|| panic!("first line: {first}"))
        .to_string();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (status, body) = rt.block_on(async {
        let r = reqwest::Client::new()
            .post(format!("http://{addr}/api/record"))
            .json(&serde_json::json!({"action": "start"}))
            .send()
            .await
            .expect("record");
        (r.status(), r.json::<Value>().await.unwrap())
    });
    assert_eq!(status, 200, "{body}");
    let file = dir.join(body["file"].as_str().unwrap());
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let t0 = std::time::Instant::now();
    let exit = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed().as_secs() < 60,
            "drape serve did not stop within 60 s of SIGTERM"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(exit.success(), "exit status after SIGTERM: {exit}");
    verify(&file);
    let back = read_back(&file);
    assert!(
        back["rows"]["/cloth"].as_u64().unwrap_or(0) > 1,
        "frames were recorded: {back}"
    );
}

// ---------------------------------------------------------------------------
// Live Rerun (`--rerun-connect`): the same entities streamed over gRPC to an
// official 0.36.3 `rerun` process that saves what it receives
// (`rerun --port P --save FILE`, no viewer window), read back as above.

/// A free TCP port on loopback (bound and released: nothing listens on it
/// afterwards, barring a race with another process).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind port 0");
    l.local_addr().unwrap().port()
}

/// An official `rerun` process receiving gRPC streams into an `.rrd` file.
struct RerunReceiver {
    child: std::process::Child,
    port: u16,
    file: PathBuf,
}

impl RerunReceiver {
    /// Starts `rerun --port P --save FILE` and waits until it listens.
    fn start(dir: &Path) -> RerunReceiver {
        let port = free_port();
        let file = dir.join("received.rrd");
        let log = std::fs::File::create(dir.join("rerun-receiver.log")).unwrap();
        // Its own process group: the venv's `rerun` is a Python wrapper
        // around the real binary, and a SIGINT to the group (what Ctrl-C
        // does) reaches both.
        use std::os::unix::process::CommandExt;
        let child = Command::new(rerun_cli())
            .process_group(0)
            .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
            .arg(&file)
            .stdout(std::process::Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start the rerun receiver: {e}; {SETUP}"));
        let mut r = RerunReceiver { child, port, file };
        let t0 = std::time::Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Some(s) = r.child.try_wait().unwrap() {
                panic!("the rerun receiver exited ({s}) before listening on {port}");
            }
            assert!(
                t0.elapsed().as_secs() < 60,
                "the rerun receiver did not listen within 60 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        r
    }

    fn addr(&self) -> String {
        format!("127.0.0.1:{}", self.port)
    }

    /// Stops the receiver (SIGINT, as Ctrl-C) once its file has stopped
    /// growing (a sender that exited may still have data in flight to
    /// it), and returns the file once the process has exited.
    fn stop(mut self) -> PathBuf {
        let t0 = std::time::Instant::now();
        let (mut last, mut still) = (0, 0);
        while still < 10 && t0.elapsed().as_secs() < 30 {
            std::thread::sleep(std::time::Duration::from_millis(100));
            let size = std::fs::metadata(&self.file).map_or(0, |m| m.len());
            still = if size > 0 && size == last { still + 1 } else { 0 };
            last = size;
        }
        self.interrupt();
        self.file.clone()
    }

    /// SIGINT to the receiver's process group, then waits until every
    /// process of the group has exited (the wrapper exits first); after
    /// 30 s, SIGKILL.
    fn interrupt(&mut self) {
        let group = format!("-{}", self.child.id());
        let signal = |sig: &str| {
            Command::new("kill")
                .args([sig, "--", &group])
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        if !signal("-INT") {
            let _ = self.child.wait();
            return;
        }
        let t0 = std::time::Instant::now();
        loop {
            let _ = self.child.try_wait();
            if !signal("-0") {
                break;
            }
            if t0.elapsed().as_secs() > 30 {
                signal("-KILL");
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let _ = self.child.wait();
    }
}

impl Drop for RerunReceiver {
    fn drop(&mut self) {
        self.interrupt();
    }
}

/// `drape run SCENE --steps N --json` with extra flags: (exit code, report
/// or Null, stderr).
fn drape_run_with(scene: &Path, steps: u64, extra: &[&str]) -> (Option<i32>, Value, String) {
    let out = run(Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("run")
        .arg(scene)
        .args(["--steps", &steps.to_string(), "--json"])
        .args(extra));
    let report = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (
        out.status.code(),
        report,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The read-back's per-entity summary without what only a file has.
fn entity_summary(back: &Value) -> Value {
    serde_json::json!({
        "application_id": back["application_id"],
        "recordings": back["recordings"],
        "static_entities": back["static_entities"],
        "temporal_entities": back["temporal_entities"],
        "timelines": back["timelines"],
        "rows": back["rows"],
        "steps": back["steps"],
        "cloth_vertex_counts": back["cloth_vertex_counts"],
        "cloth_normal_counts": back["cloth_normal_counts"],
        "cloth_triangles": back["cloth_triangles"],
    })
}

/// `drape run --rerun-connect` streams exactly what `--rrd` writes: the
/// same entities, timelines, rows per entity at the same steps, vertex
/// counts, topology, for a surface with probes and for curves with
/// obstacles.
#[test]
fn live_run_streams_what_the_file_recorder_writes() {
    let dir = scratch("live-run");
    let chain = chain_scene(&dir);
    for (name, scene, steps) in [
        ("drum", repo().join("scenes/drum.json"), 400),
        ("chain", chain, 200),
    ] {
        let sub = dir.join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let receiver = RerunReceiver::start(&sub);
        let rrd = sub.join("file.rrd");
        let rrd_arg = rrd.display().to_string();
        let addr = receiver.addr();
        let (code, report, err) =
            drape_run_with(&scene, steps, &["--rrd", &rrd_arg, "--rerun-connect", &addr]);
        assert_eq!(code, Some(0), "{name}: drape run failed: {err}");
        assert!(
            err.trim().is_empty(),
            "{name}: no warning with a viewer there: {err}"
        );
        // Fewer frames than the sink's queue: none may be dropped.
        let frames = report["frames"].as_u64().unwrap();
        assert!((2..64).contains(&frames), "{name}: {frames} frames");

        let live = read_back(&receiver.stop());
        let file = read_back(&rrd);
        assert_eq!(live["recordings"], 1, "{name}: {live}");
        assert_eq!(live["application_id"], "drape");
        assert_eq!(
            entity_summary(&live),
            entity_summary(&file),
            "{name}: live vs file"
        );
        let first = strings(&live["temporal_entities"])[0];
        assert_eq!(
            live["rows"][first].as_u64(),
            Some(frames),
            "{name}: rows of {first}"
        );
    }
}

/// Nothing listening at ADDR: the run completes at full speed, exit code
/// 0, its report on stdout, and exactly one warning line naming the URL.
#[test]
fn live_run_without_a_viewer_warns_once_and_completes() {
    let port = free_port();
    let drum = repo().join("scenes/drum.json");
    let timed = |extra: &[&str]| {
        let t0 = std::time::Instant::now();
        let out = drape_run_with(&drum, 2000, extra);
        (out, t0.elapsed().as_secs_f64())
    };
    let (_, wall_plain) = timed(&[]);
    let ((code, report, err), wall) = timed(&["--rerun-connect", &format!("127.0.0.1:{port}")]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(report["steps"], 2000, "{report}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one warning line: {err}");
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    assert!(
        lines[0].starts_with("warning: live Rerun: no viewer at ") && lines[0].contains(&url),
        "{err}"
    );
    // No wait for the viewer (the writer would wait 3 s for a connection):
    // the process takes about as long as without the flag.
    assert!(
        wall < wall_plain + 2.0,
        "{wall:.2} s with --rerun-connect, {wall_plain:.2} s without"
    );
}

/// A malformed `--rerun-connect` is bad input: exit code 2 with one line
/// naming the flag, for `run` and `serve`, before anything starts.
#[test]
fn bad_rerun_connect_addr_is_exit_code_2() {
    for bad in [
        "",
        "localhost",
        "127.0.0.1:0",
        "127.0.0.1:99999",
        "127.0.0.1:port",
        ":9876",
        "http://127.0.0.1:9876/proxy",
        "rerun+http://127.0.0.1:9876/catalog",
    ] {
        for cmd in [
            vec!["run", "scenes/drum.json", "--steps", "10"],
            vec!["serve", "drum", "--addr", "127.0.0.1:0"],
        ] {
            let out = run(Command::new(env!("CARGO_BIN_EXE_drape"))
                .args(&cmd)
                .args(["--rerun-connect", bad])
                .current_dir(repo()));
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(
                out.status.code(),
                Some(2),
                "{cmd:?} --rerun-connect {bad:?}: {err}"
            );
            assert!(err.starts_with("error: --rerun-connect: "), "{bad:?}: {err}");
            assert_eq!(err.lines().count(), 1, "{bad:?}: one line: {err}");
            assert!(out.stdout.is_empty(), "{bad:?}: nothing started");
        }
    }
    // The forms the SDK takes.
    for good in [
        "127.0.0.1:9876",
        "localhost:9876",
        "[::1]:9876",
        "rerun+http://127.0.0.1:9876/proxy",
        "rerun://viewer.example:443/proxy",
    ] {
        let t = drape::io::rerun::LiveTarget::parse(good).unwrap_or_else(|e| panic!("{good}: {e}"));
        assert!(t.url().ends_with("/proxy"), "{good} -> {}", t.url());
    }
    assert_eq!(
        drape::io::rerun::LiveTarget::parse("127.0.0.1:9876")
            .unwrap()
            .url(),
        "rerun+http://127.0.0.1:9876/proxy"
    );
}

/// Warnings `viewer_that_goes_away_is_reported_once` saw.
static WARNINGS: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

/// A viewer that goes away mid-stream: reported once, state `lost`, and
/// from then on frames cost the caller nothing (no blocking on the dead
/// connection), and `finish` returns promptly.
#[test]
fn viewer_that_goes_away_is_reported_once() {
    use drape::io::rerun::{LiveState, LiveStatus, LiveTarget};
    use std::sync::Arc;
    use std::time::{Duration, Instant};
    let dir = scratch("live-lost");
    let receiver = RerunReceiver::start(&dir);
    let target = LiveTarget::parse(&receiver.addr()).unwrap();
    let status = Arc::new(LiveStatus::new(&target, |m| {
        WARNINGS.lock().unwrap().push(m.to_string())
    }));
    let scene = drape::scene::load(&repo().join("scenes/drum.json")).unwrap();
    let mut session = Session::new(scene);
    let mut sink = RerunSink::connect(&target, status.clone(), &session).unwrap();
    let per = session.steps_per_frame();
    let frame = |session: &mut Session, sink: &mut RerunSink| {
        let f = session.frame();
        let t = Instant::now();
        sink.frame(session, &f).unwrap();
        session.step_n(per);
        t.elapsed()
    };
    let t0 = Instant::now();
    while status.report().state != LiveState::Streaming {
        assert!(t0.elapsed() < Duration::from_secs(20), "{:?}", status.report());
        frame(&mut session, &mut sink);
        std::thread::sleep(Duration::from_millis(20));
    }
    for _ in 0..5 {
        frame(&mut session, &mut sink);
    }
    drop(receiver); // SIGINT: the viewer goes away.
    let t0 = Instant::now();
    let mut slowest = Duration::ZERO;
    while status.report().state != LiveState::Lost {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "not noticed: {:?}",
            status.report()
        );
        slowest = slowest.max(frame(&mut session, &mut sink));
        std::thread::sleep(Duration::from_millis(10));
    }
    for _ in 0..200 {
        slowest = slowest.max(frame(&mut session, &mut sink));
    }
    assert!(slowest < Duration::from_millis(500), "a frame took {slowest:?}");
    let t = Instant::now();
    sink.finish(&session).unwrap();
    assert!(
        t.elapsed() < Duration::from_secs(2),
        "finish took {:?}",
        t.elapsed()
    );
    let r = status.report();
    assert!(r.frames_sent >= 5, "{r:?}");
    assert!(r.error.as_deref().unwrap_or("").contains(&target.url()), "{r:?}");
    let w = WARNINGS.lock().unwrap();
    assert_eq!(w.len(), 1, "one warning: {w:?}");
    assert!(w[0].starts_with("live Rerun: lost the viewer at "), "{w:?}");
}

/// A `drape serve` process started by a test, its stderr in a file.
struct Served {
    child: std::process::Child,
    addr: String,
    stderr: PathBuf,
    rt: tokio::runtime::Runtime,
}

impl Served {
    fn start(dir: &Path, extra: &[&str]) -> Served {
        use std::io::{BufRead, BufReader};
        let stderr = dir.join("serve.stderr");
        let mut child = Command::new(env!("CARGO_BIN_EXE_drape"))
            .arg("serve")
            .arg(repo().join("scenes/drum.json"))
            .args(["--addr", "127.0.0.1:0", "--fast", "--recordings"])
            .arg(dir.join("recordings"))
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("drape serve starts");
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().expect("a line").expect("text");
        let addr = first
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| panic!("first line: {first}"))
            .to_string();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        Served {
            child,
            addr,
            stderr,
            rt,
        }
    }

    fn get(&self, path: &str) -> Value {
        self.rt.block_on(async {
            reqwest::get(format!("http://{}{path}", self.addr))
                .await
                .expect("GET")
                .json::<Value>()
                .await
                .expect("JSON")
        })
    }

    fn post(&self, path: &str, body: Value) -> (u16, Value) {
        self.rt.block_on(async {
            let r = reqwest::Client::new()
                .post(format!("http://{}{path}", self.addr))
                .json(&body)
                .send()
                .await
                .expect("POST");
            (
                r.status().as_u16(),
                r.json::<Value>().await.unwrap_or(Value::Null),
            )
        })
    }

    /// Polls `GET /api/stats` until `ok` holds for its `rerun_live` (60 s at most).
    fn wait_live(&self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        let t0 = std::time::Instant::now();
        loop {
            let live = self.get("/api/stats")["rerun_live"].clone();
            if ok(&live) {
                return live;
            }
            assert!(t0.elapsed().as_secs() < 60, "{what}: rerun_live {live}");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// SIGTERM, then the exit status (60 s at most).
    fn stop(mut self) -> std::process::ExitStatus {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let t0 = std::time::Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                t0.elapsed().as_secs() < 60,
                "drape serve did not stop within 60 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `drape serve --rerun-connect`: streams from launch, a new recording in
/// the viewer per scene, beside a `POST /api/record` file recording; its
/// state is `rerun_live` in `GET /api/stats`.
#[test]
fn live_serve_streams_each_scene_beside_a_file_recording() {
    let dir = scratch("live-serve");
    let receiver = RerunReceiver::start(&dir);
    let served = Served::start(&dir, &["--rerun-connect", &receiver.addr()]);
    let url = format!("rerun+http://{}/proxy", receiver.addr());
    let live = served.wait_live("first scene", |l| {
        l["state"] == "streaming" && l["frames_sent"].as_u64().unwrap_or(0) > 5
    });
    assert_eq!(live["url"], url.as_str());
    assert_eq!(live["streams"], 1);
    assert_eq!(live["error"], Value::Null);

    let (status, rec) = served.post("/api/record", serde_json::json!({"action": "start"}));
    assert_eq!(status, 200, "{rec}");
    let (status, body) = served.post("/api/scene", serde_json::json!({"name": "square_drum"}));
    assert_eq!(status, 200, "{body}");
    let sent = served.get("/api/stats")["rerun_live"]["frames_sent"]
        .as_u64()
        .unwrap();
    served.wait_live("second scene", |l| {
        l["streams"] == 2 && l["state"] == "streaming" && l["frames_sent"].as_u64().unwrap() > sent + 5
    });
    // The file recording of the first scene finished at the load.
    verify(&dir.join("recordings").join(rec["file"].as_str().unwrap()));

    let exit = served.stop();
    assert!(exit.success(), "exit status after SIGTERM: {exit}");
    let recs = read_back_each(&receiver.stop());
    let recs = recs.as_array().unwrap();
    assert_eq!(recs.len(), 2, "one recording per scene: {recs:?}");
    // The drum's 1801 vertices in one, the 32 × 32 square drum's in the
    // other, every row (in either order: the first scene's stream finishes
    // in the background while the second starts).
    let mut sizes = Vec::new();
    for r in recs {
        let counts = u64s(&r["cloth_vertex_counts"]);
        assert!(counts.len() > 2, "{r}");
        assert!(counts.iter().all(|&c| c == counts[0]), "{counts:?}");
        sizes.push(counts[0]);
        for e in ["/", "/cloth", "/energy/total", "/params/k", "/probes/sample/d_n"] {
            assert!(strings(&r["entities"]).contains(&e), "{e}: {r}");
        }
    }
    sizes.sort();
    assert_eq!(sizes, [1024, 1801]);
}

/// Per recording in an `.rrd` file (the read-back script reads the first
/// only): its entities and the vertex count of each `/cloth` row.
fn read_back_each(rrd: &Path) -> Value {
    const SCRIPT: &str = r#"
import json, sys
from rerun.experimental import RrdReader
reader = RrdReader(sys.argv[1])
out = []
for rec in reader.recordings():
    entities, counts = set(), []
    for ch in reader.stream(store=rec):
        entities.add(ch.entity_path)
        batch = ch.to_record_batch()
        if ch.entity_path == "/cloth" and not ch.is_static and "Mesh3D:vertex_positions" in batch.schema.names:
            counts += [0 if v is None else len(v) for v in batch.column("Mesh3D:vertex_positions").to_pylist()]
    out.append({"entities": sorted(entities), "cloth_vertex_counts": counts})
print(json.dumps(out))
"#;
    let out = run(Command::new(python(&rerun_cli())).args(["-c", SCRIPT]).arg(rrd));
    assert!(
        out.status.success(),
        "read-back failed: {}; {SETUP}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("read-back prints JSON")
}

/// `drape serve --rerun-connect` with no viewer there: the server runs at
/// full speed, `rerun_live` says `unreachable` and why, and the log has
/// one warning, not one per scene.
#[test]
fn live_serve_without_a_viewer_reports_once_and_runs() {
    let dir = scratch("live-serve-none");
    let port = free_port();
    let served = Served::start(&dir, &["--rerun-connect", &format!("127.0.0.1:{port}")]);
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let live = served.wait_live("no viewer", |l| l["state"] == "unreachable");
    assert!(live["error"].as_str().unwrap().contains(&url), "{live}");
    let s0 = served.get("/api/stats")["steps"].as_u64().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(300));
    let s1 = served.get("/api/stats")["steps"].as_u64().unwrap();
    assert!(s1 > s0, "the simulation goes on: {s0} -> {s1}");

    let (status, body) = served.post("/api/scene", serde_json::json!({"name": "square_drum"}));
    assert_eq!(status, 200, "{body}");
    served.wait_live("second scene", |l| {
        l["streams"] == 2 && l["state"] == "unreachable"
    });
    let stderr_path = served.stderr.clone();
    let exit = served.stop();
    assert!(exit.success(), "exit status after SIGTERM: {exit}");
    let log = std::fs::read_to_string(stderr_path).unwrap();
    let warnings: Vec<&str> = log.lines().filter(|l| l.contains("live Rerun")).collect();
    assert_eq!(warnings.len(), 1, "one warning: {warnings:?}");
    assert!(warnings[0].contains(&url), "{warnings:?}");
}

/// A "viewer" that accepts the connection and then never reads (a stalled
/// or frozen process): the run still completes, exit code 0, with one
/// warning, and waits for it at most the live sink's finish bound.
#[test]
fn live_run_with_a_stalled_viewer_ends_within_the_finish_bound() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    // Accepts and holds every connection, reading and writing nothing.
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for c in listener.incoming().flatten() {
            held.push(c);
        }
    });
    let drum = repo().join("scenes/drum.json");
    let t0 = std::time::Instant::now();
    let (code, report, err) = drape_run_with(&drum, 400, &["--rerun-connect", &format!("127.0.0.1:{port}")]);
    let wall = t0.elapsed();
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(report["steps"], 400, "{report}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one warning line: {err}");
    assert!(
        lines[0].starts_with("warning: live Rerun: ") && lines[0].contains(&format!("127.0.0.1:{port}")),
        "{err}"
    );
    let bound = drape::io::rerun::FINISH_WAIT + std::time::Duration::from_secs(10);
    assert!(wall < bound, "took {wall:?}");
}
