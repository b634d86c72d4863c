//! The `"initial"` block: relaxation, perturbation, initial velocity, and
//! the folded start of a canopy.

use super::Ctx;
use super::mesh::{CanopyBuilt, CanopyShape};
use crate::scene::SceneError;
use crate::scene::file::{FoldFile, InitialFile, PerturbFile, RelaxFile};
use crate::scene::typed::{Perturb, Relax};
use crate::sim::mesh::Mesh;

/// The start the block asks for.
pub(super) struct Initial {
    pub relax: Relax,
    pub perturb: Option<Perturb>,
    /// Uniform initial velocity, m/s.
    pub velocity: Option<[f64; 3]>,
    /// Start positions differing from the rest mesh (a folded canopy).
    pub positions: Option<Vec<f64>>,
}

/// `canopy`: the generated canopy when the mesh is one (a fold needs it).
pub(super) fn validate(
    ctx: &Ctx,
    init: Option<&InitialFile>,
    canopy: Option<&CanopyBuilt>,
    mesh: &Mesh,
) -> Result<Initial, SceneError> {
    let mut out = Initial {
        relax: Relax::Off,
        perturb: None,
        velocity: None,
        positions: None,
    };
    let Some(init) = init else {
        return Ok(out);
    };
    if let Some(r) = &init.relax {
        out.relax = relax(ctx, r)?;
    }
    if let Some(p) = &init.perturb {
        out.perturb = Some(perturb(ctx, p)?);
    }
    if let Some(v) = init.velocity {
        out.velocity = Some(ctx.finite3("initial.velocity", v)?);
    }
    if let Some(f) = &init.fold {
        let Some(c) = canopy else {
            return Err(ctx.err("initial.fold", "needs a \"canopy\" mesh"));
        };
        out.positions = Some(fold(ctx, f, c, mesh)?);
    }
    if out.relax != Relax::Off && out.positions.is_some() {
        return Err(ctx.err("initial.relax", "cannot be combined with initial.fold"));
    }
    Ok(out)
}

fn relax(ctx: &Ctx, r: &RelaxFile) -> Result<Relax, SceneError> {
    Ok(match r {
        RelaxFile::Flag(false) => Relax::Off,
        RelaxFile::Flag(true) => Relax::On {
            tolerance: None,
            max_iters: 50_000,
        },
        RelaxFile::Options { tolerance, max_iters } => Relax::On {
            tolerance: match tolerance {
                Some(t) => Some(ctx.positive("initial.relax.tolerance", *t)?),
                None => None,
            },
            max_iters: max_iters.unwrap_or(50_000).min(10_000_000),
        },
    })
}

fn perturb(ctx: &Ctx, p: &PerturbFile) -> Result<Perturb, SceneError> {
    Ok(match p {
        PerturbFile::SineBump { amplitude } => Perturb::SineBump {
            amplitude: ctx.finite("initial.perturb.amplitude", *amplitude)?,
        },
        PerturbFile::RadialBump { amplitude } => Perturb::RadialBump {
            amplitude: ctx.finite("initial.perturb.amplitude", *amplitude)?,
        },
        PerturbFile::Random { amplitude, seed } => Perturb::Random {
            amplitude: ctx.non_negative("initial.perturb.amplitude", *amplitude)?,
            seed: *seed,
        },
        PerturbFile::Scale { factor } => Perturb::Scale {
            factor: ctx.positive("initial.perturb.factor", *factor)?,
        },
    })
}

/// The folded positions of canopy `c` (the fold must suit its shape); scene
/// lines hung on the canopy keep their generated positions from `mesh`.
fn fold(ctx: &Ctx, f: &FoldFile, c: &CanopyBuilt, mesh: &Mesh) -> Result<Vec<f64>, SceneError> {
    let folded = match (f, &c.shape) {
        (FoldFile::Arms { angle }, CanopyShape::Cross(cc)) => {
            if !angle.is_finite() {
                return Err(ctx.err("initial.fold.angle", "must be finite"));
            }
            cc.folded(&c.chute, *angle)
        }
        (FoldFile::Half { radius }, CanopyShape::Circular(cc)) => {
            if !radius.is_finite() {
                return Err(ctx.err("initial.fold.radius", "must be finite"));
            }
            cc.half_folded(&c.chute, *radius)
        }
        (FoldFile::Arms { .. }, _) => {
            return Err(ctx.err("initial.fold.kind", "\"arms\" folds a cross canopy only"));
        }
        (FoldFile::Half { .. }, _) => {
            return Err(ctx.err("initial.fold.kind", "\"half\" folds a circular canopy only"));
        }
    };
    let mut x = folded.map_err(|e| {
        let f = match e.field.as_str() {
            "fold_radius" => "radius",
            o => o,
        };
        ctx.err(format!("initial.fold.{f}"), e.reason)
    })?;
    x.extend_from_slice(&mesh.positions[x.len()..]);
    Ok(x)
}
