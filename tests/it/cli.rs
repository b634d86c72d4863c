//! The command line and the scene files, end to end through the real binary.

use crate::common::{COLLISION_FIELDS, drape, drape_json as run_json, keys, repo};
use std::path::{Path, PathBuf};

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("drape-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn every_scene_parses_validates_and_runs_stably() {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(repo().join("scenes")).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let scene = drape::scene::load(&p).unwrap_or_else(|e| panic!("{e}"));
        names.push(scene.name.clone());
        let mut s = drape::run::session::Session::new(scene);
        let rep = s.step_n(300);
        let f = s.frame();
        assert!(rep.stable && f.diag.stable, "{}: unstable", p.display());
        assert!(f.positions.iter().all(|v| v.is_finite()));
        assert_eq!(s.world.state.step, 300);
    }
    for required in [
        "drum",
        "drum_m10",
        "drum_m2_5",
        "square_drum",
        "youngs_modulus",
        "wrinkle",
        "hanging",
        "tablecloth",
        "parachute_cross",
        "parachute_g11",
        "canopy_fixed",
    ] {
        assert!(names.iter().any(|n| n == required), "scene {required} missing");
    }
}

#[test]
fn run_json_has_every_contract_key() {
    let v = run_json(&["run", "scenes/square_drum.json", "--steps", "200", "--json"]);
    for key in [
        "scene",
        "scheme",
        "dt",
        "steps",
        "sim_time",
        "wall_s",
        "vertices",
        "springs",
        "energy_initial",
        "energy_final",
        "energy_rel_drift",
        "omega_max",
        "omega_bound_gershgorin",
        "omega_bound_sharp",
        "omega_dt",
        "area_initial",
        "area_final",
        "stages",
        "stable",
    ] {
        assert!(v.get(key).is_some(), "missing key {key} in {v}");
    }
    assert_eq!(v["vertices"], 1024);
    assert_eq!(v["steps"], 200);
    assert_eq!(v["stable"], true);
    assert!((v["omega_dt"].as_f64().unwrap() - 0.1).abs() < 1e-9);
    assert!(v["energy_rel_drift"].as_f64().unwrap().abs() < 1e-6);
    // M = 6 on a one-diagonal grid: Gershgorin sqrt(2·6·1000/0.625).
    let g = v["omega_bound_gershgorin"].as_f64().unwrap();
    assert!((g - (12.0f64 * 1000.0 / 0.625).sqrt()).abs() < 1e-9);
    let stages: Vec<&str> = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert!(stages.contains(&"springs:fabric") && stages.contains(&"pins"));
    // Skip what the scene doesn't need: no gravity, no damping, no collision.
    assert!(
        !stages
            .iter()
            .any(|s| s.starts_with("gravity") || s.starts_with("collision") || *s == "damping")
    );
    let hang = run_json(&["run", "scenes/hanging.json", "--steps", "50", "--json"]);
    let stages = hang["stages"].as_array().unwrap();
    assert!(
        stages.iter().any(|s| s == "gravity")
            && stages.iter().any(|s| s.as_str().unwrap().starts_with("damping"))
    );
    assert!(!stages.iter().any(|s| s == "self_collision"));
    let fold = run_json(&["run", "scenes/fold.json", "--steps", "2", "--json"]);
    let stages = fold["stages"].as_array().unwrap();
    assert!(
        stages.iter().any(|s| s == "self_collision"),
        "fold.json self-collides: {stages:?}"
    );
}

#[test]
fn run_json_reports_what_the_collision_stage_did() {
    let drum = run_json(&["run", "scenes/square_drum.json", "--steps", "5", "--json"]);
    assert!(drum.get("collision").is_none(), "no collision block: {drum}");
    // The cloth reaches the sphere (1.5 cm below it) after about 46 steps.
    let v = run_json(&["run", "scenes/sphere_drape.json", "--steps", "120", "--json"]);
    let c = &v["collision"];
    // The block's fields, no more, no fewer (the server's `collision` has
    // the same ones, from the same struct).
    assert_eq!(keys(c), COLLISION_FIELDS, "{c}");
    let n = |k: &str| {
        c[k].as_f64()
            .unwrap_or_else(|| panic!("collision.{k} missing or not a number: {c}"))
    };
    assert_eq!(n("steps"), 120.0, "one collision pass per step: {c}");
    assert_eq!(c["self_collision"], true);
    assert!(n("obstacle_contacts") > 0.0, "the sphere was reached: {c}");
    assert!(
        n("edge_contacts") + n("face_contacts") <= n("obstacle_contacts"),
        "edges and faces are part of the contacts: {c}"
    );
    assert!(
        n("obstacle_sweeps") > 0.0,
        "a curved obstacle runs the edge and face passes: {c}"
    );
    assert!(n("self_rebuilds") >= 1.0, "the candidate list was built: {c}");
    assert_eq!(n("unresolved"), 0.0, "no crossing left: {c}");
    assert!(
        n("recheck_hits") <= n("obstacle_rechecks"),
        "hits come from rechecks: {c}"
    );
    let (obs, own, wall) = (
        n("obstacle_wall_s"),
        n("self_wall_s"),
        v["wall_s"].as_f64().unwrap(),
    );
    assert!(
        obs > 0.0 && own > 0.0 && obs + own < wall,
        "stage times within the run's: {c}"
    );
    assert_eq!(c["candidates_last"].as_array().map(Vec::len), Some(2));
    // The table cloth has no self-collision: its counters stay zero.
    let t = run_json(&["run", "scenes/tablecloth.json", "--steps", "3", "--json"]);
    assert_eq!(t["collision"]["self_collision"], false);
    assert_eq!(t["collision"]["self_contacts"], 0);
    assert_eq!(t["collision"]["self_wall_s"], 0.0);
}

