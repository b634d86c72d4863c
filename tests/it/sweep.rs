//! `drape sweep expand|run|collect` and `scripts/sweep_ray.py`, end to end
//! through the real binary.
//!
//! The Ray test needs Python with `ray` (the venv `scripts/setup.sh` makes:
//! `.venv/bin/python`, or `$RAY_PYTHON`); it starts a local Ray instance with
//! two CPUs, which takes 10–30 s on the shared 2-core machine.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

use crate::common::{drape, repo};

fn scratch(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("sweep-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small sweep over a 4×4 drum, written next to `dir`'s scene file.
fn write_sweep(dir: &Path, name: &str, ks: &str, extra: &str) -> PathBuf {
    let scene = r#"{"name": "tiny_drum", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
      "material": {"model": "fabric", "k": 100, "m": 0.1, "rest_scale": 0.9}, "pin": {"boundary": true},
      "initial": {"perturb": {"kind": "sine_bump", "amplitude": 0.05}},
      "integrator": {"scheme": "rk4", "dt": "auto"}, "duration": 0.05, "output": {"fps": 60}}"#;
    std::fs::write(dir.join("tiny_drum.json"), scene).unwrap();
    let sweep = format!(
        r#"{{"name": "{name}", "scene": "tiny_drum.json",
            "axes": [{{"pointer": "/material/k", "values": {ks}}},
                     {{"pointer": "/integrator/scheme", "values": ["rk4", "verlet"]}}],
            "product": "grid", "run": {{"duration": 0.02{extra}}}, "keep": ["json"]}}"#
    );
    let p = dir.join(format!("{name}.json"));
    std::fs::write(&p, sweep).unwrap();
    p
}

