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

pub mod sim_thread;

use std::net::SocketAddr;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{FromRequest, Path as UrlPath, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{any, get, post};
use axum::{Json, Router};
use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use tokio::sync::watch;
use tower_http::compression::CompressionLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::services::ServeDir;
use tower_http::trace::TraceLayer;

use crate::run::flow_slice::FlowSlice;
use crate::run::session::Session;
use crate::scene::{self, SceneError};
use crate::serve::sim_thread::{Pacing, Published, Runner, RunnerGone, RunnerOptions, SimError, Stats};
use crate::sim::integrate::Scheme;
use crate::sim::{ParamError, ParamsUpdate};

/// Largest request body accepted, bytes (scenes are small; meshes load from files).
pub const BODY_LIMIT: usize = 1 << 20;
/// Most steps one `step` command may ask for (the sim thread is busy meanwhile).
pub const MAX_MANUAL_STEPS: u64 = 100_000;
/// How often each WebSocket client gets a `{"type":"stats"}` text message.
const STATS_PERIOD: Duration = Duration::from_millis(66);

/// How to start a server.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to bind; port 0 picks a free one (see [`Server::addr`]).
    pub addr: SocketAddr,
    /// The only folder scenes load from by name.
    pub scene_dir: PathBuf,
    /// The scene file to start with.
    pub initial_scene: PathBuf,
    /// The web client (`index.html`, `app.js`, `node_modules/three`).
    pub web_dir: PathBuf,
    /// Where `POST /api/record` writes `.rrd` files.
    pub recordings_dir: PathBuf,
    /// Record from the start into this file (`drape serve --rrd`).
    pub rrd: Option<PathBuf>,
    pub runner: RunnerOptions,
    /// Allow this origin cross-origin requests (CORS is off when `None`).
    pub cors_origin: Option<String>,
}

impl Config {
    /// Loopback on a free port, scenes from `scene_dir`, starting with
    /// `initial_scene`, recordings next to the scenes folder.
    pub fn new(scene_dir: impl Into<PathBuf>, initial_scene: impl Into<PathBuf>) -> Self {
        let scene_dir = scene_dir.into();
        let recordings_dir = scene_dir
            .parent()
            .map(|p| p.join("recordings"))
            .unwrap_or_else(|| PathBuf::from("recordings"));
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            scene_dir,
            initial_scene: initial_scene.into(),
            web_dir: default_web_dir(),
            recordings_dir,
            rrd: None,
            runner: RunnerOptions::default(),
            cors_origin: None,
        }
    }
}

/// `web/` under the working directory, else the one of this source tree.
pub fn default_web_dir() -> PathBuf {
    let local = PathBuf::from("web");
    if local.join("index.html").is_file() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("web")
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
}

/// A running server. Dropping it does not stop it; call [`Server::shutdown`].
#[derive(Debug)]
pub struct Server {
    pub addr: SocketAddr,
    pub runner: Runner,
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

    /// Waits until the server stops by itself (it does not, barring errors).
    pub async fn wait(&mut self) -> std::io::Result<()> {
        (&mut self.task).await.unwrap_or(Ok(()))
    }
}

/// Loads the initial scene, starts the sim thread, binds and serves.
pub async fn spawn(config: Config) -> Result<Server, ServerError> {
    let path = config.initial_scene.clone();
    let session = tokio::task::spawn_blocking(move || scene::load(&path).map(Session::new))
        .await
        .expect("building the initial scene panicked")?;
    let runner = Runner::spawn(session, config.runner);
    if let Some(rrd) = &config.rrd {
        start_cli_recording(&runner, rrd.clone()).await?;
    }
    let (stop, stop_rx) = watch::channel(false);
    let frames = relay_frames(&runner, stop_rx.clone());
    let (stats_text_tx, stats_text) = watch::channel(Utf8Bytes::from_static(""));
    let (flow_text_tx, flow_text) = watch::channel(Utf8Bytes::from_static(""));
    let state = AppState(Arc::new(Inner {
        runner: runner.clone(),
        frames,
        stats_text,
        flow_text,
        scene_dir: config.scene_dir.clone(),
        recordings_dir: config.recordings_dir.clone(),
        stop: stop_rx.clone(),
        clients: AtomicUsize::new(0),
        frames_sent: AtomicU64::new(0),
        frames_skipped: AtomicU64::new(0),
        last_sent: std::sync::Mutex::new(Vec::new()),
        next_client_id: AtomicU64::new(0),
    }));
    tokio::spawn(broadcast_stats(state.clone(), stats_text_tx, stop_rx.clone()));
    tokio::spawn(broadcast_flow(
        runner.flow_slices(),
        flow_text_tx,
        stop_rx.clone(),
    ));
    let app = router(state, &config)?;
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
    let mut stop_signal = stop_rx;
    let task = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                let _ = stop_signal.wait_for(|s| *s).await;
            })
            .await
    });
    tracing::info!(%addr, "serving");
    Ok(Server {
        addr,
        runner,
        stop,
        task,
    })
}

