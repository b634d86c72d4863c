//! Collision (SPEC §7): obstacles and the velocity response, applied between
//! steps (consistently with the impulse method: the response is an external
//! impulse). The scene schema for `"collision"` lives here with its validation.
//!
//! Response: a vertex closer than `thickness` to an obstacle is projected out
//! along the obstacle's normal; its normal velocity is reflected with
//! `restitution` (0 = inelastic) and its tangential velocity reduced by
//! Coulomb friction.

use serde::Deserialize;

use crate::sim::World;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionFile {
    #[serde(default)]
    pub obstacles: Vec<ObstacleFile>,
    /// Distance kept from obstacles, m.
    #[serde(default = "default_thickness")]
    pub thickness: f64,
    /// Coulomb friction coefficient μ.
    #[serde(default)]
    pub friction: f64,
    /// Normal restitution e in [0, 1].
    #[serde(default)]
    pub restitution: f64,
}

fn default_thickness() -> f64 {
    0.005
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleFile {
    /// Half-space below the plane through `point` with upward `normal`.
    Plane {
        #[serde(default)]
        point: Option<[f64; 3]>,
        #[serde(default)]
        normal: Option<[f64; 3]>,
    },
    Sphere {
        center: [f64; 3],
        radius: f64,
    },
}

/// A validated obstacle.
#[derive(Debug, Clone, PartialEq)]
pub enum Obstacle {
    Plane { point: [f64; 3], normal: [f64; 3] },
    Sphere { center: [f64; 3], radius: f64 },
}

/// Validated collision settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSpec {
    pub obstacles: Vec<Obstacle>,
    pub thickness: f64,
    pub friction: f64,
    pub restitution: f64,
}

/// A validation error inside the `collision` block.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionError {
    pub field: String,
    pub reason: String,
}

fn err(field: impl Into<String>, reason: impl Into<String>) -> CollisionError {
    CollisionError {
        field: field.into(),
        reason: reason.into(),
    }
}

fn finite3(field: &str, v: [f64; 3]) -> Result<[f64; 3], CollisionError> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(v)
    } else {
        Err(err(field, "every component must be finite"))
    }
}

pub fn validate(c: &CollisionFile) -> Result<CollisionSpec, CollisionError> {
    if !(c.thickness.is_finite() && c.thickness >= 0.0) {
        return Err(err(
            "thickness",
            format!("must be finite and >= 0 (got {})", c.thickness),
        ));
    }
    if !(c.friction.is_finite() && c.friction >= 0.0) {
        return Err(err(
            "friction",
            format!("must be finite and >= 0 (got {})", c.friction),
        ));
    }
    if !(c.restitution.is_finite() && (0.0..=1.0).contains(&c.restitution)) {
        return Err(err(
            "restitution",
            format!("must be in [0, 1] (got {})", c.restitution),
        ));
    }
    let mut obstacles = Vec::new();
    for (i, o) in c.obstacles.iter().enumerate() {
        let f = |s: &str| format!("obstacles[{i}].{s}");
        obstacles.push(match o {
            ObstacleFile::Plane { point, normal } => {
                let p = finite3(&f("point"), point.unwrap_or([0.0; 3]))?;
                let n = finite3(&f("normal"), normal.unwrap_or([0.0, 0.0, 1.0]))?;
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if l == 0.0 {
                    return Err(err(f("normal"), "must not be zero"));
                }
                Obstacle::Plane {
                    point: p,
                    normal: [n[0] / l, n[1] / l, n[2] / l],
                }
            }
            ObstacleFile::Sphere { center, radius } => {
                let c = finite3(&f("center"), *center)?;
                if !(radius.is_finite() && *radius > 0.0) {
                    return Err(err(f("radius"), format!("must be finite and > 0 (got {radius})")));
                }
                Obstacle::Sphere {
                    center: c,
                    radius: *radius,
                }
            }
        });
    }
    Ok(CollisionSpec {
        obstacles,
        thickness: c.thickness,
        friction: c.friction,
        restitution: c.restitution,
    })
}

impl Obstacle {
    /// Signed distance from `p` to the obstacle surface and the outward unit
    /// normal there.
    pub fn distance(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        match *self {
            Obstacle::Plane { point, normal } => {
                let d = (p[0] - point[0]) * normal[0]
                    + (p[1] - point[1]) * normal[1]
                    + (p[2] - point[2]) * normal[2];
                (d, normal)
            }
            Obstacle::Sphere { center, radius } => {
                let r = [p[0] - center[0], p[1] - center[1], p[2] - center[2]];
                let l = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
                if l == 0.0 {
                    (-radius, [0.0, 0.0, 1.0])
                } else {
                    (l - radius, [r[0] / l, r[1] / l, r[2] / l])
                }
            }
        }
    }
}

