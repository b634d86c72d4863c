//! drape: a spring-mass fabric simulator after Li et al., "Modeling of fabric
//! surface with spring-mass system" (Commun. Comput. Phys. 14, 2013).
//!
//! The folders are the architecture and every import points down
//! (ARCHITECTURE.md):
//!
//! - core, no I/O: [`sim`] (mesh, springs, kernel, integrators), [`collide`]
//!   and [`fluid`], which use `sim` only;
//! - [`scene`]: the scene file format, its validation and `build`;
//! - [`run`]: a running scene (`Session`), output frames and sinks;
//! - [`io`]: Rerun, CSV and PNG writers; [`study`]: spectra, stress,
//!   work–precision, measurements;
//! - [`serve`]: the live server; [`cli`]: the command line.

pub mod cli;
pub mod collide;
pub mod fluid;
pub mod io;
pub mod run;
pub mod scene;
pub mod serve;
pub mod sim;
pub mod study;
