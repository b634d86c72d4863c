//! The coupled fabric–fluid step of scenes with a `"fluid"` block (issue 7,
//! SPEC §3 "fluid coupling exchanges the normal component of impulse",
//! §8.6 parachutes), and the parachute measurements (projected canopy area,
//! drag, payload velocity, line tension).
//!
//! One fluid step of length Δt_f = n_sub · Δt carries n_sub fabric steps of
//! the scene's Δt (chosen from ω_max like every other scene):
//!
//! 1. `Fluid::advance_momentum(Δt_f)` (advection, viscosity, old pressure);
//! 2. the immersed-boundary exchange (`ib::IbCoupler::exchange`) between the
//!    coupled surface vertices (canopy; never lines or payload) and the flow:
//!    normal impulses J_i that make the normal velocities agree (or obey the
//!    Darcy seepage law); the fluid gets −J_i n_i at once;
//! 3. `Fluid::project(Δt_f)`; with `coupling.rounds` > 1, exchange and
//!    projection repeat, so the condition holds on the projected flow too;
//! 4. the fabric gets +J_i n_i as an *external* velocity change
//!    (`World::add_external_velocity`, like collision impulses), so the
//!    paper's damping −κ (w − u) acts on the spring motion only and does not
//!    fight the pressure load;
//! 5. n_sub fabric steps (the scene's scheme) follow.
//!
//! n_sub is, by default, the largest count with Δt_f inside the fluid's CFL
//! limit, recomputed every fluid step (`Substeps::Auto`). Every impulse is
//! applied to both sides at once, so the momentum given to the fabric plus
//! the fluid's momentum change from the exchange is zero to round-off; the
//! running totals are kept (`CouplingTotals`) and tested.
//!
//! No I/O; after `Coupling::new` a fluid step does not allocate (normals,
//! areas and impulses live here). Scenes without a fluid block never build
//! a `Coupling`.

use crate::fluid::ib::{self, ExchangeReport, IbCoupler, IbParams, Surface};
use crate::fluid::{Fluid, FluidError, FluidParams, FluidReport};
use crate::sim::mesh::Mesh;
use crate::sim::{Trip, World};

/// A velocity component faster than this many times the undisturbed
/// stream stops a coupled run ([`Trip::RunawayFlow`]). The cheap G-11 of
/// `tests/it/parachute_box.rs` in the shipped configuration stays below
/// 1.12 times the stream for 1.5 s, a held disk blocking 11 % of a small
/// box below 3 times (44 % blockage reached 8.7 times); a reverse flow
/// through an open face or a drifting canopy grew to 5 and 10 times it
/// before anything non-finite showed (docs/parachute_opening.md, "Past
/// the scene's duration").
pub const FLOW_SPEED_LIMIT: f64 = 10.0;

/// Which vertices of a canopy mesh are what.
#[derive(Debug, Clone, PartialEq)]
pub struct CanopyRoles {
    /// Vertices `0..canopy_verts` are the canopy surface.
    pub canopy_verts: usize,
    /// Index in `mesh.curves` of each suspension line.
    pub lines: Vec<usize>,
    /// The payload vertex (end of every line).
    pub payload: u32,
    /// Rest length of each line, m.
    pub line_lengths: Vec<f64>,
}

/// Fabric sub-steps per fluid step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Substeps {
    /// As many fabric steps as fit in the fluid's CFL-limited step.
    Auto,
    Fixed(u64),
}

/// A validated `"fluid"` block.
#[derive(Debug, Clone, PartialEq)]
pub struct FluidSpec {
    pub params: FluidParams,
    pub ib: IbParams,
    /// Exchange–projection rounds per fluid step (≥ 1).
    pub rounds: usize,
    pub substeps: Substeps,
    /// Surface vertices that exchange impulse with the flow (canopy
    /// vertices; never line or payload vertices).
    pub coupled: Vec<u32>,
    /// Added-mass layer thickness in cells (0: off).
    pub added_mass: f64,
    /// `frame: "payload"`: the payload vertex the frame follows.
    pub follow: Option<u32>,
}

