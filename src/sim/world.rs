//! `World` (topology and state), `Params` (k, m, κ, Δt, scheme), `Stepper`
//! (integrator scratch and the stages a scene needs), diagnostics, and the
//! blow-up guard that keeps the last good state.
//!
//! Invariants: no I/O; a step never allocates; a step never panics on user
//! data and never commits a non-finite state; pinned vertices are not moved.

use crate::sim::analysis;
use crate::sim::drive::{Drive, Motion};
use crate::sim::integrate::{Dynamics, Integrator, Scheme, StagePost, StepInfo};
use crate::sim::kernel::ForcePlan;
use crate::sim::mesh::{Adjacency, Mesh};
use crate::sim::model::{self, SpringModel, Springs};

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

/// Fixed data of a built scene: mesh, springs, masses, which vertices move.
#[derive(Debug, Clone)]
pub struct Topology {
    pub mesh: Mesh,
    pub springs: Springs,
    pub adjacency: Adjacency,
    /// Per-vertex mass multiplier (payloads); vertex mass = m · mass_scale.
    pub mass_scale: Vec<f64>,
    /// Per-vertex damping multiplier (lines vs canopy); κ_i = κ · kappa_scale.
    pub kappa_scale: Vec<f64>,
    /// Pinned or prescribed: these vertices are not integrated by springs.
    pub is_fixed: Vec<bool>,
    /// Sorted list of the fixed vertices.
    pub fixed: Vec<u32>,
    /// Maximum spring valence M of SPEC §5.
    pub max_valence: usize,
    /// Mean rest length, m.
    pub mean_rest_len: f64,
    /// The force kernel's block plan of `springs` (built with `is_fixed`;
    /// rebuild it with `rebuild_plan` if either changes).
    pub plan: ForcePlan,
}

impl Topology {
    pub fn n_verts(&self) -> usize {
        self.mesh.n_verts()
    }

    /// Rebuilds the force plan after `springs` or `is_fixed` changed.
    pub fn rebuild_plan(&mut self) {
        self.plan = ForcePlan::new(&self.springs, &self.is_fixed);
    }
}

/// The dynamic state: positions x and integrated velocity w (the total
/// velocity less the prescribed field), both flat 3 n.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    pub x: Vec<f64>,
    pub w: Vec<f64>,
    pub t: f64,
    pub step: u64,
}

/// Energies and shape measures, computed at output rate only.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Diagnostics {
    pub time: f64,
    pub step: u64,
    /// T = Σ ½ m |v|² with v the total velocity, J.
    pub kinetic: f64,
    /// Spring energy plus the potential of constant external forces
    /// (gravity, loads) measured from the initial positions, J.
    pub potential: f64,
    /// Spring energy alone, J.
    pub spring: f64,
    pub total: f64,
    /// (E − E0) / scale, scale = max(|E0|, largest kinetic energy seen).
    pub energy_rel_drift: f64,
    pub max_strain: f64,
    pub area: f64,
    pub stable: bool,
}

/// What a call to `step`/`advance` did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepReport {
    pub steps: u64,
    /// Force evaluations (each evaluates every spring once).
    pub evals: u64,
    /// False once the guard tripped; the state is then the last good one.
    pub stable: bool,
    /// Set when this call tripped the guard.
    pub tripped: Option<Trip>,
}

/// Why the guard stopped the simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trip {
    NonFinite { step: u64 },
    Exploded { step: u64, max_strain: f64 },
}

impl std::fmt::Display for Trip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Trip::NonFinite { step } => write!(f, "non-finite state at step {step}"),
            Trip::Exploded { step, max_strain } => {
                write!(f, "blow-up at step {step} (max strain {max_strain:.3e})")
            }
        }
    }
}

/// Strain above which the guard calls the state exploded (1000 %).
pub const STRAIN_LIMIT: f64 = 10.0;

/// A stage of the step, listed by `stages()` only when the scene uses it.
pub fn stage_names(world: &World) -> Vec<String> {
    let mut s = vec![format!("springs:{}", world.params.model.name())];
    s.push(format!("integrate:{}", world.params.scheme.name()));
    if world.params.kappa > 0.0 {
        s.push(match world.damping {
            Damping::Internal => "damping".into(),
            Damping::Dashpot => "damping:dashpot".into(),
        });
    }
    if world.drive.gravity.is_some() {
        s.push("gravity".into());
    }
    if !world.drive.loads.is_empty() {
        s.push("loads".into());
    }
    if world.drive.air_drag.is_some() {
        s.push("air_drag".into());
    }
    if world.drive.field.is_some() {
        s.push("velocity_field".into());
    }
    if !world.drive.pinned.is_empty() {
        s.push("pins".into());
    }
    if !world.drive.prescribed.is_empty() {
        s.push("prescribed".into());
    }
    s.push("guard".into());
    s
}

