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

#[test]
fn curves_and_obstacles_are_recorded() {
    let dir = scratch("chain");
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