/// What the last fluid step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FluidStepReport {
    /// Fluid step Δt_f, s, and the fabric steps it carries.
    pub dt_fluid: f64,
    pub substeps: u64,
    /// The last projection of the step.
    pub fluid: FluidReport,
    /// The last exchange round.
    pub exchange: ExchangeReport,
    /// Total impulse given to the coupled points this step (all rounds), N·s.
    pub impulse_on_points: [f64; 3],
    /// Of that, what the moving fabric received as velocity (Σ m Δw), N·s.
    pub impulse_on_fabric: [f64; 3],
    /// Change of the fluid's momentum by the exchange rounds, N·s.
    pub fluid_momentum_change: [f64; 3],
    /// Force of the flow on the surface, Σ J / Δt_f, N.
    pub force: [f64; 3],
    /// Largest `max|∇·u| / (pressure_tol · max|∇·u*|)` over the rounds.
    pub div_ratio: f64,
    /// Momentum the added mass moved from the fabric to the fluid since the
    /// last fluid step (included in `impulse_on_points` with a minus sign
    /// and in `fluid_momentum_change`), N·s.
    pub added_mass_impulse: [f64; 3],
    /// Where the wall time of this step went, s: advection (with the old
    /// pressure gradient), implicit viscosity, the pressure solves of all
    /// rounds, the exchange (stencils, sweeps, normals, areas and the
    /// fabric's share), and the fabric sub-steps since the previous fluid
    /// step (everything the caller did between the two fluid steps).
    pub advection_wall_s: f64,
    pub viscosity_wall_s: f64,
    pub pressure_wall_s: f64,
    pub exchange_wall_s: f64,
    pub fabric_wall_s: f64,
}

/// Running totals over the whole run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CouplingTotals {
    pub fluid_steps: u64,
    pub impulse_on_points: [f64; 3],
    pub fluid_momentum_change: [f64; 3],
    /// Σ |J| over steps and components, the scale of the balance, N·s.
    pub impulse_abs: f64,
    /// Largest `div_after / div_tolerance` of any projection (≤ 1 when every
    /// projection met its tolerance).
    pub max_div_ratio: f64,
    /// Largest `max|∇·u|` after any projection, 1/s.
    pub max_div_after: f64,
    /// Projections that stopped at the CG iteration cap.
    pub unconverged: u64,
    /// Pressure CG iterations, summed.
    pub pressure_iters: u64,
    /// Implicit-viscosity CG iterations (three components), summed.
    pub viscous_iters: u64,
    /// Fabric sub-steps taken while coupled (calls of
    /// [`Coupling::fabric_step_done`]).
    pub fabric_steps: u64,
    /// Wall time spent in the fluid and the exchange, s.
    pub fluid_wall_s: f64,
    /// The split of the wall time, summed over the steps
    /// ([`FluidStepReport::advection_wall_s`] ...), s. `fabric_wall_s` is
    /// the time between fluid steps (the fabric sub-steps).
    pub advection_wall_s: f64,
    pub viscosity_wall_s: f64,
    pub pressure_wall_s: f64,
    pub exchange_wall_s: f64,
    pub fabric_wall_s: f64,
}

/// The fluid, the coupler and their scratch, owned by the session.
#[derive(Debug)]
pub struct Coupling {
    pub spec: FluidSpec,
    pub fluid: Fluid,
    ib: IbCoupler,
    normals: Vec<[f64; 3]>,
    areas: Vec<f64>,
    vel: Vec<f64>,
    impulse: Vec<f64>,
    round_impulse: Vec<f64>,
    /// Pressure jump [p] per vertex after the last step, Pa.
    pub jump: Vec<f64>,
    /// Added mass (`FluidSpec::added_mass` > 0): per vertex the share
    /// m_a / (m + m_a) of a sub-step's normal velocity change that the air
    /// takes, the fabric velocity after the last correction, and the
    /// momentum banked for the fluid since the last fluid step.
    added_share: Vec<f64>,
    w_ref: Vec<f64>,
    bank: Vec<f64>,
    /// Velocity of the current frame relative to the scene's (tunnel)
    /// frame, m/s: zero unless `frame: "payload"`, then the payload's
    /// velocity change along the stream so far.
    pub frame_velocity: [f64; 3],
    /// Fabric steps left before the next fluid step.
    sub_left: u64,
    /// When the last fluid step ended (the fabric sub-steps' clock).
    last_end: Option<std::time::Instant>,
    pub last: FluidStepReport,
    pub totals: CouplingTotals,
}

impl Coupling {
    pub fn new(spec: &FluidSpec, n_verts: usize) -> Result<Self, FluidError> {
        let fluid = Fluid::new(spec.params.clone())?;
        let mut ib = IbCoupler::new(spec.ib)?;
        ib.reserve(spec.coupled.len());
        Ok(Self {
            spec: spec.clone(),
            fluid,
            ib,
            normals: vec![[0.0; 3]; n_verts],
            areas: vec![0.0; n_verts],
            vel: vec![0.0; 3 * n_verts],
            impulse: vec![0.0; 3 * n_verts],
            round_impulse: vec![0.0; 3 * n_verts],
            jump: vec![0.0; n_verts],
            added_share: vec![0.0; n_verts],
            w_ref: vec![0.0; 3 * n_verts],
            bank: vec![0.0; 3 * n_verts],
            frame_velocity: [0.0; 3],
            sub_left: 0,
            last_end: None,
            last: FluidStepReport::default(),
            totals: CouplingTotals::default(),
        })
    }