/// Topology, drive, parameters and state of one simulation.
#[derive(Debug, Clone)]
pub struct World {
    pub topo: Topology,
    pub drive: Drive,
    pub params: Params,
    /// What κ damps (material property, fixed per scene).
    pub damping: Damping,
    pub state: State,
    /// The state at t = 0 (after relax and perturbation), for `reset`.
    pub initial: State,
    /// External velocity u_i(t) = u0_i + a_ext,i (t − t0) (see `drive`).
    ext_u0: Vec<f64>,
    ext_a: Vec<f64>,
    ext_t0: f64,
    /// 1/m_i for moving vertices, 0 for fixed ones.
    inv_mass: Vec<f64>,
    /// Whether all moving vertices share one mass (fast path).
    uniform_mass: bool,
    /// Whether every vertex has damping multiplier 1 (fast path).
    uniform_kappa: bool,
    /// ω_max of the linearised system at the initial state for k = k_ref,
    /// m = m_ref; rescaled by sqrt((k/m)/(k_ref/m_ref)) on parameter changes.
    omega_ref: f64,
    km_ref: f64,
    energy0: f64,
    energy_scale: f64,
    pub stable: bool,
    pub trip: Option<Trip>,
    last_good: State,
}

impl World {
    /// Builds a world from validated parts. `x0` is the initial position
    /// (after relaxation and perturbation); rest data is already in `springs`.
    pub fn new(mesh: Mesh, springs: Springs, drive: Drive, params: Params, x0: Vec<f64>) -> Self {
        let mut world = Self::new_unanalysed(mesh, springs, drive, params, x0);
        world.refresh_omega();
        world
    }

    /// As `new` without the Lanczos run for ω_max (`omega_max()` is 0 until
    /// `refresh_omega`), for builders that change the state or the masses
    /// before the world is used: ω_max is then computed once, at the end.
    pub fn new_unanalysed(mesh: Mesh, springs: Springs, drive: Drive, params: Params, x0: Vec<f64>) -> Self {
        let n = mesh.n_verts();
        let adjacency = Adjacency::from_edges(n, &springs.ends);
        let max_valence = adjacency.max_valence();
        let mut is_fixed = vec![false; n];
        for &v in &drive.pinned {
            is_fixed[v as usize] = true;
        }
        for p in &drive.prescribed {
            for &v in &p.verts {
                is_fixed[v as usize] = true;
            }
        }
        let fixed: Vec<u32> = (0..n as u32).filter(|&v| is_fixed[v as usize]).collect();
        let mean_rest_len = if springs.is_empty() {
            0.0
        } else {
            springs.rest_len.iter().sum::<f64>() / springs.len() as f64
        };
        let topo = Topology {
            mesh,
            springs,
            adjacency,
            mass_scale: vec![1.0; n],
            kappa_scale: vec![1.0; n],
            is_fixed,
            fixed,
            max_valence,
            mean_rest_len,
            plan: ForcePlan::default(),
        };
        let mut topo = topo;
        topo.rebuild_plan();
        let mut w = vec![0.0; 3 * n];
        if let Some(v0) = drive.initial_velocity {
            for i in 0..n {
                if !topo.is_fixed[i] {
                    w[3 * i..3 * i + 3].copy_from_slice(&v0);
                }
            }
        }
        let state = State {
            x: x0,
            w,
            t: 0.0,
            step: 0,
        };
        let mut world = World {
            topo,
            drive,
            params,
            damping: Damping::Internal,
            initial: state.clone(),
            last_good: state.clone(),
            state,
            ext_u0: Vec::new(),
            ext_a: Vec::new(),
            ext_t0: 0.0,
            inv_mass: Vec::new(),
            uniform_mass: true,
            uniform_kappa: true,
            omega_ref: 0.0,
            km_ref: params.k / params.m,
            energy0: 0.0,
            energy_scale: 0.0,
            stable: true,
            trip: None,
        };
        world.rebuild_derived();
        world.km_ref = params.k / params.m;
        world.restart_energy_reference();
        world
    }

    /// Re-measures ω_max (Lanczos at the current positions and parameters)
    /// and restarts the energy reference.
    pub fn refresh_omega(&mut self) {
        self.omega_ref = analysis::omega_max_lanczos(self.spring_system(), &self.state.x);
        self.km_ref = self.params.k / self.params.m;
        self.restart_energy_reference();
    }

    pub fn n_verts(&self) -> usize {
        self.topo.n_verts()
    }

