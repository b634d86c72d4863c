//! Helpers shared by the integration-test modules.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use drape::serve::sim_thread::{Pacing, RunnerOptions};
use drape::serve::{self, Config, Server};

/// The source tree (scenes, web client, scripts).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `drape` binary under test.
pub fn drape() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drape"))
}

/// Runs `drape ARGS` (which must succeed) and parses its stdout as JSON.
pub fn drape_json(args: &[&str]) -> serde_json::Value {
    stdout_json(drape().args(args))
}

/// Runs `cmd` (which must succeed) and parses its stdout as JSON.
pub fn stdout_json(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

/// xorshift64*: a small seeded generator for the property tests.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform in [−1, 1).
    pub fn signed(&mut self) -> f64 {
        self.range(-1.0, 1.0)
    }
}

/// The fields of `drape run --json`'s `collision` block; `GET /api/stats` →
/// `collision` has the same ones (the same struct, `run::collision_report`)
/// and [`LIVE_COLLISION_EXTRAS`]. Pinned: clients read them by name.
pub const COLLISION_FIELDS: &[&str] = &[
    "candidates_kept_last",
    "candidates_last",
    "ccd_hits",
    "edge_contacts",
    "face_contacts",
    "obstacle_contacts",
    "obstacle_rechecks",
    "obstacle_repasses",
    "obstacle_sweeps",
    "obstacle_wall_s",
    "recheck_hits",
    "requery_hits",
    "requery_passes",
    "self_collision",
    "self_contacts",
    "self_rebuilds",
    "self_wall_s",
    "steps",
    "unresolved",
    "zone_rounds",
    "zone_vertices",
    "zones",
    "zones_reverted",
];

/// What only the live server's `collision` has beside [`COLLISION_FIELDS`].
pub const LIVE_COLLISION_EXTRAS: &[&str] = &["contacts", "edge_contact", "obstacles", "recent"];

/// The keys of a JSON object, sorted (empty for anything else).
pub fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default();
    k.sort();
    k
}

/// Sends a request and reads its JSON answer with the status.
pub async fn json_of(req: reqwest::RequestBuilder) -> (reqwest::StatusCode, serde_json::Value) {
    let r = req.send().await.expect("the request is answered");
    let status = r.status();
    (status, r.json().await.expect("a JSON answer"))
}

/// `GET url` → (status, JSON).
pub async fn get_json(http: &reqwest::Client, url: &str) -> (reqwest::StatusCode, serde_json::Value) {
    json_of(http.get(url)).await
}

/// `POST url` with a JSON body → (status, JSON).
pub async fn post_json(
    http: &reqwest::Client,
    url: &str,
    body: &serde_json::Value,
) -> (reqwest::StatusCode, serde_json::Value) {
    json_of(http.post(url).json(body)).await
}

