//! Numerical studies built on runs: drum spectra, stability stress tests,
//! work–precision, and measurements (Young's modulus).

pub mod measure;
pub mod spectrum;
pub mod stress;
pub mod work_precision;