    /// The linearised spring system of the current parameters (for ω_max).
    pub fn spring_system(&self) -> analysis::SpringSystem<'_> {
        analysis::SpringSystem {
            model: self.params.model,
            k: self.params.k,
            m: self.params.m,
            springs: &self.topo.springs,
            mass_scale: &self.topo.mass_scale,
            is_fixed: &self.topo.is_fixed,
        }
    }

    /// Sets per-vertex mass and damping multipliers (payloads, lines).
    /// ω_max is not re-measured: call `refresh_omega` before using it.
    pub fn set_scales(&mut self, mass_scale: Vec<f64>, kappa_scale: Vec<f64>) {
        self.topo.mass_scale = mass_scale;
        self.topo.kappa_scale = kappa_scale;
        self.rebuild_derived();
    }

    /// Recomputes inverse masses and the external-velocity rates after m or
    /// the drive changed, folding the external velocity reached so far into u0.
    fn rebuild_derived(&mut self) {
        let n = self.n_verts();
        let t = self.state.t;
        if !self.ext_a.is_empty() || !self.ext_u0.is_empty() {
            let u = self.external_velocity_now(t);
            self.ext_u0 = u;
        }
        self.ext_t0 = t;
        self.inv_mass = (0..n)
            .map(|i| {
                if self.topo.is_fixed[i] {
                    0.0
                } else {
                    1.0 / (self.params.m * self.topo.mass_scale[i])
                }
            })
            .collect();
        self.uniform_mass = self.topo.mass_scale.iter().all(|&s| s == 1.0);
        self.uniform_kappa = self.topo.kappa_scale.iter().all(|&s| s == 1.0);
        let needs_u = self.drive.has_forces() || self.drive.initial_velocity.is_some();
        if needs_u {
            if self.ext_u0.len() != 3 * n {
                self.ext_u0 = vec![0.0; 3 * n];
                if let Some(v0) = self.drive.initial_velocity {
                    for i in 0..n {
                        if !self.topo.is_fixed[i] {
                            self.ext_u0[3 * i..3 * i + 3].copy_from_slice(&v0);
                        }
                    }
                }
            }
            let mut a = vec![0.0; 3 * n];
            if let Some(g) = self.drive.gravity {
                for i in 0..n {
                    if !self.topo.is_fixed[i] {
                        a[3 * i..3 * i + 3].copy_from_slice(&g);
                    }
                }
            }
            for &(v, f) in &self.drive.loads {
                let im = self.inv_mass[v as usize];
                for c in 0..3 {
                    a[3 * v as usize + c] += f[c] * im;
                }
            }
            self.ext_a = a;
        }
    }

    fn external_velocity_now(&self, t: f64) -> Vec<f64> {
        let n3 = 3 * self.n_verts();
        let mut u = vec![0.0; n3];
        if self.ext_u0.len() == n3 {
            u.copy_from_slice(&self.ext_u0);
        }
        let (decay, ramp) = self.external_decay(t);
        for i in 0..n3 {
            u[i] *= decay;
        }
        if self.ext_a.len() == n3 {
            for i in 0..n3 {
                u[i] += self.ext_a[i] * ramp;
            }
        }
        u
    }

    /// The external velocity evolves as du/dt = a_ext − c u (c the air drag,
    /// an external force, so a freely falling cloth has w = u and is not
    /// damped): u(t) = u0 · decay + a_ext · ramp with decay = e^{−c τ},
    /// ramp = (1 − e^{−c τ}) / c (= τ without drag), τ = t − t0.
    #[inline]
    fn external_decay(&self, t: f64) -> (f64, f64) {
        let tau = t - self.ext_t0;
        match self.drive.air_drag {
            Some(c) if c > 0.0 => {
                let e = (-c * tau).exp();
                (e, -(-c * tau).exp_m1() / c)
            }
            _ => (1.0, tau),
        }
    }

    /// Adds an external impulse (per unit mass, m/s) to vertex `v`: it changes
    /// the velocity and is booked as external, so damping does not remove it.
    /// Collision and fluid coupling go through here.
    pub fn add_external_velocity(&mut self, v: usize, dv: [f64; 3]) {
        let n3 = 3 * self.n_verts();
        if self.ext_u0.len() != n3 {
            self.ext_u0 = vec![0.0; n3];
        }
        for c in 0..3 {
            self.state.w[3 * v + c] += dv[c];
            self.ext_u0[3 * v + c] += dv[c];
        }
    }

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

    fn min_mass(&self) -> f64 {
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

    /// Back to the initial state (parameters kept), guard re-armed.
    pub fn reset(&mut self) {
        self.state = self.initial.clone();
        self.last_good = self.state.clone();
        self.ext_u0.clear();
        self.rebuild_derived();
        self.stable = true;
        self.trip = None;
        self.restart_energy_reference();
    }

    fn restart_energy_reference(&mut self) {
        let (t, v) = self.energies();
        self.energy0 = t + v.0;
        self.energy_scale = self.energy0.abs();
    }

    /// (kinetic, (potential incl. external, spring)).
    fn energies(&self) -> (f64, (f64, f64)) {
        let n = self.n_verts();
        let x = &self.state.x;
        let w = &self.state.w;
        let mut kin = 0.0;
        for i in 0..n {
            if self.topo.is_fixed[i] {
                continue;
            }
            let m = self.params.m * self.topo.mass_scale[i];
            let mut v = [w[3 * i], w[3 * i + 1], w[3 * i + 2]];
            if let Some(f) = &self.drive.field {
                let fv = f.at(&x[3 * i..3 * i + 3], self.state.t);
                for c in 0..3 {
                    v[c] += fv[c];
                }
            }
            kin += 0.5 * m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        }
        let spring = model::potential_energy(self.params.model, self.params.k, &self.topo.springs, x);
        let mut ext = 0.0;
        let x0 = &self.initial.x;
        if let Some(g) = self.drive.gravity {
            for i in 0..n {
                if self.topo.is_fixed[i] {
                    continue;
                }
                let m = self.params.m * self.topo.mass_scale[i];
                for c in 0..3 {
                    ext -= m * g[c] * (x[3 * i + c] - x0[3 * i + c]);
                }
            }
        }
        for &(v, f) in &self.drive.loads {
            for c in 0..3 {
                ext -= f[c] * (x[3 * v as usize + c] - x0[3 * v as usize + c]);
            }
        }
        (kin, (spring + ext, spring))
    }

    /// Energies, strain and area of the current state.
    pub fn diagnostics(&mut self) -> Diagnostics {
        let (kinetic, (potential, spring)) = self.energies();
        let total = kinetic + potential;
        self.energy_scale = self.energy_scale.max(kinetic);
        let scale = if self.energy_scale > 0.0 {
            self.energy_scale
        } else {
            1.0
        };
        Diagnostics {
            time: self.state.t,
            step: self.state.step,
            kinetic,
            potential,
            spring,
            total,
            energy_rel_drift: (total - self.energy0) / scale,
            max_strain: model::max_strain(&self.topo.springs, &self.state.x),
            area: self.topo.mesh.area_of(&self.state.x),
            stable: self.stable,
        }
    }

    /// The output-rate guard: checks for an exploded state, records the last
    /// good one, or restores it and stops. Returns false when it tripped.
    pub fn check_and_snapshot(&mut self) -> bool {
        if !self.stable {
            return false;
        }
        let strain = model::max_strain(&self.topo.springs, &self.state.x);
        let finite = self.state.x.iter().chain(&self.state.w).all(|v| v.is_finite());
        // A NaN strain counts as exploded.
        if !finite || strain.is_nan() || strain > STRAIN_LIMIT {
            self.trip = Some(if finite {
                Trip::Exploded {
                    step: self.state.step,
                    max_strain: strain,
                }
            } else {
                Trip::NonFinite {
                    step: self.state.step,
                }
            });
            self.state = self.last_good.clone();
            self.stable = false;
            return false;
        }
        self.last_good.clone_from(&self.state);
        true
    }

    fn trip_non_finite(&mut self) {
        self.trip = Some(Trip::NonFinite {
            step: self.state.step + 1,
        });
        self.state = self.last_good.clone();
        self.stable = false;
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

/// The right-hand side of SPEC §3 for the integrators:
/// dx/dt = w + v_field(x, t) (prescribed vertices: their motion, pinned: 0),
/// dw/dt = f_s / m + a_ext − κ (w − u(t)) (fixed vertices: 0).
pub struct ClothRhs<'a> {
    pub world: &'a World,
}

impl std::fmt::Debug for ClothRhs<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClothRhs").finish_non_exhaustive()
    }
}

