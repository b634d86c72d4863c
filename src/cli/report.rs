//! `drape run`'s report: the `--json` object (contract in DESIGN.md) and the
//! same figures as text.

use serde::Serialize;

use super::print_json;
use crate::fluid::coupling::Coupling;
use crate::run::collision_report::CollisionReport;
use crate::run::headless::{ChuteSummary, RunSummary};
use crate::run::session::Session;
use crate::study::measure::{self, YoungsModulus};

/// `drape run --json`. Keys print sorted (see [`print_json`]); the optional
/// blocks appear only for scenes that have them.
#[derive(Debug, Serialize)]
struct RunReport {
    scene: String,
    scheme: &'static str,
    model: &'static str,
    /// Δt, s.
    dt: f64,
    steps: u64,
    frames: u64,
    /// Simulated time reached, s.
    sim_time: f64,
    wall_s: f64,
    vertices: usize,
    springs: usize,
    triangles: usize,
    max_valence: usize,
    /// Total energies, J.
    energy_initial: f64,
    energy_final: f64,
    energy_rel_drift: f64,
    energy_max_abs_drift: f64,
    kinetic_final: f64,
    potential_final: f64,
    /// rad/s.
    omega_max: f64,
    omega_bound_gershgorin: f64,
    omega_bound_sharp: f64,
    omega_dt: f64,
    /// Largest stable Δt of the scheme, s.
    dt_limit: f64,
    /// m².
    area_initial: f64,
    area_final: f64,
    max_strain_final: f64,
    relax_residual: Option<f64>,
    stages: Vec<String>,
    step_policy: super::run::StepPolicyReport,
    stable: bool,
    trip: Option<String>,
    spring_evals_per_s: f64,
    force_evals: u64,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    chute: Option<ChuteReport>,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    canopy: Option<CanopyReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    fluid: Option<FluidReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    collision: Option<CollisionReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    youngs_modulus: Option<YoungsReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    linear_solve: Option<LinearSolveReport>,
}

/// Runs whose scheme solves a linear system per step (`implicit-euler`):
/// how the conjugate-gradient solves went. A solve is unconverged when it
/// hit `max_iters` or broke down (pᵀAp ≤ 0 or a non-finite value); the
/// step then went on with the last iterate.
#[derive(Debug, Serialize)]
struct LinearSolveReport {
    /// Steps that solved a system.
    solves: u64,
    iters_total: u64,
    iters_mean: f64,
    iters_max: u32,
    /// Solves that stopped short of `tolerance`.
    unconverged_steps: u64,
    /// Of those, the ones that broke down.
    breakdowns: u64,
    /// Largest relative residual ‖b − A Δv‖ / ‖b‖ any solve ended with.
    worst_rel_residual: f64,
    /// The relative residual a solve must reach, and its iteration cap.
    tolerance: f64,
    max_iters: u32,
}

impl LinearSolveReport {
    fn new(session: &Session, s: &RunSummary) -> Option<Self> {
        let st = &s.solves;
        if st.solves == 0 {
            return None;
        }
        let opts = &session.stepper.integrator.options;
        Some(Self {
            solves: st.solves,
            iters_total: st.iters,
            iters_mean: st.iters as f64 / st.solves as f64,
            iters_max: st.iters_max,
            unconverged_steps: st.unconverged,
            breakdowns: st.breakdowns,
            worst_rel_residual: st.worst_residual,
            tolerance: opts.cg_tolerance,
            max_iters: opts.cg_max_iters,
        })
    }
}

/// Scenes with a fluid or a canopy: area (m²) and drag (N) of the canopy.
#[derive(Debug, Serialize)]
struct ChuteReport {
    projected_area_initial: f64,
    projected_area_final: f64,
    projected_area_max: f64,
    drag_final: f64,
    drag_max: f64,
    drag_max_time: f64,
}

/// Scenes with a canopy mesh: payload (m/s) and suspension lines (N).
#[derive(Debug, Serialize)]
struct CanopyReport {
    payload_velocity_initial: [f64; 3],
    payload_velocity_final: [f64; 3],
    payload_airspeed_initial: f64,
    payload_airspeed_final: f64,
    line_tension_mean_final: f64,
    line_tension_max_final: f64,
    line_tension_max: f64,
    lines_taut_initial: f64,
    lines_taut_final: f64,
}

