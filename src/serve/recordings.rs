//! Recordings: `POST /api/record` starts and stops a Rerun recording into
//! the server's recordings folder (the file name is the server's choice,
//! never the client's), `GET /api/recordings[/{name}]` lists and downloads.
//!
//! Live Rerun (`drape serve --rerun-connect ADDR`) is separate from these: it
//! streams from launch to the viewer, one recording per scene, whether or
//! not a file recording runs; its state is `rerun_live` in `GET /api/stats`
//! (`stats::live_json`).

use axum::Json;
use axum::extract::{Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};

#[cfg(feature = "rerun")]
use crate::serve::command::{Command, RecordTo};
use crate::serve::errors::{ApiError, ApiJson};
#[cfg(feature = "rerun")]
use crate::serve::names::file_name;
use crate::serve::names::{check_name, files_with_ext};
#[cfg(not(feature = "rerun"))]
use crate::serve::recorder::NO_RERUN;
use crate::serve::{AppState, Inner};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RecordBody {
    action: String,
}

pub(super) async fn record(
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
        let path = inner.runner.request(Command::StopRecording).await??;
        return Ok(Json(json!({"recording": false, "file": file_name(&path)})));
    }
    let dir = inner.recordings_dir.clone();
    std::fs::create_dir_all(&dir).map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot create the recordings folder {}: {e}", dir.display()),
        )
    })?;
    // The folder's total cap: what is left of it bounds this file too.
    let used: u64 = files_with_ext(&dir, "rrd").iter().map(|(_, b)| b).sum();
    let limits = inner.limits;
    let left = limits.record_total_bytes.saturating_sub(used);
    if left == 0 {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "recordings folder is full: {used} bytes of its {} byte cap; delete recordings to record again",
                limits.record_total_bytes
            ),
        ));
    }
    let cap = left.min(limits.record_file_bytes);
    let path = inner
        .runner
        .request(|r| Command::StartRecording(RecordTo::Folder(dir), Some(cap), r))
        .await??;
    Ok(Json(json!({"recording": true, "file": file_name(&path)})))
}

#[cfg(not(feature = "rerun"))]
async fn record_action(_inner: &Inner, _action: &str) -> Result<Json<Value>, ApiError> {
    Err(ApiError::new(StatusCode::NOT_FOUND, NO_RERUN))
}

pub(super) async fn list_recordings(State(app): State<AppState>) -> Json<Value> {
    let files: Vec<Value> = files_with_ext(&app.0.recordings_dir, "rrd")
        .into_iter()
        .map(|(name, bytes)| json!({"name": name, "bytes": bytes}))
        .collect();
    Json(Value::Array(files))
}

pub(super) async fn download_recording(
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

/// The live stream's target (`--rerun-connect`); without the `rerun` feature
/// there is none to be had.
#[cfg(feature = "rerun")]
pub(crate) use crate::io::rerun::LiveTarget;
#[cfg(not(feature = "rerun"))]
pub(crate) type LiveTarget = std::convert::Infallible;

/// What the server keeps of its live stream: the status the sim thread's
/// stream updates.
#[cfg(feature = "rerun")]
pub(crate) type LiveHandle = std::sync::Arc<crate::io::rerun::LiveStatus>;
#[cfg(not(feature = "rerun"))]
pub(crate) type LiveHandle = std::convert::Infallible;

/// Parses `--rerun-connect`'s ADDR (the error is without the flag's name).
#[cfg(feature = "rerun")]
pub(crate) fn live_target(addr: &str) -> Result<LiveTarget, String> {
    LiveTarget::parse(addr)
}

#[cfg(not(feature = "rerun"))]
pub(crate) fn live_target(addr: &str) -> Result<LiveTarget, String> {
    Err(format!(
        "{addr}: this drape was built without Rerun support (rebuild with the default cargo feature `rerun`)"
    ))
}

/// Starts the live stream on the sim thread (it connects on its own thread:
/// this does not wait for the viewer). Failures are logged once, as a
/// warning, and shown in the stats.
#[cfg(feature = "rerun")]
pub(crate) async fn start_live(
    runner: &crate::serve::sim_thread::Runner,
    target: LiveTarget,
) -> Result<LiveHandle, crate::serve::ServerError> {
    let status = std::sync::Arc::new(crate::io::rerun::LiveStatus::new(&target, |msg| {
        tracing::warn!("{msg}")
    }));
    tracing::info!(url = %target.url(), "streaming to a Rerun viewer");
    let s = status.clone();
    runner
        .request(|r| Command::StreamRerun(target, s, r))
        .await
        .map_err(|e| crate::serve::ServerError::RerunConnect(e.to_string()))?;
    Ok(status)
}

#[cfg(not(feature = "rerun"))]
pub(crate) async fn start_live(
    _runner: &crate::serve::sim_thread::Runner,
    target: LiveTarget,
) -> Result<LiveHandle, crate::serve::ServerError> {
    match target {}
}