impl ClothRhs<'_> {
    /// The per-vertex terms of dw/dt for components `o .. o + dv.len()`,
    /// added to the spring part already in `dv`: the paper's damping
    /// −κ (w − u(t)) (unless `dashpot_done`: the dashpot model damped along
    /// the springs instead), the external acceleration, air drag; then 0 on
    /// fixed vertices.
    fn vertex_terms(&self, t: f64, w: &[f64], o: usize, dv: &mut [f64], dashpot_done: bool) {
        let world = self.world;
        let p = &world.params;
        let n3 = 3 * world.n_verts();
        let has_u = world.ext_u0.len() == n3;
        let has_a = world.ext_a.len() == n3;
        let range = o..o + dv.len();
        if p.kappa > 0.0 && !dashpot_done {
            let (decay, ramp) = world.external_decay(t);
            let uniform_kappa = world.uniform_kappa;
            for (l, i) in range.clone().enumerate() {
                let mut u = 0.0;
                if has_u {
                    u += world.ext_u0[i] * decay;
                }
                if has_a {
                    u += world.ext_a[i] * ramp;
                }
                let kappa = if uniform_kappa {
                    p.kappa
                } else {
                    p.kappa * world.topo.kappa_scale[i / 3]
                };
                dv[l] -= kappa * (w[i] - u);
            }
        }
        if has_a {
            for (l, i) in range.clone().enumerate() {
                dv[l] += world.ext_a[i];
            }
        }
        if let Some(c) = world.drive.air_drag {
            for (l, i) in range.clone().enumerate() {
                dv[l] -= c * w[i];
            }
        }
        if p.kappa > 0.0 || has_a || world.drive.air_drag.is_some() {
            let is_fixed = &world.topo.is_fixed[o / 3..(o + dv.len()) / 3];
            for (v, d) in is_fixed.iter().zip(dv.chunks_exact_mut(3)) {
                if *v {
                    d.fill(0.0);
                }
            }
        }
    }
}

