//! Work–precision benchmark (`drape bench work-precision`): for each scheme,
//! a sweep of ωΔt over more than a decade, each run to the same simulated
//! time, measuring (a) the largest vertex position error against an RK4
//! reference at a much smaller step, relative to the largest displacement of
//! the reference, (b) the energy error at the end, (c) wall time and force
//! evaluations. `scene::choose_for_tolerance` is fitted to these numbers.
//!
//! No I/O here; the CLI writes the CSV and the PNG.

use std::time::Instant;

use crate::scene::{self, Scene};
use crate::sim::integrate::Scheme;
use crate::sim::{Stepper, World};

/// ωΔt of the reference run (RK4): error ∝ (ωΔt)⁴, so 10⁻⁴ of the error at 0.1.
pub const REFERENCE_OMEGA_DT: f64 = 0.01;

/// The default sweep: 0.02 … 2.4, more than two decades.
pub const SWEEP: [f64; 9] = [0.02, 0.05, 0.1, 0.2, 0.4, 0.8, 1.2, 1.8, 2.4];

/// One run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WpPoint {
    pub scheme: Scheme,
    /// Requested ωΔt; the step is adjusted down so a whole number of steps
    /// reaches the end time (`dt`).
    pub omega_dt: f64,
    pub dt: f64,
    pub steps: u64,
    /// max_i |x_i − x_ref,i| / max_i |x_ref,i − x_0,i|.
    pub error: f64,
    /// Relative energy error at the end (SPEC §4 drift).
    pub energy_error: f64,
    pub wall_s: f64,
    pub evals: u64,
    pub stable: bool,
}

/// A built scene and its reference solution at `t_end`.
#[derive(Debug, Clone)]
pub struct WorkPrecision {
    pub world: World,
    pub omega_max: f64,
    pub t_end: f64,
    pub x_ref: Vec<f64>,
    /// max_i |x_ref,i − x_0,i|, m.
    pub disp_scale: f64,
    pub reference_wall_s: f64,
}

impl WorkPrecision {
    /// Builds `scene` and computes the RK4 reference at `REFERENCE_OMEGA_DT`.
    pub fn new(scene: &Scene, t_end: f64) -> Self {
        let world = scene::build(scene).world;
        let omega_max = world.omega_max();
        let mut me = Self {
            world,
            omega_max,
            t_end,
            x_ref: Vec::new(),
            disp_scale: 0.0,
            reference_wall_s: 0.0,
        };
        let (w, wall, _) = me.run(Scheme::Rk4, REFERENCE_OMEGA_DT);
        me.reference_wall_s = wall;
        me.disp_scale = w
            .state
            .x
            .chunks_exact(3)
            .zip(me.world.state.x.chunks_exact(3))
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        me.x_ref = w.state.x;
        me
    }

    /// Steps a copy of the world to `t_end` at ωΔt ≈ `omega_dt`; returns it,
    /// the wall time and the force evaluations.
    fn run(&self, scheme: Scheme, omega_dt: f64) -> (World, f64, u64) {
        let mut world = self.world.clone();
        let steps = (self.t_end * self.omega_max / omega_dt).ceil().max(1.0) as u64;
        let mut p = world.params();
        p.scheme = scheme;
        p.dt = self.t_end / steps as f64;
        world.set_params_unchecked(p);
        let mut stepper = Stepper::new(&world);
        let start = Instant::now();
        let rep = stepper.advance(&mut world, steps);
        (world, start.elapsed().as_secs_f64(), rep.evals)
    }

    /// One point of the sweep.
    pub fn point(&self, scheme: Scheme, omega_dt: f64) -> WpPoint {
        let (mut w, wall_s, evals) = self.run(scheme, omega_dt);
        let stable = w.stable && w.check_and_snapshot();
        let error = if stable {
            let e = w
                .state
                .x
                .chunks_exact(3)
                .zip(self.x_ref.chunks_exact(3))
                .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt())
                .fold(0.0, f64::max);
            e / self.disp_scale.max(1e-300)
        } else {
            f64::INFINITY
        };
        let energy_error = if stable {
            w.diagnostics().energy_rel_drift
        } else {
            f64::INFINITY
        };
        WpPoint {
            scheme,
            omega_dt,
            dt: w.params().dt,
            steps: w.state.step,
            error,
            energy_error,
            wall_s,
            evals,
            stable,
        }
    }

    /// The whole sweep, scheme by scheme; a scheme stops at its first
    /// unstable step size (larger ones would be unstable too).
    pub fn sweep(&self, schemes: &[Scheme], omega_dts: &[f64]) -> Vec<WpPoint> {
        let mut out = Vec::new();
        for &s in schemes {
            for &h in omega_dts {
                let p = self.point(s, h);
                let stop = !p.stable || !p.error.is_finite() || p.error > 10.0;
                out.push(p);
                if stop {
                    break;
                }
            }
        }
        out
    }
}

/// The cheapest stable point (fewest force evaluations) with error ≤ `tol`.
pub fn cheapest(points: &[WpPoint], tol: f64) -> Option<WpPoint> {
    points
        .iter()
        .filter(|p| p.stable && p.error <= tol)
        .min_by_key(|p| p.evals)
        .copied()
}

/// Least-squares fit of log error = log C + p log ωΔt over the stable points
/// of `scheme` with error in (1e-13, 1e-1) (round-off and saturation excluded).
/// Returns (C, p) when at least two points qualify.
pub fn fit_order(points: &[WpPoint], scheme: Scheme) -> Option<(f64, f64)> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.scheme == scheme && p.stable && p.error > 1e-13 && p.error < 1e-1)
        .map(|p| (p.omega_dt.ln(), p.error.ln()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let slope = sxy / sxx;
    Some(((my - slope * mx).exp(), slope))
}