#[cfg(feature = "rerun")]
async fn start_cli_recording(runner: &Runner, path: PathBuf) -> Result<(), ServerError> {
    runner
        .call(move |sim| sim.start_recording(path))
        .await
        .map_err(|e| ServerError::Record(e.to_string()))?
        .map(|_| ())
        .map_err(|e| ServerError::Record(e.to_string()))
}

#[cfg(not(feature = "rerun"))]
async fn start_cli_recording(_runner: &Runner, _path: PathBuf) -> Result<(), ServerError> {
    Err(ServerError::Record(NO_RERUN.into()))
}

#[cfg(not(feature = "rerun"))]
const NO_RERUN: &str = "recording is not available: this build of drape has the `rerun` feature off";

#[derive(Debug, Clone)]
struct AppState(Arc<Inner>);

#[derive(Debug)]
struct Inner {
    runner: Runner,
    /// The runner's frames, relayed by one task (see [`relay_frames`]).
    frames: watch::Receiver<Arc<Published>>,
    /// The `{"type":"stats"}` message, encoded once per `STATS_PERIOD` for
    /// every client (empty until the first one).
    stats_text: watch::Receiver<Utf8Bytes>,
    /// The `{"type":"flow_slice"}` message of the latest flow slice, encoded
    /// once for every client (empty when the scene has no fluid).
    flow_text: watch::Receiver<Utf8Bytes>,
    scene_dir: PathBuf,
    recordings_dir: PathBuf,
    /// Flips to true on shutdown; WebSocket tasks watch it.
    stop: watch::Receiver<bool>,
    clients: AtomicUsize,
    frames_sent: AtomicU64,
    frames_skipped: AtomicU64,
    /// Per connected client: the publication number of the last frame it was
    /// sent. Stats compare these with the latest to tell who lags.
    last_sent: std::sync::Mutex<Vec<(u64, Arc<AtomicU64>)>>,
    next_client_id: AtomicU64,
}

/// A client this many frames behind the latest counts as lagging.
const LAG_FRAMES: u64 = 3;

impl Inner {
    /// (clients lagging by `LAG_FRAMES` or more, the largest lag in frames).
    fn lagging(&self, latest_seq: u64) -> (usize, u64) {
        let list = self.last_sent.lock().unwrap_or_else(|e| e.into_inner());
        let lags = list
            .iter()
            .map(|(_, s)| latest_seq.saturating_sub(s.load(Ordering::Relaxed)));
        lags.fold((0, 0), |(n, max), lag| {
            (n + usize::from(lag >= LAG_FRAMES), max.max(lag))
        })
    }
}

fn router(state: AppState, config: &Config) -> Result<Router, ServerError> {
    let api = Router::new()
        .route("/health", get(health))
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

    let web = &config.web_dir;
    if !web.join("index.html").is_file() {
        tracing::warn!(dir = %web.display(), "no web client there (index.html missing)");
    }
    let mut app = Router::new()
        .nest("/api", api)
        // Only three.js of the npm packages is served.
        .nest_service(
            "/node_modules/three",
            ServeDir::new(web.join("node_modules/three")),
        )
        .route("/node_modules/{*rest}", any(|| async { StatusCode::NOT_FOUND }))
        .fallback_service(ServeDir::new(web))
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
    Ok(app.layer(TraceLayer::new_for_http()))
}

// ------------------------------------------------------------------ errors

