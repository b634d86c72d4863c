//! Incompressible flow and its coupling to the fabric: the MAC-grid solver,
//! the immersed-boundary exchange, canopy generators, and the parachute
//! coupling with its diagnostics. Uses `sim` only; no I/O.

pub mod canopy;
pub mod coupling;
pub mod ib;
mod solver;

pub use solver::*;
