//! The HTTP face of a [`Runner`]: the REST API of DESIGN.md, the `/ws`
//! stream of binary position frames, and the static web client.
//!
//! JSON shapes live here and nowhere else. Every error is one [`ApiError`]:
//! `{"error": "...", "field": "..."}` with a 4xx status (413 over the body
//! limit, 400 for a malformed or traversing name, 404 unknown, 409 conflict,
//! 422 invalid value with the field path). Bad input never gets a 500 and
//! never touches the running state: a refused change leaves the simulation as
//! it was.
//!
//! Scenes are built off the sim thread (`spawn_blocking`), then handed over
//! whole, so loading a big scene does not stall the running one.

pub mod assets;
pub mod auth;
pub mod command;
mod errors;
mod handlers;
mod names;
mod recorder;
mod recordings;
pub mod sim_thread;
pub mod stage_meter;
pub mod stats;
mod ws;

pub use errors::ApiError;
pub use names::utc_stamp;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use axum::Router;
use axum::extract::ws::Utf8Bytes;
use axum::http::{HeaderValue, StatusCode};
use axum::routing::{any, get, post};
use tokio::sync::watch;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::services::ServeDir;
use tower_http::trace::TraceLayer;

use crate::run::session::Session;
use crate::scene::SceneError;
use crate::scene::builtin::{Catalog, LookupError, SceneRef};
use crate::serve::auth::{Access, Guard};
#[cfg(feature = "rerun")]
use crate::serve::command::{Command, RecordTo};
use crate::serve::errors::json_errors;
use crate::serve::handlers::{
    control, get_params, get_scene, health, list_scenes, patch_params, post_scene, session, stats,
};
#[cfg(not(feature = "rerun"))]
use crate::serve::recorder::NO_RERUN;
use crate::serve::recordings::{download_recording, list_recordings, record};
use crate::serve::sim_thread::{Published, Runner, RunnerOptions};
use crate::serve::ws::{broadcast_flow, broadcast_stats, relay_frames, ws_upgrade};

/// Largest request body accepted, bytes (scenes are small; meshes load from files).
pub const BODY_LIMIT: usize = 1 << 20;
/// Most steps one `step` command may ask for (the sim thread is busy meanwhile).
pub const MAX_MANUAL_STEPS: u64 = 100_000;
/// How often each WebSocket client gets a `{"type":"stats"}` text message.
pub(crate) const STATS_PERIOD: Duration = Duration::from_millis(66);

/// How to start a server.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to bind; port 0 picks a free one (see [`Server::addr`]).
    pub addr: SocketAddr,
    /// The scenes that load by name: the built-in ones and, when it has a
    /// folder, that folder's files (no path ever comes from a client).
    pub scenes: Catalog,
    /// The scene to start with.
    pub initial_scene: SceneRef,
    /// The web client's folder (`index.html`, `app.js`, `node_modules/three`),
    /// read from disk on every request; `None`: the client built into the binary.
    pub web_dir: Option<PathBuf>,
    /// Where `POST /api/record` writes `.rrd` files.
    pub recordings_dir: PathBuf,
    /// Record from the start into this file (`drape serve --rrd`).
    pub rrd: Option<PathBuf>,
    /// Stream to a running Rerun viewer from the start (`drape serve
    /// --rerun-connect ADDR`: `HOST:PORT` or `rerun+http://HOST:PORT/proxy`),
    /// a new recording per scene; see `io::rerun::LiveStream`.
    pub rerun_connect: Option<String>,
    pub runner: RunnerOptions,
    /// Allow this origin cross-origin requests (CORS is off when `None`).
    pub cors_origin: Option<String>,
    /// Who may do what: token, viewers, allowed hosts, proxy, rate limit.
    pub access: Access,
    /// Caps on what clients may make the server spend.
    pub limits: Limits,
}

