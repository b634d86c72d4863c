//! Remote use (issue 17): roles and the control token, Host and Origin
//! checks, bounded resources (WebSocket count, rate, inline scene size,
//! recording caps), and the compact frame kind. Real servers on free ports,
//! real HTTP and WebSocket clients.

use std::time::Duration;

use futures_util::StreamExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use drape::run::frame;
use drape::serve::auth::Viewers;
use drape::serve::sim_thread::Pacing;
use drape::serve::{self, Config};

use crate::common::{TestServer, get_json, json_of};

/// The paused drum on `addr` (`TestServer::spawn` gives it a fresh
/// recordings folder).
fn config(addr: &str) -> Config {
    let mut cfg = TestServer::config("drum", false, Pacing::RealTime);
    cfg.addr = addr.parse().unwrap();
    cfg
}

async fn call(
    method: reqwest::Method,
    url: &str,
    body: Option<Value>,
    auth: Option<&str>,
) -> (StatusCode, Value) {
    let mut req = reqwest::Client::new().request(method, url);
    if let Some(b) = body {
        req = req.json(&b);
    }
    if let Some(t) = auth {
        req = req.bearer_auth(t);
    }
    json_of(req).await
}

async fn get(url: &str) -> (StatusCode, Value) {
    get_json(&reqwest::Client::new(), url).await
}

/// Reads until the first binary (frame) message; the stats text message
/// may come first.
async fn first_binary<S>(ws: &mut tokio_tungstenite::WebSocketStream<S>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    loop {
        let m = tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")
            .expect("stream open")
            .expect("valid message");
        if let Message::Binary(_) = m {
            return;
        }
    }
}

fn tiny_grid(cells: u32) -> Value {
    json!({
        "name": "tiny",
        "mesh": {"kind": "grid", "size": [1.0, 1.0], "cells": [cells, cells]},
        "material": {"model": "fabric", "k": 500, "m": 0.01},
        "pin": {"edge": "top"},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto"},
        "output": {"fps": 60}
    })
}

/// Every mutating route, with a body that would succeed for a controller.
fn mutating_calls() -> Vec<(reqwest::Method, &'static str, Value)> {
    use reqwest::Method;
    vec![
        (Method::POST, "/api/scene", json!({"name": "hanging"})),
        (Method::POST, "/api/scene", json!({"scene": tiny_grid(4)})),
        (Method::PATCH, "/api/params", json!({"k": 1234.0})),
        (
            Method::POST,
            "/api/control",
            json!({"action": "step", "steps": 3}),
        ),
        (Method::POST, "/api/control", json!({"action": "play"})),
        (Method::POST, "/api/control", json!({"action": "reset"})),
        (Method::POST, "/api/record", json!({"action": "start"})),
    ]
}

