//! The `"fluid"` block: the wind-tunnel box of incompressible flow (grid,
//! fluid, schemes, faces), the fabric sub-steps, the immersed-boundary
//! coupling, which vertices it couples, and the frame of the flow.

use super::Ctx;
use crate::fluid::coupling::{CanopyRoles, FluidSpec, Substeps};
use crate::fluid::ib::IbParams;
use crate::fluid::{Advection, Boundary, DeltaKernel, FACE_NAMES, FluidParams, ViscosityScheme};
use crate::scene::SceneError;
use crate::scene::file::{CouplingFile, FaceFile, FluidFile, SubstepsFile};
use crate::sim::mesh::Mesh;

/// A scene file must not be able to ask for gigabytes: 256³ cells at most.
const MAX_SCENE_CELLS: usize = 1 << 24;

/// Validates the `"fluid"` block into solver and coupling parameters;
/// `canopy`: the parachute roles when the mesh is a canopy.
pub(super) fn validate(
    ctx: &Ctx,
    f: &FluidFile,
    mesh: &Mesh,
    canopy: Option<&CanopyRoles>,
) -> Result<FluidSpec, SceneError> {
    let params = flow_params(ctx, f)?;
    let substeps = substeps(ctx, f.substeps.as_ref())?;
    let c = f.coupling.clone().unwrap_or_default();
    let Coupling {
        ib,
        added_mass,
        rounds,
    } = coupling(ctx, &c)?;
    let coupled = coupled_vertices(ctx, mesh, canopy)?;
    let follow = frame(ctx, f.frame.as_deref(), &params, canopy)?;
    Ok(FluidSpec {
        params,
        ib,
        rounds,
        substeps,
        coupled,
        added_mass,
        follow,
    })
}

/// The box, the fluid and the solver settings.
fn flow_params(ctx: &Ctx, f: &FluidFile) -> Result<FluidParams, SceneError> {
    let d = FluidParams::default();
    let h = ctx.positive("fluid.cell_size", f.cell_size)?;
    if f.cells.contains(&0) {
        return Err(ctx.err("fluid.cells", "needs at least 1 cell along each axis"));
    }
    if f.cells
        .iter()
        .try_fold(1usize, |a, &n| a.checked_mul(n))
        .is_none_or(|t| t > MAX_SCENE_CELLS)
    {
        return Err(ctx.err("fluid.cells", format!("more than {MAX_SCENE_CELLS} cells")));
    }
    let origin = match f.origin {
        Some(o) => ctx.finite3("fluid.origin", o)?,
        None => [
            -(f.cells[0] as f64) * h / 2.0,
            -(f.cells[1] as f64) * h / 2.0,
            -(f.cells[2] as f64) * h / 2.0,
        ],
    };
    let viscosity_scheme = match f.viscosity_scheme.as_deref() {
        None | Some("implicit") => ViscosityScheme::Implicit,
        Some("explicit") => ViscosityScheme::Explicit,
        Some(o) => {
            return Err(ctx.err(
                "fluid.viscosity_scheme",
                format!("unknown scheme '{o}' (expected implicit or explicit)"),
            ));
        }
    };
    let advection = match f.advection.as_deref() {
        None => d.advection,
        Some("maccormack") => Advection::MacCormack,
        Some("semi-lagrangian") => Advection::SemiLagrangian,
        Some("maccormack-colocated") => Advection::MacCormackColocated,
        Some("semi-lagrangian-colocated") => Advection::SemiLagrangianColocated,
        Some(o) => {
            return Err(ctx.err(
                "fluid.advection",
                format!(
                    "unknown scheme '{o}' (expected maccormack, semi-lagrangian, \
                     maccormack-colocated or semi-lagrangian-colocated)"
                ),
            ));
        }
    };
    let faces = faces(ctx, f, &d)?;
    let inflow = crate::fluid::inflow_of(&faces);
    let initial_velocity = match f.initial_velocity {
        Some(v) => ctx.finite3("fluid.initial_velocity", v)?,
        None => inflow.unwrap_or([0.0; 3]),
    };
    let params = FluidParams {
        cells: f.cells,
        cell_size: h,
        origin,
        density: match f.density {
            Some(v) => ctx.positive("fluid.density", v)?,
            None => d.density,
        },
        kinematic_viscosity: match f.kinematic_viscosity {
            Some(v) => ctx.non_negative("fluid.kinematic_viscosity", v)?,
            None => d.kinematic_viscosity,
        },
        viscosity_scheme,
        advection,
        faces,
        initial_velocity,
        cfl: f.cfl.unwrap_or(d.cfl),
        pressure_solver: match f.pressure.as_deref() {
            None | Some("fft") => crate::fluid::PressureSolver::Fft,
            Some("pcg") => crate::fluid::PressureSolver::Pcg,
            Some(s) => {
                return Err(ctx.err(
                    "fluid.pressure",
                    format!("expected \"fft\" or \"pcg\", got \"{s}\""),
                ));
            }
        },
        pressure_tol: f.pressure_tol.unwrap_or(d.pressure_tol),
        viscous_tol: f.viscous_tol.unwrap_or(d.viscous_tol),
        max_cg_iters: match f.max_cg_iters {
            Some(n) if n > 100_000 => return Err(ctx.err("fluid.max_cg_iters", "at most 100000")),
            Some(n) => n,
            None => d.max_cg_iters,
        },
        outflow_buffer: f.outflow_buffer.unwrap_or(d.outflow_buffer),
    };
    params
        .validate()
        .map_err(|e| ctx.err(format!("fluid.{}", e.field), e.reason))?;
    Ok(params)
}