    /// Back to the initial flow.
    pub fn reset(&mut self) -> Result<(), FluidError> {
        self.fluid = Fluid::new(self.spec.params.clone())?;
        self.sub_left = 0;
        self.last_end = None;
        self.last = FluidStepReport::default();
        self.totals = CouplingTotals::default();
        self.jump.fill(0.0);
        self.added_share.fill(0.0);
        self.bank.fill(0.0);
        self.frame_velocity = [0.0; 3];
        Ok(())
    }

    /// Whether the next fabric step starts a new fluid step.
    pub fn due(&self) -> bool {
        self.sub_left == 0
    }

    /// Books one fabric step as done and, with added mass, hands the air
    /// its share of the step's normal velocity change. Returns whether the
    /// fabric's velocities were changed (the integrator must then forget
    /// its cache).
    ///
    /// Added mass: a light canopy vertex pulled by its springs would cross
    /// a good part of a cell within one fluid step before the next exchange
    /// lets the air resist, and the canopy stops blocking the flow (the
    /// mass window of docs/parachute_opening.md). Here each coupled vertex
    /// moves, normal to the canopy, as if it carried an air layer of mass
    /// m_a = added_mass · ρ · A · h: after every fabric step the share
    /// m_a / (m + m_a) of its normal velocity change is taken off the
    /// fabric and banked, and the next fluid step spreads the bank into
    /// the flow before its exchange. Momentum moves, it is not made: the
    /// fabric's loss is the fluid's gain (booked in the step report).
    pub fn fabric_step_done(&mut self, world: &mut World) -> bool {
        self.sub_left = self.sub_left.saturating_sub(1);
        self.totals.fabric_steps += 1;
        if self.spec.added_mass == 0.0 {
            return false;
        }
        for &v in &self.spec.coupled {
            let v = v as usize;
            let share = self.added_share[v];
            if share == 0.0 {
                continue;
            }
            // share > 0 only for moving vertices (1/m > 0).
            let m = 1.0 / world.inv_mass()[v];
            let w = &mut world.state.w;
            let n = self.normals[v];
            let dn: f64 = (0..3)
                .map(|c| (w[3 * v + c] - self.w_ref[3 * v + c]) * n[c])
                .sum();
            let taken = share * dn;
            for c in 0..3 {
                w[3 * v + c] -= taken * n[c];
                self.bank[3 * v + c] += m * taken * n[c];
                self.w_ref[3 * v + c] = w[3 * v + c];
            }
        }
        true
    }

    /// Spreads the added-mass bank into the flow at the vertices' current
    /// positions (what a stencil cannot reach goes back to the fabric).
    fn spread_bank(&mut self, world: &mut World, rep: &mut FluidStepReport) {
        let p0 = self.fluid.momentum();
        for &v in &self.spec.coupled {
            let v = v as usize;
            let b = [self.bank[3 * v], self.bank[3 * v + 1], self.bank[3 * v + 2]];
            if b == [0.0; 3] {
                continue;
            }
            let x = [
                world.state.x[3 * v],
                world.state.x[3 * v + 1],
                world.state.x[3 * v + 2],
            ];
            let given = self.fluid.spread_impulse(x, b);
            let im = world.inv_mass()[v];
            for c in 0..3 {
                rep.added_mass_impulse[c] += given[c];
                world.state.w[3 * v + c] += (b[c] - given[c]) * im;
                self.bank[3 * v + c] = 0.0;
            }
        }
        let p1 = self.fluid.momentum();
        for c in 0..3 {
            rep.fluid_momentum_change[c] += p1[c] - p0[c];
            rep.impulse_on_points[c] -= rep.added_mass_impulse[c];
        }
    }

    /// Fabric sub-steps the next fluid step would carry at fabric step `dt`.
    pub fn substeps_for(&self, dt: f64) -> u64 {
        self.substeps_at(dt, self.fluid.max_speed())
    }

    /// [`Coupling::substeps_for`] with the flow's largest velocity
    /// component already at hand.
    fn substeps_at(&self, dt: f64, max_speed: f64) -> u64 {
        match self.spec.substeps {
            Substeps::Fixed(n) => n,
            Substeps::Auto => {
                let limit = self.fluid.stable_dt_at(max_speed);
                if limit.is_finite() && dt > 0.0 {
                    ((limit / dt) * (1.0 + 1e-12)).floor().max(1.0) as u64
                } else {
                    1
                }
            }
        }
    }