impl Dynamics for ClothRhs<'_> {
    fn len(&self) -> usize {
        3 * self.world.n_verts()
    }

    fn velocity(&mut self, t: f64, x: &[f64], w: &[f64], dx: &mut [f64]) {
        let world = self.world;
        dx.copy_from_slice(w);
        if let Some(field) = &world.drive.field {
            for i in 0..world.n_verts() {
                let f = field.at(&x[3 * i..3 * i + 3], t);
                for c in 0..3 {
                    dx[3 * i + c] += f[c];
                }
            }
        }
        for &v in &world.drive.pinned {
            dx[3 * v as usize..3 * v as usize + 3].fill(0.0);
        }
        for p in &world.drive.prescribed {
            let vel = p.motion.velocity(t);
            for &v in &p.verts {
                dx[3 * v as usize..3 * v as usize + 3].copy_from_slice(&vel);
            }
        }
    }

    fn acceleration(&mut self, t: f64, x: &[f64], w: &[f64], dv: &mut [f64]) {
        let world = self.world;
        let p = &world.params;
        let springs = &world.topo.springs;
        // The parallel kernel writes f/m on moving vertices and 0 on fixed
        // ones directly into dv (uniform masses fold 1/m into k).
        let topo = &world.topo;
        if world.uniform_mass {
            topo.plan
                .accel(p.model, p.k / p.m, springs, &topo.is_fixed, None, x, dv);
        } else {
            let im = Some(world.inv_mass.as_slice());
            topo.plan.accel(p.model, p.k, springs, &topo.is_fixed, im, x, dv);
        }
        if p.kappa > 0.0 && world.damping == Damping::Dashpot {
            // Kelvin–Voigt dashpots along the springs: a_i −= κ m/m_i ((v_i − v_j)·e) e.
            // Zero for rigid translation and at static equilibrium.
            let field = world.drive.field.as_ref();
            let vel = |i: usize| -> [f64; 3] {
                let mut v = [w[3 * i], w[3 * i + 1], w[3 * i + 2]];
                if let Some(f) = field {
                    let fv = f.at(&x[3 * i..3 * i + 3], t);
                    for c in 0..3 {
                        v[c] += fv[c];
                    }
                }
                v
            };
            for s in 0..springs.len() {
                let [i, j] = springs.ends[s];
                let (i, j) = (i as usize, j as usize);
                let d = [
                    x[3 * i] - x[3 * j],
                    x[3 * i + 1] - x[3 * j + 1],
                    x[3 * i + 2] - x[3 * j + 2],
                ];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if l <= 0.0 {
                    continue;
                }
                let (vi, vj) = (vel(i), vel(j));
                let rate =
                    ((vi[0] - vj[0]) * d[0] + (vi[1] - vj[1]) * d[1] + (vi[2] - vj[2]) * d[2]) / (l * l);
                let c = p.kappa * p.m * rate * springs.stiffness[s];
                for k in 0..3 {
                    dv[3 * i + k] -= c * d[k] * world.inv_mass[i];
                    dv[3 * j + k] += c * d[k] * world.inv_mass[j];
                }
            }
            self.vertex_terms(t, w, 0, dv, true);
        } else {
            self.vertex_terms(t, w, 0, dv, false);
        }
    }

    fn acceleration_fused(
        &mut self,
        t: f64,
        x: &[f64],
        w: &[f64],
        dv: &mut [f64],
        outs: &mut [&mut [f64]; 4],
        post: &StagePost,
    ) -> bool {
        let world = self.world;
        let p = &world.params;
        if p.kappa > 0.0 && world.damping == Damping::Dashpot {
            return false;
        }
        let topo = &world.topo;
        let (k, im) = if world.uniform_mass {
            (p.k / p.m, None)
        } else {
            (p.k, Some(world.inv_mass.as_slice()))
        };
        let this = &*self;
        let block_post = |o: usize, dvb: &mut [f64], b: &mut [&mut [f64]; 4]| {
            this.vertex_terms(t, w, o, dvb, false);
            post(o, dvb, b);
        };
        topo.plan.accel_fused(
            p.model,
            k,
            &topo.springs,
            &topo.is_fixed,
            im,
            x,
            dv,
            outs,
            &block_post,
        );
        true
    }

    fn velocity_is_v(&self) -> bool {
        self.world.drive.field.is_none() && self.world.drive.prescribed.is_empty()
    }

    fn acceleration_depends_on_x_only(&self) -> bool {
        self.world.params.kappa == 0.0 && self.world.drive.air_drag.is_none()
    }
}