/// The six face conditions: all six given, or the z wind tunnel of
/// `inflow_speed` (default 5 m/s) on the default faces `d.faces`.
fn faces(ctx: &Ctx, f: &FluidFile, d: &FluidParams) -> Result<[Boundary; 6], SceneError> {
    Ok(match (&f.faces, f.inflow_speed) {
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                "fluid.inflow_speed",
                "give either inflow_speed (the z wind tunnel) or faces, not both",
            ));
        }
        (Some(ff), None) => {
            let given = [&ff.x_lo, &ff.x_hi, &ff.y_lo, &ff.y_hi, &ff.z_lo, &ff.z_hi];
            let mut faces = [Boundary::Slip; 6];
            for (i, g) in given.iter().enumerate() {
                match g {
                    Some(face) => faces[i] = face_name(ctx, &format!("fluid.faces.{}", FACE_NAMES[i]), face)?,
                    None => {
                        return Err(ctx.err(
                            format!("fluid.faces.{}", FACE_NAMES[i]),
                            "missing (give all six faces)",
                        ));
                    }
                }
            }
            faces
        }
        (None, speed) => {
            let u = match speed {
                Some(s) => ctx.finite("fluid.inflow_speed", s)?,
                None => 5.0,
            };
            let mut faces = d.faces;
            faces[crate::fluid::Z_LO] = Boundary::Inflow([0.0, 0.0, u]);
            faces
        }
    })
}

fn face_name(ctx: &Ctx, field: &str, f: &FaceFile) -> Result<Boundary, SceneError> {
    match f {
        FaceFile::Named(s) => match s.as_str() {
            "wall" => Ok(Boundary::Wall),
            "slip" => Ok(Boundary::Slip),
            "outflow" => Ok(Boundary::Outflow),
            o => Err(ctx.err(
                field,
                format!("unknown face '{o}' (expected wall, slip, outflow or {{\"inflow\": [u, v, w]}})"),
            )),
        },
        FaceFile::Inflow(i) => Ok(Boundary::Inflow(
            ctx.finite3(&format!("{field}.inflow"), i.inflow)?,
        )),
    }
}

fn substeps(ctx: &Ctx, s: Option<&SubstepsFile>) -> Result<Substeps, SceneError> {
    Ok(match s {
        None => Substeps::Auto,
        Some(SubstepsFile::Auto(s)) if s == "auto" => Substeps::Auto,
        Some(SubstepsFile::Auto(s)) => {
            return Err(ctx.err(
                "fluid.substeps",
                format!("expected a count or \"auto\", got \"{s}\""),
            ));
        }
        Some(SubstepsFile::Count(n)) if *n < 1 || *n > 1_000_000 => {
            return Err(ctx.err(
                "fluid.substeps",
                format!("must be between 1 and 1000000 (got {n})"),
            ));
        }
        Some(SubstepsFile::Count(n)) => Substeps::Fixed(*n),
    })
}