    /// One fluid step of n_sub fabric steps (module doc), the impulse booked
    /// on the fabric as external velocity. Returns false (and stops the
    /// world) when the flow became non-finite.
    pub fn fluid_step(&mut self, world: &mut World) -> bool {
        let t0 = std::time::Instant::now();
        // The frame first: the shifted flow sets the CFL limit.
        if let Some(p) = self.spec.follow
            && !self.follow_payload(world, p as usize)
        {
            return self.stop(world);
        }
        // One scan of the flow for the runaway check and the CFL limit.
        let max_speed = self.fluid.max_speed();
        if let Some(trip) = self.box_trip(world).or_else(|| self.flow_trip(world, max_speed)) {
            world.stop_with(trip);
            return false;
        }
        let dt = world.params().dt;
        let n_sub = self.substeps_at(dt, max_speed);
        let dt_f = n_sub as f64 * dt;
        let mut rep = FluidStepReport {
            dt_fluid: dt_f,
            substeps: n_sub,
            fabric_wall_s: self.last_end.map_or(0.0, |e| (t0 - e).as_secs_f64()),
            ..Default::default()
        };
        // dt_f > 0 and finite (Δt is validated), so these cannot fail.
        let Ok(viscous) = self.fluid.advance_momentum(dt_f) else {
            return self.stop(world);
        };
        self.totals.viscous_iters += viscous as u64;
        [rep.advection_wall_s, rep.viscosity_wall_s] = self.fluid.momentum_wall_s();
        if self.spec.added_mass > 0.0 {
            self.spread_bank(world, &mut rep);
        }
        self.prepare_surface(world);
        let Some(div_ratio) = self.exchange_rounds(world, dt_f, &mut rep) else {
            return self.stop(world);
        };
        self.give_fabric(world, dt_f, &mut rep);
        if self.spec.added_mass > 0.0 {
            self.arm_added_mass(world);
        }
        for c in 0..3 {
            rep.force[c] = rep.impulse_on_points[c] / dt_f;
        }
        rep.div_ratio = div_ratio;
        self.sub_left = n_sub;
        let end = std::time::Instant::now();
        rep.exchange_wall_s =
            ((end - t0).as_secs_f64() - rep.advection_wall_s - rep.viscosity_wall_s - rep.pressure_wall_s)
                .max(0.0);
        self.book_totals(&rep, div_ratio, t0);
        self.last_end = Some(end);
        self.last = rep;
        true
    }

    /// How close the coupled surface comes to the faces of the fluid box:
    /// the vertex deepest into a face's stop margin ([`Coupling::box_margin`];
    /// or furthest beyond the face), the face's index in
    /// `FluidParams::faces`, and the vertex's distance inside the face, m
    /// (negative outside). `None` without coupled vertices.
    pub fn box_clearance(&self, x: &[f64]) -> Option<(u32, usize, f64)> {
        let (o, n, h) = (self.fluid.origin(), self.fluid.cells(), self.fluid.cell_size());
        let margins: [f64; 6] = std::array::from_fn(|f| self.box_margin(f));
        let mut best: Option<(u32, usize, f64)> = None;
        for &v in &self.spec.coupled {
            let p = &x[3 * v as usize..3 * v as usize + 3];
            for a in 0..3 {
                let lo = p[a] - o[a];
                let hi = o[a] + n[a] as f64 * h - p[a];
                for (face, d) in [(2 * a, lo), (2 * a + 1, hi)] {
                    // A NaN position counts as outside.
                    let d = if d.is_nan() { f64::NEG_INFINITY } else { d };
                    // Ranked by how far inside its own margin.
                    if best.is_none_or(|b| d - margins[face] < b.2 - margins[b.1]) {
                        best = Some((v, face, d));
                    }
                }
            }
        }
        best
    }

    /// The stop margin of face `face`, m. On an open face (inflow or
    /// outflow) it is the reach of the exchange's delta stencil (2 h for
    /// Peskin's 4-point kernel), plus the outflow buffer on an outflow face
    /// when the buffer acts ([`Fluid::outflow_buffer_active`]: it relaxes
    /// toward a non-zero stream):
    /// a marker closer than that has its stencil cut by the face (or
    /// reaching into the buffer), so an artificial condition (the
    /// prescribed inflow, the outflow's zero gradient, the buffer's
    /// relaxation) and no longer the stream sets the flow the fabric meets.
    /// A wall or slip face is a wall of the modelled tunnel: the fabric may
    /// come up to it, and the margin is 0 (only leaving through it stops).
    pub fn box_margin(&self, face: usize) -> f64 {
        let p = self.fluid.params();
        let h = self.fluid.cell_size();
        let reach = self.spec.ib.kernel.reach_cells();
        match p.faces[face] {
            crate::fluid::Boundary::Outflow if self.fluid.outflow_buffer_active() => {
                (reach + p.outflow_buffer) * h
            }
            crate::fluid::Boundary::Outflow => reach * h,
            crate::fluid::Boundary::Inflow(_) => reach * h,
            crate::fluid::Boundary::Wall | crate::fluid::Boundary::Slip => 0.0,
        }
    }

