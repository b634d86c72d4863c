//! The `"lines"` block: bundles of straight spring chains hung from surface
//! vertices to a shared end vertex (suspension lines and a payload).

use super::Ctx;
use crate::scene::SceneError;
use crate::scene::file::{LineFrom, LinesFile};
use crate::sim::mesh::{self, Mesh};

/// Per-vertex multipliers of the point mass m and of the damping κ (1 but
/// for line vertices, line ends and a canopy's payload).
pub(super) struct Scales {
    pub mass: Vec<f64>,
    pub kappa: Vec<f64>,
}

/// Adds the vertices and curves of every line to `mesh`; returns the
/// scales of all its vertices.
pub(super) fn attach(ctx: &Ctx, mesh: &mut Mesh, lines: &[LinesFile]) -> Result<Scales, SceneError> {
    let n_surface = mesh.n_verts();
    let mut mass_scale = Vec::new();
    let mut kappa_scale = Vec::new();
    for (li, l) in lines.iter().enumerate() {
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
    if !lines.is_empty() {
        mesh.validate()
            .map_err(|e| ctx.err(format!("lines: {}", e.field), e.reason))?;
    }
    mass_scale.resize(mesh.n_verts(), 1.0);
    kappa_scale.resize(mesh.n_verts(), 1.0);
    Ok(Scales {
        mass: mass_scale,
        kappa: kappa_scale,
    })
}