/// Every error answer of the API: a status and `{"error", "field"?}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
    /// The offending field's path, when there is one.
    pub field: Option<String>,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: None,
        }
    }

    fn field(status: StatusCode, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: Some(field.into()),
        }
    }

    fn invalid(field: impl Into<String>, reason: impl std::fmt::Display) -> Self {
        let field = field.into();
        Self::field(
            StatusCode::UNPROCESSABLE_ENTITY,
            field.clone(),
            format!("{field}: {reason}"),
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({ "error": self.message });
        if let Some(f) = self.field {
            body["field"] = Value::String(f);
        }
        (self.status, Json(body)).into_response()
    }
}

impl From<RunnerGone> for ApiError {
    fn from(e: RunnerGone) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string())
    }
}

impl From<ParamError> for ApiError {
    fn from(e: ParamError) -> Self {
        Self::field(StatusCode::UNPROCESSABLE_ENTITY, e.field, e.to_string())
    }
}

impl From<SceneError> for ApiError {
    fn from(e: SceneError) -> Self {
        Self::field(StatusCode::UNPROCESSABLE_ENTITY, e.field.clone(), e.to_string())
    }
}

impl From<SimError> for ApiError {
    fn from(e: SimError) -> Self {
        let status = match e {
            SimError::Sink(_) => StatusCode::INTERNAL_SERVER_ERROR,
            _ => StatusCode::CONFLICT,
        };
        Self::new(status, e.to_string())
    }
}

/// Turns error answers that are not JSON yet (the body limit's 413, a 405
/// for a wrong method) into the API's error shape.
async fn json_errors(resp: Response) -> Response {
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_lowercase()
    } else {
        text
    };
    let mut out = ApiError::new(status, message).into_response();
    if let Some(allow) = parts.headers.get(header::ALLOW) {
        out.headers_mut().insert(header::ALLOW, allow.clone());
    }
    out
}

/// A JSON body whose every rejection is an `ApiError`: too large 413, not
/// JSON 415/400, a value of the wrong kind or range 422 naming its path.
struct ApiJson<T>(T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        if let Some(ct) = req.headers().get(header::CONTENT_TYPE) {
            let ct = ct.to_str().unwrap_or("");
            if !(ct.starts_with("application/json") || ct.contains("+json")) {
                return Err(ApiError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    format!("expected content-type application/json (got {ct:?})"),
                ));
            }
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(|rej| ApiError::new(rej.status(), rej.body_text()))?;
        let de = &mut serde_json::Deserializer::from_slice(&bytes);
        let value = serde_path_to_error::deserialize(&mut *de).map_err(json_error)?;
        de.end()
            .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON: {e}")))?;
        Ok(ApiJson(value))
    }
}

/// Malformed JSON is a 400; a well-formed body with a bad value (wrong type,
/// unknown field, a number beyond f64) is a 422 naming the field's path.
fn json_error(e: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    use serde_json::error::Category;
    let path = e.path().to_string();
    let path = if path == "." { "(root)".to_string() } else { path };
    let inner = e.into_inner();
    let msg = inner.to_string();
    match inner.classify() {
        Category::Data => ApiError::invalid(path, msg),
        Category::Syntax if msg.contains("number out of range") => {
            ApiError::invalid(path, format!("must be a finite number ({msg})"))
        }
        _ => ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON: {msg}")),
    }
}

// ------------------------------------------------------------------ names

/// Checks a scene or recording name from a client: a plain file name, no
/// separators, no `..`, not absolute. 400 otherwise.
fn check_name(field: &str, name: &str) -> Result<(), ApiError> {
    let bad = |why: &str| {
        ApiError::field(
            StatusCode::BAD_REQUEST,
            field,
            format!("{field}: {why} (got {name:?})"),
        )
    };
    if name.is_empty() {
        return Err(bad("must not be empty"));
    }
    if name.contains('/') || name.contains('\\') {
        return Err(bad("must be a plain name, without '/' or '\\'"));
    }
    if name.contains("..") {
        return Err(bad("must not contain '..'"));
    }
    if Path::new(name).is_absolute() {
        return Err(bad("must not be an absolute path"));
    }
    if name.len() > 128 {
        return Err(bad("must be at most 128 characters"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        return Err(bad("may hold only letters, digits, '-', '_' and '.'"));
    }
    Ok(())
}

/// File names in `dir` ending in `.ext`, sorted (empty if `dir` is missing).
fn files_with_ext(dir: &Path, ext: &str) -> Vec<(String, u64)> {
    let mut out: Vec<(String, u64)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let p = Path::new(&name);
            (p.extension()? == ext).then(|| (name.clone(), e.metadata().map(|m| m.len()).unwrap_or(0)))
        })
        .collect();
    out.sort();
    out
}