/// A fresh, empty, not yet created scratch folder under the system's temp
/// folder, unique to this process and call.
pub fn scratch_dir(tag: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "drape-it-{}-{tag}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A WebSocket client of a test server.
pub type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A server under test with an HTTP client: in-process (`serve::spawn`,
/// port 0) or a `drape serve` child process. Dropping it stops it (a child
/// is killed, an in-process server is told to shut down) and removes its
/// recordings folder, so a failing test leaves no server behind; `stop`
/// shuts an in-process server down cleanly and checks that it did.
pub struct TestServer {
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    pub http: reqwest::Client,
    /// Where `POST /api/record` writes (in-process servers).
    pub recordings: Option<PathBuf>,
    running: Running,
}

enum Running {
    InProcess(Option<Server>),
    Child(Child),
}

impl TestServer {
    /// An in-process server from `cfg`, its recordings in a fresh scratch
    /// folder.
    pub async fn spawn(mut cfg: Config) -> Self {
        cfg.recordings_dir = scratch_dir("rec");
        let recordings = Some(cfg.recordings_dir.clone());
        let server = serve::spawn(cfg).await.expect("server starts");
        // A server bound to every address is reached on loopback.
        let base = format!("http://127.0.0.1:{}", server.addr.port());
        Self {
            base,
            http: reqwest::Client::new(),
            recordings,
            running: Running::InProcess(Some(server)),
        }
    }

    /// The loopback configuration starting with `scenes/SCENE.json`,
    /// playing or paused, with that pacing.
    pub fn config(scene: &str, running: bool, pacing: Pacing) -> Config {
        let mut cfg = Config::new(
            repo().join("scenes"),
            repo().join("scenes").join(format!("{scene}.json")),
        );
        cfg.runner = RunnerOptions { running, pacing };
        cfg
    }

    /// An in-process server of `scenes/SCENE.json` on loopback.
    pub async fn start(scene: &str, running: bool, pacing: Pacing) -> Self {
        Self::spawn(Self::config(scene, running, pacing)).await
    }

    /// A paused server of `scenes/SCENE.json`: manual stepping only.
    pub async fn paused(scene: &str) -> Self {
        Self::start(scene, false, Pacing::RealTime).await
    }

    /// `drape serve ARGS --addr 127.0.0.1:0` run in `dir`; ready once it
    /// printed its "listening on" line.
    pub fn child(dir: &Path, args: &[&str]) -> Self {
        let mut child = drape()
            .current_dir(dir)
            .arg("serve")
            .args(args)
            .args(["--addr", "127.0.0.1:0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("drape serve starts");
        let stdout = child.stdout.take().expect("piped stdout");
        let running = Running::Child(child);
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if let Some(url) = line.strip_prefix("listening on ") {
                    let _ = tx.send(url.to_string());
                }
            }
        });
        let mut me = Self {
            base: String::new(),
            http: reqwest::Client::new(),
            recordings: None,
            running,
        };
        me.base = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("a 'listening on' line within 120 s");
        me
    }

    /// The in-process server (its runner, address, token).
    pub fn server(&self) -> &Server {
        match &self.running {
            Running::InProcess(Some(s)) => s,
            _ => panic!("not an in-process server"),
        }
    }

    pub fn addr(&self) -> SocketAddr {
        self.server().addr
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// The `ws://` URL of `path` (e.g. `/ws?frame=compact`).
    pub fn ws_url(&self, path: &str) -> String {
        self.url(path).replacen("http://", "ws://", 1)
    }

    /// A WebSocket client of `path` (`/ws`, `/ws?frame=compact`).
    pub async fn ws(&self, path: &str) -> Ws {
        let (ws, _) = tokio_tungstenite::connect_async(self.ws_url(path))
            .await
            .expect("WebSocket connects");
        ws
    }

    pub async fn get(&self, path: &str) -> (reqwest::StatusCode, serde_json::Value) {
        get_json(&self.http, &self.url(path)).await
    }

    pub async fn post(
        &self,
        path: &str,
        body: serde_json::Value,
    ) -> (reqwest::StatusCode, serde_json::Value) {
        post_json(&self.http, &self.url(path), &body).await
    }

    pub async fn patch(&self, body: serde_json::Value) -> (reqwest::StatusCode, serde_json::Value) {
        json_of(self.http.patch(self.url("/api/params")).json(&body)).await
    }

    /// `GET /api/stats`, which must answer 200.
    pub async fn stats(&self) -> serde_json::Value {
        let (s, v) = self.get("/api/stats").await;
        assert_eq!(s, reqwest::StatusCode::OK, "{v}");
        v
    }

    /// `POST /api/control` with `body`, which must succeed; the answer is
    /// the stats after it.
    pub async fn control(&self, body: serde_json::Value) -> serde_json::Value {
        let (s, v) = self.post("/api/control", body).await;
        assert_eq!(s, reqwest::StatusCode::OK, "{v}");
        v
    }

    /// `n` manual steps; the answer is the stats after them.
    pub async fn step(&self, n: u64) -> serde_json::Value {
        self.control(serde_json::json!({"action": "step", "steps": n}))
            .await
    }

    /// Shuts an in-process server down cleanly (a child is killed).
    pub async fn stop(mut self) {
        if let Running::InProcess(s) = &mut self.running
            && let Some(s) = s.take()
        {
            s.shutdown().await.expect("clean shutdown");
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        match &mut self.running {
            Running::Child(c) => {
                let _ = c.kill();
                let _ = c.wait();
            }
            Running::InProcess(s) => {
                if let (Some(s), Ok(rt)) = (s.take(), tokio::runtime::Handle::try_current()) {
                    rt.spawn(async move {
                        let _ = s.shutdown().await;
                    });
                }
            }
        }
        if let Some(d) = &self.recordings {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}
