//! Scene files (`scenes/*.json`, contract in DESIGN.md): the raw serde schema
//! `SceneFile`, validation into a typed `Scene` (SI units, resolved vertex
//! sets, clear errors naming file, field and reason), and building the
//! `World` + `Stepper` with only the stages the scene uses.
//!
//! JSON shapes live here and in `server`; nothing in the numerical core
//! derives `Deserialize` or `Serialize`.

pub mod collision;

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::collide::{self, CollisionSpec};
use crate::fluid::canopy::{CircularCanopy, CrossCanopy, Parachute};
use crate::fluid::coupling::{CanopyRoles, FluidSpec, Substeps};
use crate::fluid::ib::IbParams;
use crate::fluid::{Advection, Boundary, DeltaKernel, FACE_NAMES, FluidParams, ViscosityScheme};
use crate::sim::analysis;
use crate::sim::drive::{Drive, Motion, Prescribed, VelocityField};
use crate::sim::integrate::Scheme;
use crate::sim::mesh::{self, Mesh, Plane};
use crate::sim::model::{SpringModel, Springs};
use crate::sim::{self, Damping, Params, Stepper, World};

/// A scene error: which file, which field (a JSON path), and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct SceneError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

// ---------------------------------------------------------------- raw schema

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub mesh: MeshFile,
    #[serde(default)]
    pub material: MaterialFile,
    #[serde(default)]
    pub pin: Option<PinFile>,
    #[serde(default)]
    pub initial: Option<InitialFile>,
    #[serde(default)]
    pub drive: Option<DriveFile>,
    #[serde(default)]
    pub integrator: Option<IntegratorFile>,
    #[serde(default)]
    pub collision: Option<collision::CollisionFile>,
    /// Incompressible flow around the surface, coupled by the impulse
    /// method (parachute scenes, `docs/fluid.md`).
    #[serde(default)]
    pub fluid: Option<FluidFile>,
    /// 1-D spring chains attached to surface vertices (suspension lines).
    #[serde(default)]
    pub lines: Vec<LinesFile>,
    #[serde(default)]
    pub probes: Vec<ProbeFile>,
    #[serde(default)]
    pub duration: Option<f64>,
    #[serde(default)]
    pub output: Option<OutputFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MeshFile {
    Grid {
        size: [f64; 2],
        cells: [usize; 2],
        #[serde(default)]
        plane: Option<String>,
    },
    Disk {
        radius: f64,
        rings: usize,
    },
    Cross {
        #[serde(default = "default_span")]
        span: f64,
        #[serde(default)]
        arm_width: Option<f64>,
        cells: usize,
    },
    Chain {
        start: [f64; 3],
        end: [f64; 3],
        segments: usize,
    },
    Obj {
        path: String,
    },
    /// A parachute: canopy (`shape` `"cross"` or `"circular"`), suspension
    /// lines and a payload vertex (`canopy` module).
    Canopy {
        shape: String,
        // cross
        #[serde(default)]
        span: Option<f64>,
        #[serde(default)]
        arm_width: Option<f64>,
        #[serde(default)]
        cells: Option<usize>,
        #[serde(default)]
        lines_per_arm: Option<usize>,
        // circular
        #[serde(default)]
        radius: Option<f64>,
        #[serde(default)]
        vent_radius: Option<f64>,
        #[serde(default)]
        gores: Option<usize>,
        #[serde(default)]
        cells_per_gore: Option<usize>,
        #[serde(default)]
        rings: Option<usize>,
        #[serde(default)]
        cap_height: Option<f64>,
        // both
        #[serde(default)]
        line_length: Option<f64>,
        #[serde(default)]
        line_segments: Option<usize>,
        /// Payload mass, kg (default: one point mass m).
        #[serde(default)]
        payload_mass: Option<f64>,
        /// κ multiplier of line and payload vertices (default 10: the
        /// paper's κ = 0.01 on lines against 0.001 on the canopy).
        #[serde(default)]
        line_kappa_scale: Option<f64>,
    },
}

/// `initial.fold` of a canopy mesh.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FoldFile {
    /// Cross canopy: arms folded down about the centre square by `angle` rad.
    Arms { angle: f64 },
    /// Circular canopy: the y < 0 half rolled over the other around a fold
    /// of radius `radius` m.
    Half { radius: f64 },
}

