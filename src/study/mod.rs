//! Numerical studies built on runs: drum spectra, stability stress tests,
//! work–precision, measurements (Young's modulus), and the real-time report.

pub mod live;
pub mod measure;
pub mod spectrum;
pub mod stress;
pub mod work_precision;
