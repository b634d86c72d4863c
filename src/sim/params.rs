//! The live parameters (k, m, κ, Δt, scheme) and what κ damps; their
//! validation between steps and the stability limits they are checked against.

use crate::sim::World;
use crate::sim::integrate::{Scheme, damped_stable};
use crate::sim::model::SpringModel;

/// What the damping coefficient κ acts on (scene `material.damping`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Damping {
    /// The paper's impulse method (SPEC §3): −κ v_s with v_s = w − u(t) the
    /// velocity of the spring impulse, u(t) the accumulated velocity of the
    /// external impulses. Exact for carried and falling cloth; but wherever
    /// springs statically balance an external force (a loaded sheet, a
    /// hanging or draped cloth) u keeps growing while w stays 0, so the
    /// damping force −κ (0 − u) adds to the load: the vertex feels
    /// F (1 + κ t) and the equilibrium creeps. A property of the formula as
    /// written, kept for comparison with the paper.
    Paper,
    /// Kelvin–Voigt dashpots along the springs, −κ m ((v_i − v_j)·e) e (the
    /// default): damps deformation rates only, so it is zero for rigid
    /// motion and in a uniform carrying field (free fall and carried cloth
    /// stay exact, as the paper wants) and zero at any static equilibrium
    /// (loaded and draped cloth stay put).
    #[default]
    Dashpot,
}

impl Damping {
    pub const ALL: [Damping; 2] = [Damping::Dashpot, Damping::Paper];

