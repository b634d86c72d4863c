//! The `"integrator"` block: the scheme and how Δt is chosen. A Δt in
//! seconds meets `sim::Params`'s range, the rule `PATCH /api/params` applies.

use super::Ctx;
use crate::scene::SceneError;
use crate::scene::file::{DtFile, IntegratorFile};
use crate::scene::typed::DtChoice;
use crate::sim::Params;
use crate::sim::analysis;
use crate::sim::integrate::Scheme;

/// The scheme and the Δt choice; without the block RK4 at the scheme's
/// default ωΔt.
pub(super) fn validate(ctx: &Ctx, i: Option<&IntegratorFile>) -> Result<(Scheme, DtChoice), SceneError> {
    let Some(i) = i else {
        return Ok((
            Scheme::Rk4,
            DtChoice::Auto {
                omega_dt: analysis::default_omega_dt(Scheme::Rk4),
            },
        ));
    };
    if i.scheme == "auto" {
        let tol = match i.tolerance {
            Some(t) => ctx.positive("integrator.tolerance", t)?,
            None => 1e-6,
        };
        if i.dt.is_some() {
            return Err(ctx.err("integrator.dt", "scheme \"auto\" chooses Δt itself; remove dt"));
        }
        return Ok((Scheme::Rk4, DtChoice::Tolerance { tolerance: tol }));
    }
    let scheme = Scheme::from_name(&i.scheme).ok_or_else(|| {
        ctx.err(
            "integrator.scheme",
            format!(
                "unknown scheme '{}' (expected auto, {})",
                i.scheme,
                Scheme::names()
            ),
        )
    })?;
    let omega_dt = match i.omega_dt {
        Some(h) => ctx.positive("integrator.omega_dt", h)?,
        None => analysis::default_omega_dt(scheme),
    };
    let dt = match &i.dt {
        None => DtChoice::Auto { omega_dt },
        Some(DtFile::Auto(s)) if s == "auto" => DtChoice::Auto { omega_dt },
        Some(DtFile::Auto(s)) => {
            return Err(ctx.err(
                "integrator.dt",
                format!("expected a number of seconds or \"auto\", got \"{s}\""),
            ));
        }
        Some(DtFile::Seconds(s)) => DtChoice::Seconds(ctx.in_range("integrator.dt", Params::DT_RANGE, *s)?),
    };
    if let Some(t) = i.tolerance {
        ctx.positive("integrator.tolerance", t)?;
        if scheme != Scheme::Rk45 {
            return Err(ctx.err("integrator.tolerance", "only used by scheme \"auto\" or \"rk45\""));
        }
    }
    Ok((scheme, dt))
}
