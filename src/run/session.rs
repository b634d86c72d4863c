//! A running scene: the built world and stepper, the collision stage, output
//! pacing in simulated time, probes. Shared by the headless CLI and the
//! server's sim thread. No I/O here either: sinks do that.

use crate::collide::Collider;
use crate::fluid::coupling::{self, ChuteDiag, Coupling};
use crate::run::frame::Frame;
use crate::scene::{self, Scene};
use crate::sim::{self, Diagnostics, StepReport, Stepper, World};

/// A probe sample: position and displacement split in the initial frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeSample {
    pub name: String,
    pub vertex: u32,
    pub pos: [f64; 3],
    pub d_t1: f64,
    pub d_t2: f64,
    pub d_n: f64,
}

#[derive(Debug, Clone)]
struct ProbeFrame {
    name: String,
    vertex: u32,
    origin: [f64; 3],
    t1: [f64; 3],
    t2: [f64; 3],
    n: [f64; 3],
}

/// One simulation in progress.
#[derive(Debug)]
pub struct Session {
    pub scene: Scene,
    pub world: World,
    pub stepper: Stepper,
    pub collider: Option<Collider>,
    /// The coupled flow, when the scene has a `"fluid"` block.
    pub coupling: Option<Coupling>,
    /// Residual force after `initial.relax`, N.
    pub relax_residual: Option<f64>,
    /// Bumped by the server whenever a new scene loads.
    pub scene_gen: u32,
    /// Total force evaluations so far.
    pub evals: u64,
    probes: Vec<ProbeFrame>,
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if l > 0.0 {
        [a[0] / l, a[1] / l, a[2] / l]
    } else {
        a
    }
}

impl Session {
    pub fn new(scene: Scene) -> Self {
        let built = scene::build(&scene);
        let coupling = scene.fluid.as_ref().map(|f| {
            Coupling::new(f, built.world.n_verts())
                .expect("fluid parameters are validated by scene::validate")
        });
        let mut s = Session {
            scene,
            world: built.world,
            stepper: built.stepper,
            collider: built.collider,
            coupling,
            relax_residual: built.relax_residual,
            scene_gen: 0,
            evals: 0,
            probes: Vec::new(),
        };
        s.init_probes();
        s
    }

    fn init_probes(&mut self) {
        let normals = self.world.topo.mesh.vertex_normals(&self.world.initial.x);
        self.probes = self
            .scene
            .probes
            .iter()
            .map(|p| {
                let v = p.vertex as usize;
                let x = &self.world.initial.x;
                let mut n = normals[v];
                if n == [0.0; 3] {
                    n = [0.0, 0.0, 1.0];
                }
                // t1: the x axis projected into the tangent plane (y if x ∥ n).
                let mut t1 = [1.0 - n[0] * n[0], -n[0] * n[1], -n[0] * n[2]];
                if t1.iter().map(|c| c * c).sum::<f64>() < 1e-12 {
                    t1 = [-n[1] * n[0], 1.0 - n[1] * n[1], -n[1] * n[2]];
                }
                let t1 = normalize(t1);
                let t2 = cross(n, t1);
                ProbeFrame {
                    name: p.name.clone(),
                    vertex: p.vertex,
                    origin: [x[3 * v], x[3 * v + 1], x[3 * v + 2]],
                    t1,
                    t2,
                    n,
                }
            })
            .collect();
    }

    /// Steps between two output frames (≥ 1).
    pub fn steps_per_frame(&self) -> u64 {
        ((1.0 / (self.scene.fps * self.world.params().dt)).round() as u64).max(1)
    }

