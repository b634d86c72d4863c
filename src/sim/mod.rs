//! The fabric core: mesh, spring models, force kernel, impulse-method drive,
//! frequency analysis, time integrators, and the `World` they act on.
//!
//! No I/O, no serde, no async; never panics on user data; nothing here
//! imports from any other folder of the crate.

pub mod analysis;
pub mod drive;
pub mod hessian;
pub mod integrate;
pub mod kernel;
pub mod mesh;
pub mod model;
mod params;
mod relax;
mod rhs;
mod stepper;
pub mod vec3;
mod world;

pub use params::{Damping, ParamError, ParamRange, Params, ParamsUpdate};
pub use relax::relax;
pub use rhs::ClothRhs;
pub use stepper::{STRAIN_LIMIT, StepReport, Stepper, Trip, all_finite};
pub use world::*;
