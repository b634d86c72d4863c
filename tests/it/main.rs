//! drape's integration tests: one test binary (the library links once),
//! one module per subsystem, shared helpers in `common`.

mod common;

mod accuracy;
mod analysis;
mod auth;
mod cli;
mod collision;
mod contact;
mod fluid;
mod fuzz;
mod implicit;
mod install;
mod live;
mod parachute;
mod parachute_box;
mod physics;
#[cfg(feature = "rerun")]
mod rerun;
mod self_contact;
mod serve_collision;
mod server;
mod step_policy;
mod sweep;
