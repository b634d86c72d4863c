//! The `/ws` stream: binary position frames (encoded once per frame on the
//! sim thread and shared by every client), plus the shared text messages
//! (`stats`, `scene`, `flow_slice`). A slow client only skips frames.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::IntoResponse;
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::watch;

use crate::run::flow_slice::FlowSlice;
use crate::serve::errors::ApiError;
use crate::serve::sim_thread::{Published, Runner};
use crate::serve::stats::stats_json;
use crate::serve::{AppState, STATS_PERIOD};

/// Which frame kind a client asked for (`/ws?frame=f32|compact`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameKind {
    /// Kind 1, raw f32 (the default).
    F32,
    /// Kind 2, 16-bit quantised over the frame's box (`run::frame`).
    Compact,
    /// Kind 3, predictive varints on a 1e-4-of-the-diagonal grid (opt-in).
    Packed,
}

#[derive(Debug, Deserialize)]
pub(super) struct WsQuery {
    frame: Option<String>,
    /// Read by the access check; accepted here so it is not an error.
    #[allow(dead_code)]
    token: Option<String>,
}

/// A place among the `max_ws_clients`: taken before the upgrade, given
/// back when dropped (the client left, or the upgrade failed).
struct Slot(AppState);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.0.clients.fetch_sub(1, Ordering::Relaxed);
    }
}

pub(super) async fn ws_upgrade(
    ws: WebSocketUpgrade,
    State(app): State<AppState>,
    Query(q): Query<WsQuery>,
) -> Response {
    let kind = match q.frame.as_deref() {
        None | Some("f32") => FrameKind::F32,
        Some("compact") => FrameKind::Compact,
        Some("packed") => FrameKind::Packed,
        Some(other) => {
            return ApiError::field(
                StatusCode::BAD_REQUEST,
                "frame",
                format!("frame: unknown frame kind '{other}' (expected f32, compact, packed)"),
            )
            .into_response();
        }
    };
    let max = app.0.limits.max_ws_clients;
    let taken = app
        .0
        .clients
        .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
            (n < max).then_some(n + 1)
        });
    if taken.is_err() {
        return ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("too many WebSocket clients (at most {max}); try again later"),
        )
        .into_response();
    }
    let slot = Slot(app.clone());
    ws.on_upgrade(move |socket| ws_client(socket, app, kind, slot))
}

/// Passes the runner's frames on through a second watch that the clients
/// subscribe to, so that a publication wakes one task on the sim thread (this
/// one) and the wake-ups of the clients happen on the runtime's workers.
pub(super) fn relay_frames(
    runner: &Runner,
    mut stop: watch::Receiver<bool>,
) -> watch::Receiver<Arc<Published>> {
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
pub(super) async fn broadcast_stats(
    app: AppState,
    tx: watch::Sender<Utf8Bytes>,
    mut stop: watch::Receiver<bool>,
) {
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
pub(super) async fn broadcast_flow(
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
async fn ws_client(socket: WebSocket, app: AppState, kind: FrameKind, slot: Slot) {
    let inner = &app.0;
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
                let bytes = match kind {
                    FrameKind::F32 => p.bytes.clone(),
                    FrameKind::Compact => p.compact_bytes(),
                    FrameKind::Packed => p.packed_bytes(),
                };
                (note, Message::Binary(bytes))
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
    drop(slot);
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
