//! drape's integration tests: one test binary (the library links once),
//! one module per subsystem, shared helpers in `common`.

mod common;

mod analysis;
mod cli;
mod collision;
mod fluid;
mod live;
mod parachute;
mod physics;
#[cfg(feature = "rerun")]
mod rerun;
mod server;
