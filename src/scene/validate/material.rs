//! The `"material"` block: spring law, k, m, κ, rest-length scale, damping.
//! k, m and κ are the live parameters: their ranges are `sim::Params`'s,
//! the same rule `PATCH /api/params` applies.

use super::Ctx;
use crate::scene::SceneError;
use crate::scene::file::MaterialFile;
use crate::sim::model::SpringModel;
use crate::sim::{Damping, Params};

pub(super) struct Material {
    pub model: SpringModel,
    pub k: f64,
    pub m: f64,
    pub kappa: f64,
    pub rest_scale: f64,
    pub damping: Damping,
}

pub(super) fn validate(ctx: &Ctx, mat: &MaterialFile) -> Result<Material, SceneError> {
    let model = SpringModel::from_name(&mat.model).ok_or_else(|| {
        ctx.err(
            "material.model",
            format!(
                "unknown model '{}' (expected linear, fabric, bending or choi-ko)",
                mat.model
            ),
        )
    })?;
    let k = ctx.in_range("material.k", Params::K_RANGE, mat.k)?;
    let m = ctx.in_range("material.m", Params::M_RANGE, mat.m)?;
    let kappa = ctx.in_range("material.kappa", Params::KAPPA_RANGE, mat.kappa)?;
    let rest_scale = ctx.positive("material.rest_scale", mat.rest_scale)?;
    let damping = match mat.damping.as_deref() {
        None => Damping::default(),
        Some(name) => Damping::from_name(name).ok_or_else(|| {
            ctx.err(
                "material.damping",
                format!("unknown damping '{name}' (expected dashpot, the default, or paper)"),
            )
        })?,
    };
    Ok(Material {
        model,
        k,
        m,
        kappa,
        rest_scale,
        damping,
    })
}