// ------------------------------------------------------------------ handlers

async fn health() -> Json<Value> {
    Json(json!({"status": "ok"}))
}

async fn list_scenes(State(app): State<AppState>) -> Json<Vec<String>> {
    let names = files_with_ext(&app.0.scene_dir, "json")
        .into_iter()
        .map(|(n, _)| n.trim_end_matches(".json").to_string())
        .collect();
    Json(names)
}

/// The current scene: topology for drawing, obstacles, parameters.
async fn get_scene(State(app): State<AppState>) -> Result<Json<Value>, ApiError> {
    Ok(Json(app.0.runner.call(|sim| scene_json(&sim.session)).await?))
}

fn scene_json(s: &Session) -> Value {
    let w = &s.world;
    let mesh = &w.topo.mesh;
    let (lo, hi) = crate::sim::mesh::bounds_of(&w.state.x);
    let obstacles: Vec<Value> = s
        .collider
        .as_ref()
        .map(|c| c.spec.obstacles.as_slice())
        .unwrap_or_default()
        .iter()
        .map(|o| {
            let (positions, triangles) = o.render_mesh();
            let mut v = json!({
                "kind": o.kind_name(),
                "positions": positions,
                "triangles": triangles,
            });
            // Named shape parameters (scalars as numbers), whatever the kind.
            for (key, value) in o.parameters() {
                v[key] = if value.len() == 1 {
                    json!(value[0])
                } else {
                    json!(value)
                };
            }
            v
        })
        .collect();
    let lines: Vec<&Vec<u32>> = mesh.curves.iter().map(|c| &c.verts).collect();
    let segments: usize = mesh.curves.iter().map(|c| c.verts.len().saturating_sub(1)).sum();
    json!({
        "name": s.scene.name,
        "description": s.scene.description,
        "scene_gen": s.scene_gen,
        "n_verts": w.n_verts(),
        "vertices": w.n_verts(),
        "springs": w.topo.springs.len(),
        "triangles": mesh.triangles,
        "lines": lines,
        "line_segments": segments,
        "pinned": w.topo.fixed,
        "obstacles": obstacles,
        "bounds": {"min": lo, "max": hi},
        "fps": s.scene.fps,
        "fluid": s.coupling.as_ref().map(|cp| {
            let f = &cp.fluid;
            json!({"cells": f.cells(), "cell_size": f.cell_size(), "origin": f.origin()})
        }),
        "stages": s.stages(),
        "params": params_json(s),
    })
}

fn params_json(s: &Session) -> Value {
    let w = &s.world;
    let p = w.params();
    json!({
        "k": p.k,
        "m": p.m,
        "kappa": p.kappa,
        "dt": p.dt,
        "scheme": p.scheme.name(),
        "model": p.model.name(),
        "omega_max": w.omega_max(),
        "dt_limit": w.dt_limit(),
        "omega_dt": w.omega_max() * p.dt,
        "schemes": Scheme::ALL.map(|s| s.name()),
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneBody {
    name: Option<Value>,
    scene: Option<Value>,
}

async fn post_scene(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<SceneBody>,
) -> Result<Json<Value>, ApiError> {
    let inner = &app.0;
    let scene_dir = inner.scene_dir.clone();
    let built = match (body.name, body.scene) {
        (Some(name), None) => {
            let Value::String(name) = name else {
                return Err(ApiError::invalid("name", "must be a string"));
            };
            check_name("name", &name)?;
            let stem = name.strip_suffix(".json").unwrap_or(&name).to_string();
            let path = scene_dir.join(format!("{stem}.json"));
            if !path.is_file() {
                let known: Vec<String> = files_with_ext(&scene_dir, "json")
                    .into_iter()
                    .map(|(n, _)| n.trim_end_matches(".json").to_string())
                    .collect();
                return Err(ApiError::field(
                    StatusCode::NOT_FOUND,
                    "name",
                    format!("name: no scene '{stem}' (available: {})", known.join(", ")),
                ));
            }
            tokio::task::spawn_blocking(move || scene::load(&path).map(Session::new)).await
        }
        (None, Some(scene)) => {
            check_inline_paths(&scene)?;
            tokio::task::spawn_blocking(move || {
                scene::from_value(scene, "inline scene", &scene_dir).map(Session::new)
            })
            .await
        }
        _ => {
            return Err(ApiError::invalid(
                "(root)",
                "give exactly one of {\"name\": \"...\"} or {\"scene\": {...}}",
            ));
        }
    };
    let session = built.map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("building the scene failed: {e}"),
        )
    })??;
    let (summary, stopped) = inner
        .runner
        .call(move |sim| {
            let stopped = sim.load(session);
            (scene_json(&sim.session), stopped)
        })
        .await?;
    let mut summary = summary;
    if let Some(p) = stopped {
        summary["recording_stopped"] = json!(file_name(&p));
    }
    Ok(Json(summary))
}

