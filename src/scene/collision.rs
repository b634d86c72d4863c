//! The scene format's `"collision"` block: its serde schema and its
//! validation into `collide::CollisionSpec`.

use serde::Deserialize;

use crate::collide::{CollisionSpec, Obstacle, SelfCollisionSpec, Surface};
use crate::sim::vec3::{cross, norm, scale};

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

fn non_negative(field: &str, v: f64) -> Result<f64, CollisionError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(err(field, format!("must be finite and >= 0 (got {v})")))
    }
}

fn positive(field: &str, v: f64) -> Result<f64, CollisionError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(err(field, format!("must be finite and > 0 (got {v})")))
    }
}

fn unit_interval(field: &str, v: f64) -> Result<f64, CollisionError> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(err(field, format!("must be in [0, 1] (got {v})")))
    }
}

fn normalized(field: &str, v: [f64; 3]) -> Result<[f64; 3], CollisionError> {
    let v = finite3(field, v)?;
    let l = norm(v);
    if l == 0.0 || !l.is_finite() {
        return Err(err(field, "must not be zero"));
    }
    Ok(scale(v, 1.0 / l))
}

/// Box axes (columns of the rotation by `angle` rad about unit `k`, Rodrigues).
fn rotation_axes(k: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let mut axes = [[0.0; 3]; 3];
    for (i, axis) in axes.iter_mut().enumerate() {
        let mut e = [0.0; 3];
        e[i] = 1.0;
        let kx = cross(k, e);
        for j in 0..3 {
            axis[j] = e[j] * c + s * kx[j] + (1.0 - c) * k[j] * k[i];
        }
    }
    axes
}

pub fn validate(c: &CollisionFile) -> Result<CollisionSpec, CollisionError> {
    let thickness = non_negative("thickness", c.thickness)?;
    let friction = non_negative("friction", c.friction)?;
    let restitution = unit_interval("restitution", c.restitution)?;
    let mut obstacles = Vec::new();
    let mut surfaces = Vec::new();
    for (i, o) in c.obstacles.iter().enumerate() {
        let f = |s: &str| format!("obstacles[{i}].{s}");
        let (th, mu, e) = match o {
            ObstacleFile::Plane {
                thickness,
                friction,
                restitution,
                ..
            }
            | ObstacleFile::Sphere {
                thickness,
                friction,
                restitution,
                ..
            }
            | ObstacleFile::Box {
                thickness,
                friction,
                restitution,
                ..
            }
            | ObstacleFile::EllipticTable {
                thickness,
                friction,
                restitution,
                ..
            } => (thickness, friction, restitution),
        };
        surfaces.push(Surface {
            thickness: match th {
                Some(v) => non_negative(&f("thickness"), *v)?,
                None => thickness,
            },
            friction: match mu {
                Some(v) => non_negative(&f("friction"), *v)?,
                None => friction,
            },
            restitution: match e {
                Some(v) => unit_interval(&f("restitution"), *v)?,
                None => restitution,
            },
        });
        obstacles.push(match o {
            ObstacleFile::Plane { point, normal, .. } => Obstacle::Plane {
                point: finite3(&f("point"), point.unwrap_or([0.0; 3]))?,
                normal: normalized(&f("normal"), normal.unwrap_or([0.0, 0.0, 1.0]))?,
            },
            ObstacleFile::Sphere { center, radius, .. } => Obstacle::Sphere {
                center: finite3(&f("center"), *center)?,
                radius: positive(&f("radius"), *radius)?,
            },
            ObstacleFile::Box {
                center,
                half_extents,
                axis,
                angle_deg,
                ..
            } => {
                let center = finite3(&f("center"), *center)?;
                let mut half = [0.0; 3];
                for k in 0..3 {
                    half[k] = positive(&f("half_extents"), half_extents[k])?;
                }
                let axis = normalized(&f("axis"), axis.unwrap_or([0.0, 0.0, 1.0]))?;
                let angle = angle_deg.unwrap_or(0.0);
                if !angle.is_finite() {
                    return Err(err(f("angle_deg"), format!("must be finite (got {angle})")));
                }
                Obstacle::Box {
                    center,
                    half_extents: half,
                    axes: rotation_axes(axis, angle.to_radians()),
                }
            }
            ObstacleFile::EllipticTable {
                center,
                semi_axes,
                height,
                rim_radius,
                ..
            } => {
                let center = finite3(&f("center"), *center)?;
                let a = positive(&f("semi_axes"), semi_axes[0])?;
                let b = positive(&f("semi_axes"), semi_axes[1])?;
                let height = positive(&f("height"), *height)?;
                let rim = non_negative(&f("rim_radius"), rim_radius.unwrap_or(0.0))?;
                // The rounded rim is an exact offset only below the ellipse's
                // smallest radius of curvature and half the height.
                let limit = (a.min(b).powi(2) / a.max(b)).min(height / 2.0);
                if rim >= limit {
                    return Err(err(
                        f("rim_radius"),
                        format!("must be < min(b²/a, height/2) = {limit} (got {rim})"),
                    ));
                }
                Obstacle::EllipticTable {
                    center,
                    semi_axes: [a, b],
                    height,
                    rim_radius: rim,
                }
            }
        });
    }
    let self_collision = if c.self_collision {
        Some(SelfCollisionSpec {
            thickness: positive("self_thickness", c.self_thickness.unwrap_or(thickness))?,
            friction: non_negative("self_friction", c.self_friction.unwrap_or(friction))?,
        })
    } else {
        if c.self_thickness.is_some() || c.self_friction.is_some() {
            let field = if c.self_thickness.is_some() {
                "self_thickness"
            } else {
                "self_friction"
            };
            return Err(err(field, "only used with \"self_collision\": true"));
        }
        None
    };
    Ok(CollisionSpec {
        obstacles,
        surfaces,
        thickness,
        friction,
        restitution,
        self_collision,
    })
}