/// Owns the integrator and the scratch buffers; steps a `World`.
#[derive(Debug, Clone)]
pub struct Stepper {
    pub integrator: Integrator,
    x_next: Vec<f64>,
    w_next: Vec<f64>,
    /// Parameters the integrator's carried data was built for.
    last_params: Option<Params>,
}

impl Stepper {
    pub fn new(world: &World) -> Self {
        let n3 = 3 * world.n_verts();
        Self {
            integrator: Integrator::new(n3),
            x_next: vec![0.0; n3],
            w_next: vec![0.0; n3],
            last_params: None,
        }
    }

    /// One step of Δt. Commits the new state only when it is finite; a
    /// non-finite result restores the last good state and stops the world.
    pub fn step(&mut self, world: &mut World) -> StepReport {
        if !world.stable {
            return StepReport {
                stable: false,
                ..Default::default()
            };
        }
        if self.last_params != Some(world.params) {
            self.integrator.invalidate();
            self.last_params = Some(world.params);
        }
        let (scheme, dt, t) = (world.params.scheme, world.params.dt, world.state.t);
        let info: StepInfo = {
            let mut rhs = ClothRhs { world };
            self.integrator.step(
                scheme,
                &mut rhs,
                t,
                dt,
                &world.state.x,
                &world.state.w,
                &mut self.x_next,
                &mut self.w_next,
            )
        };
        if !all_finite(&self.x_next) || !all_finite(&self.w_next) {
            world.trip_non_finite();
            return StepReport {
                steps: 0,
                evals: info.evals as u64,
                stable: false,
                tripped: world.trip,
            };
        }
        std::mem::swap(&mut world.state.x, &mut self.x_next);
        std::mem::swap(&mut world.state.w, &mut self.w_next);
        world.state.t = t + dt;
        world.state.step += 1;
        StepReport {
            steps: 1,
            evals: info.evals as u64,
            stable: true,
            tripped: None,
        }
    }

    /// `n` steps; stops early when the guard trips.
    pub fn advance(&mut self, world: &mut World, n: u64) -> StepReport {
        let mut rep = StepReport {
            stable: world.stable,
            ..Default::default()
        };
        for _ in 0..n {
            let r = self.step(world);
            rep.steps += r.steps;
            rep.evals += r.evals;
            rep.stable = r.stable;
            if !r.stable {
                rep.tripped = r.tripped.or(world.trip);
                break;
            }
        }
        rep
    }
}

/// True when every value is finite. A sum of v · 0 is NaN exactly when some
/// v is NaN or infinite; eight independent sums per chunk let the compiler
/// vectorise, and long vectors are split over rayon.
pub fn all_finite(v: &[f64]) -> bool {
    use rayon::prelude::*;
    fn chunk(v: &[f64]) -> bool {
        let mut acc = [0.0f64; 8];
        let mut it = v.chunks_exact(8);
        for c in &mut it {
            for l in 0..8 {
                acc[l] += c[l] * 0.0;
            }
        }
        let tail = it.remainder().iter().fold(0.0, |a, x| a + x * 0.0);
        acc.iter().sum::<f64>() + tail == 0.0
    }
    const PAR: usize = 1 << 16;
    if v.len() < PAR {
        chunk(v)
    } else {
        v.par_chunks(PAR / 2).all(chunk)
    }
}