/// An inline scene may name an OBJ file: only plain relative paths inside
/// the scenes folder, like scene names.
fn check_inline_paths(scene: &Value) -> Result<(), ApiError> {
    if let Some(Value::String(p)) = scene.get("mesh").and_then(|m| m.get("path")) {
        let path = Path::new(p);
        let ok = !p.is_empty() && path.components().all(|c| matches!(c, Component::Normal(_)));
        if !ok {
            return Err(ApiError::field(
                StatusCode::BAD_REQUEST,
                "mesh.path",
                format!(
                    "mesh.path: must be a relative path inside the scenes folder, without '..' (got {p:?})"
                ),
            ));
        }
    }
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

async fn get_params(State(app): State<AppState>) -> Result<Json<Value>, ApiError> {
    Ok(Json(app.0.runner.call(|sim| params_json(&sim.session)).await?))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamsBody {
    k: Option<f64>,
    m: Option<f64>,
    kappa: Option<f64>,
    dt: Option<f64>,
    scheme: Option<String>,
}

async fn patch_params(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<ParamsBody>,
) -> Result<Json<Value>, ApiError> {
    let scheme = match &body.scheme {
        None => None,
        Some(s) => Some(Scheme::from_name(s).ok_or_else(|| {
            ApiError::invalid(
                "scheme",
                format!("unknown scheme '{s}' (expected {})", Scheme::names()),
            )
        })?),
    };
    let up = ParamsUpdate {
        k: body.k,
        m: body.m,
        kappa: body.kappa,
        dt: body.dt,
        scheme,
    };
    let out = app
        .0
        .runner
        .call(move |sim| sim.set_params(&up).map(|_| params_json(&sim.session)))
        .await??;
    Ok(Json(out))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlBody {
    action: String,
    steps: Option<u64>,
    pacing: Option<String>,
}

async fn control(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<ControlBody>,
) -> Result<Json<Value>, ApiError> {
    let pacing = match &body.pacing {
        None => None,
        Some(p) => Some(Pacing::from_name(p).ok_or_else(|| {
            ApiError::invalid(
                "pacing",
                format!("unknown pacing '{p}' (expected realtime, fast)"),
            )
        })?),
    };
    if body.action != "play" && pacing.is_some() {
        return Err(ApiError::invalid("pacing", "only goes with the action 'play'"));
    }
    if body.action != "step" && body.steps.is_some() {
        return Err(ApiError::invalid("steps", "only goes with the action 'step'"));
    }
    let runner = &app.0.runner;
    match body.action.as_str() {
        "play" => runner.call(move |sim| sim.play(pacing)).await??,
        "pause" => runner.call(|sim| sim.pause()).await?,
        "reset" => runner.call(|sim| sim.reset()).await?,
        "step" => {
            let n = body.steps.unwrap_or(1);
            if !(1..=MAX_MANUAL_STEPS).contains(&n) {
                return Err(ApiError::invalid(
                    "steps",
                    format!("must be between 1 and {MAX_MANUAL_STEPS} (got {n})"),
                ));
            }
            runner.call(move |sim| sim.step(n)).await??;
        }
        other => {
            return Err(ApiError::invalid(
                "action",
                format!("unknown action '{other}' (expected play, pause, reset, step)"),
            ));
        }
    }
    Ok(Json(stats_json(&app.0, &runner.stats())))
}

async fn stats(State(app): State<AppState>) -> Json<Value> {
    Json(stats_json(&app.0, &app.0.runner.stats()))
}

fn stats_json(inner: &Inner, s: &Stats) -> Value {
    let lagging = inner.lagging(inner.runner.frames().borrow().seq);
    json!({
        "scene_gen": s.scene_gen,
        "time": s.time,
        "steps": s.steps,
        "steps_per_second": s.steps_per_second,
        "energy": {"kinetic": s.diag.kinetic, "potential": s.diag.potential, "total": s.diag.total},
        "energy_rel_drift": s.diag.energy_rel_drift,
        "max_strain": s.diag.max_strain,
        "omega_max": s.omega_max,
        "dt": s.dt,
        "dt_limit": s.dt_limit,
        "omega_dt": s.omega_max * s.dt,
        "stable": s.stable,
        "trip": s.trip,
        "running": s.running,
        "pacing": s.pacing.name(),
        "real_time_factor": s.real_time_factor,
        "keeping_real_time": s.keeping_real_time,
        "uptime_s": s.uptime_s,
        "frames_published": s.frames_published,
        "clients": inner.clients.load(Ordering::Relaxed),
        "frames_sent": inner.frames_sent.load(Ordering::Relaxed),
        "frames_skipped": inner.frames_skipped.load(Ordering::Relaxed),
        "flow_slices": s.flow_slices,
        "flow_slice_cost_s": s.flow_slice_cost_s,
        "clients_lagging": lagging.0,
        "max_frames_behind": lagging.1,
        "recording": s.recording.as_deref().map(file_name),
        "record_error": s.record_error,
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordBody {
    action: String,
}

async fn record(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<RecordBody>,
) -> Result<Json<Value>, ApiError> {
    if !matches!(body.action.as_str(), "start" | "stop") {
        return Err(ApiError::invalid(
            "action",
            format!("unknown action '{}' (expected start, stop)", body.action),
        ));
    }
    record_action(&app.0, &body.action).await
}

#[cfg(feature = "rerun")]
async fn record_action(inner: &Inner, action: &str) -> Result<Json<Value>, ApiError> {
    if action == "stop" {
        let path = inner.runner.call(|sim| sim.stop_recording()).await??;
        return Ok(Json(json!({"recording": false, "file": file_name(&path)})));
    }
    let dir = inner.recordings_dir.clone();
    std::fs::create_dir_all(&dir).map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot create the recordings folder {}: {e}", dir.display()),
        )
    })?;
    let path = inner
        .runner
        .call(move |sim| {
            let path = recording_path(&dir, &sim.session.scene.name);
            sim.start_recording(path)
        })
        .await??;
    Ok(Json(json!({"recording": true, "file": file_name(&path)})))
}

#[cfg(not(feature = "rerun"))]
async fn record_action(_inner: &Inner, _action: &str) -> Result<Json<Value>, ApiError> {
    Err(ApiError::new(StatusCode::NOT_FOUND, NO_RERUN))
}

/// `<scene>-<UTC time>.rrd` in `dir`, with a counter if that exists already.
#[cfg(feature = "rerun")]
fn recording_path(dir: &Path, scene: &str) -> PathBuf {
    let stem: String = scene
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    let stem = if stem.is_empty() {
        "scene".to_string()
    } else {
        stem
    };
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let base = format!("{stem}-{}", utc_stamp(now));
    let mut path = dir.join(format!("{base}.rrd"));
    let mut i = 2;
    while path.exists() {
        path = dir.join(format!("{base}-{i}.rrd"));
        i += 1;
    }
    path
}

/// `YYYYMMDDTHHMMSSZ` for Unix seconds (proleptic Gregorian, UTC).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let sod = unix_s % 86_400;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

async fn list_recordings(State(app): State<AppState>) -> Json<Value> {
    let files: Vec<Value> = files_with_ext(&app.0.recordings_dir, "rrd")
        .into_iter()
        .map(|(name, bytes)| json!({"name": name, "bytes": bytes}))
        .collect();
    Json(Value::Array(files))
}

async fn download_recording(
    State(app): State<AppState>,
    UrlPath(name): UrlPath<String>,
) -> Result<Response, ApiError> {
    check_name("name", &name)?;
    if !name.ends_with(".rrd") {
        return Err(ApiError::field(
            StatusCode::BAD_REQUEST,
            "name",
            format!("name: must end in .rrd (got {name:?})"),
        ));
    }
    let path = app.0.recordings_dir.join(&name);
    let bytes = tokio::fs::read(&path).await.map_err(|_| {
        ApiError::field(
            StatusCode::NOT_FOUND,
            "name",
            format!("name: no recording '{name}'"),
        )
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        bytes,
    )
        .into_response())
}

// ------------------------------------------------------------------ WebSocket

async fn ws_upgrade(ws: WebSocketUpgrade, State(app): State<AppState>) -> Response {
    ws.on_upgrade(move |socket| ws_client(socket, app))
}

/// Passes the runner's frames on through a second watch that the clients
/// subscribe to, so that a publication wakes one task on the sim thread (this
/// one) and the wake-ups of the clients happen on the runtime's workers.
fn relay_frames(runner: &Runner, mut stop: watch::Receiver<bool>) -> watch::Receiver<Arc<Published>> {
    let mut src = runner.frames();
    let (tx, rx) = watch::channel(src.borrow_and_update().clone());
    tokio::spawn(async move {
        loop {
            tokio::select! {
                changed = src.changed() => if changed.is_err() { break },
                _ = stop.wait_for(|s| *s) => break,
            }
            let p = src.borrow_and_update().clone();
            tx.send_replace(p);
        }
    });
    rx
}

/// Encodes the `{"type":"stats"}` message once every `STATS_PERIOD` (when the
/// stats changed) for all clients.
async fn broadcast_stats(app: AppState, tx: watch::Sender<Utf8Bytes>, mut stop: watch::Receiver<bool>) {
    let mut stats = app.0.runner.stats_watch();
    stats.mark_changed();
    let mut tick = tokio::time::interval(STATS_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.wait_for(|s| *s) => break,
        }
        match stats.has_changed() {
            Err(_) => break,
            Ok(false) => continue,
            Ok(true) => {}
        }
        let s = stats.borrow_and_update().clone();
        let mut v = stats_json(&app.0, &s);
        v["type"] = json!("stats");
        tx.send_replace(Utf8Bytes::from(v.to_string()));
    }
}

/// The `{"type":"flow_slice"}` text message (README, server section).
#[derive(Serialize)]
struct FlowSliceMsg<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    scene_gen: u32,
    step: u64,
    sim_time: f64,
    plane: &'static str,
    origin: [f64; 3],
    cell_size: f64,
    nx: usize,
    nz: usize,
    speed_max: f64,
    speed: &'a [u8],
}

fn flow_slice_text(s: &FlowSlice) -> String {
    let msg = FlowSliceMsg {
        kind: "flow_slice",
        scene_gen: s.scene_gen,
        step: s.step,
        sim_time: s.sim_time,
        plane: "y",
        origin: s.origin,
        cell_size: s.cell_size,
        nx: s.nx,
        nz: s.nz,
        speed_max: s.speed_max,
        speed: &s.speed,
    };
    // Plain numbers and a byte slice: serialising cannot fail.
    serde_json::to_string(&msg).unwrap_or_default()
}

/// Encodes each new flow slice once into the shared `{"type":"flow_slice"}`
/// text (empty when the scene has none). The sim thread samples at most
/// every `FLOW_SLICE_PERIOD` while playing, so this wakes at most ~10 times
/// a second, and never for a scene without a fluid.
async fn broadcast_flow(
    mut src: watch::Receiver<Option<Arc<FlowSlice>>>,
    tx: watch::Sender<Utf8Bytes>,
    mut stop: watch::Receiver<bool>,
) {
    src.mark_changed();
    loop {
        tokio::select! {
            changed = src.changed() => if changed.is_err() { break },
            _ = stop.wait_for(|s| *s) => break,
        }
        let slice = src.borrow_and_update().clone();
        let text = slice.as_deref().map(flow_slice_text).unwrap_or_default();
        tx.send_if_modified(|old| {
            if old.as_str() == text {
                return false;
            }
            *old = Utf8Bytes::from(text);
            true
        });
    }
}

/// One client: sends the latest frame whenever a new one is published
/// (skipping any it was too slow for), a `{"type":"scene"}` message when the
/// scene changes, the shared stats message when it changes, and the shared
/// flow-slice message when there is a new one (scenes with a fluid). Nothing is
/// encoded or copied per client: frames and stats are `Bytes` shared by all.
/// A client that never reads only ever blocks this task: the watch keeps
/// just the newest frame.
async fn ws_client(socket: WebSocket, app: AppState) {
    let inner = &app.0;
    inner.clients.fetch_add(1, Ordering::Relaxed);
    let id = inner.next_client_id.fetch_add(1, Ordering::Relaxed);
    let mut frames = inner.frames.clone();
    let sent_seq = Arc::new(AtomicU64::new(frames.borrow().seq));
    inner
        .last_sent
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push((id, sent_seq.clone()));
    let (mut tx, mut rx) = socket.split();
    let mut stats = inner.stats_text.clone();
    let mut flow = inner.flow_text.clone();
    let mut stop = inner.stop.clone();
    // A new client gets the current frame, stats and flow slice at once.
    frames.mark_changed();
    stats.mark_changed();
    flow.mark_changed();
    let mut last_seq: Option<u64> = None;
    let mut last_gen: Option<u32> = None;
    loop {
        let msg = tokio::select! {
            changed = frames.changed() => {
                if changed.is_err() {
                    break;
                }
                // Clone the Arc and release the borrow before awaiting.
                let p = frames.borrow_and_update().clone();
                if let Some(prev) = last_seq {
                    let skipped = p.seq.saturating_sub(prev).saturating_sub(1);
                    inner.frames_skipped.fetch_add(skipped, Ordering::Relaxed);
                }
                last_seq = Some(p.seq);
                // Announce a new scene before its first frame (not on connect).
                let note = (last_gen.is_some() && last_gen != Some(p.scene_gen)).then(|| {
                    let text = json!({"type": "scene", "scene_gen": p.scene_gen}).to_string();
                    Message::Text(Utf8Bytes::from(text))
                });
                last_gen = Some(p.scene_gen);
                inner.frames_sent.fetch_add(1, Ordering::Relaxed);
                (note, Message::Binary(p.bytes.clone()))
            }
            changed = stats.changed() => {
                if changed.is_err() {
                    break;
                }
                let text = stats.borrow_and_update().clone();
                if text.as_str().is_empty() {
                    continue;
                }
                (None, Message::Text(text))
            }
            changed = flow.changed() => {
                if changed.is_err() {
                    break;
                }
                let text = flow.borrow_and_update().clone();
                if text.as_str().is_empty() {
                    continue;
                }
                (None, Message::Text(text))
            }
            incoming = rx.next() => match incoming {
                // Clients have nothing to say; pings are answered by axum.
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                Some(Ok(_)) => continue,
            },
            _ = stop.wait_for(|s| *s) => break,
        };
        let (note, msg) = msg;
        if let Some(note) = note
            && !send_or_stop(&mut tx, note, &mut stop).await
        {
            break;
        }
        if !send_or_stop(&mut tx, msg, &mut stop).await {
            break;
        }
        if let Some(seq) = last_seq {
            sent_seq.store(seq, Ordering::Relaxed);
        }
    }
    inner
        .last_sent
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .retain(|(i, _)| *i != id);
    let _ = tokio::time::timeout(Duration::from_secs(1), tx.close()).await;
    inner.clients.fetch_sub(1, Ordering::Relaxed);
}

/// Sends one message, giving up when the server shuts down meanwhile (a
/// stalled client would otherwise hold the send forever).
async fn send_or_stop(
    tx: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    msg: Message,
    stop: &mut watch::Receiver<bool>,
) -> bool {
    tokio::select! {
        r = tx.send(msg) => r.is_ok(),
        _ = stop.wait_for(|s| *s) => false,
    }
}