/// The `"fluid"` block: a wind-tunnel box of incompressible flow and the
/// immersed-boundary coupling (`fluid`, `ib`, `parachute` modules).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidFile {
    /// Cells along x, y, z.
    pub cells: [usize; 3],
    /// Cubic cell edge h, m.
    pub cell_size: f64,
    /// Minimum corner of the box, m (default: centred on the origin in x
    /// and y, z from −cells[2]·h/2).
    #[serde(default)]
    pub origin: Option<[f64; 3]>,
    /// ρ, kg/m³ (default 1.204, air).
    #[serde(default)]
    pub density: Option<f64>,
    /// ν, m²/s (default 1.516e-5, air).
    #[serde(default)]
    pub kinematic_viscosity: Option<f64>,
    /// `"implicit"` (default) or `"explicit"`.
    #[serde(default)]
    pub viscosity_scheme: Option<String>,
    /// Momentum advection: `"maccormack"` (default, limited MacCormack) or
    /// `"semi-lagrangian"` (plain, first order).
    #[serde(default)]
    pub advection: Option<String>,
    /// Wind-tunnel shorthand: inflow at z− blowing +z at this speed (m/s),
    /// outflow at z+, slip side walls (default 5). Not with `faces`.
    #[serde(default)]
    pub inflow_speed: Option<f64>,
    /// Per-face conditions (replaces the tunnel default).
    #[serde(default)]
    pub faces: Option<FacesFile>,
    /// Initial velocity of the box, m/s (default: the inflow velocity).
    #[serde(default)]
    pub initial_velocity: Option<[f64; 3]>,
    /// Courant number of the fluid step (default 1).
    #[serde(default)]
    pub cfl: Option<f64>,
    #[serde(default)]
    pub pressure_tol: Option<f64>,
    #[serde(default)]
    pub viscous_tol: Option<f64>,
    #[serde(default)]
    pub max_cg_iters: Option<usize>,
    /// Fabric sub-steps per fluid step: `"auto"` (default, the largest
    /// count with the fluid step inside its CFL limit) or a number.
    #[serde(default)]
    pub substeps: Option<SubstepsFile>,
    #[serde(default)]
    pub coupling: Option<CouplingFile>,
    /// Frame of the flow: `"tunnel"` (default: the box is at rest, the frame
    /// of the initial descent) or `"payload"` (a parachute's: before every
    /// fluid step the flow and the fabric are shifted by minus the payload's
    /// velocity along the stream, so the payload stays put and the inflow
    /// speed is its airspeed; needs a payload, an inflow face and no walls).
    #[serde(default)]
    pub frame: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum SubstepsFile {
    Count(u64),
    Auto(String),
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FacesFile {
    #[serde(default)]
    pub x_lo: Option<FaceFile>,
    #[serde(default)]
    pub x_hi: Option<FaceFile>,
    #[serde(default)]
    pub y_lo: Option<FaceFile>,
    #[serde(default)]
    pub y_hi: Option<FaceFile>,
    #[serde(default)]
    pub z_lo: Option<FaceFile>,
    #[serde(default)]
    pub z_hi: Option<FaceFile>,
}

/// `"wall"`, `"slip"`, `"outflow"` or `{"inflow": [u, v, w]}`.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum FaceFile {
    Named(String),
    Inflow(InflowFile),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InflowFile {
    pub inflow: [f64; 3],
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CouplingFile {
    /// Gauss–Seidel sweeps of the impulse exchange (default 16).
    #[serde(default)]
    pub sweeps: Option<usize>,
    /// Exchange–projection rounds per fluid step (default 1); more rounds
    /// enforce the normal-velocity condition on the projected flow.
    #[serde(default)]
    pub rounds: Option<usize>,
    /// Darcy permeability σ, m/(s·Pa) (default 0, impermeable).
    #[serde(default)]
    pub permeability: Option<f64>,
    /// Porosity as a textile air permeability: seepage `velocity` (m/s) at
    /// a pressure drop `pressure` (Pa), e.g. ASTM D737 at 125 Pa; σ = v / Δp.
    #[serde(default)]
    pub porosity: Option<PorosityFile>,
    /// Smoothed delta of the exchange stencils: `"peskin4"` (default) or
    /// `"roma3"` (3-point, a sharper interface).
    #[serde(default)]
    pub delta: Option<String>,
    /// Exchange the tangential impulse too, so the flow takes the surface's
    /// velocity along it (no-slip); default `false`, the paper's normal
    /// impulse only (free slip along the surface).
    #[serde(default)]
    pub no_slip: Option<bool>,
    /// Added mass of the fabric sub-steps, as the thickness (in fluid
    /// cells) of the air layer that moves with each canopy vertex normal to
    /// the canopy: m_a = added_mass · ρ · A_vertex · h (default 0, off).
    /// See `fluid::coupling::Coupling::fabric_step_done`.
    #[serde(default)]
    pub added_mass: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PorosityFile {
    pub velocity: f64,
    pub pressure: f64,
}

fn default_span() -> f64 {
    1.27
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialFile {
    #[serde(default = "default_model")]
    pub model: String,
    pub k: f64,
    pub m: f64,
    #[serde(default)]
    pub kappa: f64,
    #[serde(default = "one")]
    pub rest_scale: f64,
    /// `"internal"` (the paper's −κ v_s, default) or `"dashpot"`.
    #[serde(default)]
    pub damping: Option<String>,
}

impl Default for MaterialFile {
    fn default() -> Self {
        Self {
            model: default_model(),
            k: 1000.0,
            m: 0.625,
            kappa: 0.0,
            rest_scale: 1.0,
            damping: None,
        }
    }
}

fn default_model() -> String {
    "fabric".into()
}
fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinFile {
    #[serde(default)]
    pub boundary: bool,
    #[serde(default)]
    pub edge: Option<EdgeList>,
    #[serde(default)]
    pub vertices: Vec<i64>,
    #[serde(default)]
    pub corners: bool,
    /// Every vertex (a surface held rigidly in a flow; needs `"fluid"`).
    #[serde(default)]
    pub all: bool,
}

/// One edge name or a list of them.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum EdgeList {
    One(String),
    Many(Vec<String>),
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialFile {
    #[serde(default)]
    pub relax: Option<RelaxFile>,
    #[serde(default)]
    pub perturb: Option<PerturbFile>,
    #[serde(default)]
    pub velocity: Option<[f64; 3]>,
    /// Folded start of a canopy mesh (rest lengths stay those of the
    /// unfolded canopy).
    #[serde(default)]
    pub fold: Option<FoldFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum RelaxFile {
    Flag(bool),
    Options {
        #[serde(default)]
        tolerance: Option<f64>,
        #[serde(default)]
        max_iters: Option<usize>,
    },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PerturbFile {
    /// z += A sin(π (x − x_min)/L_x) sin(π (y − y_min)/L_y) over the bounding box.
    SineBump { amplitude: f64 },
    /// z += A cos(π r / (2 R)) about the bounding box centre (disks).
    RadialBump { amplitude: f64 },
    /// Uniform random displacement in [−A, A]³ per moving vertex.
    Random {
        amplitude: f64,
        #[serde(default)]
        seed: u64,
    },
    /// Homogeneous scaling of the positions about the centroid by `factor`
    /// (1.5 = 50 % strain on every spring).
    Scale { factor: f64 },
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveFile {
    #[serde(default)]
    pub gravity: Option<[f64; 3]>,
    #[serde(default)]
    pub velocity_field: Option<FieldFile>,
    #[serde(default)]
    pub edge_force: Vec<EdgeForceFile>,
    #[serde(default)]
    pub point_force: Vec<PointForceFile>,
    #[serde(default)]
    pub prescribed: Vec<PrescribedFile>,
    /// Linear air drag coefficient c, 1/s (external force −c m v).
    #[serde(default)]
    pub air_drag: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FieldFile {
    Uniform {
        velocity: [f64; 3],
    },
    Parabolic {
        v0: f64,
        #[serde(default)]
        center: Option<[f64; 3]>,
        #[serde(default)]
        direction: Option<[f64; 3]>,
        /// `"edges_faster"` (v0 r², the paper's caption) or `"center_faster"`
        /// (v0 (R² − r²), the paper's text).
        #[serde(default = "default_form")]
        form: String,
        #[serde(default)]
        radius: Option<f64>,
        #[serde(default)]
        until: Option<f64>,
    },
}

fn default_form() -> String {
    "edges_faster".into()
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeForceFile {
    pub edge: String,
    /// Total force on the edge, N, shared equally among its vertices.
    pub force: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointForceFile {
    pub vertex: VertexRef,
    pub force: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrescribedFile {
    #[serde(default)]
    pub edge: Option<String>,
    #[serde(default)]
    pub vertices: Vec<i64>,
    #[serde(default)]
    pub velocity: Option<[f64; 3]>,
    #[serde(default)]
    pub amplitude: Option<[f64; 3]>,
    #[serde(default)]
    pub frequency: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegratorFile {
    #[serde(default = "default_scheme")]
    pub scheme: String,
    #[serde(default)]
    pub dt: Option<DtFile>,
    #[serde(default)]
    pub omega_dt: Option<f64>,
    #[serde(default)]
    pub tolerance: Option<f64>,
}

fn default_scheme() -> String {
    "rk4".into()
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum DtFile {
    Seconds(f64),
    Auto(String),
}

/// A vertex by index, or `"nearest"` to a point (`at`).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum VertexRef {
    Index(i64),
    Nearest(String),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeFile {
    pub vertex: VertexRef,
    #[serde(default)]
    pub at: Option<[f64; 3]>,
    #[serde(default)]
    pub name: Option<String>,
}

/// A bundle of straight spring chains from surface vertices to one shared
/// end vertex at `to` (a payload), each of `segments` springs. `from` is a
/// list of vertex indices or `"boundary"`; `mass_scale` multiplies the end
/// vertex's mass (a heavy payload).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinesFile {
    pub from: LineFrom,
    pub to: [f64; 3],
    pub segments: usize,
    #[serde(default)]
    pub end_mass_scale: Option<f64>,
    /// Damping multiplier of the line vertices (the paper: κ = 0.01 on lines
    /// against 0.001 on the canopy, i.e. 10).
    #[serde(default)]
    pub kappa_scale: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum LineFrom {
    Vertices(Vec<i64>),
    Named(String),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputFile {
    #[serde(default = "default_fps")]
    pub fps: f64,
}

fn default_fps() -> f64 {
    60.0
}

// ---------------------------------------------------------------- typed scene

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

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0 (got {v})")))
        }
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number >= 0 (got {v})")))
        }
    }

    fn finite3(&self, field: &str, v: [f64; 3]) -> Result<[f64; 3], SceneError> {
        if v.iter().all(|c| c.is_finite()) {
            Ok(v)
        } else {
            Err(self.err(field, "every component must be finite"))
        }
    }
}

/// Reads and validates a scene file.
pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| SceneError {
        file: file.clone(),
        field: "(file)".into(),
        reason: format!("cannot read: {e}"),
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut scene = parse_str(&text, &file, &base)?;
    scene.source = Some(path.to_path_buf());
    Ok(scene)
}

/// Parses and validates scene JSON; `file` names it in errors and `base` is
/// the folder OBJ paths are relative to.
pub fn parse_str(text: &str, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let raw: SceneFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        SceneError {
            file: file.to_string(),
            field: if path == "." || path.is_empty() {
                "(root)".into()
            } else {
                path
            },
            reason: clean_serde_message(&inner.to_string()),
        }
    })?;
    validate(raw, file, base)
}

/// Parses from a JSON value (inline scenes over REST).
pub fn from_value(value: serde_json::Value, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let raw: SceneFile = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        SceneError {
            file: file.to_string(),
            field: if path == "." { "(root)".into() } else { path },
            reason: clean_serde_message(&e.into_inner().to_string()),
        }
    })?;
    validate(raw, file, base)
}

fn clean_serde_message(s: &str) -> String {
    // serde_json appends " at line L column C"; keep it, it helps in files.
    s.to_string()
}

fn parse_plane(ctx: &Ctx, p: &Option<String>) -> Result<Plane, SceneError> {
    match p.as_deref() {
        None | Some("xy") => Ok(Plane::Xy),
        Some("xz") => Ok(Plane::Xz),
        Some(o) => Err(ctx.err("mesh.plane", format!("unknown plane '{o}' (expected xy or xz)"))),
    }
}

/// A canopy mesh as generated, with what the fold and the roles need.
struct CanopyBuilt {
    chute: Parachute,
    shape: CanopyShape,
    payload_mass: Option<f64>,
    line_kappa_scale: f64,
}

enum CanopyShape {
    Cross(CrossCanopy),
    Circular(CircularCanopy),
}

/// Builds a `"canopy"` mesh; fields that do not belong to the shape are errors.
fn build_canopy(ctx: &Ctx, m: &MeshFile) -> Result<CanopyBuilt, SceneError> {
    let MeshFile::Canopy {
        shape,
        span,
        arm_width,
        cells,
        lines_per_arm,
        radius,
        vent_radius,
        gores,
        cells_per_gore,
        rings,
        cap_height,
        line_length,
        line_segments,
        payload_mass,
        line_kappa_scale,
    } = m
    else {
        unreachable!("build_canopy is called for canopy meshes only")
    };
    let pos = |field: &str, v: Option<f64>| -> Result<Option<f64>, SceneError> {
        v.map(|v| ctx.positive(&format!("mesh.{field}"), v)).transpose()
    };
    let count = |field: &str, v: Option<usize>, max: usize| -> Result<Option<usize>, SceneError> {
        match v {
            Some(n) if n < 1 || n > max => Err(ctx.err(
                format!("mesh.{field}"),
                format!("must be between 1 and {max} (got {n})"),
            )),
            o => Ok(o),
        }
    };
    let not_for = |field: &str, given: bool, shape: &str| -> Result<(), SceneError> {
        if given {
            Err(ctx.err(
                format!("mesh.{field}"),
                format!("does not apply to shape \"{shape}\""),
            ))
        } else {
            Ok(())
        }
    };
    let map = |e: mesh::MeshError| ctx.err(format!("mesh.{}", e.field), e.reason);
    let line_length = pos("line_length", *line_length)?;
    let line_segments = count("line_segments", *line_segments, 1000)?;
    let payload_mass = pos("payload_mass", *payload_mass)?;
    let line_kappa_scale = match line_kappa_scale {
        Some(v) => ctx.non_negative("mesh.line_kappa_scale", *v)?,
        None => 10.0,
    };
    let (chute, shape) = match shape.as_str() {
        "cross" => {
            for (f, g) in [
                ("radius", radius.is_some()),
                ("vent_radius", vent_radius.is_some()),
                ("gores", gores.is_some()),
                ("cells_per_gore", cells_per_gore.is_some()),
                ("rings", rings.is_some()),
                ("cap_height", cap_height.is_some()),
            ] {
                not_for(f, g, "cross")?;
            }
            let d = CrossCanopy::default();
            let span = pos("span", *span)?.unwrap_or(d.span);
            let c = CrossCanopy {
                span,
                arm_width: pos("arm_width", *arm_width)?.unwrap_or(span / 3.0),
                cells: count("cells", *cells, 400)?.unwrap_or(d.cells),
                lines_per_arm: count("lines_per_arm", *lines_per_arm, 100)?.unwrap_or(d.lines_per_arm),
                line_length: line_length.unwrap_or(d.line_length),
                line_segments: line_segments.unwrap_or(d.line_segments),
            };
            if c.arm_width >= c.span {
                return Err(ctx.err("mesh.arm_width", "must be smaller than span"));
            }
            (c.build().map_err(map)?, CanopyShape::Cross(c))
        }
        "circular" => {
            for (f, g) in [
                ("span", span.is_some()),
                ("arm_width", arm_width.is_some()),
                ("cells", cells.is_some()),
                ("lines_per_arm", lines_per_arm.is_some()),
            ] {
                not_for(f, g, "circular")?;
            }
            let d = CircularCanopy::default();
            let c = CircularCanopy {
                radius: pos("radius", *radius)?.unwrap_or(d.radius),
                vent_radius: pos("vent_radius", *vent_radius)?.unwrap_or(d.vent_radius),
                gores: count("gores", *gores, 200)?.unwrap_or(d.gores),
                cells_per_gore: count("cells_per_gore", *cells_per_gore, 50)?.unwrap_or(d.cells_per_gore),
                rings: count("rings", *rings, 200)?.unwrap_or(d.rings),
                cap_height: match cap_height {
                    Some(h) => ctx.non_negative("mesh.cap_height", *h)?,
                    None => d.cap_height,
                },
                line_length: line_length.unwrap_or(d.line_length),
                line_segments: line_segments.unwrap_or(d.line_segments),
            };
            (c.build().map_err(map)?, CanopyShape::Circular(c))
        }
        o => {
            return Err(ctx.err(
                "mesh.shape",
                format!("unknown canopy shape '{o}' (expected cross or circular)"),
            ));
        }
    };
    Ok(CanopyBuilt {
        chute,
        shape,
        payload_mass,
        line_kappa_scale,
    })
}

fn build_mesh(ctx: &Ctx, m: &MeshFile, base: &Path) -> Result<(Mesh, Plane), SceneError> {
    let map = |e: mesh::MeshError| {
        let field = if e.field.starts_with("mesh") {
            e.field.clone()
        } else {
            format!("mesh: {}", e.field)
        };
        ctx.err(field, e.reason)
    };
    const MAX_VERTS: usize = 4_000_000;
    let (mesh, plane) = match m {
        MeshFile::Grid { size, cells, plane } => {
            if (cells[0] + 1).saturating_mul(cells[1] + 1) > MAX_VERTS {
                return Err(ctx.err("mesh.cells", format!("more than {MAX_VERTS} vertices")));
            }
            let plane = parse_plane(ctx, plane)?;
            (
                mesh::grid(size[0], size[1], cells[0], cells[1], plane).map_err(map)?,
                plane,
            )
        }
        MeshFile::Disk { radius, rings } => {
            if *rings > 1000 {
                return Err(ctx.err("mesh.rings", "at most 1000 rings"));
            }
            (mesh::disk(*radius, *rings).map_err(map)?, Plane::Xy)
        }
        MeshFile::Cross {
            span,
            arm_width,
            cells,
        } => {
            if *cells > 2000 {
                return Err(ctx.err("mesh.cells", "at most 2000 cells per span"));
            }
            let w = arm_width.unwrap_or(span / 3.0);
            (mesh::cross(*span, w, *cells).map_err(map)?, Plane::Xy)
        }
        MeshFile::Chain { start, end, segments } => {
            if *segments > MAX_VERTS {
                return Err(ctx.err("mesh.segments", format!("at most {MAX_VERTS}")));
            }
            ctx.finite3("mesh.start", *start)?;
            ctx.finite3("mesh.end", *end)?;
            (mesh::chain(*start, *end, *segments).map_err(map)?, Plane::Xy)
        }
        MeshFile::Obj { path } => {
            let p = Path::new(path);
            if p.is_absolute()
                || p.components()
                    .any(|c| matches!(c, std::path::Component::ParentDir))
            {
                return Err(ctx.err(
                    "mesh.path",
                    "must be a relative path inside the scene's folder (no '..', not absolute)",
                ));
            }
            let full = base.join(p);
            let text = std::fs::read_to_string(&full)
                .map_err(|e| ctx.err("mesh.path", format!("cannot read '{}': {e}", full.display())))?;
            let mesh = mesh::parse_obj(&text).map_err(|e| {
                ctx.err(
                    "mesh.path",
                    format!("{}: {}: {}", full.display(), e.field, e.reason),
                )
            })?;
            (mesh, Plane::Xy)
        }
        MeshFile::Canopy { .. } => (build_canopy(ctx, m)?.chute.mesh, Plane::Xy),
    };
    mesh.validate().map_err(map)?;
    if mesh.n_verts() < 3 && !matches!(m, MeshFile::Chain { .. }) {
        return Err(ctx.err("mesh", "too small: needs at least 3 vertices"));
    }
    Ok((mesh, plane))
}

/// Vertices along a named edge of the bounding box (within 1e-9 of it),
/// in the sheet's own axes: for an `xz` sheet "top"/"bottom" are z max/min.
fn edge_vertices(
    ctx: &Ctx,
    field: &str,
    mesh: &Mesh,
    plane: Plane,
    name: &str,
) -> Result<Vec<u32>, SceneError> {
    let (lo, hi) = mesh.bounds();
    let vert_axis = match plane {
        Plane::Xy => 1,
        Plane::Xz => 2,
    };
    let (axis, target) = match name {
        "top" => (vert_axis, hi[vert_axis]),
        "bottom" => (vert_axis, lo[vert_axis]),
        "left" => (0, lo[0]),
        "right" => (0, hi[0]),
        o => {
            return Err(ctx.err(
                field,
                format!("unknown edge '{o}' (expected top, bottom, left or right)"),
            ));
        }
    };
    let span = (hi[axis] - lo[axis]).abs().max(1e-300);
    let tol = 1e-9 * span.max(1.0);
    let v: Vec<u32> = (0..mesh.n_verts() as u32)
        .filter(|&i| (mesh.positions[3 * i as usize + axis] - target).abs() <= tol)
        .collect();
    if v.is_empty() {
        return Err(ctx.err(field, format!("edge '{name}' names no vertex")));
    }
    Ok(v)
}

fn vertex_index(ctx: &Ctx, field: &str, mesh: &Mesh, i: i64) -> Result<u32, SceneError> {
    if i < 0 || i as usize >= mesh.n_verts() {
        return Err(ctx.err(
            field,
            format!("vertex {i} does not exist (mesh has {} vertices)", mesh.n_verts()),
        ));
    }
    Ok(i as u32)
}

fn nearest_vertex(mesh: &Mesh, p: [f64; 3]) -> u32 {
    let mut best = (f64::INFINITY, 0u32);
    for i in 0..mesh.n_verts() {
        let q = mesh.pos(i);
        let d = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
        if d < best.0 {
            best = (d, i as u32);
        }
    }
    best.1
}

fn resolve_vertex(
    ctx: &Ctx,
    field: &str,
    mesh: &Mesh,
    v: &VertexRef,
    at: Option<[f64; 3]>,
) -> Result<u32, SceneError> {
    match v {
        VertexRef::Index(i) => vertex_index(ctx, field, mesh, *i),
        VertexRef::Nearest(s) if s == "nearest" => {
            let Some(at) = at else {
                return Err(ctx.err(field, "\"nearest\" needs an 'at' point [x, y, z]"));
            };
            ctx.finite3(field, at)?;
            Ok(nearest_vertex(mesh, at))
        }
        VertexRef::Nearest(s) => Err(ctx.err(
            field,
            format!("expected a vertex index or \"nearest\", got \"{s}\""),
        )),
    }
}

fn validate(raw: SceneFile, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let ctx = Ctx { file };
    if raw.name.trim().is_empty() {
        return Err(ctx.err("name", "must not be empty"));
    }
    let canopy_built = match &raw.mesh {
        MeshFile::Canopy { .. } => Some(build_canopy(&ctx, &raw.mesh)?),
        _ => None,
    };
    let (mut mesh, plane) = match &canopy_built {
        Some(c) => (c.chute.mesh.clone(), Plane::Xy),
        None => build_mesh(&ctx, &raw.mesh, base)?,
    };
    let n_surface = mesh.n_verts();
    let mut mass_scale = Vec::new();
    let mut kappa_scale = Vec::new();
    for (li, l) in raw.lines.iter().enumerate() {
        let field = format!("lines[{li}]");
        let from: Vec<u32> = match &l.from {
            LineFrom::Named(s) if s == "boundary" => mesh.boundary_vertices(),
            LineFrom::Named(s) => {
                return Err(ctx.err(
                    format!("{field}.from"),
                    format!("expected vertex indices or \"boundary\", got \"{s}\""),
                ));
            }
            LineFrom::Vertices(v) => {
                let mut out = Vec::new();
                for (j, &i) in v.iter().enumerate() {
                    if i < 0 || i as usize >= n_surface {
                        return Err(ctx.err(
                            format!("{field}.from[{j}]"),
                            format!("vertex {i} does not exist (surface has {n_surface} vertices)"),
                        ));
                    }
                    out.push(i as u32);
                }
                out
            }
        };
        if from.is_empty() {
            return Err(ctx.err(format!("{field}.from"), "names no vertex"));
        }
        if l.segments < 1 || l.segments > 10_000 {
            return Err(ctx.err(format!("{field}.segments"), "must be between 1 and 10000"));
        }
        let to = ctx.finite3(&format!("{field}.to"), l.to)?;
        let end_scale = match l.end_mass_scale {
            Some(v) => ctx.positive(&format!("{field}.end_mass_scale"), v)?,
            None => 1.0,
        };
        let ks = match l.kappa_scale {
            Some(v) => ctx.non_negative(&format!("{field}.kappa_scale"), v)?,
            None => 1.0,
        };
        // The shared end vertex.
        let end = mesh.n_verts() as u32;
        mesh.positions.extend_from_slice(&to);
        mass_scale.resize(mesh.n_verts(), 1.0);
        kappa_scale.resize(mesh.n_verts(), 1.0);
        mass_scale[end as usize] = end_scale;
        kappa_scale[end as usize] = ks;
        for &f in &from {
            let a = mesh.pos(f as usize);
            let mut verts = vec![f];
            for sidx in 1..l.segments {
                let t = sidx as f64 / l.segments as f64;
                let v = mesh.n_verts() as u32;
                for c in 0..3 {
                    mesh.positions.push(a[c] + t * (to[c] - a[c]));
                }
                mass_scale.push(1.0);
                kappa_scale.push(ks);
                verts.push(v);
            }
            verts.push(end);
            mesh.curves.push(mesh::Curve { verts });
        }
    }
    if !raw.lines.is_empty() {
        mesh.validate()
            .map_err(|e| ctx.err(format!("lines: {}", e.field), e.reason))?;
    }
    mass_scale.resize(mesh.n_verts(), 1.0);
    kappa_scale.resize(mesh.n_verts(), 1.0);
    let mat = &raw.material;
    let model = SpringModel::from_name(&mat.model).ok_or_else(|| {
        ctx.err(
            "material.model",
            format!(
                "unknown model '{}' (expected linear, fabric, bending or choi-ko)",
                mat.model
            ),
        )
    })?;
    let k = ctx.positive("material.k", mat.k)?;
    let m = ctx.positive("material.m", mat.m)?;
    let kappa = ctx.non_negative("material.kappa", mat.kappa)?;
    let rest_scale = ctx.positive("material.rest_scale", mat.rest_scale)?;
    // Canopy roles: a heavy payload, more damping on the lines (SPEC §8.6).
    let canopy = canopy_built.as_ref().map(|c| {
        let ch = &c.chute;
        if let Some(pm) = c.payload_mass {
            mass_scale[ch.payload as usize] = pm / m;
        }
        for v in ch.canopy_verts..ch.mesh.n_verts() {
            kappa_scale[v] = c.line_kappa_scale;
        }
        CanopyRoles {
            canopy_verts: ch.canopy_verts,
            lines: ch.lines.clone(),
            payload: ch.payload,
            line_lengths: ch.line_lengths.clone(),
        }
    });
    let damping = match mat.damping.as_deref() {
        None | Some("internal") => Damping::Internal,
        Some("dashpot") => Damping::Dashpot,
        Some(o) => {
            return Err(ctx.err(
                "material.damping",
                format!("unknown damping '{o}' (expected internal or dashpot)"),
            ));
        }
    };

    // Pins.
    let mut pinned: Vec<u32> = Vec::new();
    if let Some(pin) = &raw.pin {
        if pin.all {
            if raw.fluid.is_none() {
                return Err(ctx.err(
                    "pin.all",
                    "pins every vertex: only a surface held in a \"fluid\" may",
                ));
            }
            pinned.extend(0..mesh.n_verts() as u32);
        }
        if pin.boundary {
            let b = mesh.boundary_vertices();
            if b.is_empty() {
                return Err(ctx.err("pin.boundary", "the mesh has no boundary vertices"));
            }
            pinned.extend(b);
        }
        if let Some(edges) = &pin.edge {
            let names: Vec<String> = match edges {
                EdgeList::One(s) => vec![s.clone()],
                EdgeList::Many(v) => v.clone(),
            };
            for n in names {
                pinned.extend(edge_vertices(&ctx, "pin.edge", &mesh, plane, &n)?);
            }
        }
        for (i, &v) in pin.vertices.iter().enumerate() {
            pinned.push(vertex_index(&ctx, &format!("pin.vertices[{i}]"), &mesh, v)?);
        }
        if pin.corners {
            let (lo, hi) = mesh.bounds();
            let (a0, a1) = match plane {
                Plane::Xy => (0, 1),
                Plane::Xz => (0, 2),
            };
            for cx in [lo[a0], hi[a0]] {
                for cy in [lo[a1], hi[a1]] {
                    let mut p = [0.0; 3];
                    p[a0] = cx;
                    p[a1] = cy;
                    pinned.push(nearest_vertex(&mesh, p));
                }
            }
        }
    }
    pinned.sort_unstable();
    pinned.dedup();

    // Drive.
    let mut drive = Drive {
        pinned: pinned.clone(),
        ..Default::default()
    };
    if let Some(d) = &raw.drive {
        if let Some(g) = d.gravity {
            let g = ctx.finite3("drive.gravity", g)?;
            if g != [0.0; 3] {
                drive.gravity = Some(g);
            }
        }
        if let Some(f) = &d.velocity_field {
            drive.field = Some(match f {
                FieldFile::Uniform { velocity } => VelocityField::Uniform {
                    velocity: ctx.finite3("drive.velocity_field.velocity", *velocity)?,
                },
                FieldFile::Parabolic {
                    v0,
                    center,
                    direction,
                    form,
                    radius,
                    until,
                } => {
                    if !v0.is_finite() {
                        return Err(ctx.err("drive.velocity_field.v0", "must be finite"));
                    }
                    let (lo, hi) = mesh.bounds();
                    let c = center.unwrap_or([
                        (lo[0] + hi[0]) / 2.0,
                        (lo[1] + hi[1]) / 2.0,
                        (lo[2] + hi[2]) / 2.0,
                    ]);
                    ctx.finite3("drive.velocity_field.center", c)?;
                    let d = direction.unwrap_or([0.0, 0.0, 1.0]);
                    ctx.finite3("drive.velocity_field.direction", d)?;
                    let dn = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    if dn == 0.0 {
                        return Err(ctx.err("drive.velocity_field.direction", "must not be zero"));
                    }
                    let center_faster = match form.as_str() {
                        "edges_faster" => false,
                        "center_faster" => true,
                        o => {
                            return Err(ctx.err(
                                "drive.velocity_field.form",
                                format!("unknown form '{o}' (expected edges_faster or center_faster)"),
                            ));
                        }
                    };
                    let default_r = ((hi[0] - lo[0]).max(hi[1] - lo[1])) / 2.0 * std::f64::consts::SQRT_2;
                    let r = match radius {
                        Some(r) => ctx.positive("drive.velocity_field.radius", *r)?,
                        None => default_r,
                    };
                    let until = match until {
                        Some(u) => ctx.positive("drive.velocity_field.until", *u)?,
                        None => f64::INFINITY,
                    };
                    VelocityField::Parabolic {
                        v0: *v0,
                        center: c,
                        direction: [d[0] / dn, d[1] / dn, d[2] / dn],
                        center_faster,
                        radius: r,
                        until,
                    }
                }
            });
        }
        if let Some(c) = d.air_drag {
            let c = ctx.non_negative("drive.air_drag", c)?;
            if c > 0.0 {
                drive.air_drag = Some(c);
            }
        }
        for (i, ef) in d.edge_force.iter().enumerate() {
            let field = format!("drive.edge_force[{i}]");
            let f = ctx.finite3(&format!("{field}.force"), ef.force)?;
            let verts = edge_vertices(&ctx, &format!("{field}.edge"), &mesh, plane, &ef.edge)?;
            let share = 1.0 / verts.len() as f64;
            for v in verts {
                if !pinned.contains(&v) {
                    drive.loads.push((v, [f[0] * share, f[1] * share, f[2] * share]));
                }
            }
        }
        for (i, pf) in d.point_force.iter().enumerate() {
            let field = format!("drive.point_force[{i}]");
            let f = ctx.finite3(&format!("{field}.force"), pf.force)?;
            let v = resolve_vertex(&ctx, &format!("{field}.vertex"), &mesh, &pf.vertex, None)?;
            drive.loads.push((v, f));
        }
        for (i, pr) in d.prescribed.iter().enumerate() {
            let field = format!("drive.prescribed[{i}]");
            let mut verts = Vec::new();
            if let Some(e) = &pr.edge {
                verts.extend(edge_vertices(&ctx, &format!("{field}.edge"), &mesh, plane, e)?);
            }
            for (j, &v) in pr.vertices.iter().enumerate() {
                verts.push(vertex_index(&ctx, &format!("{field}.vertices[{j}]"), &mesh, v)?);
            }
            if verts.is_empty() {
                return Err(ctx.err(field, "names no vertex (give 'edge' or 'vertices')"));
            }
            let motion = match (pr.velocity, pr.amplitude, pr.frequency) {
                (Some(v), None, None) => Motion::Velocity(ctx.finite3(&format!("{field}.velocity"), v)?),
                (None, Some(a), Some(f)) => Motion::Oscillate {
                    amplitude: ctx.finite3(&format!("{field}.amplitude"), a)?,
                    frequency: ctx.positive(&format!("{field}.frequency"), f)?,
                },
                _ => {
                    return Err(ctx.err(
                        field,
                        "give either 'velocity' or both 'amplitude' and 'frequency'",
                    ));
                }
            };
            verts.sort_unstable();
            verts.dedup();
            verts.retain(|v| !pinned.contains(v));
            drive.prescribed.push(Prescribed { verts, motion });
        }
    }

    // Initial state options.
    let mut relax = Relax::Off;
    let mut perturb = None;
    let mut initial_positions: Option<Vec<f64>> = None;
    if let Some(init) = &raw.initial {
        if let Some(r) = &init.relax {
            relax = match r {
                RelaxFile::Flag(false) => Relax::Off,
                RelaxFile::Flag(true) => Relax::On {
                    tolerance: None,
                    max_iters: 50_000,
                },
                RelaxFile::Options { tolerance, max_iters } => Relax::On {
                    tolerance: match tolerance {
                        Some(t) => Some(ctx.positive("initial.relax.tolerance", *t)?),
                        None => None,
                    },
                    max_iters: max_iters.unwrap_or(50_000).min(10_000_000),
                },
            };
        }
        if let Some(p) = &init.perturb {
            perturb = Some(match p {
                PerturbFile::SineBump { amplitude } => Perturb::SineBump {
                    amplitude: finite(&ctx, "initial.perturb.amplitude", *amplitude)?,
                },
                PerturbFile::RadialBump { amplitude } => Perturb::RadialBump {
                    amplitude: finite(&ctx, "initial.perturb.amplitude", *amplitude)?,
                },
                PerturbFile::Random { amplitude, seed } => Perturb::Random {
                    amplitude: ctx.non_negative("initial.perturb.amplitude", *amplitude)?,
                    seed: *seed,
                },
                PerturbFile::Scale { factor } => Perturb::Scale {
                    factor: ctx.positive("initial.perturb.factor", *factor)?,
                },
            });
        }
        if let Some(v) = init.velocity {
            drive.initial_velocity = Some(ctx.finite3("initial.velocity", v)?);
        }
        if let Some(f) = &init.fold {
            let Some(c) = &canopy_built else {
                return Err(ctx.err("initial.fold", "needs a \"canopy\" mesh"));
            };
            let folded = match (f, &c.shape) {
                (FoldFile::Arms { angle }, CanopyShape::Cross(cc)) => {
                    if !angle.is_finite() {
                        return Err(ctx.err("initial.fold.angle", "must be finite"));
                    }
                    cc.folded(&c.chute, *angle)
                }
                (FoldFile::Half { radius }, CanopyShape::Circular(cc)) => {
                    if !radius.is_finite() {
                        return Err(ctx.err("initial.fold.radius", "must be finite"));
                    }
                    cc.half_folded(&c.chute, *radius)
                }
                (FoldFile::Arms { .. }, _) => {
                    return Err(ctx.err("initial.fold.kind", "\"arms\" folds a cross canopy only"));
                }
                (FoldFile::Half { .. }, _) => {
                    return Err(ctx.err("initial.fold.kind", "\"half\" folds a circular canopy only"));
                }
            };
            let mut x = folded.map_err(|e| {
                let f = match e.field.as_str() {
                    "fold_radius" => "radius",
                    o => o,
                };
                ctx.err(format!("initial.fold.{f}"), e.reason)
            })?;
            // Scene lines hung on the canopy keep their generated positions.
            x.extend_from_slice(&mesh.positions[x.len()..]);
            initial_positions = Some(x);
        }
    }
    if relax != Relax::Off && initial_positions.is_some() {
        return Err(ctx.err("initial.relax", "cannot be combined with initial.fold"));
    }

    // Integrator.
    let (scheme, dt) = match &raw.integrator {
        None => (
            Scheme::Rk4,
            DtChoice::Auto {
                omega_dt: analysis::default_omega_dt(Scheme::Rk4),
            },
        ),
        Some(i) => {
            if i.scheme == "auto" {
                let tol = match i.tolerance {
                    Some(t) => ctx.positive("integrator.tolerance", t)?,
                    None => 1e-6,
                };
                if i.dt.is_some() {
                    return Err(ctx.err("integrator.dt", "scheme \"auto\" chooses Δt itself; remove dt"));
                }
                (Scheme::Rk4, DtChoice::Tolerance { tolerance: tol })
            } else {
                let scheme = Scheme::from_name(&i.scheme).ok_or_else(|| {
                    ctx.err(
                        "integrator.scheme",
                        format!(
                            "unknown scheme '{}' (expected auto, {})",
                            i.scheme,
                            Scheme::names()
                        ),
                    )
                })?;
                let omega_dt = match i.omega_dt {
                    Some(h) => ctx.positive("integrator.omega_dt", h)?,
                    None => analysis::default_omega_dt(scheme),
                };
                let dt = match &i.dt {
                    None => DtChoice::Auto { omega_dt },
                    Some(DtFile::Auto(s)) if s == "auto" => DtChoice::Auto { omega_dt },
                    Some(DtFile::Auto(s)) => {
                        return Err(ctx.err(
                            "integrator.dt",
                            format!("expected a number of seconds or \"auto\", got \"{s}\""),
                        ));
                    }
                    Some(DtFile::Seconds(s)) => DtChoice::Seconds(ctx.positive("integrator.dt", *s)?),
                };
                if let Some(t) = i.tolerance {
                    let t = ctx.positive("integrator.tolerance", t)?;
                    if scheme != Scheme::Rk45 {
                        return Err(
                            ctx.err("integrator.tolerance", "only used by scheme \"auto\" or \"rk45\"")
                        );
                    }
                    let _ = t;
                }
                (scheme, dt)
            }
        }
    };

    let collision = match &raw.collision {
        None => None,
        Some(c) => {
            Some(collision::validate(c).map_err(|e| ctx.err(format!("collision.{}", e.field), e.reason))?)
        }
    };
    let fluid = match &raw.fluid {
        None => None,
        Some(f) => Some(validate_fluid(&ctx, f, &mesh, canopy.as_ref())?),
    };

    let mut probes = Vec::new();
    for (i, p) in raw.probes.iter().enumerate() {
        let v = resolve_vertex(&ctx, &format!("probes[{i}].vertex"), &mesh, &p.vertex, p.at)?;
        probes.push(Probe {
            name: p.name.clone().unwrap_or_else(|| format!("probe{i}")),
            vertex: v,
        });
    }
    let duration = match raw.duration {
        Some(d) => ctx.positive("duration", d)?,
        None => 10.0,
    };
    let fps = match &raw.output {
        Some(o) => {
            let f = ctx.positive("output.fps", o.fps)?;
            if f > 10_000.0 {
                return Err(ctx.err("output.fps", "at most 10000"));
            }
            f
        }
        None => 60.0,
    };
    let n_moving = (0..mesh.n_verts() as u32)
        .filter(|v| pinned.binary_search(v).is_err())
        .count();
    // A surface held rigidly in a stream is a valid scene: the flow moves.
    if n_moving == 0 && fluid.is_none() {
        return Err(ctx.err("pin", "pins every vertex: nothing can move"));
    }

    Ok(Scene {
        name: raw.name,
        description: raw.description,
        source: None,
        mesh,
        model,
        k,
        m,
        kappa,
        rest_scale,
        damping,
        drive,
        relax,
        perturb,
        scheme,
        dt,
        collision,
        mass_scale,
        kappa_scale,
        probes,
        duration,
        fps,
        initial_positions,
        canopy,
        fluid,
    })
}

fn face_name(ctx: &Ctx, field: &str, f: &FaceFile) -> Result<Boundary, SceneError> {
    match f {
        FaceFile::Named(s) => match s.as_str() {
            "wall" => Ok(Boundary::Wall),
            "slip" => Ok(Boundary::Slip),
            "outflow" => Ok(Boundary::Outflow),
            o => Err(ctx.err(
                field,
                format!("unknown face '{o}' (expected wall, slip, outflow or {{\"inflow\": [u, v, w]}})"),
            )),
        },
        FaceFile::Inflow(i) => Ok(Boundary::Inflow(
            ctx.finite3(&format!("{field}.inflow"), i.inflow)?,
        )),
    }
}

/// Validates the `"fluid"` block into solver and coupling parameters.
fn validate_fluid(
    ctx: &Ctx,
    f: &FluidFile,
    mesh: &Mesh,
    canopy: Option<&CanopyRoles>,
) -> Result<FluidSpec, SceneError> {
    let d = FluidParams::default();
    let h = ctx.positive("fluid.cell_size", f.cell_size)?;
    if f.cells.contains(&0) {
        return Err(ctx.err("fluid.cells", "needs at least 1 cell along each axis"));
    }
    // A scene file must not be able to ask for gigabytes: 256³ cells at most.
    const MAX_SCENE_CELLS: usize = 1 << 24;
    if f.cells
        .iter()
        .try_fold(1usize, |a, &n| a.checked_mul(n))
        .is_none_or(|t| t > MAX_SCENE_CELLS)
    {
        return Err(ctx.err("fluid.cells", format!("more than {MAX_SCENE_CELLS} cells")));
    }
    let origin = match f.origin {
        Some(o) => ctx.finite3("fluid.origin", o)?,
        None => [
            -(f.cells[0] as f64) * h / 2.0,
            -(f.cells[1] as f64) * h / 2.0,
            -(f.cells[2] as f64) * h / 2.0,
        ],
    };
    let viscosity_scheme = match f.viscosity_scheme.as_deref() {
        None | Some("implicit") => ViscosityScheme::Implicit,
        Some("explicit") => ViscosityScheme::Explicit,
        Some(o) => {
            return Err(ctx.err(
                "fluid.viscosity_scheme",
                format!("unknown scheme '{o}' (expected implicit or explicit)"),
            ));
        }
    };
    let advection = match f.advection.as_deref() {
        None => d.advection,
        Some("maccormack") => Advection::MacCormack,
        Some("semi-lagrangian") => Advection::SemiLagrangian,
        Some(o) => {
            return Err(ctx.err(
                "fluid.advection",
                format!("unknown scheme '{o}' (expected maccormack or semi-lagrangian)"),
            ));
        }
    };
    let faces = match (&f.faces, f.inflow_speed) {
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                "fluid.inflow_speed",
                "give either inflow_speed (the z wind tunnel) or faces, not both",
            ));
        }
        (Some(ff), None) => {
            let given = [&ff.x_lo, &ff.x_hi, &ff.y_lo, &ff.y_hi, &ff.z_lo, &ff.z_hi];
            let mut faces = [Boundary::Slip; 6];
            for (i, g) in given.iter().enumerate() {
                match g {
                    Some(face) => faces[i] = face_name(ctx, &format!("fluid.faces.{}", FACE_NAMES[i]), face)?,
                    None => {
                        return Err(ctx.err(
                            format!("fluid.faces.{}", FACE_NAMES[i]),
                            "missing (give all six faces)",
                        ));
                    }
                }
            }
            faces
        }
        (None, speed) => {
            let u = match speed {
                Some(s) => finite(ctx, "fluid.inflow_speed", s)?,
                None => 5.0,
            };
            let mut faces = d.faces;
            faces[crate::fluid::Z_LO] = Boundary::Inflow([0.0, 0.0, u]);
            faces
        }
    };
    let inflow = crate::fluid::inflow_of(&faces);
    let initial_velocity = match f.initial_velocity {
        Some(v) => ctx.finite3("fluid.initial_velocity", v)?,
        None => inflow.unwrap_or([0.0; 3]),
    };
    let params = FluidParams {
        cells: f.cells,
        cell_size: h,
        origin,
        density: match f.density {
            Some(v) => ctx.positive("fluid.density", v)?,
            None => d.density,
        },
        kinematic_viscosity: match f.kinematic_viscosity {
            Some(v) => ctx.non_negative("fluid.kinematic_viscosity", v)?,
            None => d.kinematic_viscosity,
        },
        viscosity_scheme,
        advection,
        faces,
        initial_velocity,
        cfl: f.cfl.unwrap_or(d.cfl),
        pressure_tol: f.pressure_tol.unwrap_or(d.pressure_tol),
        viscous_tol: f.viscous_tol.unwrap_or(d.viscous_tol),
        max_cg_iters: match f.max_cg_iters {
            Some(n) if n > 100_000 => return Err(ctx.err("fluid.max_cg_iters", "at most 100000")),
            Some(n) => n,
            None => d.max_cg_iters,
        },
    };
    params
        .validate()
        .map_err(|e| ctx.err(format!("fluid.{}", e.field), e.reason))?;
    let substeps = match &f.substeps {
        None => Substeps::Auto,
        Some(SubstepsFile::Auto(s)) if s == "auto" => Substeps::Auto,
        Some(SubstepsFile::Auto(s)) => {
            return Err(ctx.err(
                "fluid.substeps",
                format!("expected a count or \"auto\", got \"{s}\""),
            ));
        }
        Some(SubstepsFile::Count(n)) if *n < 1 || *n > 1_000_000 => {
            return Err(ctx.err(
                "fluid.substeps",
                format!("must be between 1 and 1000000 (got {n})"),
            ));
        }
        Some(SubstepsFile::Count(n)) => Substeps::Fixed(*n),
    };
    let c = f.coupling.clone().unwrap_or_default();
    let permeability = match (c.permeability, &c.porosity) {
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                "fluid.coupling.porosity",
                "give either permeability or porosity, not both",
            ));
        }
        (Some(p), None) => ctx.non_negative("fluid.coupling.permeability", p)?,
        (None, Some(p)) => {
            ctx.non_negative("fluid.coupling.porosity.velocity", p.velocity)?
                / ctx.positive("fluid.coupling.porosity.pressure", p.pressure)?
        }
        (None, None) => 0.0,
    };
    let kernel = match c.delta.as_deref() {
        None | Some("peskin4") => DeltaKernel::Peskin4,
        Some("roma3") => DeltaKernel::Roma3,
        Some(o) => {
            return Err(ctx.err(
                "fluid.coupling.delta",
                format!("unknown delta '{o}' (expected peskin4 or roma3)"),
            ));
        }
    };
    let ib = IbParams {
        permeability,
        sweeps: c.sweeps.unwrap_or(IbParams::default().sweeps),
        kernel,
        no_slip: c.no_slip.unwrap_or(false),
    };
    ib.validate()
        .map_err(|e| ctx.err(format!("fluid.coupling.{}", e.field), e.reason))?;
    let added_mass = match c.added_mass {
        None => 0.0,
        Some(a) if a.is_finite() && (0.0..=100.0).contains(&a) => a,
        Some(a) => {
            return Err(ctx.err(
                "fluid.coupling.added_mass",
                format!("must be a number of cells between 0 and 100 (got {a})"),
            ));
        }
    };
    let rounds = match c.rounds {
        None => 1,
        Some(r) if (1..=20).contains(&r) => r,
        Some(r) => {
            return Err(ctx.err(
                "fluid.coupling.rounds",
                format!("must be between 1 and 20 (got {r})"),
            ));
        }
    };
    // Coupled: the canopy of a parachute, else every vertex on a triangle
    // (scene lines are 1-D and left out).
    let coupled: Vec<u32> = match canopy {
        Some(c) => (0..c.canopy_verts as u32).collect(),
        None => {
            let mut on = vec![false; mesh.n_verts()];
            for t in &mesh.triangles {
                for &v in t {
                    on[v as usize] = true;
                }
            }
            (0..mesh.n_verts() as u32).filter(|&v| on[v as usize]).collect()
        }
    };
    if coupled.is_empty() {
        return Err(ctx.err(
            "fluid",
            "the mesh has no surface (triangles) to couple to the flow",
        ));
    }
    let follow = match f.frame.as_deref() {
        None | Some("tunnel") => None,
        Some("payload") => {
            let Some(c) = canopy else {
                return Err(ctx.err(
                    "fluid.frame",
                    "'payload' needs a parachute (mesh.kind 'canopy') with a payload",
                ));
            };
            let Some(stream) = params.inflow_velocity().filter(|v| v.iter().any(|&x| x != 0.0)) else {
                return Err(ctx.err(
                    "fluid.frame",
                    "'payload' needs an inflow face with a non-zero velocity",
                ));
            };
            params.check_frame_shift(stream).map_err(|e| {
                ctx.err(
                    "fluid.frame",
                    format!(
                        "'payload' is not allowed with face {}: {}",
                        e.field.trim_start_matches("faces."),
                        e.reason
                    ),
                )
            })?;
            Some(c.payload)
        }
        Some(o) => {
            return Err(ctx.err(
                "fluid.frame",
                format!("unknown frame '{o}' (expected tunnel or payload)"),
            ));
        }
    };
    Ok(FluidSpec {
        params,
        ib,
        rounds,
        substeps,
        coupled,
        added_mass,
        follow,
    })
}

