//! `Stepper`: the integrator and its scratch buffers, one guarded step at a time.

use crate::sim::Params;
pub use crate::sim::integrate::all_finite;
use crate::sim::integrate::{Integrator, SolveStats, StepInfo};
use crate::sim::{ClothRhs, World};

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
    NonFinite {
        step: u64,
    },
    Exploded {
        step: u64,
        max_strain: f64,
    },
    /// A coupled vertex of a fluid scene came closer than `margin` (m) to a
    /// face of the fluid box, or left it (`inside` < 0: m inside the face),
    /// at time `time` (s): the flow the fabric meets there is the face's
    /// condition, not the stream's.
    LeftFluidBox {
        step: u64,
        time: f64,
        vertex: u32,
        face: &'static str,
        /// The face's condition: "outflow", "inflow", "slip" or "wall".
        condition: &'static str,
        inside: f64,
        margin: f64,
    },
    /// The flow of a fluid scene ran away: its fastest velocity component
    /// (`speed`, m/s) passed `limit` (m/s, a multiple of the undisturbed
    /// stream's speed `stream`) at time `time` (s). With the fabric held
    /// nothing else trips before the flow turns non-finite.
    RunawayFlow {
        step: u64,
        time: f64,
        speed: f64,
        stream: f64,
        limit: f64,
    },
}

impl std::fmt::Display for Trip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Trip::NonFinite { step } => write!(f, "non-finite state at step {step}"),
            Trip::Exploded { step, max_strain } => {
                write!(f, "blow-up at step {step} (max strain {max_strain:.3e})")
            }
            Trip::LeftFluidBox {
                step,
                time,
                vertex,
                face,
                condition,
                inside,
                margin,
            } => {
                let what = if *inside < 0.0 {
                    format!(
                        "fabric left the fluid box: coupled vertex {vertex} is {:.3} m beyond its {face} face ({condition})",
                        -inside
                    )
                } else {
                    format!(
                        "fabric at the edge of the fluid box: coupled vertex {vertex} is {inside:.3} m from its {face} face ({condition})"
                    )
                };
                write!(
                    f,
                    "{what} at t = {time:.4} s (step {step}; the stop margin is {margin:.3} m: on an \
                     open face the coupling stencil's reach and any outflow buffer, within which \
                     the face's condition and not the stream sets the flow the fabric meets); \
                     last good state kept; enlarge the box or let it follow the payload \
                     (fluid.frame \"payload\")"
                )
            }
            Trip::RunawayFlow {
                step,
                time,
                speed,
                stream,
                limit,
            } => write!(
                f,
                "runaway flow in the fluid box: a velocity component of {speed:.1} m/s at t = \
                 {time:.4} s (step {step}), above the limit of {limit:.1} m/s ({:.0} times the \
                 stream's {stream:.2} m/s); last good state kept",
                limit / stream
            ),
        }
    }
}

/// Strain above which the guard calls the state exploded (1000 %).
pub const STRAIN_LIMIT: f64 = 10.0;

/// Owns the integrator and the scratch buffers; steps a `World`.
#[derive(Debug, Clone)]
pub struct Stepper {
    pub integrator: Integrator,
    x_next: Vec<f64>,
    w_next: Vec<f64>,
    /// Parameters the integrator's carried data was built for.
    last_params: Option<Params>,
    /// The implicit scheme's linear solves since this stepper was built
    /// (or `solves` was last reset), converged or not.
    pub solves: SolveStats,
}

impl Stepper {
    pub fn new(world: &World) -> Self {
        let n3 = 3 * world.n_verts();
        Self {
            integrator: Integrator::new(n3),
            x_next: vec![0.0; n3],
            w_next: vec![0.0; n3],
            last_params: None,
            solves: SolveStats::default(),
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
        self.solves.record(&info);
        let finite = info
            .finite
            .unwrap_or_else(|| all_finite(&self.x_next) && all_finite(&self.w_next));
        if !finite {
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
