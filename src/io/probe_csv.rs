//! `drape run --probe-csv FILE`: the probes' time series as CSV.

use std::io::Write;

use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::run::sink::{FrameSink, SinkError};

/// Writes every probe's time series as CSV with a header row:
/// `probe,vertex,t,x,y,z,d_t1,d_t2,d_n` — positions and the displacement from
/// the initial position split into two tangential components (an orthonormal
/// basis of the initial tangent plane) and the normal component (along the
/// initial vertex normal).
#[derive(Debug)]
pub struct ProbeCsvSink {
    path: String,
    out: std::io::BufWriter<std::fs::File>,
}

impl ProbeCsvSink {
    pub fn create(path: &str) -> Result<Self, SinkError> {
        let f = std::fs::File::create(path).map_err(|e| SinkError {
            path: path.into(),
            reason: format!("cannot create: {e}"),
        })?;
        let mut out = std::io::BufWriter::new(f);
        writeln!(out, "probe,vertex,t,x,y,z,d_t1,d_t2,d_n").map_err(|e| SinkError {
            path: path.into(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            path: path.into(),
            out,
        })
    }
}

impl FrameSink for ProbeCsvSink {
    fn frame(&mut self, session: &Session, frame: &Frame) -> Result<(), SinkError> {
        for s in session.probe_samples() {
            writeln!(
                self.out,
                "{},{},{},{},{},{},{},{},{}",
                s.name, s.vertex, frame.sim_time, s.pos[0], s.pos[1], s.pos[2], s.d_t1, s.d_t2, s.d_n
            )
            .map_err(|e| SinkError {
                path: self.path.clone(),
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }

    fn finish(&mut self, _session: &Session) -> Result<(), SinkError> {
        self.out.flush().map_err(|e| SinkError {
            path: self.path.clone(),
            reason: e.to_string(),
        })
    }
}
