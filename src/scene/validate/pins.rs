//! The `"pin"` block: which vertices are held in place.

use super::Ctx;
use super::vertices::{edge_vertices, nearest_vertex, vertex_index};
use crate::scene::SceneError;
use crate::scene::file::{EdgeList, PinFile};
use crate::sim::mesh::{Mesh, Plane};

/// The pinned vertices, sorted and without repeats. `has_fluid`: the scene
/// has a `"fluid"` block, the only case where every vertex may be pinned.
pub(super) fn validate(
    ctx: &Ctx,
    pin: Option<&PinFile>,
    has_fluid: bool,
    mesh: &Mesh,
    plane: Plane,
) -> Result<Vec<u32>, SceneError> {
    let mut pinned: Vec<u32> = Vec::new();
    if let Some(pin) = pin {
        if pin.all {
            if !has_fluid {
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
                pinned.extend(edge_vertices(ctx, "pin.edge", mesh, plane, &n)?);
            }
        }
        for (i, &v) in pin.vertices.iter().enumerate() {
            pinned.push(vertex_index(ctx, &format!("pin.vertices[{i}]"), mesh, v)?);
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
                    pinned.push(nearest_vertex(mesh, p));
                }
            }
        }
    }
    pinned.sort_unstable();
    pinned.dedup();
    Ok(pinned)
}