fn finite(ctx: &Ctx, field: &str, v: f64) -> Result<f64, SceneError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ctx.err(field, format!("must be finite (got {v})")))
    }
}

/// The result of building: the world, its stepper, and what the build
/// measured (relaxation residual, Δt choice).
#[derive(Debug)]
pub struct Built {
    pub world: World,
    pub stepper: Stepper,
    /// Largest residual force after `initial.relax`, N (None when off).
    pub relax_residual: Option<f64>,
    /// The collision stage, when the scene has one.
    pub collider: Option<collide::Collider>,
}

/// Perturbs positions per SPEC / DESIGN (`sine_bump` etc.).
pub fn apply_perturb(fixed: &[bool], x: &mut [f64], p: &Perturb) {
    let (lo, hi) = mesh::bounds_of(x);
    let n = x.len() / 3;
    match *p {
        Perturb::SineBump { amplitude } => {
            let (lx, ly) = ((hi[0] - lo[0]).max(1e-300), (hi[1] - lo[1]).max(1e-300));
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                let sx = (std::f64::consts::PI * (x[3 * i] - lo[0]) / lx).sin();
                let sy = (std::f64::consts::PI * (x[3 * i + 1] - lo[1]) / ly).sin();
                x[3 * i + 2] += amplitude * sx * sy;
            }
        }
        Perturb::RadialBump { amplitude } => {
            let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
            let r_max = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0).max(1e-300);
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                let r = ((x[3 * i] - c[0]).powi(2) + (x[3 * i + 1] - c[1]).powi(2)).sqrt();
                x[3 * i + 2] += amplitude * (std::f64::consts::FRAC_PI_2 * (r / r_max).min(1.0)).cos();
            }
        }
        Perturb::Random { amplitude, seed } => {
            let mut s = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407)
                | 1;
            for i in 0..n {
                for c in 0..3 {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    let r = (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
                    if !fixed[i] {
                        x[3 * i + c] += amplitude * r;
                    }
                }
            }
        }
        Perturb::Scale { factor } => {
            let mut c = [0.0; 3];
            for i in 0..n {
                for k in 0..3 {
                    c[k] += x[3 * i + k] / n as f64;
                }
            }
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                for k in 0..3 {
                    x[3 * i + k] = c[k] + factor * (x[3 * i + k] - c[k]);
                }
            }
        }
    }
}

