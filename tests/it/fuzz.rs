//! A seeded fuzz of what users send: mutated scene files (the CLI must
//! answer with exit code 0 or 2, never a panic) and mutated REST bodies
//! (the server must answer 2xx or 4xx, never a 5xx, and keep running). The
//! generator is a fixed-seed LCG, so a failure replays exactly; the seed and
//! the offending input are in the message.

use std::process::Command;

use reqwest::StatusCode;
use serde_json::{Value, json};

use drape::serve::sim_thread::{Pacing, RunnerOptions};
use drape::serve::{self, Config};

use crate::common::repo;

/// A small deterministic generator (Knuth's MMIX LCG).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Values that break a field in different ways.
fn odd_value(r: &mut Lcg) -> Value {
    let pool = [
        json!(null),
        json!(-1),
        json!(0),
        json!(0.5),
        json!(3),
        json!(-1e-300),
        json!(1e308),
        json!("x"),
        json!(""),
        json!("auto"),
        json!(true),
        json!([]),
        json!([1, 2]),
        json!([1.0, "a", null]),
        json!({}),
        json!({"kind": "nothing"}),
    ];
    pool[r.below(pool.len())].clone()
}

/// Paths to every value in `v` (object keys and array indices).
fn paths(v: &Value, here: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                here.push(k.clone());
                out.push(here.clone());
                paths(c, here, out);
                here.pop();
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                here.push(i.to_string());
                out.push(here.clone());
                paths(c, here, out);
                here.pop();
            }
        }
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[String]) -> Option<&'a mut Value> {
    path.iter().try_fold(v, |v, k| match v {
        Value::Object(m) => m.get_mut(k),
        Value::Array(a) => a.get_mut(k.parse::<usize>().ok()?),
        _ => None,
    })
}

/// One to three mutations: replace a value, delete a key, add an unknown
/// key.
fn mutate(base: &Value, r: &mut Lcg) -> Value {
    let mut v = base.clone();
    for _ in 0..1 + r.below(3) {
        let mut all = Vec::new();
        paths(&v, &mut Vec::new(), &mut all);
        if all.is_empty() {
            break;
        }
        let path = all[r.below(all.len())].clone();
        match r.below(3) {
            0 => {
                if let Some(slot) = at(&mut v, &path) {
                    *slot = odd_value(r);
                }
            }
            1 => {
                let (last, parent) = path.split_last().expect("non-empty");
                if let Some(Value::Object(m)) = at(&mut v, parent) {
                    m.remove(last);
                }
            }
            _ => {
                let (_, parent) = path.split_last().expect("non-empty");
                if let Some(Value::Object(m)) = at(&mut v, parent) {
                    m.insert("surprise".into(), odd_value(r));
                }
            }
        }
    }
    v
}