/// Scenes with a fluid block: the solver's grid and its totals over the run.
#[derive(Debug, Serialize)]
struct FluidReport {
    cells: [usize; 3],
    cell_size: f64,
    fluid_steps: u64,
    substeps: u64,
    dt_fluid: f64,
    max_div_after: f64,
    max_div_ratio: f64,
    unconverged_projections: u64,
    pressure_iters_per_step: f64,
    impulse_on_points: [f64; 3],
    fluid_momentum_change: [f64; 3],
    momentum_balance_rel: f64,
    fluid_wall_s: f64,
    frame_velocity: [f64; 3],
    /// Where the wall time went, s (summed over the run): advection (with
    /// the old pressure gradient), implicit viscosity, pressure solves,
    /// the immersed-boundary exchange, and the fabric sub-steps between
    /// fluid steps.
    advection_wall_s: f64,
    viscosity_wall_s: f64,
    pressure_wall_s: f64,
    exchange_wall_s: f64,
    fabric_wall_s: f64,
    /// Fabric sub-steps taken while coupled, and viscous CG iterations.
    fabric_steps: u64,
    viscous_iters: u64,
}

/// The Young's modulus measurement (scenes with an edge force).
#[derive(Debug, Serialize)]
struct YoungsReport {
    force: f64,
    length: f64,
    width: f64,
    elongation: f64,
    modulus: f64,
    ratio_to_k: f64,
    mid_width_ratio: f64,
    mid_ratio_to_k: f64,
    mid_poisson: f64,
    /// The linear limit (static equilibrium under 1e-4 of the load).
    small_strain: Option<SmallStrainReport>,
}

#[derive(Debug, Serialize)]
struct SmallStrainReport {
    ratio_to_k: f64,
    mid_ratio_to_k: f64,
    mid_poisson: f64,
}

impl ChuteReport {
    fn new(c: &ChuteSummary) -> Self {
        Self {
            projected_area_initial: c.initial.projected_area,
            projected_area_final: c.last.projected_area,
            projected_area_max: c.area_max,
            drag_final: c.last.drag,
            drag_max: c.drag_max,
            drag_max_time: c.drag_max_time,
        }
    }
}

impl CanopyReport {
    fn new(c: &ChuteSummary) -> Self {
        Self {
            payload_velocity_initial: c.initial.payload_velocity,
            payload_velocity_final: c.last.payload_velocity,
            payload_airspeed_initial: c.initial.payload_airspeed,
            payload_airspeed_final: c.last.payload_airspeed,
            line_tension_mean_final: c.last.line_tension_mean,
            line_tension_max_final: c.last.line_tension_max,
            line_tension_max: c.line_tension_max,
            lines_taut_initial: c.initial.lines_taut,
            lines_taut_final: c.last.lines_taut,
        }
    }
}

impl FluidReport {
    fn new(cp: &Coupling) -> Self {
        let t = &cp.totals;
        // Newton's third law over the run: the impulse the fabric got from
        // the markers and the fluid's momentum change should cancel.
        let balance = (0..3)
            .map(|c| (t.impulse_on_points[c] + t.fluid_momentum_change[c]).abs())
            .fold(0.0, f64::max);
        Self {
            cells: cp.fluid.cells(),
            cell_size: cp.fluid.cell_size(),
            fluid_steps: t.fluid_steps,
            substeps: cp.last.substeps,
            dt_fluid: cp.last.dt_fluid,
            max_div_after: t.max_div_after,
            max_div_ratio: t.max_div_ratio,
            unconverged_projections: t.unconverged,
            pressure_iters_per_step: if t.fluid_steps > 0 {
                t.pressure_iters as f64 / t.fluid_steps as f64
            } else {
                0.0
            },
            impulse_on_points: t.impulse_on_points,
            fluid_momentum_change: t.fluid_momentum_change,
            momentum_balance_rel: if t.impulse_abs > 0.0 {
                balance / t.impulse_abs
            } else {
                0.0
            },
            fluid_wall_s: t.fluid_wall_s,
            frame_velocity: cp.frame_velocity,
            advection_wall_s: t.advection_wall_s,
            viscosity_wall_s: t.viscosity_wall_s,
            pressure_wall_s: t.pressure_wall_s,
            exchange_wall_s: t.exchange_wall_s,
            fabric_wall_s: t.fabric_wall_s,
            fabric_steps: t.fabric_steps,
            viscous_iters: t.viscous_iters,
        }
    }
}