    /// `n` (fabric) steps, with collision resolved after each step and, in
    /// a scene with a fluid, a fluid step (with its impulse exchange) before
    /// every n_sub-th one (`parachute`). Stops at a trip.
    pub fn step_n(&mut self, n: u64) -> StepReport {
        let mut rep = StepReport {
            stable: self.world.stable,
            ..Default::default()
        };
        if self.coupling.is_none() && self.collider.is_none() {
            rep = self.stepper.advance(&mut self.world, n);
        } else {
            for _ in 0..n {
                if let Some(cp) = &mut self.coupling {
                    if !self.world.stable {
                        rep.stable = false;
                        break;
                    }
                    if cp.due() {
                        if !cp.fluid_step(&mut self.world) {
                            rep.stable = false;
                            rep.tripped = self.world.trip;
                            break;
                        }
                        // The state changed outside the integrator.
                        self.stepper.integrator.invalidate();
                    }
                }
                let r = self.stepper.step(&mut self.world);
                if let Some(cp) = &mut self.coupling
                    && cp.fabric_step_done(&mut self.world)
                {
                    self.stepper.integrator.invalidate();
                }
                rep.steps += r.steps;
                rep.evals += r.evals;
                rep.stable = r.stable;
                if !r.stable {
                    rep.tripped = r.tripped;
                    break;
                }
                if let Some(c) = &mut self.collider
                    && c.apply(&mut self.world) > 0
                {
                    self.stepper.integrator.invalidate();
                }
            }
        }
        self.evals += rep.evals;
        rep
    }

    /// Runs the output-rate guard and builds a frame of the current state.
    pub fn frame(&mut self) -> Frame {
        self.world.check_and_snapshot();
        let diag = self.world.diagnostics();
        self.frame_with(diag)
    }

    /// A frame with precomputed diagnostics.
    pub fn frame_with(&self, diag: Diagnostics) -> Frame {
        Frame {
            scene_gen: self.scene_gen,
            step: self.world.state.step,
            sim_time: self.world.state.t,
            positions: self.world.state.x.iter().map(|&v| v as f32).collect(),
            diag,
        }
    }

    /// Current probe samples.
    pub fn probe_samples(&self) -> Vec<ProbeSample> {
        let x = &self.world.state.x;
        self.probes
            .iter()
            .map(|p| {
                let v = p.vertex as usize;
                let pos = [x[3 * v], x[3 * v + 1], x[3 * v + 2]];
                let d = [pos[0] - p.origin[0], pos[1] - p.origin[1], pos[2] - p.origin[2]];
                let dot = |a: [f64; 3]| a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
                ProbeSample {
                    name: p.name.clone(),
                    vertex: p.vertex,
                    pos,
                    d_t1: dot(p.t1),
                    d_t2: dot(p.t2),
                    d_n: dot(p.n),
                }
            })
            .collect()
    }

    /// The stages a step of this scene runs (plus output-rate work).
    pub fn stages(&self) -> Vec<String> {
        let mut s = sim::stage_names(&self.world);
        if let Some(c) = &self.collider {
            s.insert(s.len() - 1, format!("collision:{}", c.spec.obstacles.len()));
            if c.self_collision() {
                s.insert(s.len() - 1, "self_collision".into());
            }
        }
        if let Some(cp) = &self.coupling {
            let n = cp.fluid.cells();
            s.insert(s.len() - 1, format!("fluid:{}x{}x{}", n[0], n[1], n[2]));
            s.insert(s.len() - 1, format!("ib_exchange:{}", cp.spec.coupled.len()));
        }
        s.push("diagnostics@output".into());
        s
    }

    /// Back to t = 0.
    pub fn reset(&mut self) {
        self.world.reset();
        self.stepper.integrator.invalidate();
        if let Some(cp) = &mut self.coupling {
            // The parameters were validated when the scene loaded.
            cp.reset()
                .expect("fluid parameters are validated by scene::validate");
        }
    }

    /// Parachute measurements of the current state (scenes with a fluid or
    /// a canopy mesh; None otherwise).
    pub fn chute_diag(&self) -> Option<ChuteDiag> {
        if self.coupling.is_none() && self.scene.canopy.is_none() {
            return None;
        }
        Some(coupling::measure(
            &self.world,
            self.coupling.as_ref(),
            self.scene.canopy.as_ref(),
        ))
    }
}
