//! The sim thread's Rerun outputs: the file recording (`POST /api/record`,
//! `drape serve --rrd`) and the live stream to a viewer (`--rerun-connect`).
//! Both are fed at the scene's output rate in simulated time, on the sim
//! thread, which owns the [`Recorder`]; without the `rerun` feature neither
//! can exist and every start is refused with [`NO_RERUN`].

use std::path::PathBuf;

use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::serve::command::{LiveSlot, RecordTo, SimError};
use crate::sim::Params;

/// Why recording is refused in a build without Rerun.
#[cfg(not(feature = "rerun"))]
pub const NO_RERUN: &str = "recording is not available: this build of drape has the `rerun` feature off";

/// An open recording (cargo feature `rerun`).
#[cfg(feature = "rerun")]
struct Recording {
    sink: crate::io::rerun::RerunSink,
    path: PathBuf,
    /// Stop by itself once the file is this large, bytes.
    max_bytes: Option<u64>,
}

/// The recording (one at a time) and the live stream, with what the stats
/// say about them.
#[derive(Default)]
pub(super) struct Recorder {
    #[cfg(feature = "rerun")]
    recording: Option<Recording>,
    /// The last recording error, if the sink failed.
    pub error: Option<String>,
    /// Why the last recording stopped by itself (its size cap), if it did.
    pub stopped: Option<String>,
    /// The live Rerun stream (`--rerun-connect`), beside any recording.
    live: Option<LiveSlot>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path())
            .field("live", &self.live.is_some())
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// True when a recording or a live stream wants frames.
    pub(super) fn wants_frames(&self) -> bool {
        self.path().is_some() || self.live.is_some()
    }

    /// The file being recorded to, if any.
    pub(super) fn path(&self) -> Option<PathBuf> {
        #[cfg(feature = "rerun")]
        {
            self.recording.as_ref().map(|r| r.path.clone())
        }
        #[cfg(not(feature = "rerun"))]
        {
            None
        }
    }

    /// Feeds a frame to the live stream and the recording; a failing sink
    /// ends the recording and leaves its reason in `error` (the simulation
    /// goes on). A recording that reached its size cap stops, saying so in
    /// `stopped`.
    pub(super) fn frame(&mut self, session: &Session, frame: &Frame) {
        #[cfg(feature = "rerun")]
        if let Some(l) = &mut self.live {
            l.frame(session, frame);
        }
        #[cfg(feature = "rerun")]
        if let Some(r) = &mut self.recording {
            if let Err(e) = crate::run::sink::FrameSink::frame(&mut r.sink, session, frame) {
                self.error = Some(e.to_string());
                self.recording = None;
                return;
            }
            // One `stat` per output frame; the writer thread lags the
            // file by its queue, so the file may pass the cap by that much.
            let size = std::fs::metadata(&r.path).map(|m| m.len()).unwrap_or(0);
            if let Some(cap) = r.max_bytes
                && size >= cap
            {
                let name = r.path.display().to_string();
                if self.finish(session).is_ok() {
                    self.stopped = Some(format!("recording {name} stopped at the size cap ({cap} bytes)"));
                }
            }
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (session, frame);
    }

    /// Logs a parameter change at the current step to both outputs.
    pub(super) fn params(&mut self, p: &Params, session: &Session) {
        #[cfg(feature = "rerun")]
        {
            let st = &session.world.state;
            if let Some(r) = &mut self.recording {
                r.sink.log_params(p, st.t, st.step);
            }
            if let Some(l) = &mut self.live {
                l.log_params(p, st.t, st.step);
            }
        }
        #[cfg(not(feature = "rerun"))]
        let _ = (p, session);
    }

    /// A new scene replaced the old (whose recording the caller finished):
    /// the live stream starts a new recording in the viewer.
    pub(super) fn new_scene(&mut self, session: &Session) {
        #[cfg(feature = "rerun")]
        if let Some(l) = &mut self.live {
            l.restart(session);
        }
        #[cfg(not(feature = "rerun"))]
        let _ = session;
    }

    /// Streams to a running viewer from now on (`--rerun-connect`).
    #[cfg(feature = "rerun")]
    pub(super) fn stream(
        &mut self,
        target: crate::io::rerun::LiveTarget,
        status: std::sync::Arc<crate::io::rerun::LiveStatus>,
        session: &mut Session,
    ) {
        self.live = Some(crate::io::rerun::LiveStream::start(target, status, session));
    }

    /// The sim thread ends: finishes the recording and the live stream.
    pub(super) fn close(&mut self, session: &Session) {
        let _ = self.finish(session);
        #[cfg(feature = "rerun")]
        if let Some(l) = &mut self.live {
            l.finish(session);
        }
    }

    /// Finishes the open recording, if any; returns its file.
    pub(super) fn finish(&mut self, session: &Session) -> Result<Option<PathBuf>, SimError> {
        #[cfg(feature = "rerun")]
        if let Some(mut r) = self.recording.take() {
            crate::run::sink::FrameSink::finish(&mut r.sink, session).map_err(|e| {
                self.error = Some(e.to_string());
                SimError::Sink(e.to_string())
            })?;
            return Ok(Some(r.path));
        }
        #[cfg(not(feature = "rerun"))]
        let _ = session;
        Ok(None)
    }

    /// Starts recording the running scene to `to` (chosen by the server,
    /// never by a client), stopping by itself at `max_bytes`.
    #[cfg(feature = "rerun")]
    pub(super) fn start(
        &mut self,
        session: &Session,
        to: RecordTo,
        max_bytes: Option<u64>,
    ) -> Result<PathBuf, SimError> {
        if let Some(r) = &self.recording {
            return Err(SimError::AlreadyRecording(r.path.display().to_string()));
        }
        let path = match to {
            RecordTo::File(path) => path,
            RecordTo::Folder(dir) => crate::serve::names::recording_path(&dir, &session.scene.name),
        };
        let mut sink =
            crate::io::rerun::RerunSink::create(&path, session).map_err(|e| SimError::Sink(e.to_string()))?;
        let st = &session.world.state;
        sink.log_params(&session.world.params(), st.t, st.step);
        self.error = None;
        self.stopped = None;
        self.recording = Some(Recording {
            sink,
            path: path.clone(),
            max_bytes,
        });
        Ok(path)
    }

    /// Stops the recording and flushes its file.
    pub(super) fn stop(&mut self, session: &Session) -> Result<PathBuf, SimError> {
        #[cfg(feature = "rerun")]
        {
            self.finish(session)?.ok_or(SimError::NotRecording)
        }
        #[cfg(not(feature = "rerun"))]
        {
            let _ = session;
            Err(SimError::Sink(NO_RERUN.into()))
        }
    }

    #[cfg(not(feature = "rerun"))]
    pub(super) fn start(
        &mut self,
        _session: &Session,
        _to: RecordTo,
        _max_bytes: Option<u64>,
    ) -> Result<PathBuf, SimError> {
        Err(SimError::Sink(NO_RERUN.into()))
    }
}