/// Caps on the resources clients can make the server spend. The defaults
/// fit one workstation; `drape serve` flags change them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest `.rrd` file a recording may grow to, bytes; the recorder
    /// stops cleanly there and says so (`record_stopped` in the stats). The
    /// writer's queue may carry it a few frames past.
    pub record_file_bytes: u64,
    /// Largest total of the `.rrd` files in the recordings folder, bytes: a
    /// recording may not start when the folder holds this much, and stops
    /// when it would pass it.
    pub record_total_bytes: u64,
    /// Most vertices of a scene loaded over the network (`POST /api/scene`,
    /// by name or inline); the CLI allows 4 million.
    pub scene_max_verts: usize,
    /// Longest a network scene load may take to build, s; beyond it the
    /// load is refused with 422 (the build finishes in the background and
    /// is dropped; one build runs at a time).
    pub scene_build_s: f64,
    /// Most WebSocket clients at once; one more gets 503.
    pub max_ws_clients: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            record_file_bytes: 1 << 30,
            record_total_bytes: 10 << 30,
            scene_max_verts: 250_000,
            scene_build_s: 10.0,
            max_ws_clients: 64,
        }
    }
}

impl Config {
    /// Loopback on a free port, the built-in scenes and those of `scene_dir`,
    /// starting with the file `initial_scene`, recordings next to the scenes
    /// folder, the built-in web client.
    pub fn new(scene_dir: impl Into<PathBuf>, initial_scene: impl Into<PathBuf>) -> Self {
        let scene_dir = scene_dir.into();
        let recordings_dir = scene_dir
            .parent()
            .map(|p| p.join("recordings"))
            .unwrap_or_else(|| PathBuf::from("recordings"));
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            scenes: Catalog::new(Some(scene_dir)),
            initial_scene: SceneRef::File(initial_scene.into()),
            web_dir: None,
            recordings_dir,
            rrd: None,
            rerun_connect: None,
            runner: RunnerOptions::default(),
            cors_origin: None,
            access: Access::default(),
            limits: Limits::default(),
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("{0}")]
    Scene(#[from] SceneError),
    #[error("cannot listen on {addr}: {reason}")]
    Bind { addr: SocketAddr, reason: String },
    #[error("--rrd: {0}")]
    Record(String),
    #[error("--cors-origin: {0}")]
    Cors(String),
    #[error("--token: {0}")]
    Token(String),
    #[error("--rerun-connect: {0}")]
    RerunConnect(String),
}

/// A running server. Dropping it does not stop it; call [`Server::shutdown`].
#[derive(Debug)]
pub struct Server {
    pub addr: SocketAddr,
    pub runner: Runner,
    /// The control token (given or generated); `None`: everyone controls.
    pub token: Option<String>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Server {
    /// Graceful shutdown: stop accepting, close WebSocket streams, finish
    /// in-flight requests, then stop the sim thread (finishing a recording).
    pub async fn shutdown(self) -> std::io::Result<()> {
        let _ = self.stop.send(true);
        let served = self.task.await.unwrap_or(Ok(()));
        let runner = self.runner.clone();
        let _ = tokio::task::spawn_blocking(move || runner.shutdown()).await;
        served
    }

    /// The URL that carries the control token, to print after
    /// `listening on` (`None` when there is no token).
    pub fn control_url(&self) -> Option<String> {
        self.token
            .as_ref()
            .map(|t| format!("http://{}/?token={t}", self.addr))
    }

    /// Waits until the server stops by itself (it does not, barring errors).
    pub async fn wait(&mut self) -> std::io::Result<()> {
        (&mut self.task).await.unwrap_or(Ok(()))
    }
}

/// Loads the initial scene, starts the sim thread, binds and serves.
pub async fn spawn(config: Config) -> Result<Server, ServerError> {
    if let Some(t) = &config.access.token {
        auth::check_token(t).map_err(ServerError::Token)?;
    }
    let live = match &config.rerun_connect {
        Some(addr) => Some(recordings::live_target(addr).map_err(ServerError::RerunConnect)?),
        None => None,
    };
    let (scenes, initial) = (config.scenes.clone(), config.initial_scene.clone());
    let session = tokio::task::spawn_blocking(move || scenes.load_ref(&initial).map(Session::new))
        .await
        .expect("building the initial scene panicked")
        .map_err(|e| match e {
            LookupError::Invalid(e) => ServerError::Scene(e),
            other => ServerError::Scene(SceneError {
                file: "(scene)".into(),
                field: "(name)".into(),
                reason: other.to_string(),
            }),
        })?;
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .map_err(|e| ServerError::Bind {
            addr: config.addr,
            reason: e.to_string(),
        })?;
    let addr = listener.local_addr().map_err(|e| ServerError::Bind {
        addr: config.addr,
        reason: e.to_string(),
    })?;
    let guard = Arc::new(Guard::new(&config.access, addr, config.cors_origin.clone()));
    let runner = Runner::spawn(session, config.runner);
    if let Some(rrd) = &config.rrd {
        start_cli_recording(&runner, rrd.clone(), config.limits.record_file_bytes).await?;
    }
    let rerun_live = match live {
        Some(target) => Some(recordings::start_live(&runner, target).await?),
        None => None,
    };
    let (stop, stop_rx) = watch::channel(false);
    let frames = relay_frames(&runner, stop_rx.clone());
    let (stats_text_tx, stats_text) = watch::channel(Utf8Bytes::from_static(""));
    let (flow_text_tx, flow_text) = watch::channel(Utf8Bytes::from_static(""));
    let state = AppState(Arc::new(Inner {
        runner: runner.clone(),
        frames,
        stats_text,
        flow_text,
        scenes: config.scenes.clone(),
        recordings_dir: config.recordings_dir.clone(),
        stop: stop_rx.clone(),
        clients: AtomicUsize::new(0),
        frames_sent: AtomicU64::new(0),
        frames_skipped: AtomicU64::new(0),
        last_sent: std::sync::Mutex::new(Vec::new()),
        next_client_id: AtomicU64::new(0),
        guard: guard.clone(),
        limits: config.limits,
        building: Arc::new(tokio::sync::Semaphore::new(1)),
        rerun_live,
    }));
    tokio::spawn(broadcast_stats(state.clone(), stats_text_tx, stop_rx.clone()));
    tokio::spawn(broadcast_flow(
        runner.flow_slices(),
        flow_text_tx,
        stop_rx.clone(),
    ));
    let app = router(state, &config, guard.clone())?;
    let mut stop_signal = stop_rx;
    let task = tokio::spawn(async move {
        axum::serve(listener, app.into_make_service_with_connect_info::<SocketAddr>())
            .with_graceful_shutdown(async move {
                let _ = stop_signal.wait_for(|s| *s).await;
            })
            .await
    });
    tracing::info!(%addr, "serving");
    Ok(Server {
        addr,
        runner,
        token: guard.token.clone(),
        stop,
        task,
    })
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM, whichever comes first: what
/// `drape serve` waits for before [`Server::shutdown`].
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(feature = "rerun")]
async fn start_cli_recording(runner: &Runner, path: PathBuf, max_bytes: u64) -> Result<(), ServerError> {
    runner
        .request(|r| Command::StartRecording(RecordTo::File(path), Some(max_bytes), r))
        .await
        .map_err(|e| ServerError::Record(e.to_string()))?
        .map(|_| ())
        .map_err(|e| ServerError::Record(e.to_string()))
}

#[cfg(not(feature = "rerun"))]
async fn start_cli_recording(_runner: &Runner, _path: PathBuf, _max_bytes: u64) -> Result<(), ServerError> {
    Err(ServerError::Record(NO_RERUN.into()))
}

#[derive(Debug, Clone)]
pub(crate) struct AppState(pub(crate) Arc<Inner>);

#[derive(Debug)]
pub(crate) struct Inner {
    pub(crate) runner: Runner,
    /// The runner's frames, relayed by one task (see [`relay_frames`]).
    pub(crate) frames: watch::Receiver<Arc<Published>>,
    /// The `{"type":"stats"}` message, encoded once per `STATS_PERIOD` for
    /// every client (empty until the first one).
    pub(crate) stats_text: watch::Receiver<Utf8Bytes>,
    /// The `{"type":"flow_slice"}` message of the latest flow slice, encoded
    /// once for every client (empty when the scene has no fluid).
    pub(crate) flow_text: watch::Receiver<Utf8Bytes>,
    pub(crate) scenes: Catalog,
    pub(crate) recordings_dir: PathBuf,
    /// Flips to true on shutdown; WebSocket tasks watch it.
    pub(crate) stop: watch::Receiver<bool>,
    pub(crate) clients: AtomicUsize,
    pub(crate) frames_sent: AtomicU64,
    pub(crate) frames_skipped: AtomicU64,
    /// Per connected client: the publication number of the last frame it was
    /// sent. Stats compare these with the latest to tell who lags.
    pub(crate) last_sent: std::sync::Mutex<Vec<(u64, Arc<AtomicU64>)>>,
    pub(crate) next_client_id: AtomicU64,
    pub(crate) guard: Arc<Guard>,
    pub(crate) limits: Limits,
    /// One network scene build at a time (its permit lives as long as the
    /// build, even one that timed out).
    pub(crate) building: Arc<tokio::sync::Semaphore>,
    /// The live Rerun stream's status (`--rerun-connect`), for the stats.
    pub(crate) rerun_live: Option<recordings::LiveHandle>,
}

/// A client this many frames behind the latest counts as lagging.
const LAG_FRAMES: u64 = 3;

impl Inner {
    /// (clients lagging by `LAG_FRAMES` or more, the largest lag in frames).
    pub(crate) fn lagging(&self, latest_seq: u64) -> (usize, u64) {
        let list = self.last_sent.lock().unwrap_or_else(|e| e.into_inner());
        let lags = list
            .iter()
            .map(|(_, s)| latest_seq.saturating_sub(s.load(Ordering::Relaxed)));
        lags.fold((0, 0), |(n, max), lag| {
            (n + usize::from(lag >= LAG_FRAMES), max.max(lag))
        })
    }
}

fn router(state: AppState, config: &Config, guard: Arc<Guard>) -> Result<Router, ServerError> {
    let api = Router::new()
        .route("/health", get(health))
        .route("/session", get(session))
        .route("/scenes", get(list_scenes))
        .route("/scene", get(get_scene).post(post_scene))
        .route("/params", get(get_params).patch(patch_params))
        .route("/control", post(control))
        .route("/stats", get(stats))
        .route("/record", post(record))
        .route("/recordings", get(list_recordings))
        .route("/recordings/{name}", get(download_recording))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such API endpoint") })
        // Inner to outer: the body limit answers 413 in plain text, which
        // `json_errors` then turns into the `{"error"}` shape like every
        // other error of the API.
        .layer(RequestBodyLimitLayer::new(BODY_LIMIT))
        .layer(axum::middleware::map_response(json_errors))
        .with_state(state.clone());

    let mut app = Router::new().nest("/api", api);
    app = match &config.web_dir {
        // Development: from disk on every request, so a reload shows an edit.
        Some(web) => {
            if !web.join("index.html").is_file() {
                tracing::warn!(dir = %web.display(), "no web client there (index.html missing)");
            }
            app
                // Only three.js of the npm packages is served.
                .nest_service(
                    "/node_modules/three",
                    ServeDir::new(web.join("node_modules/three")),
                )
                .route("/node_modules/{*rest}", any(|| async { StatusCode::NOT_FOUND }))
                .fallback_service(ServeDir::new(web))
        }
        None => {
            if !assets::THREE_EMBEDDED {
                tracing::warn!(
                    "this drape was built without three.js (no `npm ci` in web/): the client page says so"
                );
            }
            app.fallback(assets::serve)
        }
    };
    let mut app = app
        .layer(CompressionLayer::new())
        // Outside the compression layer: an upgraded connection has no body to compress.
        .route("/ws", get(ws_upgrade).with_state(state));
    if let Some(origin) = &config.cors_origin {
        let origin = HeaderValue::from_str(origin).map_err(|e| ServerError::Cors(e.to_string()))?;
        app = app.layer(
            tower_http::cors::CorsLayer::new()
                .allow_origin(origin)
                .allow_methods(tower_http::cors::Any)
                .allow_headers(tower_http::cors::Any),
        );
    }
    // Outermost but for tracing: no route runs before the access check.
    let app = app.layer(axum::middleware::from_fn_with_state(guard, auth::check));
    Ok(app.layer(TraceLayer::new_for_http()))
}