/// Builds the world: springs from the mesh as built (times `rest_scale`),
/// then `relax`, then `perturb`, then ω_max and Δt.
pub fn build(scene: &Scene) -> Built {
    let edges = scene.mesh.unique_edges();
    let springs = Springs::from_rest(&edges, &scene.mesh.positions, scene.rest_scale);
    let params = Params {
        model: scene.model,
        k: scene.k,
        m: scene.m,
        kappa: scene.kappa,
        dt: 1e-3,
        scheme: scene.scheme,
    };
    let x0 = scene
        .initial_positions
        .clone()
        .unwrap_or_else(|| scene.mesh.positions.clone());
    // ω_max (a Lanczos run) is measured once, for the state the run starts
    // from; relaxation needs it before it starts too.
    let mut world = World::new_unanalysed(scene.mesh.clone(), springs, scene.drive.clone(), params, x0);
    world.damping = scene.damping;
    if scene
        .mass_scale
        .iter()
        .chain(&scene.kappa_scale)
        .any(|&v| v != 1.0)
    {
        world.set_scales(scene.mass_scale.clone(), scene.kappa_scale.clone());
    }
    let mut relax_residual = None;
    if let Relax::On { tolerance, max_iters } = &scene.relax {
        world.refresh_omega();
        let tol = tolerance.unwrap_or(1e-9 * scene.k * world.topo.mean_rest_len.max(1e-12));
        relax_residual = Some(sim::relax(&mut world, tol, *max_iters));
    }
    if let Some(p) = &scene.perturb {
        let mut x = world.state.x.clone();
        apply_perturb(&world.topo.is_fixed, &mut x, p);
        world.set_initial_positions_unanalysed(x);
    }
    world.refresh_omega();
    let omega = world.omega_max();
    let (scheme, dt) = match scene.dt {
        DtChoice::Seconds(s) => (scene.scheme, s),
        DtChoice::Auto { omega_dt } => (scene.scheme, auto_dt(omega_dt, omega)),
        DtChoice::Tolerance { tolerance } => {
            let (s, h) = choose_for_tolerance(tolerance);
            (s, auto_dt(h, omega))
        }
    };
    let mut p = world.params();
    p.scheme = scheme;
    p.dt = dt;
    world.set_params_unchecked(p);
    let collider = scene
        .collision
        .as_ref()
        .map(|c| collide::Collider::new(c, &world));
    let stepper = Stepper::new(&world);
    Built {
        world,
        stepper,
        relax_residual,
        collider,
    }
}