#[test]
fn scheme_and_dt_flags_override_the_scene() {
    let v = run_json(&[
        "run",
        "scenes/drum.json",
        "--steps",
        "20",
        "--scheme",
        "verlet",
        "--dt",
        "1e-4",
        "--json",
    ]);
    assert_eq!(v["scheme"], "verlet");
    assert_eq!(v["dt"], 1e-4);
    assert!((v["sim_time"].as_f64().unwrap() - 2e-3).abs() < 1e-12);
}

#[test]
fn youngs_modulus_scene_reproduces_the_papers_ratio() {
    let v = run_json(&["run", "scenes/youngs_modulus.json", "--steps", "10", "--json"]);
    let y = &v["youngs_modulus"];
    let ratio = y["ratio_to_k"].as_f64().unwrap();
    // Paper §4.1: E_s ≈ 1.1 k; the sides become concave.
    assert!((1.0..1.3).contains(&ratio), "E_s/k = {ratio}");
    assert!(y["mid_width_ratio"].as_f64().unwrap() < 1.0);
    assert!(v["relax_residual"].as_f64().unwrap() <= 1e-6);
}

#[test]
fn obj_and_probe_csv_outputs() {
    let d = tmpdir("out");
    let obj = d.join("final.obj");
    let csv = d.join("probe.csv");
    let out = drape()
        .args(["run", "scenes/drum.json", "--steps", "120"])
        .arg("--obj")
        .arg(&obj)
        .arg("--probe-csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mesh = drape::sim::mesh::parse_obj(&std::fs::read_to_string(&obj).unwrap()).unwrap();
    let scene = drape::scene::load(Path::new("scenes/drum.json")).unwrap();
    assert_eq!(mesh.n_verts(), scene.mesh.n_verts());
    assert_eq!(mesh.triangles, scene.mesh.triangles);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "probe,vertex,t,x,y,z,d_t1,d_t2,d_n");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').skip(2).map(|c| c.parse().unwrap()).collect())
        .collect();
    // one row per output frame: the start plus one per frame interval
    let dt = 0.1 / drape::run::session::Session::new(scene).world.omega_max();
    let per = (1.0 / (60.0 * dt)).round() as usize;
    assert_eq!(rows.len(), 1 + 120usize.div_ceil(per));
    assert_eq!(rows[0][4..7], [0.0, 0.0, 0.0]);
    assert!(
        rows.last().unwrap()[4..7].iter().any(|v| v.abs() > 1e-7),
        "probe did not move"
    );
}

#[test]
fn oscillator_command_prints_table1_values() {
    let v = run_json(&[
        "oscillator",
        "--scheme",
        "rk4",
        "--omega-dt",
        "0.1",
        "--steps",
        "40000",
        "--json",
    ]);
    let c = v["energy_rel_change"].as_f64().unwrap();
    let expect = (1.0 - 0.1f64.powi(6) / 72.0 + 0.1f64.powi(8) / 576.0).powi(40000) - 1.0;
    assert!(((c - expect) / expect).abs() < 0.05, "{c} vs {expect}");
    assert_eq!(v["scheme"], "rk4");
    assert_eq!(v["steps"], 40000);
    let all = run_json(&["oscillator", "--json"]);
    assert_eq!(all.as_array().unwrap().len(), 8 * 3);
}