/// Static equilibrium under springs, pins and constant loads (scene
/// `initial.relax`): FIRE minimisation of V_springs − Σ f_ext · x over the
/// moving vertices. Returns the largest residual force per vertex reached (N).
pub fn relax(world: &mut World, tolerance: f64, max_iters: usize) -> f64 {
    let n = world.n_verts();
    let n3 = 3 * n;
    let p = world.params;
    let mut f = vec![0.0; n3];
    let mut vel = vec![0.0; n3];
    let omega = world.omega_max().max(1e-12);
    // FIRE (Bitzek et al. 2006) with unit masses scaled so ω Δt ≈ 0.3.
    let mut dt = 0.3 / omega * (p.m).sqrt();
    let dt_max = 10.0 * dt;
    let mut alpha = 0.1;
    let mut since_neg = 0;
    let ext_f: Vec<f64> = {
        let mut e = vec![0.0; n3];
        if let Some(g) = world.drive.gravity {
            for i in 0..n {
                let m = p.m * world.topo.mass_scale[i];
                for c in 0..3 {
                    e[3 * i + c] += m * g[c];
                }
            }
        }
        for &(v, ff) in &world.drive.loads {
            for c in 0..3 {
                e[3 * v as usize + c] += ff[c];
            }
        }
        e
    };
    let residual = |f: &[f64]| -> f64 {
        f.chunks_exact(3)
            .map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())
            .fold(0.0, f64::max)
    };
    let force = |x: &[f64], f: &mut [f64]| {
        model::accumulate_forces(p.model, p.k, &world.topo.springs, x, f);
        for i in 0..n3 {
            f[i] += ext_f[i];
        }
        for &v in &world.topo.fixed {
            f[3 * v as usize..3 * v as usize + 3].fill(0.0);
        }
    };
    let mut x = world.state.x.clone();
    force(&x, &mut f);
    let mut res = residual(&f);
    let mut it = 0;
    while it < max_iters && res > tolerance {
        let power: f64 = f.iter().zip(&vel).map(|(a, b)| a * b).sum();
        let fn_ = f.iter().map(|a| a * a).sum::<f64>().sqrt();
        let vn = vel.iter().map(|a| a * a).sum::<f64>().sqrt();
        if power > 0.0 {
            for i in 0..n3 {
                vel[i] = (1.0 - alpha) * vel[i] + alpha * f[i] / fn_.max(1e-300) * vn;
            }
            since_neg += 1;
            if since_neg > 5 {
                dt = (dt * 1.1).min(dt_max);
                alpha *= 0.99;
            }
        } else {
            vel.fill(0.0);
            dt *= 0.5;
            alpha = 0.1;
            since_neg = 0;
        }
        // Semi-implicit Euler with unit mass.
        for i in 0..n3 {
            vel[i] += dt * f[i] / p.m;
            x[i] += dt * vel[i];
        }
        force(&x, &mut f);
        res = residual(&f);
        it += 1;
        if !res.is_finite() {
            break;
        }
    }
    if res.is_finite() {
        world.state.x = x;
        world.initial = world.state.clone();
        world.last_good = world.state.clone();
        world.restart_energy_reference();
    }
    res
}

impl World {
    /// Replaces the initial state's positions (after perturbation) and
    /// re-derives everything that depends on them.
    pub fn set_initial_positions(&mut self, x: Vec<f64>) {
        self.set_initial_positions_unanalysed(x);
        self.refresh_omega();
    }

    /// `set_initial_positions` without re-measuring ω_max (call `refresh_omega`).
    pub fn set_initial_positions_unanalysed(&mut self, x: Vec<f64>) {
        self.state.x = x;
        self.initial = self.state.clone();
        self.last_good = self.state.clone();
    }

    /// Whether vertex v is held by a prescribed motion.
    pub fn motion_of(&self, v: u32) -> Option<&Motion> {
        self.drive
            .prescribed
            .iter()
            .find(|p| p.verts.contains(&v))
            .map(|p| &p.motion)
    }