    /// The stop of a coupled vertex within [`Coupling::box_margin`] of a
    /// face of the box (or beyond a wall): the run would go on with a flow the
    /// scene does not model, and a canopy drifting through the outflow
    /// face grew a flow of 10× the stream and a drag of 3× before anything
    /// non-finite showed (docs/parachute_opening.md, "Past the scene's
    /// duration").
    fn box_trip(&self, world: &World) -> Option<Trip> {
        let (vertex, face, inside) = self.box_clearance(&world.state.x)?;
        if !inside.is_finite() {
            // A NaN or infinite position is a blow-up, not fabric that
            // drifted out: say so. (The stepper checks every fabric step,
            // so only a state set from outside the stepper gets here.)
            return Some(Trip::NonFinite {
                step: world.state.step,
            });
        }
        let margin = self.box_margin(face);
        (inside < margin).then(|| Trip::LeftFluidBox {
            step: world.state.step,
            time: world.state.t,
            vertex,
            face: crate::fluid::FACE_NAMES[face],
            condition: self.fluid.params().faces[face].name(),
            inside,
            margin,
        })
    }

    /// The stop of a runaway flow: a velocity component above
    /// [`FLOW_SPEED_LIMIT`] times the undisturbed stream's speed. A held
    /// body (`canopy_fixed`) has no strain for the guard to see, so before
    /// this nothing stopped such a run until the flow was non-finite. No
    /// limit without a stream (still air gives no scale). `speed`: the
    /// flow's largest velocity component ([`Fluid::max_speed`]).
    fn flow_trip(&self, world: &World, speed: f64) -> Option<Trip> {
        let u = self.fluid.stream_velocity();
        let stream = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let limit = FLOW_SPEED_LIMIT * stream;
        if limit.is_nan() || limit <= 0.0 {
            return None;
        }
        // A NaN speed is left to the projection's non-finite check.
        (speed > limit).then_some(Trip::RunawayFlow {
            step: world.state.step,
            time: world.state.t,
            speed,
            stream,
            limit,
        })
    }

    /// Normals, lumped areas and the fabric's total velocity (the
    /// integrated part plus any field) of the coupled surface; zeroes the
    /// step's impulse.
    fn prepare_surface(&mut self, world: &World) {
        let x = &world.state.x;
        vertex_normals_into(&world.topo.mesh, x, &mut self.normals);
        ib::lumped_areas(&world.topo.mesh, x, &mut self.areas);
        self.vel.copy_from_slice(&world.state.w);
        if let Some(f) = &world.drive.field {
            for &v in &self.spec.coupled {
                let v = v as usize;
                let fv = f.at(&x[3 * v..3 * v + 3], world.state.t);
                for c in 0..3 {
                    self.vel[3 * v + c] += fv[c];
                }
            }
        }
        for &v in &self.spec.coupled {
            let v = v as usize;
            self.impulse[3 * v..3 * v + 3].fill(0.0);
        }
    }

    /// The exchange–projection rounds of one fluid step. Returns the
    /// largest `div_after / div_tolerance` over the rounds, or `None` when
    /// the flow became non-finite.
    fn exchange_rounds(&mut self, world: &World, dt_f: f64, rep: &mut FluidStepReport) -> Option<f64> {
        let mut div_ratio: f64 = 0.0;
        for round in 0..self.spec.rounds {
            let p0 = self.fluid.momentum();
            let surf = Surface {
                positions: &world.state.x,
                velocities: &mut self.vel,
                inv_mass: world.inv_mass(),
                normals: &self.normals,
                areas: &self.areas,
                verts: &self.spec.coupled,
            };
            let ex = self
                .ib
                .exchange(
                    &mut self.fluid,
                    dt_f,
                    surf,
                    &mut self.round_impulse,
                    &mut self.jump,
                )
                .ok()?;
            let p1 = self.fluid.momentum();
            for c in 0..3 {
                rep.fluid_momentum_change[c] += p1[c] - p0[c];
                rep.impulse_on_points[c] += ex.impulse_on_points[c];
            }
            for &v in &self.spec.coupled {
                let v = v as usize;
                for c in 0..3 {
                    self.impulse[3 * v + c] += self.round_impulse[3 * v + c];
                }
            }
            rep.exchange = ex;
            let projected = if round == 0 {
                self.fluid.project(dt_f)
            } else {
                self.fluid.project_again(dt_f)
            };
            let fr = projected.ok()?;
            if fr.non_finite {
                return None;
            }
            if fr.div_tolerance > 0.0 {
                div_ratio = div_ratio.max(fr.div_after / fr.div_tolerance);
            }
            self.totals.max_div_after = self.totals.max_div_after.max(fr.div_after);
            self.totals.pressure_iters += fr.pressure_iters as u64;
            if !fr.pressure_converged {
                self.totals.unconverged += 1;
            }
            rep.pressure_wall_s += fr.pressure_wall_s;
            rep.fluid = fr;
        }
        Some(div_ratio)
    }