/// Runs the CLI on a scene text and returns (exit code, stderr).
fn run_bad(dir: &Path, name: &str, text: &str) -> (i32, String) {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    let out = drape()
        .arg("run")
        .arg(&p)
        .args(["--steps", "2"])
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_scene_files_exit_2_with_one_line_naming_file_field_reason() {
    let d = tmpdir("bad");
    std::fs::write(d.join("broken.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    let base = r#""name": "bad", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]}"#;
    let cases: Vec<(&str, String, &str, &str)> = vec![
        (
            "unknown_field.json",
            format!("{{{base}, \"colour\": 3}}"),
            "colour",
            "unknown field",
        ),
        (
            "wrong_type.json",
            format!("{{{base}, \"material\": {{\"k\": \"stiff\", \"m\": 1}}}}"),
            "material.k",
            "invalid type",
        ),
        (
            "k_zero.json",
            format!("{{{base}, \"material\": {{\"k\": 0, \"m\": 1}}}}"),
            "material.k",
            "> 0",
        ),
        (
            "m_neg.json",
            format!("{{{base}, \"material\": {{\"k\": 1, \"m\": -2}}}}"),
            "material.m",
            "> 0",
        ),
        (
            "kappa_neg.json",
            format!("{{{base}, \"material\": {{\"k\": 1, \"m\": 1, \"kappa\": -0.1}}}}"),
            "material.kappa",
            ">= 0",
        ),
        (
            "dt_zero.json",
            format!("{{{base}, \"integrator\": {{\"dt\": 0}}}}"),
            "integrator.dt",
            "> 0",
        ),
        (
            "dt_inf.json",
            format!("{{{base}, \"integrator\": {{\"dt\": 1e999}}}}"),
            "integrator.dt",
            "",
        ),
        (
            "dt_word.json",
            format!("{{{base}, \"integrator\": {{\"dt\": \"fast\"}}}}"),
            "integrator.dt",
            "auto",
        ),
        (
            "tiny.json",
            r#"{"name": "t", "mesh": {"kind": "disk", "radius": 1, "rings": 1}}"#.into(),
            "mesh.rings",
            "at least 2",
        ),
        (
            "no_cells.json",
            r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [0, 3]}}"#.into(),
            "mesh.cells",
            "at least 1",
        ),
        (
            "missing_obj.json",
            r#"{"name": "t", "mesh": {"kind": "obj", "path": "nope.obj"}}"#.into(),
            "mesh.path",
            "cannot read",
        ),
        (
            "broken_obj.json",
            r#"{"name": "t", "mesh": {"kind": "obj", "path": "broken.obj"}}"#.into(),
            "mesh.path",
            "line 4",
        ),
        (
            "pin_none.json",
            format!("{{{base}, \"pin\": {{\"vertices\": [99]}}}}"),
            "pin.vertices[0]",
            "does not exist",
        ),
        (
            "pin_edge.json",
            format!("{{{base}, \"pin\": {{\"edge\": \"middle\"}}}}"),
            "pin.edge",
            "unknown edge",
        ),
        (
            "scheme.json",
            format!("{{{base}, \"integrator\": {{\"scheme\": \"leapfrog\"}}}}"),
            "integrator.scheme",
            "unknown scheme",
        ),
        (
            "not_json.json",
            "{ this is not json".into(),
            "",
            "key must be a string",
        ),
    ];
    for (file, text, field, reason) in cases {
        let (code, err) = run_bad(&d, file, &text);
        assert_eq!(code, 2, "{file}: exit code {code}, stderr: {err}");
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "{file}: expected one line, got {err:?}");
        assert!(
            lines[0].contains(file),
            "{file}: line does not name the file: {}",
            lines[0]
        );
        assert!(
            lines[0].contains(field),
            "{file}: line does not name field {field}: {}",
            lines[0]
        );
        assert!(
            lines[0].contains(reason),
            "{file}: line does not give reason '{reason}': {}",
            lines[0]
        );
        assert!(!err.contains("panicked"), "{file}: panicked: {err}");
    }
}

#[test]
fn bad_flags_exit_2() {
    for args in [
        vec!["run", "scenes/drum.json", "--dt", "-1"],
        vec!["run", "scenes/drum.json", "--scheme", "nope"],
        vec!["run", "scenes/drum.json", "--threads", "0"],
        vec!["run", "scenes/drum.json", "--probe-csv", "/nonexistent-dir/x.csv"],
        vec!["run", "scenes/does_not_exist.json"],
        vec!["oscillator", "--omega-dt", "0"],
        vec!["oscillator", "--scheme", "bogus"],
        vec!["run", "scenes/drum.json", "--steps", "many"],
    ] {
        let out = drape().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_built_in_name_runs_the_shipped_file() {
    let by_name = run_json(&["run", "square_drum", "--steps", "5", "--threads", "1", "--json"]);
    let by_path = run_json(&[
        "run",
        "scenes/square_drum.json",
        "--steps",
        "5",
        "--threads",
        "1",
        "--json",
    ]);
    for key in [
        "scene",
        "vertices",
        "springs",
        "dt",
        "energy_initial",
        "energy_final",
        "stages",
    ] {
        assert_eq!(by_name[key], by_path[key], "{key}");
    }
}

#[test]
fn json_reports_print_their_keys_sorted() {
    // Scripts diff these lines; the order has been alphabetical since the start.
    let out = drape()
        .args(["run", "youngs_modulus", "--steps", "2", "--json"])
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut keys: Vec<&String> = v.as_object().unwrap().keys().collect();
    keys.sort();
    let mut at = 0;
    for k in keys {
        let i = text[at..]
            .find(&format!("\"{k}\":"))
            .unwrap_or_else(|| panic!("{k} out of order"));
        at += i;
    }
    assert!(
        text.contains("\"youngs_modulus\":{\"elongation\":"),
        "nested keys sorted too"
    );
}
