//! The live server against its contract (DESIGN.md: REST table, WebSocket
//! bytes): a real server on a free loopback port, real HTTP (reqwest) and
//! WebSocket (tokio-tungstenite) clients. Servers start paused wherever the
//! test can drive the simulation by manual steps instead of waiting.

use std::net::SocketAddr;
use std::time::Duration;

use futures_util::StreamExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio::net::TcpStream;
use tokio_tungstenite::MaybeTlsStream;
use tokio_tungstenite::tungstenite::Message;

use drape::run::frame::{self, Decoded};
use drape::serve;
use drape::serve::command::Command;
use drape::serve::sim_thread::Pacing;

use crate::common::{TestServer, Ws, json_of, repo};

/// Timing-sensitive tests take this exclusively; the others share it, so the
/// stalled-client measurement does not compete with other test servers.
static MACHINE: tokio::sync::RwLock<()> = tokio::sync::RwLock::const_new(());

/// The next binary message, decoded and checked against the byte contract;
/// text messages are collected into `texts`.
async fn next_frame_with(ws: &mut Ws, texts: &mut Vec<Value>) -> (Vec<u8>, Decoded) {
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(60), ws.next())
            .await
            .expect("a message within 60 s")
            .expect("stream open")
            .expect("valid message");
        match msg {
            Message::Binary(b) => {
                let d = frame::decode(&b).expect("a positions frame");
                return (b.to_vec(), d);
            }
            Message::Text(t) => texts.push(serde_json::from_str(&t).expect("text messages are JSON")),
            _ => {}
        }
    }
}

async fn next_frame(ws: &mut Ws) -> Decoded {
    next_frame_with(ws, &mut Vec::new()).await.1
}

/// Frames until one has `pred` true.
async fn frame_where(ws: &mut Ws, pred: impl Fn(&Decoded) -> bool) -> Decoded {
    loop {
        let d = next_frame(ws).await;
        if pred(&d) {
            return d;
        }
    }
}

fn n_verts_of(scene: &str) -> usize {
    let s = drape::scene::load(&repo().join("scenes").join(format!("{scene}.json"))).unwrap();
    s.mesh.n_verts()
}

