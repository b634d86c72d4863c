//! The `"collision"` block: validation into `collide::CollisionSpec`.
//! Its messages say "finite and >= 0" (`docs/collision.md`) where the other
//! blocks say "a finite number >= 0".

use super::Ctx;
use crate::collide::{CollisionSpec, Obstacle, SelfCollisionSpec, Surface};
use crate::scene::SceneError;
pub use crate::scene::file::{CollisionFile, ObstacleFile};
use crate::sim::ParamRange;
use crate::sim::vec3::{cross, norm, scale};

/// A validation error inside the `collision` block.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionError {
    pub field: String,
    pub reason: String,
}

fn in_range(ctx: &Ctx, field: &str, range: ParamRange, v: f64) -> Result<f64, SceneError> {
    if range.admits(v) {
        Ok(v)
    } else {
        Err(ctx.err(field, format!("must be finite and {} (got {v})", range.bound())))
    }
}

fn non_negative(ctx: &Ctx, field: &str, v: f64) -> Result<f64, SceneError> {
    in_range(ctx, field, ParamRange::NonNegative, v)
}

fn positive(ctx: &Ctx, field: &str, v: f64) -> Result<f64, SceneError> {
    in_range(ctx, field, ParamRange::Positive, v)
}

fn unit_interval(ctx: &Ctx, field: &str, v: f64) -> Result<f64, SceneError> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(ctx.err(field, format!("must be in [0, 1] (got {v})")))
    }
}

fn normalized(ctx: &Ctx, field: &str, v: [f64; 3]) -> Result<[f64; 3], SceneError> {
    let v = ctx.finite3(field, v)?;
    let l = norm(v);
    if l == 0.0 || !l.is_finite() {
        return Err(ctx.err(field, "must not be zero"));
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

/// Validates a `"collision"` block on its own; fields are named inside it
/// (`thickness`, `obstacles[0].radius`).
pub fn validate(c: &CollisionFile) -> Result<CollisionSpec, CollisionError> {
    validate_in(&Ctx::new(""), c).map_err(|e| CollisionError {
        field: e.field,
        reason: e.reason,
    })
}

/// The block's defaults of every obstacle's surface, the obstacles, and
/// self-collision; `ctx` names the fields within the block.
pub(super) fn validate_in(ctx: &Ctx, c: &CollisionFile) -> Result<CollisionSpec, SceneError> {
    let defaults = Surface {
        thickness: non_negative(ctx, "thickness", c.thickness)?,
        friction: non_negative(ctx, "friction", c.friction)?,
        restitution: unit_interval(ctx, "restitution", c.restitution)?,
    };
    let mut obstacles = Vec::new();
    let mut surfaces = Vec::new();
    for (i, o) in c.obstacles.iter().enumerate() {
        surfaces.push(surface(ctx, i, o, &defaults)?);
        obstacles.push(obstacle(ctx, i, o)?);
    }
    let self_collision = if c.self_collision {
        Some(SelfCollisionSpec {
            thickness: positive(
                ctx,
                "self_thickness",
                c.self_thickness.unwrap_or(defaults.thickness),
            )?,
            friction: non_negative(ctx, "self_friction", c.self_friction.unwrap_or(defaults.friction))?,
        })
    } else {
        if c.self_thickness.is_some() || c.self_friction.is_some() {
            let field = if c.self_thickness.is_some() {
                "self_thickness"
            } else {
                "self_friction"
            };
            return Err(ctx.err(field, "only used with \"self_collision\": true"));
        }
        None
    };
    if c.edge_contact.is_some() && obstacles.is_empty() {
        return Err(ctx.err("edge_contact", "only used with \"obstacles\" (the list is empty)"));
    }
    Ok(CollisionSpec {
        edge_contact: c.edge_contact.unwrap_or(true),
        obstacles,
        surfaces,
        thickness: defaults.thickness,
        friction: defaults.friction,
        restitution: defaults.restitution,
        self_collision,
    })
}

/// Obstacle `i`'s surface: its own thickness, friction and restitution, or
/// the block's `defaults`.
fn surface(ctx: &Ctx, i: usize, o: &ObstacleFile, defaults: &Surface) -> Result<Surface, SceneError> {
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
    Ok(Surface {
        thickness: match th {
            Some(v) => non_negative(ctx, &f("thickness"), *v)?,
            None => defaults.thickness,
        },
        friction: match mu {
            Some(v) => non_negative(ctx, &f("friction"), *v)?,
            None => defaults.friction,
        },
        restitution: match e {
            Some(v) => unit_interval(ctx, &f("restitution"), *v)?,
            None => defaults.restitution,
        },
    })
}

/// Obstacle `i`'s shape.
fn obstacle(ctx: &Ctx, i: usize, o: &ObstacleFile) -> Result<Obstacle, SceneError> {
    let f = |s: &str| format!("obstacles[{i}].{s}");
    Ok(match o {
        ObstacleFile::Plane { point, normal, .. } => Obstacle::Plane {
            point: ctx.finite3(&f("point"), point.unwrap_or([0.0; 3]))?,
            normal: normalized(ctx, &f("normal"), normal.unwrap_or([0.0, 0.0, 1.0]))?,
        },
        ObstacleFile::Sphere { center, radius, .. } => Obstacle::Sphere {
            center: ctx.finite3(&f("center"), *center)?,
            radius: positive(ctx, &f("radius"), *radius)?,
        },
        ObstacleFile::Box {
            center,
            half_extents,
            axis,
            angle_deg,
            ..
        } => {
            let center = ctx.finite3(&f("center"), *center)?;
            let mut half = [0.0; 3];
            for k in 0..3 {
                half[k] = positive(ctx, &f("half_extents"), half_extents[k])?;
            }
            let axis = normalized(ctx, &f("axis"), axis.unwrap_or([0.0, 0.0, 1.0]))?;
            let angle = ctx.finite(&f("angle_deg"), angle_deg.unwrap_or(0.0))?;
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
            let center = ctx.finite3(&f("center"), *center)?;
            let a = positive(ctx, &f("semi_axes"), semi_axes[0])?;
            let b = positive(ctx, &f("semi_axes"), semi_axes[1])?;
            let height = positive(ctx, &f("height"), *height)?;
            let rim = non_negative(ctx, &f("rim_radius"), rim_radius.unwrap_or(0.0))?;
            // The rounded rim is an exact offset only below the ellipse's
            // smallest radius of curvature and half the height.
            let limit = (a.min(b).powi(2) / a.max(b)).min(height / 2.0);
            if rim >= limit {
                return Err(ctx.err(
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
    })
}
