//! Numerical studies built on runs: drum spectra, stability stress tests,
//! work–precision, measurements (Young's modulus), parameter sweeps, and the
//! real-time report of the shipped scenes.

pub mod live;
pub mod measure;
pub mod spectrum;
pub mod stress;
pub mod sweep;
pub mod work_precision;
