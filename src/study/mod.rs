//! Numerical studies built on runs: drum spectra, stability stress tests,
//! work–precision, measurements (Young's modulus), parameter sweeps, the
//! real-time report of the shipped scenes, and the drag of a held disk or
//! sphere (the fluid coupling's validation).

pub mod drag;
pub mod live;
pub mod measure;
pub mod spectrum;
pub mod stress;
pub mod sweep;
pub mod work_precision;