/// Off loopback a token is generated; without it every mutating route is
/// 401, with a wrong one 403, JSON errors both, and nothing changed; with it
/// (header or query) the call goes through. Viewing stays open.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn off_loopback_a_token_is_required_for_every_mutating_route() {
    let server = TestServer::spawn(config("0.0.0.0:0")).await;
    let token = server
        .server()
        .token
        .clone()
        .expect("a token is generated off loopback");
    assert_eq!(token.len(), 32);
    let url = server.server().control_url().unwrap();
    assert!(url.ends_with(&format!("/?token={token}")), "{url}");
    let b = &server.base;
    let before = get(&format!("{b}/api/scene")).await.1;
    for (method, path, body) in mutating_calls() {
        let (s, v) = call(method.clone(), &format!("{b}{path}"), Some(body.clone()), None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{method} {path}: {v}");
        assert!(v["error"].as_str().unwrap().contains("token"), "{v}");
        let (s, v) = call(
            method.clone(),
            &format!("{b}{path}"),
            Some(body),
            Some("wrong-token-0123456789"),
        )
        .await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{method} {path}: {v}");
        assert!(v["error"].is_string());
    }
    // Nothing changed: same scene, parameters, step; no recording.
    let after = get(&format!("{b}/api/scene")).await.1;
    assert_eq!(after["scene_gen"], before["scene_gen"]);
    assert_eq!(after["params"], before["params"]);
    let stats = get(&format!("{b}/api/stats")).await.1;
    assert_eq!(stats["steps"], 0);
    assert_eq!(stats["running"], false);
    assert!(stats["recording"].is_null());
    assert_eq!(get(&format!("{b}/api/recordings")).await.1, json!([]));
    // The viewer is told what it is.
    let (s, who) = get(&format!("{b}/api/session")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(who["role"], "viewer");
    assert_eq!(who["token_required"], true);
    // With the token: header or query.
    let step = json!({"action": "step", "steps": 2});
    let (s, v) = call(
        reqwest::Method::POST,
        &format!("{b}/api/control"),
        Some(step.clone()),
        Some(&token),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["steps"], 2);
    let (s, v) = call(
        reqwest::Method::POST,
        &format!("{b}/api/control?token={token}"),
        Some(step),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["steps"], 4);
    let (_, who) = get(&format!("{b}/api/session?token={token}")).await;
    assert_eq!(who["role"], "controller");
    server.stop().await;
}

/// On loopback with no flags everyone controls (as before); a configured
/// token applies there too; `--viewers token` closes viewing as well.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loopback_is_open_and_viewers_token_closes_viewing() {
    let open = TestServer::spawn(config("127.0.0.1:0")).await;
    assert!(open.server().token.is_none() && open.server().control_url().is_none());
    let (_, who) = get(&format!("{}/api/session", open.base)).await;
    assert_eq!(who["role"], "controller");
    assert_eq!(who["token_required"], false);
    open.stop().await;

    let mut cfg = config("127.0.0.1:0");
    cfg.access.token = Some("a-long-enough-token-1".into());
    cfg.access.viewers = Viewers::Token;
    let s = TestServer::spawn(cfg).await;
    let b = &s.base;
    assert_eq!(get(&format!("{b}/api/stats")).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(get(&format!("{b}/api/health")).await.0, StatusCode::OK);
    let (st, _) = call(
        reqwest::Method::GET,
        &format!("{b}/api/stats"),
        None,
        Some("a-long-enough-token-1"),
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    let ws = s.ws_url("/ws");
    let refused = tokio_tungstenite::connect_async(ws.as_str()).await;
    assert!(refused.is_err(), "no token: no stream");
    let (mut ok, _) = tokio_tungstenite::connect_async(format!("{ws}?token=a-long-enough-token-1"))
        .await
        .expect("with the token");
    first_binary(&mut ok).await;
    let _ = ok.close(None).await;
    s.stop().await;

    let mut bad = config("127.0.0.1:0");
    bad.access.token = Some("short".into());
    let err = serve::spawn(bad).await.expect_err("a short token is refused");
    assert!(err.to_string().starts_with("--token:"), "{err}");
}

/// DNS rebinding: a Host that is not this server is 403 (JSON), on every
/// route; a WebSocket upgrade from a foreign Origin is refused, from the
/// page's own origin accepted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_host_and_wrong_origin_are_refused() {
    let mut cfg = config("127.0.0.1:0");
    cfg.access.allow_hosts = vec!["drape.example".into()];
    let s = TestServer::spawn(cfg).await;
    let b = &s.base;
    let client = &s.http;
    for (host, want) in [
        ("evil.example", StatusCode::FORBIDDEN),
        ("evil.example:80", StatusCode::FORBIDDEN),
        ("drape.example", StatusCode::OK),
        ("localhost", StatusCode::OK),
    ] {
        let (st, v) = json_of(client.get(format!("{b}/api/health")).header("host", host)).await;
        assert_eq!(st, want, "Host: {host}");
        if want == StatusCode::FORBIDDEN {
            assert!(v["error"].as_str().unwrap().starts_with("Host:"), "{v}");
        }
    }
    // A rebound page cannot start a recording either.
    let r = client
        .post(format!("{b}/api/record"))
        .header("host", "evil.example")
        .json(&json!({"action": "start"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    assert_eq!(get(&format!("{b}/api/recordings")).await.1, json!([]));
    let ws = s.ws_url("/ws");
    let mut req = ws.as_str().into_client_request().unwrap();
    req.headers_mut()
        .insert("origin", "http://evil.example".parse().unwrap());
    assert!(
        tokio_tungstenite::connect_async(req).await.is_err(),
        "foreign origin"
    );
    let mut req = ws.as_str().into_client_request().unwrap();
    let own = s.base.clone();
    req.headers_mut().insert("origin", own.parse().unwrap());
    let (mut c, _) = tokio_tungstenite::connect_async(req).await.expect("own origin");
    let _ = c.close(None).await;
    s.stop().await;
}

/// Caps: one WebSocket over the limit is 503; a burst of mutating calls
/// over the rate is 429; an inline scene over the vertex cap is 422 naming
/// the mesh, before and after building, and the running scene stays.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_rate_and_scene_size_are_capped() {
    let mut cfg = config("127.0.0.1:0");
    cfg.limits.max_ws_clients = 1;
    cfg.limits.scene_max_verts = 50;
    cfg.access.mutation_burst = 4.0;
    cfg.access.mutations_per_s = 0.01;
    let s = TestServer::spawn(cfg).await;
    let b = &s.base;
    let ws = s.ws_url("/ws");
    let (mut first, _) = tokio_tungstenite::connect_async(ws.as_str()).await.unwrap();
    first_binary(&mut first).await;
    match tokio_tungstenite::connect_async(ws.as_str()).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!("a second client is refused with 503: {other:?}"),
    }
    let _ = first.close(None).await;
    drop(first);

    let scene_url = format!("{b}/api/scene");
    let post = |body: Value| call(reqwest::Method::POST, &scene_url, Some(body), None);
    // Over the cap by its size fields (8×8 cells: 81 vertices).
    let (st, v) = post(json!({"scene": tiny_grid(8)})).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["field"], "mesh");
    assert!(v["error"].as_str().unwrap().contains("81 vertices"), "{v}");
    // Counted once built (a by-name scene of the folder: drum, 1801).
    let (st, v) = post(json!({"name": "drum"})).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["field"], "mesh");
    assert_eq!(get(&format!("{b}/api/scene")).await.1["scene_gen"], 0);
    // Two of the burst of four are spent; two more pass, the next is 429.
    let (st, _) = post(json!({"scene": tiny_grid(4)})).await;
    assert_eq!(st, StatusCode::OK);
    let (st, _) = post(json!({"scene": tiny_grid(4)})).await;
    assert_eq!(st, StatusCode::OK);
    let (st, v) = post(json!({"scene": tiny_grid(4)})).await;
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS, "{v}");
    assert!(v["error"].as_str().unwrap().starts_with("rate:"), "{v}");
    assert_eq!(get(&format!("{b}/api/scene")).await.1["scene_gen"], 2);
    s.stop().await;
}