    pub fn name(self) -> &'static str {
        match self {
            Damping::Paper => "paper",
            Damping::Dashpot => "dashpot",
        }
    }

    /// The scene name; `"internal"` is the older name of `"paper"`.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "internal" => Some(Damping::Paper),
            _ => Self::ALL.into_iter().find(|d| d.name() == s),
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

    /// The bound the live Δt check uses (rad/s), for the current k and m:
    /// Model-I's ω_max for Models I, II and Choi–Ko, an upper bound whatever
    /// the state (Model-II's lateral stiffness grows with tension during a
    /// run, so the start-of-run ω_max is not conservative); ω_max otherwise.
    pub fn omega_limit(&self) -> f64 {
        self.omega_limit_for(&self.params)
    }

    fn omega_limit_for(&self, p: &Params) -> f64 {
        self.omega_live_ref * ((p.k / p.m) / self.km_ref).sqrt()
    }

    /// Gershgorin bound of SPEC §5, sqrt(2 k max_i Σ_s s_s / m_i) over the
    /// moving vertices i and their springs s with stiffness multipliers s_s
    /// (sqrt(2 M k / m) for uniform springs and masses, M the valence).
    pub fn omega_bound_gershgorin(&self) -> f64 {
        (2.0 * self.params.k * self.stiffness_valence() / self.params.m).sqrt()
    }

    /// The paper's sharper bound, sqrt(M k / m) with M as in
    /// `omega_bound_gershgorin`.
    pub fn omega_bound_sharp(&self) -> f64 {
        (self.params.k * self.stiffness_valence() / self.params.m).sqrt()
    }

    /// max_i Σ_{s at i} s_s / mass_scale_i over moving vertices (the valence
    /// M for uniform springs and masses).
    fn stiffness_valence(&self) -> f64 {
        let topo = &self.topo;
        let mut sum = vec![0.0; topo.n_verts()];
        for (s, &[i, j]) in topo.springs.ends.iter().enumerate() {
            sum[i as usize] += topo.springs.stiffness[s];
            sum[j as usize] += topo.springs.stiffness[s];
        }
        (0..topo.n_verts())
            .filter(|&i| !topo.is_fixed[i])
            .map(|i| sum[i] / topo.mass_scale[i])
            .fold(0.0, f64::max)
    }

    /// Largest stable Δt of the current scheme without damping: its
    /// imaginary-axis limit over `omega_limit` (infinite for the adaptive
    /// and implicit schemes).
    pub fn dt_limit(&self) -> f64 {
        self.dt_limit_for(self.params.scheme, self.omega_limit())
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

    /// The damping rate c (1/s) of a mode of frequency ω under `p`: modes
    /// decay as x'' = −ω² x − c x'. The paper's −κ (w − u) is κ I per vertex
    /// (the largest multiplier counts); the dashpots are κ m/k times the
    /// axial stiffness, so a mode of ω has c = κ ω² / (k/m) (Rayleigh
    /// damping; exact at rest, where Model-II's Hessian is axial). Air drag
    /// adds its c to every mode.
    fn damping_rate(&self, p: &Params, omega: f64) -> f64 {
        let air = self.drive.air_drag.unwrap_or(0.0);
        if p.kappa == 0.0 {
            return air;
        }
        air + match self.damping {
            Damping::Paper => p.kappa * self.topo.kappa_scale.iter().cloned().fold(0.0, f64::max),
            Damping::Dashpot => p.kappa * omega * omega / (p.k / p.m),
        }
    }

    /// Whether `p` keeps every mode ω ∈ [0, ω_limit] with its damping rate
    /// inside the scheme's stability region (`integrate::damped_stable`).
    /// Euler and Heun, unstable for any undamped oscillation, are checked on
    /// the damping alone (ω = 0); rk45 and implicit Euler have no limit.
    fn damping_stable(&self, p: &Params, omega: f64) -> bool {
        const SAMPLES: usize = 64;
        let samples = match p.scheme {
            Scheme::Rk45 | Scheme::ImplicitEuler => return true,
            Scheme::Euler | Scheme::Heun => 0,
            _ => SAMPLES,
        };
        (0..=samples).all(|i| {
            let w = if samples == 0 {
                0.0
            } else {
                omega * i as f64 / samples as f64
            };
            let c = self.damping_rate(p, w);
            c == 0.0 || damped_stable(p.scheme, w * p.dt, c * p.dt)
        })
    }

    /// The largest κ (1/s) with which `p` stays stable (bisection), or None
    /// when even κ = 0 is unstable (air drag alone).
    fn kappa_limit(&self, p: &Params, omega: f64) -> Option<f64> {
        let with = |kappa: f64| Params { kappa, ..*p };
        if !self.damping_stable(&with(0.0), omega) {
            return None;
        }
        let (mut lo, mut hi) = (0.0, p.kappa);
        // Shrink geometrically while the bracket spans decades (κ may be
        // 1e300), then bisect.
        for _ in 0..300 {
            let mid = if lo == 0.0 {
                hi * 1e-3
            } else if hi > 4.0 * lo {
                (lo * hi).sqrt()
            } else {
                0.5 * (lo + hi)
            };
            if self.damping_stable(&with(mid), omega) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }

    /// The damping part of the step limit: Ok when `p` is inside it, else
    /// the refusal naming the limit (field `kappa` unless only Δt or the
    /// scheme changed).
    fn check_damping(&self, p: &Params, field: &'static str) -> Result<(), ParamError> {
        let omega = self.omega_limit_for(p);
        if self.damping_stable(p, omega) {
            return Ok(());
        }
        let what = format!(
            "{} damping at Δt = {:.6e} s with {} (ω_max bound {:.4e} rad/s, ωΔt = {:.4})",
            self.damping.name(),
            p.dt,
            p.scheme.name(),
            omega,
            omega * p.dt
        );
        let reason = match self.kappa_limit(p, omega) {
            Some(k) => format!(
                "κ = {:.6e} 1/s (κΔt = {:.4e}) exceeds the stability limit κ ≤ {:.6e} 1/s (κΔt ≤ {:.4e}) of {what}",
                p.kappa,
                p.kappa * p.dt,
                k,
                k * p.dt
            ),
            None => format!(
                "air drag {:.4e} 1/s alone exceeds the stability limit of {what}",
                self.drive.air_drag.unwrap_or(0.0)
            ),
        };
        Err(ParamError { field, reason })
    }

    /// Checks the current parameters against the damping part of the step
    /// limit, as `apply_params` does for an update: for a scene as loaded
    /// (its Δt is taken as given, as the CLI's `--dt` is).
    pub fn check_damping_limit(&self) -> Result<(), ParamError> {
        self.check_damping(&self.params, "kappa")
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
        let omega = self.omega_limit_for(&p);
        let limit = self.dt_limit_for(p.scheme, omega);
        if p.dt > limit {
            return Err(dt_error(&p, limit, omega));
        }
        self.check_damping(&p, if up.kappa.is_some() { "kappa" } else { "dt" })?;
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

fn dt_error(p: &Params, limit: f64, omega: f64) -> ParamError {
    ParamError {
        field: "dt",
        reason: format!(
            "{:.6e} s exceeds the stability limit {:.6e} s of {} (ω_max bound = {:.4e} rad/s, ωΔt limit {:.4})",
            p.dt,
            limit,
            p.scheme.name(),
            omega,
            limit * omega
        ),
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