    /// The jump [p] of the whole step (the exchange wrote the last round's),
    /// and the fabric's share of the impulse: the external velocity J / m
    /// on moving vertices.
    fn give_fabric(&mut self, world: &mut World, dt_f: f64, rep: &mut FluidStepReport) {
        for &v in &self.spec.coupled {
            let v = v as usize;
            let n = self.normals[v];
            let j: f64 = (0..3).map(|c| self.impulse[3 * v + c] * n[c]).sum();
            self.jump[v] = if self.areas[v] > 0.0 {
                j / (self.areas[v] * dt_f)
            } else {
                0.0
            };
        }
        for &v in &self.spec.coupled {
            let v = v as usize;
            let im = world.inv_mass()[v];
            if im == 0.0 {
                continue;
            }
            let j = [
                self.impulse[3 * v],
                self.impulse[3 * v + 1],
                self.impulse[3 * v + 2],
            ];
            let before = [
                world.state.w[3 * v],
                world.state.w[3 * v + 1],
                world.state.w[3 * v + 2],
            ];
            world.add_external_velocity(v, [j[0] * im, j[1] * im, j[2] * im]);
            let m = 1.0 / im;
            for c in 0..3 {
                rep.impulse_on_fabric[c] += m * (world.state.w[3 * v + c] - before[c]);
            }
        }
    }

    /// The sub-steps start from here; each coupled vertex drags an air
    /// layer of mass m_a = added_mass · ρ · A · h normal to it.
    fn arm_added_mass(&mut self, world: &World) {
        let layer = self.spec.added_mass * self.fluid.params().density * self.fluid.params().cell_size;
        for &v in &self.spec.coupled {
            let v = v as usize;
            let im = world.inv_mass()[v];
            let ma = layer * self.areas[v];
            self.added_share[v] = if im > 0.0 && ma > 0.0 {
                ma / (ma + 1.0 / im)
            } else {
                0.0
            };
            self.w_ref[3 * v..3 * v + 3].copy_from_slice(&world.state.w[3 * v..3 * v + 3]);
        }
    }

    /// Adds the step to the running totals.
    fn book_totals(&mut self, rep: &FluidStepReport, div_ratio: f64, t0: std::time::Instant) {
        let t = &mut self.totals;
        t.fluid_steps += 1;
        for c in 0..3 {
            t.impulse_on_points[c] += rep.impulse_on_points[c];
            t.fluid_momentum_change[c] += rep.fluid_momentum_change[c];
        }
        t.impulse_abs += self.spec.coupled.iter().fold(0.0, |a, &v| {
            let v = v as usize;
            a + self.impulse[3 * v].abs() + self.impulse[3 * v + 1].abs() + self.impulse[3 * v + 2].abs()
        });
        t.max_div_ratio = t.max_div_ratio.max(div_ratio);
        t.fluid_wall_s += t0.elapsed().as_secs_f64();
        t.advection_wall_s += rep.advection_wall_s;
        t.viscosity_wall_s += rep.viscosity_wall_s;
        t.pressure_wall_s += rep.pressure_wall_s;
        t.exchange_wall_s += rep.exchange_wall_s;
        t.fabric_wall_s += rep.fabric_wall_s;
    }

    fn stop(&mut self, world: &mut World) -> bool {
        world.stable = false;
        world.trip = Some(Trip::NonFinite {
            step: world.state.step,
        });
        false
    }

    /// Velocity of the undisturbed stream in `p`: the inflow velocity, else
    /// the initial velocity.
    fn stream_velocity_of(p: &FluidParams) -> [f64; 3] {
        p.inflow_velocity().unwrap_or(p.initial_velocity)
    }

    /// Direction the flow comes from towards the surface: the scene's stream
    /// velocity's direction (kept when the frame follows the payload), else
    /// +z (unit vector).
    pub fn stream_axis(&self) -> [f64; 3] {
        let v = Self::stream_velocity_of(&self.spec.params);
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if l > 0.0 {
            [v[0] / l, v[1] / l, v[2] / l]
        } else {
            [0.0, 0.0, 1.0]
        }
    }

    /// Speed of the undisturbed stream along [`Coupling::stream_axis`] in the
    /// current frame (the inflow speed; with `frame: "payload"` the
    /// payload's airspeed at the last fluid step), m/s.
    pub fn stream_speed(&self) -> f64 {
        let v = self.fluid.stream_velocity();
        let a = self.stream_axis();
        v[0] * a[0] + v[1] * a[1] + v[2] * a[2]
    }