/// The collision stage: obstacles against vertices.
#[derive(Debug, Clone)]
pub struct Collider {
    pub spec: CollisionSpec,
    /// Contacts resolved by the last `apply`.
    pub last_contacts: usize,
}

impl Collider {
    pub fn new(spec: &CollisionSpec, _world: &World) -> Self {
        Self {
            spec: spec.clone(),
            last_contacts: 0,
        }
    }

    /// Resolves obstacle contacts of every moving vertex; returns how many.
    pub fn apply(&mut self, world: &mut World) -> usize {
        let n = world.n_verts();
        let th = self.spec.thickness;
        let mut contacts = 0;
        for i in 0..n {
            if world.topo.is_fixed[i] {
                continue;
            }
            for o in &self.spec.obstacles {
                let p = [
                    world.state.x[3 * i],
                    world.state.x[3 * i + 1],
                    world.state.x[3 * i + 2],
                ];
                let (d, nrm) = o.distance(p);
                if d >= th {
                    continue;
                }
                contacts += 1;
                for c in 0..3 {
                    world.state.x[3 * i + c] += (th - d) * nrm[c];
                }
                let w = [
                    world.state.w[3 * i],
                    world.state.w[3 * i + 1],
                    world.state.w[3 * i + 2],
                ];
                let vn = w[0] * nrm[0] + w[1] * nrm[1] + w[2] * nrm[2];
                if vn < 0.0 {
                    // Normal: reflect with restitution. Tangential: Coulomb.
                    let dvn = -(1.0 + self.spec.restitution) * vn;
                    let vt = [w[0] - vn * nrm[0], w[1] - vn * nrm[1], w[2] - vn * nrm[2]];
                    let vt_len = (vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2]).sqrt();
                    let scale = if vt_len > 0.0 {
                        (self.spec.friction * dvn / vt_len).min(1.0)
                    } else {
                        0.0
                    };
                    let dv = [
                        dvn * nrm[0] - scale * vt[0],
                        dvn * nrm[1] - scale * vt[1],
                        dvn * nrm[2] - scale * vt[2],
                    ];
                    world.add_external_velocity(i, dv);
                }
            }
        }
        self.last_contacts = contacts;
        contacts
    }
}

impl Obstacle {
    /// Short kind name for clients (`"plane"`, `"sphere"`, ...).
    pub fn kind_name(&self) -> &'static str {
        match self {
            Obstacle::Plane { .. } => "plane",
            Obstacle::Sphere { .. } => "sphere",
        }
    }

    /// A triangle mesh for display (browser, Rerun): positions and triangles.
    /// Planes are drawn as a 4 m square around their point.
    pub fn render_mesh(&self) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        match *self {
            Obstacle::Plane { point, normal } => {
                let a = if normal[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
                let d = a[0] * normal[0] + a[1] * normal[1] + a[2] * normal[2];
                let mut u = [a[0] - d * normal[0], a[1] - d * normal[1], a[2] - d * normal[2]];
                let l = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                u.iter_mut().for_each(|c| *c /= l);
                let v = [
                    normal[1] * u[2] - normal[2] * u[1],
                    normal[2] * u[0] - normal[0] * u[2],
                    normal[0] * u[1] - normal[1] * u[0],
                ];
                let h = 2.0;
                let corner = |s: f64, t: f64| {
                    [
                        (point[0] + h * (s * u[0] + t * v[0])) as f32,
                        (point[1] + h * (s * u[1] + t * v[1])) as f32,
                        (point[2] + h * (s * u[2] + t * v[2])) as f32,
                    ]
                };
                (
                    vec![corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)],
                    vec![[0, 1, 2], [0, 2, 3]],
                )
            }
            Obstacle::Sphere { center, radius } => {
                let (nu, nv) = (24usize, 12usize);
                let mut pos = Vec::new();
                let mut tri = Vec::new();
                for j in 0..=nv {
                    let th = std::f64::consts::PI * j as f64 / nv as f64;
                    for i in 0..nu {
                        let ph = std::f64::consts::TAU * i as f64 / nu as f64;
                        pos.push([
                            (center[0] + radius * th.sin() * ph.cos()) as f32,
                            (center[1] + radius * th.sin() * ph.sin()) as f32,
                            (center[2] + radius * th.cos()) as f32,
                        ]);
                    }
                }
                for j in 0..nv {
                    for i in 0..nu {
                        let a = (j * nu + i) as u32;
                        let b = (j * nu + (i + 1) % nu) as u32;
                        let c = ((j + 1) * nu + (i + 1) % nu) as u32;
                        let d = ((j + 1) * nu + i) as u32;
                        tri.push([a, d, c]);
                        tri.push([a, c, b]);
                    }
                }
                (pos, tri)
            }
        }
    }
}