fn scene(name: &str) -> Value {
    let text = std::fs::read_to_string(repo().join("scenes").join(format!("{name}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// 40 mutated scene files through `drape run`: exit code 0 or 2, and a
/// one-line error on 2.
#[test]
fn mutated_scene_files_exit_0_or_2() {
    let dir = std::env::temp_dir().join(format!("drape-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bases = [scene("drum"), scene("hanging"), scene("sphere_drape")];
    let mut r = Lcg(0x5EED_0017);
    for i in 0..40 {
        let v = mutate(&bases[i % bases.len()], &mut r);
        let path = dir.join(format!("case{i}.json"));
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_drape"))
            .args(["run"])
            .arg(&path)
            .args(["--steps", "2", "--threads", "1", "--json"])
            .output()
            .expect("drape runs");
        let code = out.status.code();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            matches!(code, Some(0) | Some(2)),
            "case {i} (seed 0x5EED0017): exit {code:?}\n{stderr}\n{v}"
        );
        if code == Some(2) {
            assert!(stderr.contains("error"), "case {i}: {stderr}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// 120 mutated REST bodies (inline scenes, parameter patches, control and
/// record actions) at a live server: never a 5xx, always a JSON answer,
/// and the server keeps stepping afterwards.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutated_rest_bodies_get_4xx_never_5xx() {
    let root = repo();
    let mut cfg = Config::new(root.join("scenes"), root.join("scenes/drum.json"));
    cfg.runner = RunnerOptions {
        running: false,
        pacing: Pacing::RealTime,
    };
    cfg.recordings_dir = std::env::temp_dir().join(format!("drape-fuzz-rec-{}", std::process::id()));
    cfg.access.mutation_burst = 1e6;
    let s = serve::spawn(cfg).await.unwrap();
    let base = format!("http://{}", s.addr);
    let http = reqwest::Client::new();
    let small = json!({
        "name": "tiny",
        "mesh": {"kind": "grid", "size": [1.0, 1.0], "cells": [6, 6]},
        "material": {"model": "fabric", "k": 500, "m": 0.01},
        "pin": {"edge": "top"},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto"},
        "output": {"fps": 60}
    });
    let bodies = [
        ("POST", "/api/scene", json!({"scene": small})),
        ("POST", "/api/scene", json!({"name": "hanging"})),
        (
            "PATCH",
            "/api/params",
            json!({"k": 800.0, "m": 0.7, "kappa": 0.1, "dt": 1e-4, "scheme": "rk4"}),
        ),
        ("POST", "/api/control", json!({"action": "step", "steps": 2})),
        (
            "POST",
            "/api/control",
            json!({"action": "play", "pacing": "fast"}),
        ),
        ("POST", "/api/record", json!({"action": "stop"})),
    ];
    let mut r = Lcg(0x5EED_0117);
    let mut statuses = std::collections::BTreeMap::new();
    for i in 0..120 {
        let (method, path, body) = &bodies[i % bodies.len()];
        let body = mutate(body, &mut r);
        let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let resp = http
            .request(method, format!("{base}{path}"))
            .json(&body)
            .send()
            .await
            .expect("an answer");
        let status = resp.status();
        let v: Value = resp
            .json()
            .await
            .unwrap_or_else(|e| panic!("case {i}: not JSON ({e}): {body}"));
        assert!(
            status.is_success() || status.is_client_error(),
            "case {i} (seed 0x5EED0117) {path} {body}: {status} {v}"
        );
        if status.is_client_error() {
            assert!(v["error"].is_string(), "case {i}: {v}");
        }
        *statuses.entry(status.as_u16()).or_insert(0) += 1;
        // Whatever happened, the server still answers.
        let (st, stats) = {
            let r = http.get(format!("{base}/api/stats")).send().await.unwrap();
            (r.status(), r.json::<Value>().await.unwrap())
        };
        assert_eq!(st, StatusCode::OK, "case {i}: {stats}");
    }
    println!("statuses: {statuses:?}");
    assert!(
        statuses.keys().any(|&c| c >= 400),
        "the fuzz reached the error paths"
    );
    assert!(statuses.contains_key(&200), "and the success paths");
    // Still alive and stepping: pause, load a known scene and step it.
    let pause = http
        .post(format!("{base}/api/control"))
        .json(&json!({"action": "pause"}))
        .send()
        .await
        .unwrap();
    assert_eq!(pause.status(), StatusCode::OK);
    let load = http
        .post(format!("{base}/api/scene"))
        .json(&json!({"name": "drum"}))
        .send()
        .await
        .unwrap();
    assert_eq!(load.status(), StatusCode::OK);
    let step = http
        .post(format!("{base}/api/control"))
        .json(&json!({"action": "step", "steps": 3}))
        .send()
        .await
        .unwrap();
    assert_eq!(step.status(), StatusCode::OK);
    let v: Value = step.json().await.unwrap();
    assert_eq!(v["steps"], 3);
    assert_eq!(v["stable"], true);
    s.shutdown().await.unwrap();
}