    /// `frame: "payload"`: shifts the flow and every moving vertex by minus
    /// the payload's velocity along the stream (a Galilean change of frame;
    /// the fabric's shift is booked as external velocity, so the paper's
    /// damping of the spring motion does not see it).
    fn follow_payload(&mut self, world: &mut World, payload: usize) -> bool {
        let a = self.stream_axis();
        let w = &world.state.w;
        let along = w[3 * payload] * a[0] + w[3 * payload + 1] * a[1] + w[3 * payload + 2] * a[2];
        if along == 0.0 {
            return true;
        }
        let dv = [-along * a[0], -along * a[1], -along * a[2]];
        if self.fluid.shift_frame(dv).is_err() {
            return false;
        }
        for v in 0..world.n_verts() {
            if world.inv_mass()[v] > 0.0 {
                world.add_external_velocity(v, dv);
            }
        }
        for c in 0..3 {
            self.frame_velocity[c] -= dv[c];
        }
        true
    }
}

/// Area-weighted unit vertex normals into `out` (zero for vertices on no
/// triangle); the in-place form of `Mesh::vertex_normals`.
pub fn vertex_normals_into(mesh: &Mesh, x: &[f64], out: &mut [[f64; 3]]) {
    out.iter_mut().for_each(|n| *n = [0.0; 3]);
    for t in &mesh.triangles {
        let p = |i: u32| [x[3 * i as usize], x[3 * i as usize + 1], x[3 * i as usize + 2]];
        let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let cr = [
            u[1] * w[2] - u[2] * w[1],
            u[2] * w[0] - u[0] * w[2],
            u[0] * w[1] - u[1] * w[0],
        ];
        for &v in t {
            for k in 0..3 {
                out[v as usize][k] += cr[k];
            }
        }
    }
    for n in out.iter_mut() {
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if l > 0.0 {
            for c in n.iter_mut() {
                *c /= l;
            }
        }
    }
}

/// Parachute measurements of one state (output rate).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ChuteDiag {
    /// Area of the canopy's shadow on the plane normal to the stream, m².
    pub projected_area: f64,
    /// Drag: the flow's force on the surface along the stream over the last
    /// fluid step, N.
    pub drag: f64,
    /// Payload velocity in the tunnel frame, m/s (zero without a payload).
    pub payload_velocity: [f64; 3],
    /// Payload speed relative to the undisturbed air along the stream,
    /// U − v·ê, m/s: the descent speed of the frame the air is at rest in.
    pub payload_airspeed: f64,
    /// Tension of each line's segment at the payload, mean and max, N.
    pub line_tension_mean: f64,
    pub line_tension_max: f64,
    /// Fraction of lines pulled straight (attachment–payload distance at
    /// least 98 % of the line's rest length).
    pub lines_taut: f64,
    /// Σ of the line forces on the payload along the stream, N.
    pub line_pull: f64,
}

