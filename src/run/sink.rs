//! Output sinks: everything that consumes frames goes through `FrameSink`.
//! Sinks run at output rate, never per step.

use crate::run::frame::Frame;
use crate::run::session::Session;

/// A consumer of output frames. `frame` is called at output rate with the
/// session (for topology and probes) and the frame just made.
pub trait FrameSink {
    fn frame(&mut self, session: &Session, frame: &Frame) -> Result<(), SinkError>;
    /// Called once at the end of a run (flush files).
    fn finish(&mut self, _session: &Session) -> Result<(), SinkError> {
        Ok(())
    }
}

/// An output that could not be written; names the file.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct SinkError {
    pub path: String,
    pub reason: String,
}
