//! drape as an installed tool: the built binary run from an empty folder
//! (no `scenes/`, no `web/` next to it) finds its scenes and its web client
//! inside itself.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::Message;

use crate::common::{TestServer, drape, repo, stdout_json};

/// A fresh empty folder under the system's temp dir.
fn empty_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("drape-install-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `drape` started in `dir`.
fn drape_in(dir: &PathBuf) -> Command {
    let mut c = drape();
    c.current_dir(dir);
    c
}

/// The shipped scenes' file stems, sorted.
fn shipped_scenes() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(repo().join("scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .map(|p| p.file_stem().unwrap().to_str().unwrap().to_string())
        .collect();
    names.sort();
    names
}

#[test]
fn run_by_name_and_scenes_work_from_an_empty_folder() {
    let dir = empty_dir("run");
    let v = stdout_json(drape_in(&dir).args(["run", "drum", "--duration", "0.05", "--json"]));
    assert_eq!(v["scene"], "drum");
    assert_eq!(v["stable"], true);
    assert!(v["steps"].as_u64().unwrap() > 10, "{v}");
    assert!((v["sim_time"].as_f64().unwrap() - 0.05).abs() < 1e-3, "{v}");

    let out = drape_in(&dir).arg("scenes").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), shipped_scenes().len(), "{text}");
    for (line, name) in lines.iter().zip(shipped_scenes()) {
        let file: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(repo().join(format!("scenes/{name}.json"))).unwrap(),
        )
        .unwrap();
        let desc = file["description"].as_str().unwrap();
        assert!(line.starts_with(&format!("{name} ")), "{line}");
        assert!(line.trim_end().ends_with(desc.trim()), "{name}: {line}");
    }

    let list = stdout_json(drape_in(&dir).args(["scenes", "--json"]));
    let list = list.as_array().expect("a JSON array");
    let names: Vec<&str> = list.iter().map(|e| e["name"].as_str().unwrap()).collect();
    assert_eq!(names, shipped_scenes());
    assert!(
        list.iter()
            .all(|e| !e["description"].as_str().unwrap().is_empty())
    );
    // Nothing was written next to the user's files.
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_from_an_empty_folder_has_its_client_scenes_and_stream() {
    let dir = empty_dir("serve");
    let server = TestServer::child(&dir, &[]);
    let http = &server.http;

    let page = http.get(&server.base).send().await.unwrap();
    assert_eq!(page.status(), 200);
    assert_eq!(page.headers()["content-type"], "text/html; charset=utf-8");
    let html = page.text().await.unwrap();
    assert!(html.contains("importmap") && html.contains("app.js"), "{html}");
    let app = http.get(server.url("/app.js")).send().await.unwrap();
    assert_eq!(app.status(), 200);
    assert_eq!(app.headers()["content-type"], "text/javascript; charset=utf-8");
    let three_installed = repo()
        .join("web/node_modules/three/build/three.module.js")
        .is_file();
    let three = http
        .get(server.url("/node_modules/three/build/three.module.js"))
        .send()
        .await
        .unwrap();
    if three_installed {
        assert_eq!(three.status(), 200);
    } else {
        assert!(html.contains("three.js was not embedded"));
    }
    let missing = http.get(server.url("/no-such-file.js")).send().await.unwrap();
    assert_eq!(missing.status(), 404);

    let (_, scenes) = server.get("/api/scenes").await;
    assert_eq!(scenes, serde_json::json!(shipped_scenes()));
    let (_, scene) = server.get("/api/scene").await;
    assert_eq!(scene["name"], "drum", "the default scene");
    let n_verts = scene["n_verts"].as_u64().unwrap();

    let mut ws = server.ws("/ws").await;
    let bytes = loop {
        let msg = tokio::time::timeout(Duration::from_secs(60), ws.next())
            .await
            .expect("a message within 60 s")
            .expect("stream open")
            .unwrap();
        if let Message::Binary(b) = msg {
            break b;
        }
    };
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    assert_eq!(u32_at(0), 1, "kind 1: positions");
    assert_eq!(u64::from(u32_at(24)), n_verts);
    assert_eq!(bytes.len(), 28 + 12 * n_verts as usize);

    // A scene loads by name over REST though no scenes/ folder is here.
    let (s, v) = server
        .post("/api/scene", serde_json::json!({"name": "square_drum"}))
        .await;
    assert_eq!(s, 200, "{v}");
    #[cfg(feature = "rerun")]
    {
        // Recordings go to ./recordings, created when first needed.
        assert!(!dir.join("recordings").exists());
        for action in ["start", "stop"] {
            let (s, v) = server
                .post("/api/record", serde_json::json!({"action": action}))
                .await;
            assert_eq!(s, 200, "{action}: {v}");
        }
        let rrd = std::fs::read_dir(dir.join("recordings")).unwrap().count();
        assert_eq!(rrd, 1);
    }
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_web_dir_reads_the_client_from_disk_on_every_request() {
    let dir = empty_dir("web");
    let web = dir.join("client");
    std::fs::create_dir_all(&web).unwrap();
    std::fs::write(web.join("index.html"), "<!doctype html><p>first</p>").unwrap();
    let scenes = dir.join("scenes");
    std::fs::create_dir_all(&scenes).unwrap();
    let mut mine: serde_json::Value =
        serde_json::from_str(drape::scene::builtin::get("square_drum").unwrap().text).unwrap();
    mine["name"] = serde_json::json!("mine");
    std::fs::write(scenes.join("mine.json"), mine.to_string()).unwrap();
    let server = TestServer::child(&dir, &["mine", "--web", "client", "--scenes", "scenes"]);
    let page = || async {
        server
            .http
            .get(&server.base)
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    };
    assert!(page().await.contains("first"));
    std::fs::write(web.join("index.html"), "<!doctype html><p>second</p>").unwrap();
    assert!(page().await.contains("second"), "an edit shows on reload");
    let (_, list) = server.get("/api/scenes").await;
    let list: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|n| n.as_str())
        .collect();
    assert!(list.contains(&"mine") && list.contains(&"drum"), "{list:?}");
    let (_, scene) = server.get("/api/scene").await;
    assert_eq!(scene["name"], "mine");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn unknown_names_and_missing_files_are_bad_input() {
    let dir = empty_dir("bad");
    for (args, wanted) in [
        (vec!["run", "nope"], "no scene named 'nope'"),
        (vec!["run", "scenes/drum.json"], "give `drum`"),
        (
            vec!["serve", "nope", "--addr", "127.0.0.1:0"],
            "nope: no such scene",
        ),
        (
            vec!["serve", "--scenes", "missing", "--addr", "127.0.0.1:0"],
            "--scenes",
        ),
        (vec!["spectrum", "nope", "--probe", "0"], "no scene named 'nope'"),
        (vec!["stress", "../x"], "no such scene file"),
    ] {
        let out = drape_in(&dir).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(wanted), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