impl From<&YoungsModulus> for YoungsReport {
    fn from(y: &YoungsModulus) -> Self {
        Self {
            force: y.force,
            length: y.length,
            width: y.width,
            elongation: y.elongation,
            modulus: y.modulus,
            ratio_to_k: y.ratio_to_k,
            mid_width_ratio: y.mid_width_ratio,
            mid_ratio_to_k: y.mid_ratio_to_k,
            mid_poisson: y.mid_poisson,
            small_strain: y.small_strain.map(|l| SmallStrainReport {
                ratio_to_k: l.ratio_to_k,
                mid_ratio_to_k: l.mid_ratio_to_k,
                mid_poisson: l.mid_poisson,
            }),
        }
    }
}

fn print_collision_text(c: &crate::collide::Collider, wall_s: f64) {
    let r = CollisionReport::of(c);
    let share = |t: f64| if wall_s > 0.0 { 100.0 * t / wall_s } else { 0.0 };
    println!(
        "  collision: {} obstacle contacts ({} edge, {} face) in {:.2} s wall ({:.0} % of the run)",
        r.obstacle_contacts,
        r.edge_contacts,
        r.face_contacts,
        r.obstacle_wall_s,
        share(r.obstacle_wall_s)
    );
    if r.self_collision {
        println!(
            "  self-collision: {} contacts, {} crossings caught, {} list rebuilds, re-query {} passes / {} hits, {} impact zones ({} reverted, {} unresolved) in {:.2} s wall ({:.0} %)",
            r.self_contacts,
            r.ccd_hits,
            r.self_rebuilds,
            r.requery_passes,
            r.requery_hits,
            r.zones,
            r.zones_reverted,
            r.unresolved,
            r.self_wall_s,
            share(r.self_wall_s)
        );
    }
}

/// Spring evaluations per second of wall time over the run.
fn evals_per_s(session: &Session, s: &RunSummary) -> f64 {
    s.spring_evals_per_s(session.world.topo.springs.len())
}

fn run_report(session: &Session, s: &RunSummary, youngs: Option<&YoungsModulus>) -> RunReport {
    let w = &session.world;
    let p = w.params();
    let omega = w.omega_max();
    let has_canopy = session.scene.canopy.is_some();
    RunReport {
        scene: session.scene.name.clone(),
        scheme: p.scheme.name(),
        model: p.model.name(),
        dt: p.dt,
        steps: s.steps,
        frames: s.frames,
        sim_time: w.state.t,
        wall_s: s.wall_s,
        vertices: w.n_verts(),
        springs: w.topo.springs.len(),
        triangles: w.topo.mesh.triangles.len(),
        max_valence: w.topo.max_valence,
        energy_initial: s.initial.total,
        energy_final: s.last.total,
        energy_rel_drift: s.last.energy_rel_drift,
        energy_max_abs_drift: s.max_abs_drift,
        kinetic_final: s.last.kinetic,
        potential_final: s.last.potential,
        omega_max: omega,
        omega_bound_gershgorin: w.omega_bound_gershgorin(),
        omega_bound_sharp: w.omega_bound_sharp(),
        omega_dt: omega * p.dt,
        dt_limit: w.dt_limit(),
        area_initial: s.initial.area,
        area_final: s.last.area,
        max_strain_final: s.last.max_strain,
        relax_residual: session.relax_residual,
        stages: session.stages(),
        step_policy: super::run::StepPolicyReport::of(session),
        stable: w.stable,
        trip: s.trip.map(|t| t.to_string()),
        spring_evals_per_s: evals_per_s(session, s),
        force_evals: s.evals,
        chute: s.chute.as_ref().map(ChuteReport::new),
        canopy: s.chute.as_ref().filter(|_| has_canopy).map(CanopyReport::new),
        fluid: session.coupling.as_ref().map(FluidReport::new),
        collision: session.collider.as_ref().map(CollisionReport::of),
        youngs_modulus: youngs.map(YoungsReport::from),
        linear_solve: LinearSolveReport::new(session, s),
    }
}

/// Prints the run's report: one JSON object, or a few lines of text.
pub(super) fn report_run(session: &Session, s: &RunSummary, as_json: bool) -> anyhow::Result<()> {
    let youngs = measure::youngs_modulus(session);
    if as_json {
        print_json(&run_report(session, s, youngs.as_ref()))
    } else {
        print_text(session, s, youngs.as_ref());
        Ok(())
    }
}