/// The validated `fluid.coupling` block.
struct Coupling {
    ib: IbParams,
    added_mass: f64,
    rounds: usize,
}

fn coupling(ctx: &Ctx, c: &CouplingFile) -> Result<Coupling, SceneError> {
    let permeability = match (c.permeability, &c.porosity) {
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                "fluid.coupling.porosity",
                "give either permeability or porosity, not both",
            ));
        }
        (Some(p), None) => ctx.non_negative("fluid.coupling.permeability", p)?,
        (None, Some(p)) => {
            ctx.non_negative("fluid.coupling.porosity.velocity", p.velocity)?
                / ctx.positive("fluid.coupling.porosity.pressure", p.pressure)?
        }
        (None, None) => 0.0,
    };
    let kernel = match c.delta.as_deref() {
        None | Some("peskin4") => DeltaKernel::Peskin4,
        Some("roma3") => DeltaKernel::Roma3,
        Some(o) => {
            return Err(ctx.err(
                "fluid.coupling.delta",
                format!("unknown delta '{o}' (expected peskin4 or roma3)"),
            ));
        }
    };
    let ib = IbParams {
        permeability,
        sweeps: c.sweeps.unwrap_or(IbParams::default().sweeps),
        kernel,
        no_slip: c.no_slip.unwrap_or(false),
    };
    ib.validate()
        .map_err(|e| ctx.err(format!("fluid.coupling.{}", e.field), e.reason))?;
    let added_mass = match c.added_mass {
        None => 0.0,
        Some(a) if a.is_finite() && (0.0..=100.0).contains(&a) => a,
        Some(a) => {
            return Err(ctx.err(
                "fluid.coupling.added_mass",
                format!("must be a number of cells between 0 and 100 (got {a})"),
            ));
        }
    };
    let rounds = match c.rounds {
        None => 1,
        Some(r) if (1..=20).contains(&r) => r,
        Some(r) => {
            return Err(ctx.err(
                "fluid.coupling.rounds",
                format!("must be between 1 and 20 (got {r})"),
            ));
        }
    };
    Ok(Coupling {
        ib,
        added_mass,
        rounds,
    })
}

/// Coupled: the canopy of a parachute, else every vertex on a triangle
/// (scene lines are 1-D and left out).
fn coupled_vertices(ctx: &Ctx, mesh: &Mesh, canopy: Option<&CanopyRoles>) -> Result<Vec<u32>, SceneError> {
    let coupled: Vec<u32> = match canopy {
        Some(c) => (0..c.canopy_verts as u32).collect(),
        None => {
            let mut on = vec![false; mesh.n_verts()];
            for t in &mesh.triangles {
                for &v in t {
                    on[v as usize] = true;
                }
            }
            (0..mesh.n_verts() as u32).filter(|&v| on[v as usize]).collect()
        }
    };
    if coupled.is_empty() {
        return Err(ctx.err(
            "fluid",
            "the mesh has no surface (triangles) to couple to the flow",
        ));
    }
    Ok(coupled)
}

/// `fluid.frame`: the payload vertex the flow follows, if any.
fn frame(
    ctx: &Ctx,
    frame: Option<&str>,
    params: &FluidParams,
    canopy: Option<&CanopyRoles>,
) -> Result<Option<u32>, SceneError> {
    match frame {
        None | Some("tunnel") => Ok(None),
        Some("payload") => {
            let Some(c) = canopy else {
                return Err(ctx.err(
                    "fluid.frame",
                    "'payload' needs a parachute (mesh.kind 'canopy') with a payload",
                ));
            };
            let Some(stream) = params.inflow_velocity().filter(|v| v.iter().any(|&x| x != 0.0)) else {
                return Err(ctx.err(
                    "fluid.frame",
                    "'payload' needs an inflow face with a non-zero velocity",
                ));
            };
            params.check_frame_shift(stream).map_err(|e| {
                ctx.err(
                    "fluid.frame",
                    format!(
                        "'payload' is not allowed with face {}: {}",
                        e.field.trim_start_matches("faces."),
                        e.reason
                    ),
                )
            })?;
            Ok(Some(c.payload))
        }
        Some(o) => Err(ctx.err(
            "fluid.frame",
            format!("unknown frame '{o}' (expected tunnel or payload)"),
        )),
    }
}
