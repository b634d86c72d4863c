//! The raw scene format (`scenes/*.json`, contract in DESIGN.md): every
//! serde type of a scene file, as written, before any value is checked.
//! `validate` turns a `SceneFile` into a typed `Scene`; nothing outside
//! `scene/` derives `Deserialize` for the scene format.

use serde::Deserialize;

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
    pub collision: Option<CollisionFile>,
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
        /// `"diagonal"` (default: squares cut by one diagonal, the paper's
        /// regular triangulation) or `"equilateral"` (rows of equilateral
        /// triangles, side size[0]/cells[0]; size[1] must be
        /// cells[1] · side · √3/2).
        #[serde(default)]
        pattern: Option<String>,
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
    /// Pressure solve: `"fft"` (default, exact by fast transforms) or
    /// `"pcg"` (Jacobi-preconditioned CG to `pressure_tol`, the reference).
    #[serde(default)]
    pub pressure: Option<String>,
    #[serde(default)]
    pub pressure_tol: Option<f64>,
    #[serde(default)]
    pub viscous_tol: Option<f64>,
    #[serde(default)]
    pub max_cg_iters: Option<usize>,
    /// Buffer layer before each outflow face, in cells, where the flow is
    /// relaxed toward the stream so a wake leaves without reverse flow
    /// (default 0, off).
    #[serde(default)]
    pub outflow_buffer: Option<f64>,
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
    /// `"dashpot"` (default: zero for rigid motion and at rest) or `"paper"`
    /// (the paper's −κ v_s; `"internal"` is its older name).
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

/// The `"collision"` block (validated by `validate::collision`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionFile {
    #[serde(default)]
    pub obstacles: Vec<ObstacleFile>,
    /// Distance kept from obstacles, m (default 0.005; per obstacle overridable).
    #[serde(default = "default_thickness")]
    pub thickness: f64,
    /// Coulomb friction coefficient μ (default 0; per obstacle overridable).
    #[serde(default)]
    pub friction: f64,
    /// Normal restitution e in [0, 1] (default 0; per obstacle overridable).
    #[serde(default)]
    pub restitution: f64,
    /// Cloth against itself (default false).
    #[serde(default)]
    pub self_collision: bool,
    /// Cloth thickness h for self-collision, m (default: `thickness`). Keep it
    /// below about half the mesh spacing, or a flat sheet repels itself.
    #[serde(default)]
    pub self_thickness: Option<f64>,
    /// Cloth-on-cloth friction μ (default: `friction`).
    #[serde(default)]
    pub self_friction: Option<f64>,
    /// Edge and face contact against obstacles besides vertex contact
    /// (default true; only with obstacles): cloth edges against ridges and
    /// rims, face interiors against corners and tangent points.
    #[serde(default)]
    pub edge_contact: Option<bool>,
}

fn default_thickness() -> f64 {
    0.005
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleFile {
    /// Half-space below the plane through `point` (default origin) with
    /// upward `normal` (default +z).
    Plane {
        point: Option<[f64; 3]>,
        normal: Option<[f64; 3]>,
        thickness: Option<f64>,
        friction: Option<f64>,
        restitution: Option<f64>,
    },
    Sphere {
        center: [f64; 3],
        radius: f64,
        thickness: Option<f64>,
        friction: Option<f64>,
        restitution: Option<f64>,
    },
    /// A box of `half_extents` around `center`, turned by `angle_deg` about
    /// `axis` (default: axis-aligned; axis default +z).
    Box {
        center: [f64; 3],
        half_extents: [f64; 3],
        axis: Option<[f64; 3]>,
        angle_deg: Option<f64>,
        thickness: Option<f64>,
        friction: Option<f64>,
        restitution: Option<f64>,
    },
    /// An oval table top: the elliptic cylinder x²/a² + y²/b² ≤ 1 (semi-axes
    /// `semi_axes` = [a, b] along x and y, vertical axis z) whose top face is
    /// centred at `center` and which extends `height` below it; the top rim
    /// is rounded with `rim_radius` (default 0, a sharp rim).
    EllipticTable {
        center: [f64; 3],
        semi_axes: [f64; 2],
        height: f64,
        rim_radius: Option<f64>,
        thickness: Option<f64>,
        friction: Option<f64>,
        restitution: Option<f64>,
    },
}
