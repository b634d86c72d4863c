//! `drape bench live`: the real-time report, through the real binary. No
//! timing assertions (the machine is shared and noisy): the figures are
//! checked against each other and against `drape run --json`.

use crate::common::{drape, drape_json, stdout_json};

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

/// Without `--scene-dir` the report runs the scenes built into the binary,
/// from any folder.
#[test]
fn live_report_runs_the_built_in_scenes_from_anywhere() {
    let dir = std::env::temp_dir().join(format!("drape-live-anywhere-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let v = stdout_json(drape().current_dir(&dir).args([
        "bench",
        "live",
        "--scenes",
        "youngs_modulus",
        "--duration",
        "0.01",
        "--json",
    ]));
    let row = &v.as_array().expect("a JSON array")[0];
    assert_eq!(row["scene"], "youngs_modulus");
    assert_eq!(row["file"], "youngs_modulus (built in)", "{row}");
    let err = drape()
        .current_dir(&dir)
        .args(["bench", "live", "--scenes", "no_such_scene"])
        .output()
        .unwrap();
    assert_eq!(err.status.code(), Some(2));
    let msg = String::from_utf8_lossy(&err.stderr);
    assert!(msg.contains("--scenes") && msg.contains("no_such_scene"), "{msg}");
}

#[test]
fn live_report_rows_agree_with_drape_run() {
    let scenes = ["youngs_modulus", "wrinkle"];
    // youngs_modulus keeps the paper's ωΔt; wrinkle picks its step by
    // tolerance (docs/analysis.md, section 7).
    let choices = ["omega_dt", "tolerance"];
    let v = drape_json(&[
        "bench",
        "live",
        "--scenes",
        &scenes.join(","),
        "--duration",
        "0.05",
        "--json",
    ]);
    let rows = v.as_array().expect("a JSON array");
    assert_eq!(rows.len(), scenes.len());
    for ((row, name), choice) in rows.iter().zip(scenes).zip(choices) {
        assert_eq!(row["scene"], name, "{row}");
        let (sim_time, wall_s, rtf) = (f(row, "sim_time"), f(row, "wall_s"), f(row, "rtf"));
        assert!(wall_s > 0.0 && sim_time > 0.0, "{row}");
        assert!((rtf - sim_time / wall_s).abs() <= 1e-12 * rtf, "{row}");
        // --duration 0.05 of steps of dt, as `drape run --duration` counts.
        let (dt, steps) = (f(row, "dt"), row["steps"].as_u64().unwrap());
        assert_eq!(steps, ((0.05 / dt).round() as u64).max(1), "{row}");
        assert!((sim_time - steps as f64 * dt).abs() < 1e-9, "{row}");
        assert_eq!(row["duration"], 0.05);
        assert!(
            row["duration_note"].is_null(),
            "an explicit duration is not a shortened default"
        );
        let stages = row["stages"].as_array().unwrap();
        assert!(!stages.is_empty(), "{row}");
        assert_eq!(row["fluid"], false);
        assert_eq!(row["target_rtf"], 1.5);
        assert_eq!(row["meets_target"], rtf >= 1.5, "{row}");
        assert_eq!(row["stable"], true);
        assert_eq!(row["step_choice"], choice, "{row}");
        assert!(
            row["why"]
                .as_str()
                .unwrap()
                .contains(row["scheme"].as_str().unwrap())
        );
        let evals_per_s = f(row, "spring_evals_per_s");
        assert!(evals_per_s > 0.0, "{row}");

        // The same run through `drape run`: same sizes, scheme, Δt, steps
        // and stages (the timings differ run to run).
        let path = format!("scenes/{name}.json");
        let run = drape_json(&["run", &path, "--duration", "0.05", "--json"]);
        for key in [
            "vertices", "springs", "scheme", "dt", "steps", "stages", "omega_dt", "frames",
        ] {
            assert_eq!(row[key], run[key], "{name}: {key} differs from drape run");
        }
        assert_eq!(row["sim_time"], run["sim_time"]);
    }
}

#[test]
fn live_report_rejects_bad_flags_with_exit_2() {
    for (args, needle) in [
        (vec!["--duration", "0"], "--duration"),
        (vec!["--duration", "nan"], "--duration"),
        (vec!["--scenes", "no_such_scene"], "no_such_scene"),
        (vec!["--scene-dir", "no/such/dir"], "--scene-dir"),
    ] {
        let out = drape().args(["bench", "live"]).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(needle) && err.lines().count() == 1,
            "{args:?}: {err}"
        );
    }
}
