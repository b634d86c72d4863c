//! Numerical studies built on runs: drum spectra, stability stress tests,
//! work–precision, measurements (Young's modulus), and parameter sweeps.

pub mod measure;
pub mod spectrum;
pub mod stress;
pub mod sweep;
pub mod work_precision;