fn small_grid(name: &str) -> Value {
    json!({
        "name": name,
        "mesh": {"kind": "grid", "size": [1.0, 1.0], "cells": [8, 8]},
        "material": {"model": "fabric", "k": 500, "m": 0.01},
        "pin": {"edge": "top"},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto"},
        "output": {"fps": 60}
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_scene_list() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    assert_eq!(
        h.get("/api/health").await,
        (StatusCode::OK, json!({"status": "ok"}))
    );
    let (s, list) = h.get("/api/scenes").await;
    assert_eq!(s, StatusCode::OK);
    let names: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(names.contains(&"drum") && names.contains(&"hanging"), "{names:?}");
    let (s, scene) = h.get("/api/scene").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(scene["name"], "drum");
    assert_eq!(scene["scene_gen"], 0);
    assert_eq!(scene["n_verts"], n_verts_of("drum"));
    assert!(!scene["triangles"].as_array().unwrap().is_empty());
    assert_eq!(scene["params"]["scheme"], "rk4");
    let (_, unknown) = h.get("/api/nothing-here").await;
    assert!(unknown["error"].is_string());
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_follow_the_byte_contract_and_move() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let n = n_verts_of("drum");
    let mut ws = h.ws("/ws").await;
    // A new client gets the current frame right away.
    let (bytes, first) = next_frame_with(&mut ws, &mut Vec::new()).await;
    assert_eq!(u32::from_le_bytes(bytes[0..4].try_into().unwrap()), 1, "kind");
    assert_eq!(
        u32::from_le_bytes(bytes[4..8].try_into().unwrap()),
        0,
        "scene_gen"
    );
    assert_eq!(u64::from_le_bytes(bytes[8..16].try_into().unwrap()), first.step);
    assert_eq!(
        f64::from_le_bytes(bytes[16..24].try_into().unwrap()),
        first.sim_time
    );
    assert_eq!(
        u32::from_le_bytes(bytes[24..28].try_into().unwrap()) as usize,
        n,
        "n_verts"
    );
    assert_eq!(bytes.len(), 28 + 12 * n);
    assert_eq!(first.step, 0);

    // Manual steps: exactly that many, and the cloth moved.
    let st = h.step(25).await;
    assert_eq!(st["steps"], 25);
    let after = frame_where(&mut ws, |d| d.step == 25).await;
    let dt = st["dt"].as_f64().unwrap();
    assert!((after.sim_time - 25.0 * dt).abs() < 1e-12);
    assert_ne!(after.positions, first.positions, "positions move after steps");

    // Play: frames keep coming, with increasing steps and moving positions.
    h.control(json!({"action": "play"})).await;
    let a = frame_where(&mut ws, |d| d.step > 25).await;
    let b = frame_where(&mut ws, |d| d.step > a.step).await;
    assert_ne!(a.positions, b.positions);
    let (_, stats) = h.get("/api/stats").await;
    assert_eq!(stats["running"], true);
    for key in ["time", "steps", "steps_per_second", "omega_max", "dt", "stable"] {
        assert!(!stats[key].is_null(), "stats.{key}");
    }
    for key in ["kinetic", "potential", "total"] {
        assert!(stats["energy"][key].is_f64(), "stats.energy.{key}");
    }
    // Pause stops the stream at one step.
    let paused = h.control(json!({"action": "pause"})).await;
    assert_eq!(paused["running"], false);
    let at = paused["steps"].as_u64().unwrap();
    frame_where(&mut ws, |d| d.step == at).await;
    assert_eq!(h.get("/api/stats").await.1["steps"], at);
    // Reset goes back to t = 0 and the first frame.
    h.control(json!({"action": "reset"})).await;
    let r = frame_where(&mut ws, |d| d.step == 0).await;
    assert_eq!(r.positions, first.positions);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_by_name_and_inline() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let mut ws = h.ws("/ws").await;
    next_frame(&mut ws).await;

    let (s, v) = h.post("/api/scene", json!({"name": "hanging"})).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["name"], "hanging");
    assert_eq!(v["scene_gen"], 1);
    assert_eq!(v["n_verts"], n_verts_of("hanging"));
    // A frame of the old scene may still be in flight when the response
    // arrives; the first frame of the new one must follow its scene message.
    let mut texts = Vec::new();
    let f = loop {
        let (_, f) = next_frame_with(&mut ws, &mut texts).await;
        if f.scene_gen != 0 {
            break f;
        }
        texts.clear();
    };
    assert_eq!(f.scene_gen, 1);
    assert_eq!(f.positions.len(), 3 * n_verts_of("hanging"));
    assert!(
        texts.iter().any(|t| t["type"] == "scene" && t["scene_gen"] == 1),
        "a scene message precedes the new scene's frames: {texts:?}"
    );

    // The ".json" suffix is accepted too.
    assert_eq!(
        h.post("/api/scene", json!({"name": "drum.json"})).await.0,
        StatusCode::OK
    );

    let (s, v) = h.post("/api/scene", json!({"scene": small_grid("tiny")})).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["name"], "tiny");
    assert_eq!(v["scene_gen"], 3);
    assert_eq!(v["n_verts"], 81);
    assert_eq!(v["params"]["scheme"], "verlet");
    assert!(v["stages"].as_array().unwrap().iter().any(|s| s == "gravity"));
    let f = frame_where(&mut ws, |d| d.scene_gen == 3).await;
    assert_eq!(f.positions.len(), 3 * 81);
    h.step(10).await;
    let f = frame_where(&mut ws, |d| d.scene_gen == 3 && d.step == 10).await;
    assert!(f.positions.iter().all(|p| p.is_finite()));
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_scenes_are_refused_and_the_running_one_kept() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    h.step(5).await;

    // Unknown name: 404.
    let (s, v) = h.post("/api/scene", json!({"name": "no_such_scene"})).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    assert!(v["error"].as_str().unwrap().contains("no_such_scene"));

    // Traversal and paths: 400.
    for name in [
        "../scenes/drum",
        "..",
        "/etc/passwd",
        "scenes/drum",
        "a\\b",
        "..drum",
        "",
        "dr um",
    ] {
        let (s, v) = h.post("/api/scene", json!({"name": name})).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{name:?}: {v}");
        assert_eq!(v["field"], "name");
    }
    let (s, _) = h
        .post(
            "/api/scene",
            json!({"scene": {"name": "x", "mesh": {"kind": "obj", "path": "../../etc/passwd"}}}),
        )
        .await;
    assert_eq!(s, StatusCode::BAD_REQUEST);

    // Invalid inline scenes: 422 with the field path, like the CLI.
    let mut negative = small_grid("bad");
    negative["material"]["k"] = json!(-5);
    let mut unknown = small_grid("bad");
    unknown["mesh"]["colour"] = json!("red");
    let mut wrong_type = small_grid("bad");
    wrong_type["mesh"]["cells"] = json!("many");
    for (scene, field) in [
        (negative, "material.k"),
        (unknown, "mesh"),
        (wrong_type, "mesh"),
        (json!({"name": "x"}), "(root)"),
    ] {
        let (s, v) = h.post("/api/scene", json!({ "scene": scene })).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
        let got = v["field"].as_str().unwrap();
        assert!(
            got.starts_with(field),
            "field {got:?} should start with {field:?}: {v}"
        );
        assert!(v["error"].as_str().unwrap().contains(got), "{v}");
    }
    // Neither or both keys.
    assert_eq!(
        h.post("/api/scene", json!({})).await.0,
        StatusCode::UNPROCESSABLE_ENTITY
    );
    assert_eq!(
        h.post("/api/scene", json!({"name": "drum", "scene": small_grid("x")}))
            .await
            .0,
        StatusCode::UNPROCESSABLE_ENTITY
    );
    assert_eq!(
        h.post("/api/scene", json!({"name": 7})).await.0,
        StatusCode::UNPROCESSABLE_ENTITY
    );

    // Nothing changed.
    let (_, scene) = h.get("/api/scene").await;
    assert_eq!(scene["name"], "drum");
    assert_eq!(scene["scene_gen"], 0);
    assert_eq!(h.get("/api/stats").await.1["steps"], 5);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_parameter_change_takes_effect() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let mut ws = h.ws("/ws").await;
    next_frame(&mut ws).await;
    let (_, p0) = h.get("/api/params").await;
    for key in ["k", "m", "kappa", "dt", "scheme", "omega_max", "dt_limit"] {
        assert!(!p0[key].is_null(), "params.{key}");
    }
    let omega0 = p0["omega_max"].as_f64().unwrap();
    let rel = |a: f64, b: f64| ((a - b) / b).abs();

    // k × 4 doubles ω_max (and halves the Δt limit).
    let (s, p) = h.patch(json!({"k": 4000.0})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(p["k"], 4000.0);
    assert!(rel(p["omega_max"].as_f64().unwrap(), 2.0 * omega0) < 1e-9);
    assert!(
        rel(
            h.get("/api/stats").await.1["omega_max"].as_f64().unwrap(),
            2.0 * omega0
        ) < 1e-9
    );

    // m × 4 brings it back.
    let (s, p) = h.patch(json!({"m": 2.5})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(p["m"], 2.5);
    assert!(rel(p["omega_max"].as_f64().unwrap(), omega0) < 1e-9);

    // κ > 0 adds the damping stage.
    let (s, p) = h.patch(json!({"kappa": 0.3})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(p["kappa"], 0.3);
    let stages = h.get("/api/scene").await.1["stages"].clone();
    assert!(
        stages
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s.as_str().is_some_and(|s| s.starts_with("damping"))),
        "{stages}"
    );

    // Δt: stats and frames show it.
    let (s, p) = h.patch(json!({"dt": 5e-4})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(p["dt"], 5e-4);
    assert_eq!(h.get("/api/stats").await.1["dt"], 5e-4);
    h.step(10).await;
    let f = frame_where(&mut ws, |d| d.step == 10).await;
    assert!((f.sim_time - 10.0 * 5e-4).abs() < 1e-12, "{}", f.sim_time);

    // Scheme.
    let (s, p) = h.patch(json!({"scheme": "verlet"})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(p["scheme"], "verlet");
    let stages = h.get("/api/scene").await.1["stages"].clone();
    assert!(
        stages.as_array().unwrap().iter().any(|s| s == "integrate:verlet"),
        "{stages}"
    );
    h.step(4).await;
    frame_where(&mut ws, |d| d.step == 14).await;

    // Several at once apply together.
    let (s, p) = h.patch(json!({"k": 1000.0, "m": 0.625, "scheme": "rk4"})).await;
    assert_eq!(s, StatusCode::OK, "{p}");
    assert_eq!(
        (p["k"].as_f64(), p["m"].as_f64(), p["scheme"].as_str()),
        (Some(1000.0), Some(0.625), Some("rk4"))
    );
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_invalid_value_is_a_422_and_changes_nothing() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    h.step(3).await;
    let (_, before) = h.get("/api/params").await;
    let limit = before["dt_limit"].as_f64().unwrap();
    let cases = [
        (r#"{"k": 0}"#, "k"),
        (r#"{"k": -1}"#, "k"),
        (r#"{"k": "stiff"}"#, "k"),
        (r#"{"k": true}"#, "k"),
        (r#"{"k": 1e400}"#, "k"),
        (r#"{"m": 0}"#, "m"),
        (r#"{"m": -0.5}"#, "m"),
        (r#"{"m": -1e400}"#, "m"),
        (r#"{"kappa": -0.1}"#, "kappa"),
        (r#"{"kappa": 1e999}"#, "kappa"),
        (r#"{"kappa": [1]}"#, "kappa"),
        (r#"{"dt": 0}"#, "dt"),
        (r#"{"dt": -1e-3}"#, "dt"),
        (r#"{"dt": 1e400}"#, "dt"),
        (r#"{"scheme": "leapfrog2000"}"#, "scheme"),
        (r#"{"scheme": 4}"#, "scheme"),
        (r#"{"stiffness": 10}"#, "stiffness"),
        // Valid alone, but together they break the limit: refused as a whole.
        (r#"{"k": 2000, "dt": 0.02}"#, "dt"),
        // k up by 10⁴ pushes the running Δt past the new limit.
        (r#"{"k": 1e7}"#, "dt"),
    ];
    for (body, field) in cases {
        let req = h.http.patch(h.url("/api/params"));
        let (s, v) = json_of(req.header("content-type", "application/json").body(body)).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        let msg = v["error"].as_str().unwrap();
        assert!(msg.contains(field), "{body}: {msg}");
    }
    // The unstable Δt names the limit.
    let (s, v) = h.patch(json!({"dt": limit * 1.01})).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(v["field"], "dt");
    let msg = v["error"].as_str().unwrap();
    assert!(
        msg.contains("stability limit") && msg.contains(&format!("{limit:.6e}")),
        "{msg}"
    );
    // Just under the limit is accepted.
    let (s, v) = h.patch(json!({"dt": limit * 0.99})).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    h.patch(json!({"dt": before["dt"]})).await;

    // Malformed JSON is a 400; a wrong content type a 415; all JSON errors.
    let req = h.http.patch(h.url("/api/params"));
    let (s, v) = json_of(req.header("content-type", "application/json").body("{\"k\": ")).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert!(v["error"].is_string());
    let r = h
        .http
        .patch(h.url("/api/params"))
        .header("content-type", "text/plain")
        .body("{}")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);

    // Control commands too.
    for body in [
        json!({"action": "jump"}),
        json!({"action": "step", "steps": 0}),
        json!({"action": "step", "steps": 1_000_000_000u64}),
        json!({"action": "step", "steps": -1}),
        json!({"action": "play", "pacing": "warp"}),
        json!({"action": "pause", "steps": 3}),
        json!({"steps": 3}),
    ] {
        let (s, v) = h.post("/api/control", body.clone()).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
    }

    // Nothing changed, and the simulation still runs.
    let (_, after) = h.get("/api/params").await;
    assert_eq!(after, before);
    assert_eq!(h.step(2).await["steps"], 5);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn body_limit_and_method_errors_are_json() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let big = format!("{{\"name\": \"{}\"}}", "x".repeat(serve::BODY_LIMIT + 10));
    let req = h.http.post(h.url("/api/scene"));
    let (s, v) = json_of(req.header("content-type", "application/json").body(big)).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE);
    assert!(v["error"].is_string());
    // Without a Content-Length (chunked) the limit holds while reading.
    let (status, body) = chunked_post(h.addr(), "/api/control", serve::BODY_LIMIT + 4096).await;
    assert_eq!(status, 413, "{body}");
    assert!(body.contains("\"error\""), "{body}");

    let (s, v) = json_of(h.http.delete(h.url("/api/params"))).await;
    assert_eq!(s, StatusCode::METHOD_NOT_ALLOWED);
    assert!(v["error"].is_string());
    assert_eq!(h.get("/api/health").await.0, StatusCode::OK);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recordings_names_are_checked() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let (s, list) = h.get("/api/recordings").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(list, json!([]));
    for name in [
        "..%2F..%2Fetc%2Fpasswd",
        "..%2F",
        "x.txt",
        "%2Fetc%2Fpasswd.rrd",
        "a%5Cb.rrd",
    ] {
        let r = h
            .http
            .get(h.url(&format!("/api/recordings/{name}")))
            .send()
            .await
            .unwrap();
        let (s, url) = (r.status(), r.url().to_string());
        let v = r.text().await.unwrap();
        assert_eq!(s, StatusCode::BAD_REQUEST, "{name} ({url}): {v}");
        assert!(v.contains("\"field\":\"name\""), "{v}");
    }
    let (s, _) = h.get("/api/recordings/missing.rrd").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, _) = h.post("/api/record", json!({"action": "rewind"})).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    let (s, _) = h
        .post("/api/record", json!({"action": "start", "path": "/tmp/x.rrd"}))
        .await;
    assert_eq!(
        s,
        StatusCode::UNPROCESSABLE_ENTITY,
        "a client never chooses the path"
    );
    h.stop().await;
}

#[cfg(feature = "rerun")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recording_start_stop_list_download() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let (s, v) = h.post("/api/record", json!({"action": "stop"})).await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    let (s, v) = h.post("/api/record", json!({"action": "start"})).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let file = v["file"].as_str().unwrap().to_string();
    assert!(file.starts_with("drum-") && file.ends_with("Z.rrd"), "{file}");
    let (s, _) = h.post("/api/record", json!({"action": "start"})).await;
    assert_eq!(s, StatusCode::CONFLICT);
    assert_eq!(h.get("/api/stats").await.1["recording"], file.as_str());
    h.step(30).await;
    h.patch(json!({"k": 1500.0})).await;
    h.step(30).await;
    let (s, v) = h.post("/api/record", json!({"action": "stop"})).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["file"], file.as_str());
    let (_, list) = h.get("/api/recordings").await;
    assert_eq!(list[0]["name"], file.as_str());
    assert!(list[0]["bytes"].as_u64().unwrap() > 0);
    let r = h
        .http
        .get(h.url(&format!("/api/recordings/{file}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let bytes = r.bytes().await.unwrap();
    assert_eq!(bytes.len() as u64, list[0]["bytes"].as_u64().unwrap());
    assert_eq!(
        bytes,
        std::fs::read(h.recordings.as_ref().unwrap().join(&file)).unwrap()
    );
    h.stop().await;
}

#[cfg(not(feature = "rerun"))]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recording_without_the_feature_says_so() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let (s, v) = h.post("/api/record", json!({"action": "start"})).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(v["error"].as_str().unwrap().contains("rerun"), "{v}");
    h.stop().await;
}

/// POSTs `len` bytes of spaces with chunked transfer encoding (no
/// Content-Length) over a raw connection; returns the status and body.
async fn chunked_post(addr: SocketAddr, path: &str, len: usize) -> (u16, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = TcpStream::connect(addr).await.unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/json\r\n\
         transfer-encoding: chunked\r\nconnection: close\r\n\r\n"
    );
    s.write_all(head.as_bytes()).await.unwrap();
    let chunk = vec![b' '; 16 * 1024];
    let mut sent = 0;
    while sent < len {
        let frame = [
            format!("{:x}\r\n", chunk.len()).into_bytes(),
            chunk.clone(),
            b"\r\n".to_vec(),
        ]
        .concat();
        // The server may answer and close before it has read everything.
        if s.write_all(&frame).await.is_err() {
            break;
        }
        sent += chunk.len();
    }
    let _ = s.write_all(b"0\r\n\r\n").await;
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut out)).await;
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, text)
}

/// A WebSocket client that completes the handshake and then never reads,
/// with a tiny receive buffer so the server's sends back up quickly.
async fn stalled_client(addr: SocketAddr) -> Ws {
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(addr).await.unwrap();
    let (ws, _) = tokio_tungstenite::client_async(format!("ws://{addr}/ws"), MaybeTlsStream::Plain(stream))
        .await
        .expect("handshake");
    ws
}

/// The sim thread's own view, sampled on the sim thread between two chunks:
/// its step count, the instant, and its scheduler times from
/// `/proc/thread-self/schedstat` (ns on a core, ns runnable but waiting).
#[derive(Debug, Clone, Copy)]
struct SimSample {
    steps: u64,
    at: std::time::Instant,
    run_ns: u64,
    wait_ns: u64,
}

async fn sim_sample(h: &TestServer) -> SimSample {
    let c = h
        .server()
        .runner
        .request(Command::Clock)
        .await
        .expect("sim thread");
    let (run_ns, wait_ns) = c.sched_ns.expect("/proc/thread-self/schedstat (Linux)");
    SimSample {
        steps: c.steps,
        at: c.at,
        run_ns,
        wait_ns,
    }
}

/// What one window measured on one server.
#[derive(Debug, Clone, Copy)]
struct Window {
    /// Steps per wall second.
    wall_rate: f64,
    /// Steps per second of the wall time the sim thread was not kept off a
    /// core by other threads (wall − runnable-but-waiting). Blocking on a
    /// client (sleeping in a send, a lock, a full channel) is in this time,
    /// so it lowers the rate; CPU contention from the rest of the machine is
    /// not, so it does not.
    rate: f64,
    /// Share of the window the sim thread was neither running nor waiting
    /// for a core: asleep (blocked).
    asleep: f64,
}

fn window(a: SimSample, b: SimSample) -> Window {
    let wall = b.at.duration_since(a.at).as_secs_f64();
    let run = (b.run_ns - a.run_ns) as f64 * 1e-9;
    let wait = (b.wait_ns - a.wait_ns) as f64 * 1e-9;
    let steps = (b.steps - a.steps) as f64;
    Window {
        wall_rate: steps / wall,
        rate: steps / (wall - wait).max(1e-6),
        asleep: ((wall - run - wait) / wall).max(0.0),
    }
}

/// Both servers measured over the same wall window.
async fn windows(servers: [&TestServer; 2], len: Duration) -> [Window; 2] {
    let (a0, a1) = tokio::join!(sim_sample(servers[0]), sim_sample(servers[1]));
    tokio::time::sleep(len).await;
    let (b0, b1) = tokio::join!(sim_sample(servers[0]), sim_sample(servers[1]));
    [window(a0, b0), window(a1, b1)]
}

/// Waits (bounded) until `h` is backed up on its stalled client: its sends
/// block and the client falls frames behind. Returns how far behind.
async fn wait_backed_up(h: &TestServer) -> u64 {
    for _ in 0..500 {
        let (_, s) = h.get("/api/stats").await;
        let behind = s["max_frames_behind"].as_u64().unwrap();
        if s["clients_lagging"] == 1 && behind >= 10 {
            return behind;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("the stalled client never backed the server up");
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] * v[m]).sqrt()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_client_does_not_slow_the_solver() {
    // Alone on the machine as far as this test binary goes.
    let _g = MACHINE.write().await;
    // Two identical servers solve flat out side by side, so load from
    // elsewhere on the machine hits both at once; the stalled client goes to
    // each in turn, which cancels any bias between the two. Each window's
    // rate leaves out the time a sim thread waited for a core (CPU
    // contention) but keeps any time it slept, which is what a server that
    // blocked on its slow client would do.
    let a = TestServer::start("drum", true, Pacing::Fast).await;
    let b = TestServer::start("drum", true, Pacing::Fast).await;
    windows([&a, &b], Duration::from_millis(300)).await; // warm-up
    let mut ratios = Vec::new();
    let mut wall_ratios = Vec::new();
    let mut asleep = Vec::new();
    let mut fell_behind = 0;
    for round in 0..16 {
        let (stalled, free) = if round % 2 == 0 { (&a, &b) } else { (&b, &a) };
        let ws = stalled_client(stalled.addr()).await;
        let behind0 = wait_backed_up(stalled).await;
        let [w_stalled, w_free] = windows([stalled, free], Duration::from_millis(400)).await;
        ratios.push(w_stalled.rate / w_free.rate);
        wall_ratios.push(w_stalled.wall_rate / w_free.wall_rate);
        asleep.push(w_stalled.asleep);
        let (_, s) = stalled.get("/api/stats").await;
        assert_eq!(s["clients"], 1);
        let behind1 = s["max_frames_behind"].as_u64().unwrap();
        assert!(
            behind1 > behind0,
            "frames go on being published past the stalled client"
        );
        fell_behind += behind1;
        drop(ws);
    }
    // The median over both assignments: robust to a burst of outside load
    // that hits one server harder during one window.
    let ratio = median(&ratios);
    println!(
        "steps/s with a stalled client / without, same windows, contention left out: {ratio:.3} \
         (rounds {ratios:.3?}); plain wall-clock ratio {:.3}; the stalled server's sim thread slept \
         {:.1} % of the time (median); the stalled clients fell {fell_behind} frames behind in all",
        median(&wall_ratios),
        100.0 * median(&asleep),
    );
    assert!((ratio - 1.0).abs() <= 0.10, "ratio {ratio:.3} outside 1 ± 0.10");
    a.stop().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_time_pacing_reports_whether_it_keeps_up() {
    let _g = MACHINE.read().await;
    let h = TestServer::start("drum", true, Pacing::RealTime).await;
    let mut ws = h.ws("/ws").await;
    // Wait for the measuring window to fill (frames are the clock here).
    let f0 = next_frame(&mut ws).await;
    frame_where(&mut ws, |d| d.sim_time > f0.sim_time + 0.8).await;
    let (_, s) = h.get("/api/stats").await;
    assert_eq!(s["pacing"], "realtime");
    let factor = s["real_time_factor"].as_f64().unwrap();
    assert!(
        factor > 0.0 && factor < 1.3,
        "simulated time must not run ahead of wall time: {factor}"
    );
    assert_eq!(s["keeping_real_time"], factor >= 0.95, "{s}");
    // Switching to fast pacing is a play option.
    let v = h.control(json!({"action": "play", "pacing": "fast"})).await;
    assert_eq!(v["pacing"], "fast");
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn static_client_is_served() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let r = h.http.get(&h.base).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert!(r.text().await.unwrap().contains("importmap"));
    let r = h.http.get(h.url("/app.js")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    // Of web/node_modules only three.js is served (when installed).
    let r = h
        .http
        .get(h.url("/node_modules/playwright-core/package.json"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    if repo()
        .join("web/node_modules/three/build/three.module.js")
        .is_file()
    {
        let r = h
            .http
            .get(h.url("/node_modules/three/build/three.module.js"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
    }
    // JSON answers are gzip-compressed when asked for.
    let r = h
        .http
        .get(h.url("/api/scene"))
        .header("accept-encoding", "gzip")
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.headers().get("content-encoding").map(|v| v.to_str().unwrap()),
        Some("gzip")
    );
    // CORS is off: no allow-origin header for a foreign origin.
    let r = h
        .http
        .get(h.url("/api/health"))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_websocket_clients() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let mut ws = h.ws("/ws").await;
    next_frame(&mut ws).await;
    let stalled = stalled_client(h.addr()).await;
    tokio::time::timeout(Duration::from_secs(10), h.stop())
        .await
        .expect("shutdown completes even with a stalled client");
    // The reading client sees the stream end.
    let end = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match ws.next().await {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(_)) => {}
            }
        }
    })
    .await;
    assert!(end.is_ok());
    drop(stalled);
    let _ = ws.close(None).await;
}

/// A small rigid disk in a wind tunnel: the cheapest scene with a fluid.
fn tiny_fluid(name: &str) -> Value {
    json!({
        "name": name,
        "mesh": {"kind": "disk", "radius": 0.25, "rings": 4},
        "material": {"model": "fabric", "k": 5000, "m": 0.1, "kappa": 0.0},
        "pin": {"all": true},
        "integrator": {"scheme": "rk4", "dt": 0.001},
        "fluid": {
            "cells": [10, 8, 12], "cell_size": 0.1, "origin": [-0.5, -0.4, -0.6],
            "inflow_speed": 5.0, "pressure_tol": 1e-5, "substeps": "auto"
        },
        "output": {"fps": 50}
    })
}

/// The next text message of `kind`, skipping frames and other texts.
async fn next_text_of(ws: &mut Ws, kind: &str, within: Duration) -> Option<Value> {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        let msg = match tokio::time::timeout_at(deadline, ws.next()).await {
            Err(_) => return None,
            Ok(m) => m.expect("stream open").expect("valid message"),
        };
        if let Message::Text(t) = msg {
            let v: Value = serde_json::from_str(&t).expect("text messages are JSON");
            if v["type"] == kind {
                return Some(v);
            }
        }
    }
}

/// Checks one flow_slice message against the README's description; returns
/// the speeds in m/s.
fn check_flow_slice(v: &Value, fluid: &Value) -> Vec<f64> {
    assert_eq!(v["plane"], "y", "{v}");
    let nx = v["nx"].as_u64().unwrap() as usize;
    let nz = v["nz"].as_u64().unwrap() as usize;
    let cells = fluid["cells"].as_array().unwrap();
    assert_eq!(nx as u64, cells[0].as_u64().unwrap(), "one sample per cell in x");
    assert_eq!(nz as u64, cells[2].as_u64().unwrap(), "one sample per cell in z");
    let h = v["cell_size"].as_f64().unwrap();
    assert_eq!(h, fluid["cell_size"].as_f64().unwrap());
    let o: Vec<f64> = v["origin"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    let fo: Vec<f64> = fluid["origin"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    let ny = cells[1].as_u64().unwrap() as f64;
    assert!(
        (o[0] - (fo[0] + 0.5 * h)).abs() < 1e-12,
        "first cell centre in x: {o:?}"
    );
    assert!(
        (o[1] - (fo[1] + 0.5 * ny * h)).abs() < 1e-12,
        "mid-y plane: {o:?}"
    );
    assert!(
        (o[2] - (fo[2] + 0.5 * h)).abs() < 1e-12,
        "first cell centre in z: {o:?}"
    );
    let top = v["speed_max"].as_f64().unwrap();
    assert!(top.is_finite() && top > 0.0, "speed_max {top}");
    let q = v["speed"].as_array().unwrap();
    assert_eq!(q.len(), nx * nz, "nx·nz speeds");
    q.iter()
        .map(|s| {
            let s = s.as_u64().expect("speeds are integers");
            assert!(s <= 255, "quantised to 0..=255: {s}");
            let sp = s as f64 / 255.0 * top;
            assert!(sp.is_finite() && (0.0..=top).contains(&sp));
            sp
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fluid_scene_streams_a_flow_slice() {
    let _g = MACHINE.read().await;
    let h = TestServer::paused("drum").await;
    let mut ws = h.ws("/ws").await;
    next_frame(&mut ws).await;
    let (s, scene) = h
        .post("/api/scene", json!({"scene": tiny_fluid("tiny_fluid")}))
        .await;
    assert_eq!(s, StatusCode::OK, "{scene}");
    let fluid = &scene["fluid"];
    assert_eq!(
        fluid["cells"],
        json!([10, 8, 12]),
        "GET /api/scene describes the fluid box"
    );
    // The slice of the state just loaded (uniform inflow) comes at once.
    let first = next_text_of(&mut ws, "flow_slice", Duration::from_secs(30))
        .await
        .expect("a flow slice after loading a fluid scene");
    assert_eq!(first["scene_gen"], 1);
    assert_eq!(first["step"], 0);
    let sp0 = check_flow_slice(&first, fluid);
    assert!(
        sp0.iter().all(|&s| (s - 5.0).abs() < 0.05),
        "uniform 5 m/s at t = 0"
    );
    // After a few fluid steps the disk has disturbed the stream.
    h.step(60).await;
    let v = loop {
        let v = next_text_of(&mut ws, "flow_slice", Duration::from_secs(60))
            .await
            .expect("a flow slice after manual steps");
        if v["step"] == 60 {
            break v;
        }
    };
    assert_eq!(v["scene_gen"], 1);
    assert!(v["sim_time"].as_f64().unwrap() > 0.05);
    let sp = check_flow_slice(&v, fluid);
    let (lo, hi) = sp
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, u), &s| (l.min(s), u.max(s)));
    assert!(hi - lo > 0.5, "the flow around the disk varies: {lo} … {hi} m/s");
    let (_, st) = h.get("/api/stats").await;
    let cost = st["flow_slice_cost_s"].as_f64().unwrap();
    println!(
        "flow slice {}×{}: {} samples so far, last one took {:.1} µs on the sim thread; {} bytes of JSON",
        v["nx"],
        v["nz"],
        st["flow_slices"],
        cost * 1e6,
        v.to_string().len()
    );
    assert!(cost > 0.0 && cost < 0.05, "{cost}");

    // Playing: slices keep coming, at most ~10 a second.
    h.control(json!({"action": "play", "pacing": "fast"})).await;
    let t0 = tokio::time::Instant::now();
    let mut n = 0;
    let mut last_step = 60;
    while t0.elapsed() < Duration::from_secs(2) {
        let left = Duration::from_secs(2).saturating_sub(t0.elapsed());
        let Some(v) = next_text_of(&mut ws, "flow_slice", left).await else {
            break;
        };
        let step = v["step"].as_u64().unwrap();
        assert!(step > last_step, "each slice shows a newer state");
        last_step = step;
        check_flow_slice(&v, fluid);
        n += 1;
    }
    let rate = n as f64 / t0.elapsed().as_secs_f64();
    assert!(n >= 2, "slices while playing: {n}");
    assert!(rate <= 11.0, "at most ~10 Hz: {rate:.1}/s");

    // A new client gets the current slice at once.
    let mut ws2 = h.ws("/ws").await;
    assert!(
        next_text_of(&mut ws2, "flow_slice", Duration::from_secs(10))
            .await
            .is_some()
    );
    drop(ws2);

    // Back to a scene without a fluid: no more slices of any scene after it.
    let (s, drum) = h.post("/api/scene", json!({"name": "drum"})).await;
    assert_eq!(s, StatusCode::OK);
    assert!(drum["fluid"].is_null());
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Some(v) = next_text_of(&mut ws, "flow_slice", deadline - tokio::time::Instant::now()).await {
        assert_eq!(
            v["scene_gen"], 1,
            "only a slice of the fluid scene still in flight"
        );
    }
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scene_without_fluid_sends_no_flow_slice() {
    let _g = MACHINE.read().await;
    let h = TestServer::start("drum", true, Pacing::RealTime).await;
    let (_, scene) = h.get("/api/scene").await;
    assert!(scene["fluid"].is_null());
    let mut ws = h.ws("/ws").await;
    let mut texts = Vec::new();
    let t0 = tokio::time::Instant::now();
    let mut frames = 0;
    while t0.elapsed() < Duration::from_secs(3) {
        next_frame_with(&mut ws, &mut texts).await;
        frames += 1;
    }
    assert!(frames > 10, "the drum plays: {frames} frames");
    assert!(texts.iter().any(|t| t["type"] == "stats"));
    assert!(
        texts.iter().all(|t| t["type"] != "flow_slice"),
        "no flow slice for the drum"
    );
    let (_, st) = h.get("/api/stats").await;
    assert_eq!(st["flow_slices"], 0, "the drum never samples a flow");
    h.stop().await;
}

/// What sampling costs the sim thread: one sample of canopy_fixed's
/// x–z slice (one value per cell) against the solver's own work, measured on the sim thread.
/// While playing a sample is taken at most once per `FLOW_SLICE_PERIOD`;
/// asserted as a ratio to the fluid step measured alongside it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn flow_slice_sampling_costs_little_against_the_solver() {
    use drape::run::flow_slice::FlowSlice;
    use drape::serve::sim_thread::FLOW_SLICE_PERIOD;
    let _g = MACHINE.write().await;
    let h = TestServer::start("canopy_fixed", false, Pacing::RealTime).await;
    let (_, scene) = h.get("/api/scene").await;
    let cells = &scene["fluid"]["cells"];
    let want = (cells[0].as_u64().unwrap() * cells[2].as_u64().unwrap()) as usize;
    // The same scene, stepped and sampled here: the ratio of the two costs
    // is what matters, not which thread pays them.
    let mut session = drape::run::session::Session::new(
        drape::scene::load(&repo().join("scenes/canopy_fixed.json")).expect("canopy_fixed loads"),
    );
    session.step_n(50); // warm-up: one fluid step
    let (sample_s, step_s, steps, fluid, len) = {
        let sim = &mut session;
        let reps = 50;
        let t = std::time::Instant::now();
        let mut len = 0;
        for _ in 0..reps {
            len += std::hint::black_box(FlowSlice::sample(sim))
                .map(|s| s.speed.len())
                .unwrap_or(0);
        }
        let sample_s = t.elapsed().as_secs_f64() / reps as f64;
        let fluid_steps =
            |s: &drape::run::session::Session| s.coupling.as_ref().map_or(0, |c| c.totals.fluid_steps);
        let f0 = fluid_steps(sim);
        let t = std::time::Instant::now();
        let rep = sim.step_n(100);
        let step_s = t.elapsed().as_secs_f64();
        (sample_s, step_s, rep.steps, fluid_steps(sim) - f0, len / reps)
    };
    assert_eq!(len, want, "one sample per cell of the x–z plane");
    assert_eq!(steps, 100);
    let share = sample_s / FLOW_SLICE_PERIOD.as_secs_f64();
    println!(
        "canopy_fixed flow slice ({len} samples): {:.0} µs per sample; 100 steps ({fluid} fluid steps) \
         took {:.1} ms; at most one sample per {} ms is {:.2} % of the sim thread",
        sample_s * 1e6,
        step_s * 1e3,
        FLOW_SLICE_PERIOD.as_millis(),
        100.0 * share
    );
    // A ratio measured in one run (not a wall-clock bound): one sample
    // costs under a tenth of one fluid step of the same scene (measured
    // ≈ 0.15 %), so sampling at most every period cannot slow the solver
    // noticeably.
    assert!(fluid > 0, "100 steps include a fluid step");
    let per_fluid_step = step_s / fluid as f64;
    assert!(
        sample_s < 0.1 * per_fluid_step,
        "one sample ({:.0} µs) vs one fluid step ({:.1} ms)",
        sample_s * 1e6,
        per_fluid_step * 1e3
    );
    h.stop().await;
}
