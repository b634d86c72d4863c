//! The step policy end to end (issue 15, item 2): which scheme and ωΔt a
//! run steps with and why, in `drape run --json`, in `GET /api/params`, in
//! `GET /api/stats` and in the WebSocket `{"type":"stats"}` message, and how
//! a live PATCH changes it.

use std::time::Duration;

use futures_util::StreamExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use drape::serve::sim_thread::{Pacing, RunnerOptions};
use drape::serve::{self, Config};

use crate::common::{drape_json, repo};

fn scene(name: &str) -> String {
    repo()
        .join("scenes")
        .join(format!("{name}.json"))
        .display()
        .to_string()
}

/// ωΔt of a policy agrees with the run's own ω_max·Δt.
fn check_consistent(policy: &Value, omega_dt: f64) {
    let h = policy["omega_dt"].as_f64().expect("omega_dt is a number");
    assert!(
        (h - omega_dt).abs() <= 1e-12 * omega_dt,
        "{policy} vs ωΔt {omega_dt}"
    );
    assert!(
        policy["reason"].as_str().is_some_and(|r| !r.is_empty()),
        "{policy}"
    );
}

#[test]
fn run_json_reports_the_step_policy_and_why() {
    // hanging chooses by tolerance: RK4 at ωΔt ≈ 0.56 from the fits.
    let v = drape_json(&["run", &scene("hanging"), "--steps", "5", "--json"]);
    let p = &v["step_policy"];
    assert_eq!(p["scheme"], "rk4");
    assert_eq!(p["source"], "auto");
    assert_eq!(p["tolerance"], 1e-4);
    check_consistent(p, v["omega_dt"].as_f64().unwrap());
    let h = p["omega_dt"].as_f64().unwrap();
    assert!((0.5..0.6).contains(&h), "{p}");
    let reason = p["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("auto: tolerance 1e-4 → rk4 at ωΔt 0.56")
            && reason.contains("work–precision fit, error ≈"),
        "{reason}"
    );

    // The drum's file says RK4 at the paper's 0.1.
    let v = drape_json(&["run", &scene("drum"), "--steps", "5", "--json"]);
    assert_eq!(v["step_policy"]["source"], "scene");
    assert_eq!(v["step_policy"]["tolerance"], Value::Null);
    assert_eq!(v["step_policy"]["reason"], "scene file: rk4 at ωΔt 0.100 (paper)");

    // A flag overrides the file, and the report says so.
    let v = drape_json(&[
        "run",
        &scene("hanging"),
        "--steps",
        "5",
        "--scheme",
        "verlet",
        "--json",
    ]);
    assert_eq!(v["step_policy"]["scheme"], "verlet");
    assert_eq!(v["step_policy"]["source"], "changed");
    check_consistent(&v["step_policy"], v["omega_dt"].as_f64().unwrap());
    assert!(
        v["step_policy"]["reason"]
            .as_str()
            .unwrap()
            .starts_with("command line: verlet at ωΔt "),
        "{}",
        v["step_policy"]
    );
}

async fn get(http: &reqwest::Client, base: &str, path: &str) -> Value {
    let r = http.get(format!("{base}{path}")).send().await.expect("GET");
    assert_eq!(r.status(), StatusCode::OK);
    r.json().await.expect("JSON")
}

async fn patch(http: &reqwest::Client, base: &str, body: Value) -> Value {
    let r = http
        .patch(format!("{base}/api/params"))
        .json(&body)
        .send()
        .await
        .expect("PATCH");
    assert_eq!(r.status(), StatusCode::OK);
    r.json().await.expect("JSON")
}

/// The next `{"type":"stats"}` message whose `step_policy` satisfies `pred`.
async fn ws_stats_where(
    ws: &mut tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        let msg = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("a matching stats message within 30 s")
            .expect("stream open")
            .expect("valid message");
        if let Message::Text(t) = msg {
            let v: Value = serde_json::from_str(&t).expect("JSON");
            if v["type"] == "stats" && pred(&v["step_policy"]) {
                return v;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_serves_the_step_policy_and_a_patch_changes_it() {
    let mut cfg = Config::new(repo().join("scenes"), repo().join("scenes").join("hanging.json"));
    cfg.runner = RunnerOptions {
        running: false,
        pacing: Pacing::RealTime,
    };
    let recordings = std::env::temp_dir().join(format!("drape-step-policy-{}", std::process::id()));
    cfg.recordings_dir = recordings.clone();
    let server = serve::spawn(cfg).await.expect("server starts");
    let base = format!("http://{}", server.addr);
    let http = reqwest::Client::new();

    // GET /api/params: the policy now and the scene file's own, with its Δt.
    let p = get(&http, &base, "/api/params").await;
    let omega = p["omega_max"].as_f64().unwrap();
    assert_eq!(p["step_policy"]["source"], "auto");
    assert_eq!(p["step_policy"]["scheme"], "rk4");
    assert_eq!(p["step_policy"]["tolerance"], 1e-4);
    check_consistent(&p["step_policy"], p["omega_dt"].as_f64().unwrap());
    assert_eq!(p["scene_step_policy"]["dt"], p["dt"]);
    assert_eq!(p["scene_step_policy"]["reason"], p["step_policy"]["reason"]);
    // GET /api/stats and the WebSocket stats message carry the same.
    let s = get(&http, &base, "/api/stats").await;
    assert_eq!(s["step_policy"], p["step_policy"]);
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server.addr))
        .await
        .expect("WebSocket connects");
    let first = ws_stats_where(&mut ws, |_| true).await;
    assert_eq!(first["step_policy"], p["step_policy"]);

    // The paper's RK4 at ωΔt 0.1 by PATCH: the policy says it was changed.
    let changed = patch(&http, &base, json!({"scheme": "rk4", "dt": 0.1 / omega})).await;
    let sp = &changed["step_policy"];
    assert_eq!(sp["source"], "changed");
    assert_eq!(sp["tolerance"], Value::Null);
    assert_eq!(sp["reason"], "changed live by PATCH: rk4 at ωΔt 0.100 (paper)");
    let live = ws_stats_where(&mut ws, |sp| sp["source"] == "changed").await;
    assert_eq!(live["step_policy"], changed["step_policy"]);
    assert_eq!(
        get(&http, &base, "/api/stats").await["step_policy"],
        changed["step_policy"]
    );
    // The scene's own policy is unchanged, and PATCHing it back restores the reason.
    let back = &changed["scene_step_policy"];
    assert_eq!(back["source"], "auto");
    let restored = patch(&http, &base, json!({"scheme": back["scheme"], "dt": back["dt"]})).await;
    assert_eq!(restored["step_policy"], p["step_policy"]);
    ws_stats_where(&mut ws, |sp| sp["source"] == "auto").await;

    // k moves ω_max, so the same Δt is no longer the policy's ωΔt.
    let stiffer = patch(&http, &base, json!({"k": 4000.0})).await;
    assert_eq!(stiffer["step_policy"]["source"], "changed");
    check_consistent(&stiffer["step_policy"], stiffer["omega_dt"].as_f64().unwrap());

    drop(ws);
    server.shutdown().await.expect("clean shutdown");
    let _ = std::fs::remove_dir_all(&recordings);
}
