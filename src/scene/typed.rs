//! The validated scene: every value checked and in SI units, every vertex
//! set resolved. `validate` makes one from a `SceneFile`; `build` turns it
//! into a `World` and its `Stepper`.

use std::path::PathBuf;

use crate::collide::CollisionSpec;
use crate::fluid::coupling::{CanopyRoles, FluidSpec};
use crate::sim::Damping;
use crate::sim::drive::Drive;
use crate::sim::integrate::Scheme;
use crate::sim::mesh::Mesh;
use crate::sim::model::SpringModel;

/// How Δt was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DtChoice {
    Seconds(f64),
    /// Δt = omega_dt / ω_max.
    Auto {
        omega_dt: f64,
    },
    /// Scheme `"auto"`: cheapest scheme and Δt for a tolerance.
    Tolerance {
        tolerance: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Relax {
    Off,
    On {
        tolerance: Option<f64>,
        max_iters: usize,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Perturb {
    SineBump { amplitude: f64 },
    RadialBump { amplitude: f64 },
    Random { amplitude: f64, seed: u64 },
    Scale { factor: f64 },
}

/// A probe vertex whose trajectory is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Probe {
    pub name: String,
    pub vertex: u32,
}

/// A validated scene: every value checked, every vertex set resolved.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    pub description: String,
    /// The file it came from, if any.
    pub source: Option<PathBuf>,
    /// The mesh as built or loaded (rest configuration).
    pub mesh: Mesh,
    pub model: SpringModel,
    pub k: f64,
    pub m: f64,
    pub kappa: f64,
    pub rest_scale: f64,
    pub damping: Damping,
    pub drive: Drive,
    pub relax: Relax,
    pub perturb: Option<Perturb>,
    pub scheme: Scheme,
    pub dt: DtChoice,
    pub collision: Option<CollisionSpec>,
    /// Per-vertex mass multipliers (1 except line ends with a payload).
    pub mass_scale: Vec<f64>,
    /// Per-vertex damping multipliers (lines may differ from the canopy).
    pub kappa_scale: Vec<f64>,
    pub probes: Vec<Probe>,
    /// Simulated duration of a headless run, s.
    pub duration: f64,
    /// Output (frame) rate, frames per simulated second.
    pub fps: f64,
    /// Start positions differing from the rest mesh (a folded canopy).
    pub initial_positions: Option<Vec<f64>>,
    /// Parachute roles of the vertices (canopy meshes).
    pub canopy: Option<CanopyRoles>,
    /// The coupled flow (scenes with a `"fluid"` block).
    pub fluid: Option<FluidSpec>,
}
