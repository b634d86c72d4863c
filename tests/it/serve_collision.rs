//! The collision stage's report in the live server (issue 15, items 4 and
//! 7): `GET /api/stats` → `collision` (the stage's counters since the scene
//! was loaded or reset, with the fields of `drape run --json`'s block, and
//! the last window: ≈ 1 s while playing, a manual step's own while paused)
//! and `step_split` (where
//! the step's wall time went), the same in the WebSocket stats message,
//! null for a scene without a collision stage, and unchanged by bad input.

use std::time::Duration;

use futures_util::StreamExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use drape::run::session::Session;
use drape::serve::sim_thread::Pacing;

use crate::common::{COLLISION_FIELDS, LIVE_COLLISION_EXTRAS, TestServer, keys, repo};

/// The fields of `collision.recent`.
const RECENT_FIELDS: &[&str] = &[
    "ccd_hits_per_step",
    "contacts_per_step",
    "obstacle_contacts_per_step",
    "obstacle_share",
    "self_contacts_per_step",
    "self_share",
    "share",
    "steps",
    "window_s",
];

fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} is a count in {v}"))
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is a number in {v}"))
}

/// The same scene stepped headless by the library: its collision totals
/// after `n` steps (obstacle contacts, self-contacts, CCD hits).
fn headless_totals(scene: &str, n: u64) -> [u64; 3] {
    let s = drape::scene::load(&repo().join("scenes").join(format!("{scene}.json"))).unwrap();
    let mut session = Session::new(s);
    session.step_n(n);
    let t = session.collider.as_ref().expect("a collision stage").totals;
    [t.obstacle_contacts, t.self_contacts, t.ccd_hits]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_report_the_collision_stage_growing_for_fold_and_null_for_drum() {
    let h = TestServer::paused("fold").await;
    let s0 = h.stats().await;
    let c0 = &s0["collision"];
    // The fields of `drape run --json`'s collision block (the same struct)
    // and the server's own beside them, no more, no fewer.
    let mut want: Vec<&str> = COLLISION_FIELDS
        .iter()
        .chain(LIVE_COLLISION_EXTRAS)
        .copied()
        .collect();
    want.sort();
    assert_eq!(keys(c0), want, "{c0}");
    assert_eq!(c0["self_collision"], true, "{c0}");
    assert_eq!((u(c0, "obstacles"), u(c0, "steps"), u(c0, "contacts")), (1, 0, 0));
    assert_eq!(c0["recent"], Value::Null, "no window closed yet");
    assert_eq!(s0["step_split"], Value::Null);

    // 150 steps: the bottom edge reaches the ground; the counters are those
    // of the same scene stepped headless (collision is deterministic).
    let a = h.step(150).await;
    let ca = &a["collision"];
    assert_eq!(u(ca, "steps"), 150);
    let [obstacle, selfc, ccd] = headless_totals("fold", 150);
    assert!(obstacle > 0, "fold touches the ground within 150 steps");
    assert_eq!(
        [
            u(ca, "obstacle_contacts"),
            u(ca, "self_contacts"),
            u(ca, "ccd_hits")
        ],
        [obstacle, selfc, ccd]
    );
    assert_eq!(u(ca, "contacts"), obstacle + selfc + ccd);
    assert!(
        f(ca, "obstacle_wall_s") > 0.0 && f(ca, "self_wall_s") > 0.0,
        "{ca}"
    );

    // Paused, a manual step is a window of its own (its cost, not a share
    // averaged over the pause before it), however short.
    let ra = &ca["recent"];
    assert_eq!(keys(ra), RECENT_FIELDS, "{ra}");
    assert_eq!(u(ra, "steps"), 150, "{ra}");

    // A second step: the totals grow; the window is that step alone, its
    // rates those of its steps.
    let b = h.step(150).await;
    let cb = &b["collision"];
    assert_eq!(u(cb, "steps"), 300);
    assert!(u(cb, "obstacle_contacts") > u(ca, "obstacle_contacts"), "{cb}");
    assert!(f(cb, "self_wall_s") > f(ca, "self_wall_s"));
    let r = &cb["recent"];
    let in_window = 150;
    assert_eq!(u(r, "steps"), in_window, "{r}");
    let per = (u(cb, "contacts") - u(ca, "contacts")) as f64 / in_window as f64;
    assert!(
        (f(r, "contacts_per_step") - per).abs() <= 1e-9 * per.max(1.0),
        "{r}"
    );
    let share = f(r, "share");
    assert!(share > 0.0 && share <= 1.0, "{r}");
    assert!((share - f(r, "obstacle_share") - f(r, "self_share")).abs() < 1e-12);
    // step_split: the same window; no fluid in fold.
    let sp = &b["step_split"];
    assert_eq!(u(sp, "steps"), in_window);
    assert_eq!(sp["collision_share"], r["share"]);
    assert_eq!(sp["fluid_share"], Value::Null);
    // The window spans the step only: the thread stepped nearly all of it
    // (the rest is reading the clock and the counters).
    let busy = f(sp, "stepping_share");
    assert!(busy > 0.5 && busy <= 1.0, "{sp}");
    assert!(f(sp, "window_s") < f(sp, "step_wall_s") + 0.5, "{sp}");
    let fabric = f(sp, "fabric_share");
    assert!((fabric + share - 1.0).abs() < 1e-9 || fabric == 0.0, "{sp}");
    // GET /api/stats says the same as the control answer.
    assert_eq!(h.stats().await["collision"], *cb);

    // Bad input changes nothing, the counters included.
    for body in [
        json!({"action": "step", "steps": 0}),
        json!({"action": "step", "steps": "ten"}),
        json!({"action": "jump"}),
        json!({"action": "reset", "steps": 3}),
    ] {
        let (st, v) = h.post("/api/control", body.clone()).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body} → {v}");
        assert!(v["error"].is_string(), "{v}");
    }
    assert_eq!(h.stats().await["collision"], *cb);

    // The WebSocket stats message carries the same object.
    let mut ws = h.ws("/ws").await;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let msg = loop {
        let m = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("a stats message within 30 s")
            .expect("stream open")
            .expect("valid message");
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).expect("JSON");
            // The shared message is re-encoded at most every 66 ms: an
            // earlier one may come first.
            if v["type"] == "stats" && v["collision"]["steps"] == 300 {
                break v;
            }
        }
    };
    assert_eq!(msg["collision"], *cb);
    drop(ws);

    // Reset: totals from zero again, no window yet.
    let (st, v) = h.post("/api/control", json!({"action": "reset"})).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let cr = &v["collision"];
    assert_eq!((u(cr, "steps"), u(cr, "contacts")), (0, 0), "{cr}");
    assert_eq!(cr["recent"], Value::Null);
    assert_eq!(u(&h.step(10).await["collision"], "steps"), 10);

    // The drum has no collision stage: null, and step_split says so too.
    let (st, v) = h.post("/api/scene", json!({"name": "drum"})).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(h.stats().await["collision"], Value::Null);
    let d = h.step(20).await;
    assert_eq!(d["collision"], Value::Null);
    let sp = &d["step_split"];
    assert_eq!(u(sp, "steps"), 20, "{sp}");
    assert_eq!(
        [&sp["collision_share"], &sp["self_share"], &sp["fluid_share"]],
        [&Value::Null; 3]
    );
    assert_eq!(f(sp, "fabric_share"), 1.0);
    h.stop().await;
}

