//! Vertex sets named in a scene file: bounding-box edges, indices, and the
//! vertex nearest a point (pins, drive loads, probes).

use super::Ctx;
use crate::scene::SceneError;
use crate::scene::file::VertexRef;
use crate::sim::mesh::{Mesh, Plane};

/// Vertices along a named edge of the bounding box (within 1e-9 of it),
/// in the sheet's own axes: for an `xz` sheet "top"/"bottom" are z max/min.
pub(super) fn edge_vertices(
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

pub(super) fn vertex_index(ctx: &Ctx, field: &str, mesh: &Mesh, i: i64) -> Result<u32, SceneError> {
    if i < 0 || i as usize >= mesh.n_verts() {
        return Err(ctx.err(
            field,
            format!("vertex {i} does not exist (mesh has {} vertices)", mesh.n_verts()),
        ));
    }
    Ok(i as u32)
}

pub(super) fn nearest_vertex(mesh: &Mesh, p: [f64; 3]) -> u32 {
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

pub(super) fn resolve_vertex(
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