/// Shadow area of the triangles of `mesh` (positions `x`) on the plane
/// normal to `axis`, by rasterising onto a `res`² grid over the shadow's
/// bounding box (overlapping layers count once), m².
pub fn projected_area(mesh: &Mesh, x: &[f64], axis: [f64; 3], res: usize) -> f64 {
    if mesh.triangles.is_empty() || res == 0 {
        return 0.0;
    }
    // An orthonormal basis (e1, e2) of the plane normal to the axis.
    let a = axis;
    let helper = if a[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let d = helper[0] * a[0] + helper[1] * a[1] + helper[2] * a[2];
    let mut e1 = [helper[0] - d * a[0], helper[1] - d * a[1], helper[2] - d * a[2]];
    let l = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]).sqrt();
    e1 = [e1[0] / l, e1[1] / l, e1[2] / l];
    let e2 = [
        a[1] * e1[2] - a[2] * e1[1],
        a[2] * e1[0] - a[0] * e1[2],
        a[0] * e1[1] - a[1] * e1[0],
    ];
    let proj = |v: u32| {
        let p = [x[3 * v as usize], x[3 * v as usize + 1], x[3 * v as usize + 2]];
        (
            p[0] * e1[0] + p[1] * e1[1] + p[2] * e1[2],
            p[0] * e2[0] + p[1] * e2[1] + p[2] * e2[2],
        )
    };
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for t in &mesh.triangles {
        for &v in t {
            let (u, w) = proj(v);
            lo = (lo.0.min(u), lo.1.min(w));
            hi = (hi.0.max(u), hi.1.max(w));
        }
    }
    let side = (hi.0 - lo.0).max(hi.1 - lo.1);
    if !(side > 0.0 && side.is_finite()) {
        return 0.0;
    }
    let px = side / res as f64;
    let mut covered = vec![false; res * res];
    for t in &mesh.triangles {
        let (p0, p1, p2) = (proj(t[0]), proj(t[1]), proj(t[2]));
        let area2 = (p1.0 - p0.0) * (p2.1 - p0.1) - (p2.0 - p0.0) * (p1.1 - p0.1);
        if area2 == 0.0 {
            continue;
        }
        let cell = |v: f64, o: f64| (((v - o) / px).floor().max(0.0) as usize).min(res - 1);
        let (i0, i1) = (
            cell(p0.0.min(p1.0).min(p2.0), lo.0),
            cell(p0.0.max(p1.0).max(p2.0), lo.0),
        );
        let (j0, j1) = (
            cell(p0.1.min(p1.1).min(p2.1), lo.1),
            cell(p0.1.max(p1.1).max(p2.1), lo.1),
        );
        let edge = |a: (f64, f64), b: (f64, f64), q: (f64, f64)| {
            (b.0 - a.0) * (q.1 - a.1) - (q.0 - a.0) * (b.1 - a.1)
        };
        for j in j0..=j1 {
            for i in i0..=i1 {
                let q = (lo.0 + (i as f64 + 0.5) * px, lo.1 + (j as f64 + 0.5) * px);
                let (s0, s1, s2) = (edge(p0, p1, q), edge(p1, p2, q), edge(p2, p0, q));
                let inside = if area2 > 0.0 {
                    s0 >= 0.0 && s1 >= 0.0 && s2 >= 0.0
                } else {
                    s0 <= 0.0 && s1 <= 0.0 && s2 <= 0.0
                };
                if inside {
                    covered[j * res + i] = true;
                }
            }
        }
    }
    covered.iter().filter(|&&c| c).count() as f64 * px * px
}

/// The parachute measurements of the world's current state.
pub fn measure(world: &World, coupling: Option<&Coupling>, roles: Option<&CanopyRoles>) -> ChuteDiag {
    let x = &world.state.x;
    let axis = coupling.map(|c| c.stream_axis()).unwrap_or([0.0, 0.0, 1.0]);
    let mut d = ChuteDiag {
        projected_area: projected_area(&world.topo.mesh, x, axis, 256),
        ..Default::default()
    };
    if let Some(c) = coupling {
        let f = c.last.force;
        d.drag = f[0] * axis[0] + f[1] * axis[1] + f[2] * axis[2];
    }
    let Some(r) = roles else {
        return d;
    };
    let pl = r.payload as usize;
    let v = [
        world.state.w[3 * pl],
        world.state.w[3 * pl + 1],
        world.state.w[3 * pl + 2],
    ];
    d.payload_velocity = v;
    let speed = coupling.map(|c| c.stream_speed()).unwrap_or(0.0);
    d.payload_airspeed = speed - (v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2]);
    let p = world.params();
    let springs = &world.topo.springs;
    let adj = &world.topo.adjacency;
    let (mut sum, mut max, mut taut, mut pull) = (0.0, 0.0f64, 0usize, 0.0);
    let pt = |i: usize| [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    for (l, &ci) in r.lines.iter().enumerate() {
        let verts = &world.topo.mesh.curves[ci].verts;
        let (Some(&last), Some(&prev)) = (verts.last(), verts.get(verts.len().wrapping_sub(2))) else {
            continue;
        };
        let (last, prev) = (last as usize, prev as usize);
        let lo = adj.offsets[last] as usize;
        let nb = adj.neighbors_of(last);
        let Some(k) = nb.iter().position(|&n| n as usize == prev) else {
            continue;
        };
        let s = adj.edge_ids[lo + k] as usize;
        let len = dist(pt(last), pt(prev));
        let tension = (p.k * springs.stiffness[s] * (len - springs.rest_len[s])).max(0.0);
        sum += tension;
        max = max.max(tension);
        if len > 0.0 {
            let e = [
                (x[3 * prev] - x[3 * last]) / len,
                (x[3 * prev + 1] - x[3 * last + 1]) / len,
                (x[3 * prev + 2] - x[3 * last + 2]) / len,
            ];
            pull += tension * (e[0] * axis[0] + e[1] * axis[1] + e[2] * axis[2]);
        }
        let chord = dist(pt(verts[0] as usize), pt(last));
        if chord >= 0.98 * r.line_lengths[l] {
            taut += 1;
        }
    }
    if !r.lines.is_empty() {
        d.line_tension_mean = sum / r.lines.len() as f64;
        d.lines_taut = taut as f64 / r.lines.len() as f64;
    }
    d.line_tension_max = max;
    d.line_pull = pull;
    d
}