/// A small cloth lying on a sphere: obstacle contact from the first step,
/// no self-collision.
fn cloth_on_ball() -> Value {
    json!({
        "name": "cloth_on_ball",
        "mesh": {"kind": "grid", "size": [0.6, 0.6], "cells": [12, 12]},
        "material": {"model": "fabric", "k": 100, "m": 0.001, "kappa": 0.5},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto", "omega_dt": 1.0},
        "collision": {
            "thickness": 0.005,
            "obstacles": [{"kind": "sphere", "center": [0, 0, -0.3], "radius": 0.3}]
        },
        "output": {"fps": 30}
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_playing_scene_reports_its_recent_contact_rate_and_shares() {
    let h = TestServer::start("drum", true, Pacing::RealTime).await;
    let (st, v) = h.post("/api/scene", json!({"scene": cloth_on_ball()})).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let s = loop {
        let s = h.stats().await;
        if !s["collision"]["recent"].is_null() {
            break s;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no collision window within 30 s: {s}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let c = &s["collision"];
    assert_eq!(c["self_collision"], false);
    let r = &c["recent"];
    assert_eq!(keys(r), RECENT_FIELDS, "{r}");
    assert!(u(r, "steps") > 0 && f(r, "window_s") >= 1.0, "{r}");
    assert!(f(r, "obstacle_contacts_per_step") > 0.0, "{r}");
    assert_eq!(f(r, "self_contacts_per_step"), 0.0);
    assert_eq!(f(r, "self_share"), 0.0);
    let share = f(r, "share");
    assert!(share > 0.0 && share <= 1.0, "{r}");
    let sp = &s["step_split"];
    assert_eq!(sp["self_share"], Value::Null, "{sp}");
    assert_eq!(sp["obstacle_share"], r["obstacle_share"]);
    let busy = f(sp, "stepping_share");
    assert!(busy > 0.0 && busy <= 1.0 + 1e-9, "{sp}");
    assert!(f(sp, "step_wall_s") <= f(sp, "window_s"), "{sp}");
    assert!(u(c, "steps") >= u(r, "steps"), "{c}");
    h.stop().await;
}
