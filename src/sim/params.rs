//! The live parameters (k, m, κ, Δt, scheme) and what κ damps; their
//! validation between steps and the stability limits they are checked against.

use crate::sim::World;
use crate::sim::integrate::Scheme;
use crate::sim::model::SpringModel;

/// Which velocity the damping coefficient κ acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Damping {
    /// The paper's impulse method (SPEC §3): −κ v_s with v_s = w − u(t) the
    /// velocity of the spring impulse. Exact for carried and falling cloth;
    /// but where springs statically balance an external force for a long
    /// time (a hanging cloth), v_s grows like g t and so does the damping
    /// force — use `Dashpot` for such scenes.
    #[default]
    Internal,
    /// Kelvin–Voigt dashpots along the springs, −κ m ((v_i − v_j)·e) e:
    /// damps deformation rates only (zero for rigid translation and in
    /// static equilibrium).
    Dashpot,
}

impl Damping {
    pub fn name(self) -> &'static str {
        match self {
            Damping::Internal => "internal",
            Damping::Dashpot => "dashpot",
        }
    }
}

/// The parameters users change live (REST `PATCH /api/params`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Spring law (SPEC §2). Default Model-II (`fabric`).
    pub model: SpringModel,
    /// Spring constant k, N/m.
    pub k: f64,
    /// Point mass m per vertex, kg.
    pub m: f64,
    /// Damping coefficient κ of the internal velocity, 1/s (SPEC §3).
    pub kappa: f64,
    /// Time step Δt, s.
    pub dt: f64,
    /// Integration scheme.
    pub scheme: Scheme,
}

/// A partial update of `Params`, validated as a whole before it applies.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ParamsUpdate {
    pub k: Option<f64>,
    pub m: Option<f64>,
    pub kappa: Option<f64>,
    pub dt: Option<f64>,
    pub scheme: Option<Scheme>,
}

/// Why a parameter update was refused; `field` names the parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct ParamError {
    pub field: &'static str,
    pub reason: String,
}

/// The range a live parameter must lie in. One rule for `apply_params`
/// (REST) and for the scene file's `material` and `integrator` blocks, each
/// phrasing its own message with `bound`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamRange {
    /// Finite and > 0.
    Positive,
    /// Finite and >= 0.
    NonNegative,
}

impl ParamRange {
    pub fn admits(self, v: f64) -> bool {
        v.is_finite()
            && match self {
                ParamRange::Positive => v > 0.0,
                ParamRange::NonNegative => v >= 0.0,
            }
    }

    /// The bound as messages write it: `> 0` or `>= 0`.
    pub fn bound(self) -> &'static str {
        match self {
            ParamRange::Positive => "> 0",
            ParamRange::NonNegative => ">= 0",
        }
    }
}

impl Params {
    /// Range of the spring constant k.
    pub const K_RANGE: ParamRange = ParamRange::Positive;
    /// Range of the point mass m.
    pub const M_RANGE: ParamRange = ParamRange::Positive;
    /// Range of the damping coefficient κ.
    pub const KAPPA_RANGE: ParamRange = ParamRange::NonNegative;
    /// Range of the time step Δt.
    pub const DT_RANGE: ParamRange = ParamRange::Positive;
}

impl World {
    /// ω_max for the current k and m (rad/s): the Lanczos value at the
    /// initial state, rescaled by sqrt(k/m).
    pub fn omega_max(&self) -> f64 {
        self.omega_ref * ((self.params.k / self.params.m) / self.km_ref).sqrt()
    }

    /// Gershgorin bound sqrt(2 M k / m) of SPEC §5 with the actual M.
    pub fn omega_bound_gershgorin(&self) -> f64 {
        (2.0 * self.topo.max_valence as f64 * self.params.k / self.min_mass()).sqrt()
    }

    /// The paper's sharper bound sqrt(M k / m).
    pub fn omega_bound_sharp(&self) -> f64 {
        (self.topo.max_valence as f64 * self.params.k / self.min_mass()).sqrt()
    }

    pub(super) fn min_mass(&self) -> f64 {
        self.params.m * self.topo.mass_scale.iter().cloned().fold(f64::INFINITY, f64::min)
    }

    /// Largest stable Δt of the current scheme: its imaginary-axis limit over
    /// ω_max (infinite for the adaptive and implicit schemes).
    pub fn dt_limit(&self) -> f64 {
        self.dt_limit_for(self.params.scheme, self.omega_max())
    }

    pub fn dt_limit_for(&self, scheme: Scheme, omega: f64) -> f64 {
        let lim = scheme.imaginary_axis_limit();
        match scheme {
            // Euler and Heun are unstable for undamped oscillation at every
            // Δt (growth 1 + h² and 1 + h⁴/4 per step): allow them at the
            // paper's accuracy step so they can still be compared.
            Scheme::Euler | Scheme::Heun => 0.1 / omega,
            _ => lim / omega,
        }
    }

    /// Validates and applies a parameter update between steps. Nothing
    /// changes when any field is refused.
    pub fn apply_params(&mut self, up: &ParamsUpdate) -> Result<Params, ParamError> {
        let mut p = self.params;
        if let Some(k) = up.k {
            in_range("k", Params::K_RANGE, k)?;
            p.k = k;
        }
        if let Some(m) = up.m {
            in_range("m", Params::M_RANGE, m)?;
            p.m = m;
        }
        if let Some(kappa) = up.kappa {
            in_range("kappa", Params::KAPPA_RANGE, kappa)?;
            p.kappa = kappa;
        }
        if let Some(dt) = up.dt {
            in_range("dt", Params::DT_RANGE, dt)?;
            p.dt = dt;
        }
        if let Some(s) = up.scheme {
            p.scheme = s;
        }
        let omega = self.omega_ref * ((p.k / p.m) / self.km_ref).sqrt();
        let limit = self.dt_limit_for(p.scheme, omega);
        if p.dt > limit {
            return Err(ParamError {
                field: "dt",
                reason: format!(
                    "{:.6e} s exceeds the stability limit {:.6e} s of {} (ω_max = {:.4e} rad/s, ωΔt limit {:.4})",
                    p.dt,
                    limit,
                    p.scheme.name(),
                    omega,
                    limit * omega
                ),
            });
        }
        self.set_params_unchecked(p);
        Ok(p)
    }

    /// Applies parameters without the stability check (stress tests, CLI
    /// `--dt` overrides). Values must still be finite and positive.
    pub fn set_params_unchecked(&mut self, p: Params) {
        let m_changed = p.m != self.params.m;
        self.params = p;
        if m_changed {
            self.rebuild_derived();
        }
    }
}

fn in_range(field: &'static str, range: ParamRange, v: f64) -> Result<(), ParamError> {
    if range.admits(v) {
        Ok(())
    } else {
        Err(ParamError {
            field,
            reason: format!("must be finite and {} (got {v})", range.bound()),
        })
    }
}