/// `GET /ws?frame=compact`: kind 2, 52 + 6 n bytes, every vertex within
/// 1e-4 of the box diagonal of the kind-1 frame of the same step; an
/// unknown kind is a 400.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compact_frames_are_kind_2_and_within_the_error_bound() {
    let s = TestServer::spawn(config("127.0.0.1:0")).await;
    let b = &s.base;
    call(
        reqwest::Method::POST,
        &format!("{b}/api/control"),
        Some(json!({"action": "step", "steps": 40})),
        None,
    )
    .await;
    let ws = s.ws_url("/ws");
    let next = |mut c: tokio_tungstenite::WebSocketStream<_>| async move {
        loop {
            let m = tokio::time::timeout(Duration::from_secs(30), c.next())
                .await
                .expect("a frame")
                .expect("open")
                .expect("valid");
            // The frame of the stepped state: a client that connects right
            // after the step's reply may first get the previous frame, which
            // the relay has not replaced yet.
            if let Message::Binary(bytes) = m
                && u64::from_le_bytes(bytes[8..16].try_into().unwrap()) == 40
            {
                let _ = c.close(None).await;
                return bytes.to_vec();
            }
        }
    };
    let (raw, _) = tokio_tungstenite::connect_async(ws.as_str()).await.unwrap();
    let (small, _) = tokio_tungstenite::connect_async(format!("{ws}?frame=compact"))
        .await
        .unwrap();
    let (raw, small) = (next(raw).await, next(small).await);
    let n = u32::from_le_bytes(raw[24..28].try_into().unwrap()) as usize;
    assert_eq!(u32::from_le_bytes(small[0..4].try_into().unwrap()), 2, "kind");
    assert_eq!(small[4..24], raw[4..24], "scene_gen, step, sim_time as in kind 1");
    assert_eq!(small.len(), 52 + 6 * n);
    assert_eq!(raw.len(), 28 + 12 * n, "kind 1 unchanged");
    let (a, c) = (frame::decode(&raw).unwrap(), frame::decode(&small).unwrap());
    assert_eq!(a.step, 40);
    let axis = |k: usize| {
        let v = a.positions.iter().skip(k).step_by(3);
        let (lo, hi) = v.fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        hi - lo
    };
    let diag = (0..3).map(|k| axis(k).powi(2)).sum::<f32>().sqrt();
    let worst = a
        .positions
        .chunks_exact(3)
        .zip(c.positions.chunks_exact(3))
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>().sqrt())
        .fold(0.0, f32::max);
    assert!(worst <= 1e-4 * diag, "worst error {worst} vs diagonal {diag}");
    // Packed (kind 3, opt-in): same header fields, within the bound, and
    // at least 4× smaller than kind 1 on the drum.
    let (packed, _) = tokio_tungstenite::connect_async(format!("{ws}?frame=packed"))
        .await
        .unwrap();
    let packed = next(packed).await;
    assert_eq!(u32::from_le_bytes(packed[0..4].try_into().unwrap()), 3, "kind");
    assert_eq!(packed[4..24], raw[4..24]);
    let p = frame::decode(&packed).unwrap();
    let worst = a
        .positions
        .chunks_exact(3)
        .zip(p.positions.chunks_exact(3))
        .map(|(x, y)| (0..3).map(|k| (x[k] - y[k]).powi(2)).sum::<f32>().sqrt())
        .fold(0.0, f32::max);
    assert!(
        worst <= 1e-4 * diag,
        "packed: worst error {worst} vs diagonal {diag}"
    );
    println!(
        "drum frame bytes: kind 1 {}, kind 2 {}, kind 3 {} ({:.2}x, {:.2}x fewer)",
        raw.len(),
        small.len(),
        packed.len(),
        raw.len() as f64 / small.len() as f64,
        raw.len() as f64 / packed.len() as f64
    );
    assert!(
        raw.len() >= 4 * packed.len(),
        "kind 1 {} vs packed {}",
        raw.len(),
        packed.len()
    );
    match tokio_tungstenite::connect_async(format!("{ws}?frame=png")).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!("unknown frame kind is a 400: {other:?}"),
    }
    s.stop().await;
}