fn auto_dt(omega_dt: f64, omega: f64) -> f64 {
    if omega > 0.0 && omega.is_finite() {
        omega_dt / omega
    } else {
        1e-3
    }
}

/// Work–precision fits `error ≈ C (ωΔt)^p` of the fixed-step schemes, from
/// `drape bench work-precision` on the drum (t = 1 s) and the wrinkle
/// (t = 0.5 s) scenes (docs/analysis.md), with the largest ωΔt of the sweep
/// that was stable on the drum. Euler, symplectic Euler and implicit Euler are never
/// cheaper at any tolerance below 1e-2, and rk45's error is set by its own
/// tolerance rather than by Δt, so they are not candidates.
struct WpFit {
    scheme: Scheme,
    evals_per_step: f64,
    /// (C, p) on the drum and on the wrinkle.
    fits: [(f64, f64); 2],
    /// Largest ωΔt measured stable on the drum.
    stable: f64,
}

const WP_FITS: [WpFit; 4] = [
    WpFit {
        scheme: Scheme::Heun,
        evals_per_step: 2.0,
        fits: [(5.243e-2, 1.99), (2.468e-5, 2.29)],
        stable: 0.8,
    },
    WpFit {
        scheme: Scheme::Rk4,
        evals_per_step: 4.0,
        fits: [(8.437e-4, 3.69), (6.067e-8, 3.80)],
        stable: 2.4,
    },
    WpFit {
        scheme: Scheme::Verlet,
        evals_per_step: 1.0,
        fits: [(1.252e-2, 1.97), (1.295e-4, 1.00)],
        stable: 1.8,
    },
    WpFit {
        scheme: Scheme::Yoshida4,
        evals_per_step: 3.0,
        fits: [(9.142e-3, 3.81), (8.473e-4, 1.00)],
        stable: 1.2,
    },
];

/// Scheme `"auto"`: the cheapest scheme and ωΔt reaching `tolerance`
/// (relative position error over the run), from the work–precision
/// measurements (`WP_FITS`, docs/analysis.md). Per scheme the step is the
/// smaller of the two scenes' ωΔt = (tol / C)^(1/p), kept inside the
/// measured stable range; the cost is force evaluations per unit ωt,
/// evals_per_step / ωΔt. At 1e-6 this is RK4 at ωΔt ≈ 0.16.
pub fn choose_for_tolerance(tolerance: f64) -> (Scheme, f64) {
    let tol = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        1e-6
    };
    let mut best = (Scheme::Rk4, 0.1, f64::INFINITY);
    for f in &WP_FITS {
        let h = f
            .fits
            .iter()
            .map(|&(c, p)| (tol / c).powf(1.0 / p))
            .fold(f64::INFINITY, f64::min)
            .clamp(1e-3, f.stable);
        let cost = f.evals_per_step / h;
        if cost < best.2 {
            best = (f.scheme, h, cost);
        }
    }
    (best.0, best.1)
}
