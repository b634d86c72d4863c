//! The `"drive"` block: gravity, a carrying velocity field, air drag, edge
//! and point loads, prescribed motion (the impulse method's external terms).

use super::Ctx;
use super::vertices::{edge_vertices, resolve_vertex, vertex_index};
use crate::scene::SceneError;
use crate::scene::file::{DriveFile, FieldFile, PrescribedFile};
use crate::sim::drive::{Drive, Motion, Prescribed, VelocityField};
use crate::sim::mesh::{Mesh, Plane};

/// The drive of the scene; `pinned` (sorted) takes no loads and no
/// prescribed motion.
pub(super) fn validate(
    ctx: &Ctx,
    d: Option<&DriveFile>,
    mesh: &Mesh,
    plane: Plane,
    pinned: &[u32],
) -> Result<Drive, SceneError> {
    let mut drive = Drive {
        pinned: pinned.to_vec(),
        ..Default::default()
    };
    let Some(d) = d else {
        return Ok(drive);
    };
    if let Some(g) = d.gravity {
        let g = ctx.finite3("drive.gravity", g)?;
        if g != [0.0; 3] {
            drive.gravity = Some(g);
        }
    }
    if let Some(f) = &d.velocity_field {
        drive.field = Some(velocity_field(ctx, f, mesh)?);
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
        let verts = edge_vertices(ctx, &format!("{field}.edge"), mesh, plane, &ef.edge)?;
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
        let v = resolve_vertex(ctx, &format!("{field}.vertex"), mesh, &pf.vertex, None)?;
        drive.loads.push((v, f));
    }
    for (i, pr) in d.prescribed.iter().enumerate() {
        let field = format!("drive.prescribed[{i}]");
        drive
            .prescribed
            .push(prescribed(ctx, &field, pr, mesh, plane, pinned)?);
    }
    Ok(drive)
}

/// `drive.velocity_field`: uniform, or parabolic about an axis.
fn velocity_field(ctx: &Ctx, f: &FieldFile, mesh: &Mesh) -> Result<VelocityField, SceneError> {
    Ok(match f {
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
    })
}

/// One `drive.prescribed[i]` entry (`field`): its vertices less the pinned
/// ones, moving at a velocity or oscillating.
fn prescribed(
    ctx: &Ctx,
    field: &str,
    pr: &PrescribedFile,
    mesh: &Mesh,
    plane: Plane,
    pinned: &[u32],
) -> Result<Prescribed, SceneError> {
    let mut verts = Vec::new();
    if let Some(e) = &pr.edge {
        verts.extend(edge_vertices(ctx, &format!("{field}.edge"), mesh, plane, e)?);
    }
    for (j, &v) in pr.vertices.iter().enumerate() {
        verts.push(vertex_index(ctx, &format!("{field}.vertices[{j}]"), mesh, v)?);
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
    Ok(Prescribed { verts, motion })
}
