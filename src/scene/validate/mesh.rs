//! The `"mesh"` block: a generated sheet (grid, disk, cross, chain), an OBJ
//! file, or a parachute canopy with its suspension lines and payload.

use std::path::Path;

use super::Ctx;
use crate::fluid::canopy::{CircularCanopy, CrossCanopy, Parachute};
use crate::fluid::coupling::CanopyRoles;
use crate::scene::SceneError;
use crate::scene::file::MeshFile;
use crate::scene::validate::lines::Scales;
use crate::sim::mesh::{self, Mesh, Plane};

/// The validated mesh: its vertices in the rest configuration, the plane a
/// sheet lies in (named edges are in its axes), and what a canopy mesh
/// brings besides.
pub(super) struct Surface {
    pub mesh: Mesh,
    pub plane: Plane,
    pub canopy: Option<CanopyBuilt>,
}

/// An equilateral lattice's height follows from its width and row count:
/// `size[1]` must be cells[1] · (size[0]/cells[0]) · √3/2 to 0.1 %.
fn check_equilateral_height(ctx: &Ctx, size: [f64; 2], cells: [usize; 2]) -> Result<(), SceneError> {
    if cells[0] == 0 || cells[1] == 0 || !(size[0] > 0.0 && size[0].is_finite()) {
        return Ok(()); // the generator names these
    }
    let want = mesh::equilateral_height(size[0], cells[0], cells[1]);
    if (size[1] - want).abs() <= 1e-3 * want {
        return Ok(());
    }
    let rows = (size[1] / mesh::equilateral_height(size[0], cells[0], 1))
        .round()
        .max(1.0);
    Err(ctx.err(
        "mesh.size",
        format!(
            "an equilateral lattice {} wide with {} cells per row and {} rows is {want:.6} high, not {} \
             (set size[1] to {want:.6}, or cells[1] to {rows} for a height near {})",
            size[0], cells[0], cells[1], size[1], size[1]
        ),
    ))
}

fn parse_plane(ctx: &Ctx, p: &Option<String>) -> Result<Plane, SceneError> {
    match p.as_deref() {
        None | Some("xy") => Ok(Plane::Xy),
        Some("xz") => Ok(Plane::Xz),
        Some(o) => Err(ctx.err("mesh.plane", format!("unknown plane '{o}' (expected xy or xz)"))),
    }
}

/// A canopy mesh as generated, with what the fold and the roles need.
pub(super) struct CanopyBuilt {
    pub chute: Parachute,
    pub shape: CanopyShape,
    payload_mass: Option<f64>,
    line_kappa_scale: f64,
}

impl CanopyBuilt {
    /// The parachute roles of the vertices, and their scales: a heavy
    /// payload, more damping on the lines (SPEC §8.6).
    pub fn roles(&self, m: f64, scales: &mut Scales) -> CanopyRoles {
        let ch = &self.chute;
        if let Some(pm) = self.payload_mass {
            scales.mass[ch.payload as usize] = pm / m;
        }
        for v in ch.canopy_verts..ch.mesh.n_verts() {
            scales.kappa[v] = self.line_kappa_scale;
        }
        CanopyRoles {
            canopy_verts: ch.canopy_verts,
            lines: ch.lines.clone(),
            payload: ch.payload,
            line_lengths: ch.line_lengths.clone(),
        }
    }
}

pub(super) enum CanopyShape {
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

/// Builds or loads the mesh of the `"mesh"` block and checks it.
pub(super) fn validate(ctx: &Ctx, m: &MeshFile, base: &Path) -> Result<Surface, SceneError> {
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
        MeshFile::Grid {
            size,
            cells,
            plane,
            pattern,
        } => {
            if (cells[0] + 1).saturating_mul(cells[1] + 1) > MAX_VERTS {
                return Err(ctx.err("mesh.cells", format!("more than {MAX_VERTS} vertices")));
            }
            let plane = parse_plane(ctx, plane)?;
            let sheet = match pattern.as_deref() {
                None | Some("diagonal") => mesh::grid(size[0], size[1], cells[0], cells[1], plane),
                Some("equilateral") => {
                    check_equilateral_height(ctx, *size, *cells)?;
                    mesh::equilateral(size[0], cells[0], cells[1], plane)
                }
                Some(o) => {
                    return Err(ctx.err(
                        "mesh.pattern",
                        format!("unknown pattern '{o}' (expected diagonal or equilateral)"),
                    ));
                }
            };
            (sheet.map_err(map)?, plane)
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
        MeshFile::Canopy { .. } => {
            // `fluid::canopy` validates the mesh it generates.
            let canopy = build_canopy(ctx, m)?;
            return Ok(Surface {
                mesh: canopy.chute.mesh.clone(),
                plane: Plane::Xy,
                canopy: Some(canopy),
            });
        }
    };
    mesh.validate().map_err(map)?;
    if mesh.n_verts() < 3 && !matches!(m, MeshFile::Chain { .. }) {
        return Err(ctx.err("mesh", "too small: needs at least 3 vertices"));
    }
    Ok(Surface {
        mesh,
        plane,
        canopy: None,
    })
}
