//! Writers: Rerun recordings, probe and series CSV files, PNG plots and
//! snapshots. Uses `run` and below.

pub mod plot;
pub mod probe_csv;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod series;
