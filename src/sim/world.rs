//! `World` (topology and state), `Params` (k, m, κ, Δt, scheme), `Stepper`
//! (integrator scratch and the stages a scene needs), diagnostics, and the
//! blow-up guard that keeps the last good state.
//!
//! Invariants: no I/O; a step never allocates; a step never panics on user
//! data and never commits a non-finite state; pinned vertices are not moved.

use crate::sim::analysis;
use crate::sim::drive::{Drive, Motion};
use crate::sim::kernel::ForcePlan;
use crate::sim::mesh::{Adjacency, Mesh};
use crate::sim::model::{self, SpringModel, Springs};
use crate::sim::{Damping, Params, STRAIN_LIMIT, Trip};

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

/// A stage of the step, listed by `stages()` only when the scene uses it.
pub fn stage_names(world: &World) -> Vec<String> {
    let mut s = vec![format!("springs:{}", world.params.model.name())];
    s.push(format!("integrate:{}", world.params.scheme.name()));
    if world.params.kappa > 0.0 {
        s.push(match world.damping {
            Damping::Paper => "damping:paper".into(),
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
    /// Private to `sim`: `set_params_unchecked` keeps `inv_mass` in step with m.
    pub(super) params: Params,
    /// What κ damps (material property, fixed per scene).
    pub damping: Damping,
    pub state: State,
    /// The state at t = 0 (after relax and perturbation), for `reset`.
    pub initial: State,
    /// External velocity u_i(t) = u0_i + a_ext,i (t − t0) (see `drive`).
    pub(super) ext_u0: Vec<f64>,
    pub(super) ext_a: Vec<f64>,
    pub(super) ext_t0: f64,
    /// 1/m_i for moving vertices, 0 for fixed ones.
    pub(super) inv_mass: Vec<f64>,
    /// Whether all moving vertices share one mass (fast path).
    pub(super) uniform_mass: bool,
    /// Whether every vertex has damping multiplier 1 (fast path).
    pub(super) uniform_kappa: bool,
    /// ω_max of the linearised system at the initial state for k = k_ref,
    /// m = m_ref; rescaled by sqrt((k/m)/(k_ref/m_ref)) on parameter changes.
    pub(super) omega_ref: f64,
    /// The configuration-independent bound of the live Δt check at k_ref,
    /// m_ref: ω_max of the Model-I Hessian for Models I, II and Choi–Ko
    /// (each Model-II spring block has eigenvalues k and k (1 − l0/l) ≤ k,
    /// so H_II ≼ H_I whatever the state), ω_max itself otherwise.
    pub(super) omega_live_ref: f64,
    pub(super) km_ref: f64,
    pub(super) energy0: f64,
    pub(super) energy_scale: f64,
    pub stable: bool,
    pub trip: Option<Trip>,
    pub(super) last_good: State,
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
            damping: Damping::default(),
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
            omega_live_ref: 0.0,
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
        let sys = self.spring_system();
        // Choi–Ko at rest sits exactly at the kink, where the compressed
        // side's Hessian is zero: take ω_max from the tension side (Model-II).
        let tension = analysis::SpringSystem {
            model: match sys.model {
                SpringModel::ChoiKo => SpringModel::Fabric,
                m => m,
            },
            ..sys
        };
        let omega = analysis::omega_max_lanczos(tension, &self.state.x);
        let live = match sys.model {
            SpringModel::Fabric | SpringModel::ChoiKo => {
                let linear = analysis::SpringSystem {
                    model: SpringModel::Linear,
                    ..sys
                };
                analysis::omega_max_lanczos(linear, &self.state.x).max(omega)
            }
            _ => omega,
        };
        self.omega_ref = omega;
        self.omega_live_ref = live;
        self.km_ref = self.params.k / self.params.m;
        self.restart_energy_reference();
    }

    pub fn n_verts(&self) -> usize {
        self.topo.n_verts()
    }

    /// The live parameters. Change them with `apply_params` (validated) or
    /// `set_params_unchecked`, which both keep the inverse masses in step.
    #[inline]
    pub fn params(&self) -> Params {
        self.params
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
    pub(super) fn rebuild_derived(&mut self) {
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

    pub(super) fn external_velocity_now(&self, t: f64) -> Vec<f64> {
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
    pub(super) fn external_decay(&self, t: f64) -> (f64, f64) {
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
    ///
    /// u(t) = u0 e^{−c (t − t0)} + …: an impulse at time t is booked into u0
    /// as dv e^{c (t − t0)}, so that u(t) gains exactly dv at its own time
    /// and air drag decays it from then on, not from t0.
    pub fn add_external_velocity(&mut self, v: usize, dv: [f64; 3]) {
        let n3 = 3 * self.n_verts();
        if self.ext_u0.len() != n3 {
            self.ext_u0 = vec![0.0; n3];
        }
        let (mut decay, _) = self.external_decay(self.state.t);
        if decay < 1e-3 {
            // Restart the reference time before e^{c (t − t0)} grows large.
            self.rebase_external();
            decay = 1.0;
        }
        for c in 0..3 {
            self.state.w[3 * v + c] += dv[c];
            self.ext_u0[3 * v + c] += dv[c] / decay;
        }
    }

    /// Folds the external velocity reached by now into u0 and restarts its
    /// reference time t0 at the current time (u(t) is unchanged).
    fn rebase_external(&mut self) {
        let t = self.state.t;
        self.ext_u0 = self.external_velocity_now(t);
        self.ext_t0 = t;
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

    pub(super) fn restart_energy_reference(&mut self) {
        let (t, v) = self.energies();
        self.energy0 = t + v.0;
        self.energy_scale = self.energy0.abs();
    }

    /// (kinetic, (potential incl. external, spring)).
    pub(super) fn energies(&self) -> (f64, (f64, f64)) {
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
        let energies = self.energies();
        let strain = model::max_strain(&self.topo.springs, &self.state.x);
        let area = self.topo.mesh.area_of(&self.state.x);
        self.diagnostics_from(energies, strain, area)
    }

    /// `Diagnostics` of the current state from its energies (as `energies`
    /// returns them), max strain and area.
    fn diagnostics_from(&mut self, energies: (f64, (f64, f64)), max_strain: f64, area: f64) -> Diagnostics {
        let (kinetic, (potential, spring)) = energies;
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
            max_strain,
            area,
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
        self.guard(finite, strain)
    }

    /// `check_and_snapshot` followed by `diagnostics`, with the same results
    /// bit for bit (each quantity computed by the same code, the strain the
    /// guard measured reported rather than measured again), but with the
    /// passes over the springs (energy, strain), the triangles (area) and the
    /// vertices (finiteness) run concurrently on the rayon pool: the
    /// output-rate work of the headless runner, which otherwise ran on one
    /// thread while the others waited.
    pub fn check_and_diagnose(&mut self) -> Diagnostics {
        if !self.stable {
            return self.diagnostics();
        }
        let this = &*self;
        let (energies, (strain, (area, finite))) = rayon::join(
            || this.energies(),
            || {
                rayon::join(
                    || model::max_strain(&this.topo.springs, &this.state.x),
                    || {
                        rayon::join(
                            || this.topo.mesh.area_of(&this.state.x),
                            || this.state.x.iter().chain(&this.state.w).all(|v| v.is_finite()),
                        )
                    },
                )
            },
        );
        if !self.guard(finite, strain) {
            // Restored: the diagnostics of the state now current.
            return self.diagnostics();
        }
        self.diagnostics_from(energies, strain, area)
    }

    /// The guard's decision on a measured state, then the snapshot of the
    /// last good one (`check_and_snapshot`).
    fn guard(&mut self, finite: bool, strain: f64) -> bool {
        if !self.guard_checked(finite, strain) {
            return false;
        }
        self.last_good.clone_from(&self.state);
        true
    }

    /// The guard's decision alone: a non-finite state, a NaN strain or one
    /// above `STRAIN_LIMIT` restores the last good state and stops (false);
    /// otherwise nothing changes (true).
    fn guard_checked(&mut self, finite: bool, strain: f64) -> bool {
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
        true
    }

    /// Stops the world for a reason found outside the guard (a fluid
    /// scene's fabric leaving the fluid box, `Trip::LeftFluidBox`), the way
    /// the guard does: the last good state is restored and kept.
    pub fn stop_with(&mut self, trip: Trip) {
        self.trip = Some(trip);
        self.state = self.last_good.clone();
        self.stable = false;
    }

    pub(super) fn trip_non_finite(&mut self) {
        self.trip = Some(Trip::NonFinite {
            step: self.state.step + 1,
        });
        self.state = self.last_good.clone();
        self.stable = false;
    }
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
