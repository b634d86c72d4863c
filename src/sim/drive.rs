//! External drives of the impulse method (SPEC §3): the prescribed external
//! velocity field, constant external forces (gravity, edge and point loads),
//! pinned and prescribed vertices.
//!
//! The internal (spring) velocity is v_s = w − u(t), where `w` is the
//! integrated velocity (everything but the prescribed field) and
//! u_i(t) = u0_i + a_ext,i (t − t0) is the velocity the external impulses alone
//! have given vertex i: the initial velocity, gravity, loads and, when coupled,
//! fluid impulses. Damping −κ v_s acts on v_s only, so a cloth carried by a
//! uniform field or falling freely is not slowed.

/// A prescribed external velocity field v_e(x, t) (SPEC §3, §8.4).
#[derive(Debug, Clone, PartialEq)]
pub enum VelocityField {
    /// v_e = velocity everywhere, m/s.
    Uniform { velocity: [f64; 3] },
    /// v_e = v0 · s(r) · direction, with r the distance from `center` in the
    /// plane normal to `direction`: s = r² (`edges_faster`, the paper's
    /// caption v0 (x² + y²)) or s = R² − r² (`center_faster`, the paper's
    /// text); active while t < `until` (s).
    Parabolic {
        v0: f64,
        center: [f64; 3],
        direction: [f64; 3],
        center_faster: bool,
        radius: f64,
        until: f64,
    },
}

impl VelocityField {
    #[inline]
    pub fn at(&self, x: &[f64], t: f64) -> [f64; 3] {
        match *self {
            Self::Uniform { velocity } => velocity,
            Self::Parabolic {
                v0,
                center,
                direction,
                center_faster,
                radius,
                until,
            } => {
                if t >= until {
                    return [0.0; 3];
                }
                let r = [x[0] - center[0], x[1] - center[1], x[2] - center[2]];
                let along = r[0] * direction[0] + r[1] * direction[1] + r[2] * direction[2];
                let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2] - along * along;
                let s = if center_faster { radius * radius - r2 } else { r2 };
                [
                    v0 * s * direction[0],
                    v0 * s * direction[1],
                    v0 * s * direction[2],
                ]
            }
        }
    }
}

/// Prescribed motion of a vertex set (a boundary condition).
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Constant velocity, m/s.
    Velocity([f64; 3]),
    /// x(t) = x0 + amplitude sin(2π frequency t); velocity is its derivative.
    Oscillate { amplitude: [f64; 3], frequency: f64 },
}

impl Motion {
    #[inline]
    pub fn velocity(&self, t: f64) -> [f64; 3] {
        match *self {
            Self::Velocity(v) => v,
            Self::Oscillate { amplitude, frequency } => {
                let w = std::f64::consts::TAU * frequency;
                let c = w * (w * t).cos();
                [amplitude[0] * c, amplitude[1] * c, amplitude[2] * c]
            }
        }
    }
}

/// Vertices driven by a prescribed motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Prescribed {
    pub verts: Vec<u32>,
    pub motion: Motion,
}

/// Everything external acting on the fabric, resolved to vertices.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Drive {
    /// Uniform gravitational acceleration, m/s²; `None` when zero.
    pub gravity: Option<[f64; 3]>,
    /// Constant forces on vertices (N), as (vertex, force): edge and point loads.
    pub loads: Vec<(u32, [f64; 3])>,
    /// The prescribed external velocity field.
    pub field: Option<VelocityField>,
    /// Uniform initial velocity given to every free vertex (an external
    /// impulse at t = 0, so it is not damped), m/s.
    pub initial_velocity: Option<[f64; 3]>,
    /// Pinned (fixed) vertices.
    pub pinned: Vec<u32>,
    /// Vertices with prescribed motion.
    pub prescribed: Vec<Prescribed>,
    /// Linear air drag c (1/s): an external force −c m w per vertex, w the
    /// velocity relative to the prescribed field (still air when there is
    /// none). `None` when zero.
    pub air_drag: Option<f64>,
}

impl Drive {
    /// True when any constant external force acts (gravity or loads).
    pub fn has_forces(&self) -> bool {
        self.gravity.is_some() || !self.loads.is_empty()
    }
}