fn sweep(args: &[&str]) -> Output {
    drape().arg("sweep").args(args).output().unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn results(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("results"))
        .map(|d| d.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// A report without the fields that measure wall time.
fn without_timing(v: Value) -> Value {
    match v {
        Value::Object(m) => Value::Object(
            m.into_iter()
                .filter(|(k, _)| !(k.ends_with("wall_s") || k.ends_with("_per_s")))
                .map(|(k, v)| (k, without_timing(v)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.into_iter().map(without_timing).collect()),
        other => other,
    }
}

#[test]
fn expand_validates_every_variant_and_names_the_bad_one() {
    let dir = scratch("expand");
    let good = write_sweep(&dir, "good", "[100, 200]", "");
    let out = dir.join("out");
    let o = sweep(&["expand", good.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let vs = m["variants"].as_array().unwrap();
    assert_eq!(vs.len(), 4);
    for v in vs {
        let id = v["id"].as_str().unwrap();
        let scene: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(v["scene"].as_str().unwrap())).unwrap())
                .unwrap();
        assert_eq!(scene["material"]["k"], v["values"]["/material/k"], "{id}");
        assert_eq!(
            scene["integrator"]["scheme"], v["values"]["/integrator/scheme"],
            "{id}"
        );
        assert_eq!(v["hash"].as_str().unwrap().len(), 16);
    }
    // One bad value refuses the whole sweep, naming file, variant and field.
    let bad = write_sweep(&dir, "bad", "[100, -5]", "");
    let out_bad = dir.join("out_bad");
    let o = sweep(&[
        "expand",
        bad.to_str().unwrap(),
        "--out",
        out_bad.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let msg = String::from_utf8_lossy(&o.stderr);
    assert_eq!(msg.lines().count(), 1, "{msg}");
    assert!(
        msg.contains("bad.json") && msg.contains("/material/k=-5") && msg.contains("material.k"),
        "{msg}"
    );
    assert!(
        !out_bad.join("manifest.json").exists(),
        "a refused sweep wrote a manifest"
    );
    // A bad field of the sweep itself.
    let p = dir.join("typo.json");
    std::fs::write(
        &p,
        r#"{"name": "t", "scene": "tiny_drum.json", "axes": [{"pointer": "/material/k", "valuez": [1]}]}"#,
    )
    .unwrap();
    let o = sweep(&["expand", p.to_str().unwrap(), "--out", out_bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("typo.json: axes[0]"),
        "{}",
        text(&o)
    );
}

#[test]
fn run_resumes_without_rerunning_finished_variants_and_collect_tabulates() {
    let dir = scratch("resume");
    let s = write_sweep(&dir, "resume", "[100, 200]", "");
    let out = dir.join("out");
    let (sp, op) = (s.to_str().unwrap(), out.to_str().unwrap());
    let o = sweep(&["run", sp, "--out", op, "--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("ran 4, skipped 0"), "{}", text(&o));
    assert_eq!(results(&out).len(), 4);
    let first: Vec<String> = results(&out)
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    // Again: nothing to do, nothing rewritten.
    let o = sweep(&["run", sp, "--out", op]);
    assert!(text(&o).contains("ran 0, skipped 4"), "{}", text(&o));
    let again: Vec<String> = results(&out)
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    assert_eq!(first, again);
    // An interrupted sweep: one result lost; only that one runs.
    std::fs::remove_file(&results(&out)[1]).unwrap();
    let o = sweep(&["run", sp, "--out", op]);
    assert!(text(&o).contains("ran 1, skipped 3"), "{}", text(&o));
    // An edited axis value re-runs only its variants.
    write_sweep(&dir, "resume", "[100, 300]", "");
    let o = sweep(&["run", sp, "--out", op]);
    assert!(text(&o).contains("ran 2, skipped 2"), "{}", text(&o));

    let o = sweep(&[
        "collect",
        sp,
        "--out",
        op,
        "--fields",
        "scheme,steps,stable",
        "--plot",
        "steps",
        "--x",
        "/material/k",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], "/material/k,/integrator/scheme,scheme,steps,stable");
    assert_eq!(rows.len(), 5, "{csv}");
    assert!(
        rows[1].starts_with("100,rk4,rk4,") && rows[1].ends_with(",true"),
        "{csv}"
    );
    assert!(rows[4].starts_with("300,verlet,verlet,"), "{csv}");
    assert!(
        std::fs::read_to_string(out.join("table.md"))
            .unwrap()
            .contains("| 300 | verlet | verlet |")
    );
    assert!(std::fs::metadata(out.join("plot.png")).unwrap().len() > 1000);
}

#[test]
fn a_failed_variant_is_reported_with_its_error_and_the_others_finish() {
    let dir = scratch("fail");
    let s = write_sweep(&dir, "fail", "[100, 200]", "");
    let text_of = std::fs::read_to_string(&s)
        .unwrap()
        .replace(r#""keep": ["json"]"#, r#""keep": ["json", "obj"]"#);
    std::fs::write(&s, text_of).unwrap();
    let out = dir.join("out");
    let (sp, op) = (s.to_str().unwrap(), out.to_str().unwrap());
    assert!(sweep(&["expand", sp, "--out", op]).status.success());
    // Variant 1 cannot write its OBJ: a folder stands where the file goes.
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let bad_id = m["variants"][1]["id"].as_str().unwrap().to_string();
    std::fs::create_dir_all(out.join("results").join(format!("{bad_id}.obj"))).unwrap();
    let o = sweep(&["run", sp, "--out", op, "--jobs", "2"]);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("ran 3, skipped 0 (already done), failed 1"), "{t}");
    assert!(
        t.contains(&format!("failed: {bad_id} (")) && t.contains("/material/k=100"),
        "{t}"
    );
    let e: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("results").join(format!("{bad_id}.error.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(e["id"], bad_id.as_str());
    assert!(e["error"].as_str().unwrap().contains(".obj"), "{e}");
    assert!(!out.join("results").join(format!("{bad_id}.json")).exists());
    // Fixed, the next run does only that variant.
    std::fs::remove_dir(out.join("results").join(format!("{bad_id}.obj"))).unwrap();
    let o = sweep(&["run", sp, "--out", op]);
    assert!(
        text(&o).contains("ran 1, skipped 3 (already done), failed 0"),
        "{}",
        text(&o)
    );
    assert!(!out.join("results").join(format!("{bad_id}.error.json")).exists());
}

fn ray_python() -> PathBuf {
    const SETUP: &str =
        "run `scripts/setup.sh ray` (a venv .venv with ray), or set RAY_PYTHON to a Python that imports ray";
    let py = std::env::var_os("RAY_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    let ok = Command::new(&py)
        .args(["-c", "import ray"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(ok, "{} cannot import ray; {SETUP}", py.display());
    py
}

#[test]
fn local_and_ray_runs_of_one_sweep_give_the_same_results() {
    let py = ray_python();
    let dir = scratch("ray");
    let s = write_sweep(&dir, "ray", "[100, 200]", "");
    let (local, ray) = (dir.join("local"), dir.join("ray"));
    let o = sweep(&[
        "run",
        s.to_str().unwrap(),
        "--out",
        local.to_str().unwrap(),
        "--jobs",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = sweep(&["expand", s.to_str().unwrap(), "--out", ray.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let script = repo().join("scripts/sweep_ray.py");
    let run_ray = || {
        Command::new(&py)
            .arg(&script)
            .arg(&ray)
            .args(["--drape", env!("CARGO_BIN_EXE_drape"), "--local-cpus", "2"])
            .env("RAY_DISABLE_USAGE_STATS", "1")
            .output()
            .unwrap()
    };
    let o = run_ray();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("ran 4, skipped 0"), "{}", text(&o));
    let (a, b) = (results(&local), results(&ray));
    assert_eq!(
        a.iter()
            .map(|p| p.file_name().unwrap().to_owned())
            .collect::<Vec<_>>(),
        b.iter()
            .map(|p| p.file_name().unwrap().to_owned())
            .collect::<Vec<_>>()
    );
    for (pa, pb) in a.iter().zip(&b) {
        let va: Value = serde_json::from_str(&std::fs::read_to_string(pa).unwrap()).unwrap();
        let vb: Value = serde_json::from_str(&std::fs::read_to_string(pb).unwrap()).unwrap();
        assert_eq!(without_timing(va), without_timing(vb), "{}", pa.display());
    }
    // Resumes the same way: a second dispatch runs nothing.
    let o = run_ray();
    assert!(text(&o).contains("ran 0, skipped 4"), "{}", text(&o));
}

#[test]
fn shipped_sweeps_expand() {
    for entry in std::fs::read_dir(repo().join("sweeps")).unwrap() {
        let p = entry.unwrap().path();
        let out = scratch(&format!("shipped-{}", p.file_stem().unwrap().to_string_lossy()));
        let o = sweep(&["expand", p.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}: {}", p.display(), text(&o));
    }
}