    /// Inverse masses (0 for fixed vertices).
    pub fn inv_mass(&self) -> &[f64] {
        &self.inv_mass
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::integrate::{Dynamics, Restricted};

    /// The Nyström form RK4 takes for position-only forces is the classical
    /// method: over 200 steps of a bumped drum the two agree to round-off
    /// (relative to how far the state moved), while one step of a 2nd-order
    /// scheme would already differ by ~Δt³.
    #[test]
    fn nystrom_rk4_is_classical_rk4_to_round_off() {
        let w = world(
            r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [40, 40]},
                "material": {"k": 1000, "m": 0.5}, "pin": {"boundary": true},
                "drive": {"gravity": [0, 0, -9.81]},
                "initial": {"perturb": {"kind": "sine_bump", "amplitude": 0.05}},
                "integrator": {"scheme": "rk4", "dt": 1e-3}}"#,
        );
        assert!(ClothRhs { world: &w }.acceleration_depends_on_x_only());
        let n3 = 3 * w.n_verts();
        let run = |classical: bool| {
            let mut integ = Integrator::new(n3);
            let (mut x, mut v) = (w.state.x.clone(), w.state.w.clone());
            let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
            for s in 0..200 {
                let t = s as f64 * 1e-3;
                if classical {
                    let mut sys = Restricted {
                        sys: ClothRhs { world: &w },
                        fused: true,
                        x_only: false,
                    };
                    integ.step(Scheme::Rk4, &mut sys, t, 1e-3, &x, &v, &mut xo, &mut vo);
                } else {
                    let mut sys = ClothRhs { world: &w };
                    integ.step(Scheme::Rk4, &mut sys, t, 1e-3, &x, &v, &mut xo, &mut vo);
                }
                std::mem::swap(&mut x, &mut xo);
                std::mem::swap(&mut v, &mut vo);
            }
            (x, v)
        };
        let (xn, vn) = run(false);
        let (xc, vc) = run(true);
        let max = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        let moved = max(&xc, &w.state.x);
        let vmax = vc.iter().fold(0.0f64, |m, p| m.max(p.abs()));
        assert!(moved > 1e-3 && vmax > 1e-2, "the drum moved: {moved}, {vmax}");
        let (dx, dv) = (max(&xn, &xc), max(&vn, &vc));
        assert!(dx > 0.0, "the two forms round differently");
        assert!(
            dx < 1e-12 * moved.max(1.0) && dv < 1e-11 * vmax.max(1.0),
            "dx {dx:e}, dv {dv:e}"
        );
    }

    fn world(json: &str) -> World {
        let scene = crate::scene::parse_str(json, "test", std::path::Path::new(".")).expect("valid scene");
        crate::scene::build(&scene).world
    }

    /// The fused RK4 and Verlet (updates inside the force pass) give the
    /// same bits as the separate passes, with gravity and pins (RK4 with
    /// damping, the classical tableau, and without, the Nyström form; Verlet
    /// fuses only for x-only forces), on a mesh of several kernel blocks, on one and two threads.
    #[test]
    fn fused_steps_are_bitwise_the_separate_passes() {
        for (scheme, kappa) in [(Scheme::Rk4, 0.3), (Scheme::Rk4, 0.0), (Scheme::Verlet, 0.0)] {
            let w = world(&format!(
                r#"{{"name": "t", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [79, 79]}},
                    "material": {{"k": 1000, "m": 0.5, "kappa": {kappa}}}, "pin": {{"boundary": true}},
                    "drive": {{"gravity": [0, 0, -9.81]}},
                    "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.05}}}},
                    "integrator": {{"scheme": "rk4", "dt": 1e-4}}}}"#
            ));
            assert!(w.topo.plan.ghosts() > 0);
            let fused_path = {
                let mut outs: [&mut [f64]; 4] = [&mut [], &mut [], &mut [], &mut []];
                let n3 = 3 * w.n_verts();
                let (x, v, mut dv) = (w.state.x.clone(), w.state.w.clone(), vec![0.0; n3]);
                ClothRhs { world: &w }.acceleration_fused(0.0, &x, &v, &mut dv, &mut outs, &|_, _, _| {})
            };
            assert!(fused_path, "{scheme:?}: the fused path is taken");
            let (xs, vs) = steps(&w, scheme, false, 1);
            assert!(xs.iter().zip(&w.state.x).any(|(a, b)| a != b), "the state moved");
            for (fused, threads) in [(true, 1), (true, 2), (false, 2)] {
                let (x, v) = steps(&w, scheme, fused, threads);
                let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
                assert!(
                    same(&x, &xs) && same(&v, &vs),
                    "{scheme:?}: fused {fused}, {threads} threads"
                );
            }
        }
    }

    /// Five steps of `scheme` from the world's state, with or without the
    /// fused path, on `threads` threads.
    fn steps(w: &World, scheme: Scheme, fused: bool, threads: usize) -> (Vec<f64>, Vec<f64>) {
        let n3 = 3 * w.n_verts();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let mut integ = Integrator::new(n3);
            let (mut x, mut v) = (w.state.x.clone(), w.state.w.clone());
            let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
            for s in 0..5 {
                let t = s as f64 * 1e-4;
                if fused {
                    integ.step(
                        scheme,
                        &mut ClothRhs { world: w },
                        t,
                        1e-4,
                        &x,
                        &v,
                        &mut xo,
                        &mut vo,
                    );
                } else {
                    let mut sys = Restricted {
                        sys: ClothRhs { world: w },
                        fused: false,
                        x_only: true,
                    };
                    integ.step(scheme, &mut sys, t, 1e-4, &x, &v, &mut xo, &mut vo);
                }
                std::mem::swap(&mut x, &mut xo);
                std::mem::swap(&mut v, &mut vo);
            }
            (x, v)
        })
    }
}