fn print_text(session: &Session, s: &RunSummary, youngs: Option<&YoungsModulus>) {
    let w = &session.world;
    let p = w.params();
    let omega = w.omega_max();
    println!(
        "{}: {} steps of {} at dt = {:.4e} s (ωΔt = {:.4}), t = {:.4} s in {:.3} s wall",
        session.scene.name,
        s.steps,
        p.scheme.name(),
        p.dt,
        omega * p.dt,
        w.state.t,
        s.wall_s
    );
    println!(
        "  {} vertices, {} springs, M = {}; ω_max = {:.4e} rad/s (Gershgorin {:.4e}, sharp {:.4e})",
        w.n_verts(),
        w.topo.springs.len(),
        w.topo.max_valence,
        omega,
        w.omega_bound_gershgorin(),
        w.omega_bound_sharp()
    );
    println!(
        "  energy {:.6e} -> {:.6e} J (rel. drift {:.3e}); area {:.6} -> {:.6} m²; max strain {:.3e}",
        s.initial.total,
        s.last.total,
        s.last.energy_rel_drift,
        s.initial.area,
        s.last.area,
        s.last.max_strain
    );
    println!("  stages: {}", session.stages().join(", "));
    println!("  step: {}", super::run::StepPolicyReport::of(session).reason);
    if let Some(c) = &s.chute {
        print_chute_text(session, c);
    }
    if let Some(cp) = &session.coupling {
        let t = &cp.totals;
        println!(
            "  fluid {:?} cells of {} m: {} steps of {:.4e} s ({} fabric sub-steps), max |div u| {:.3e} 1/s, {:.1} s wall (advection {:.1}, viscosity {:.1}, pressure {:.1}, exchange {:.1}; fabric {:.1})",
            cp.fluid.cells(),
            cp.fluid.cell_size(),
            t.fluid_steps,
            cp.last.dt_fluid,
            cp.last.substeps,
            t.max_div_after,
            t.fluid_wall_s,
            t.advection_wall_s,
            t.viscosity_wall_s,
            t.pressure_wall_s,
            t.exchange_wall_s,
            t.fabric_wall_s
        );
    }
    if let Some(c) = &session.collider {
        print_collision_text(c, s.wall_s);
    }
    println!("  {:.3e} spring evaluations/s", evals_per_s(session, s));
    if let Some(l) = LinearSolveReport::new(session, s) {
        println!(
            "  linear solves: {} (CG iterations mean {:.1}, max {}); {} stopped short of the tolerance {:.1e} ({} breakdowns), worst relative residual {:.3e}",
            l.solves,
            l.iters_mean,
            l.iters_max,
            l.unconverged_steps,
            l.tolerance,
            l.breakdowns,
            l.worst_rel_residual
        );
    }
    if let Some(y) = youngs {
        println!(
            "  Young's surface modulus E_s = F l / (D Δl) = {:.4e} N/m = {:.4} k (Δl = {:.4e} m); mid width {:.4} of rest",
            y.modulus, y.ratio_to_k, y.elongation, y.mid_width_ratio
        );
        println!(
            "  away from the clamped edge: E/k = {:.4}, Poisson ratio {:.4}",
            y.mid_ratio_to_k, y.mid_poisson
        );
        match y.small_strain {
            Some(l) => println!(
                "  small-strain limit (1e-4 of the load): E_s = {:.4} k; away from the edge E/k = {:.4}, Poisson ratio {:.4}",
                l.ratio_to_k, l.mid_ratio_to_k, l.mid_poisson
            ),
            None => println!("  small-strain limit: relaxation did not converge"),
        }
    }
    match s.trip {
        None => println!("  stable"),
        Some(t) => println!("  UNSTABLE: {t}; last good state kept (t = {:.4} s)", w.state.t),
    }
}

fn print_chute_text(session: &Session, c: &ChuteSummary) {
    println!(
        "  projected area {:.4} -> {:.4} m² (max {:.4}); drag {:.4} N (max {:.4} N at t = {:.3} s)",
        c.initial.projected_area, c.last.projected_area, c.area_max, c.last.drag, c.drag_max, c.drag_max_time
    );
    if session.scene.canopy.is_some() {
        println!(
            "  payload airspeed {:.4} -> {:.4} m/s; line tension mean {:.4} N, max {:.4} N; lines taut {:.0} %",
            c.initial.payload_airspeed,
            c.last.payload_airspeed,
            c.last.line_tension_mean,
            c.line_tension_max,
            100.0 * c.last.lines_taut
        );
    }
}
