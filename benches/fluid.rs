//! Cost per fluid step at 32³, 64³ and 96³ cells (issues 7, 14): a 3.2 m wind
//! tunnel blowing 5 m/s past the rigidly held cross canopy (1.27 m, so the
//! pressure solve has real work every step), with and without the immersed
//! boundary exchange. Plain timing (`harness = false`): a few steps per size
//! after warm-up, median wall time, with the transform pressure solve
//! (`fft`, the default) and the CG reference (`pcg`) side by side, split
//! into advection, viscosity, exchange and pressure; the fabric sub-step count is that of the
//! cross parachute as shipped (fabric step by tolerance) inside one fluid
//! step at that grid's CFL step. Then the wall time of one simulated second
//! of `scenes/parachute_cross.json` (coupled, as `drape run` steps it;
//! `DRAPE_BENCH_CHUTE_S=0.2` shortens it and extrapolates), once per pressure
//! solver, with the coupling's own split of the wall time: the reference
//! (`pcg`, fabric RK4 at the paper's ωΔt = 0.1, implicit viscosity: the
//! configuration issue 14 set its target against), the transform solve with
//! that sub-step policy, and the scene as shipped (transform solve, fabric
//! step chosen by tolerance).
//! Run: `cargo bench --bench fluid`; `DRAPE_BENCH_SIZES=32,64` limits the sizes.

use drape::fluid::canopy::CrossCanopy;
use drape::fluid::ib::{IbCoupler, IbParams, Surface, lumped_areas};
use drape::fluid::{Fluid, FluidParams, PressureSolver, ViscosityScheme};
use drape::run::session::Session;
use drape::scene::DtChoice;
use drape::sim::integrate::Scheme;
use std::time::Instant;

fn main() {
    let sizes: Vec<usize> = std::env::var("DRAPE_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![32, 64, 96]);
    let chute = CrossCanopy::default().build().expect("cross canopy");
    let n = chute.mesh.n_verts();
    let pos = chute.mesh.positions.clone();
    let normals = chute.mesh.vertex_normals(&pos);
    let mut areas = vec![0.0; n];
    lumped_areas(&chute.mesh, &pos, &mut areas);
    let verts: Vec<u32> = (0..chute.canopy_verts as u32).collect();
    let inv_mass = vec![0.0; n];
    println!(
        "threads {}, canopy points {}",
        rayon::current_num_threads(),
        verts.len()
    );
    // Fabric Δt of the cross parachute scene (from ω_max, the scene's RK4 ωΔt).
    let scene_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/parachute_cross.json");
    let scene = drape::scene::load(&scene_path).expect("parachute_cross scene");
    // The paper's sub-step policy (RK4 at ωΔt = 0.1), the reference of issue 14.
    let mut paper = scene.clone();
    paper.scheme = Scheme::Rk4;
    paper.dt = DtChoice::Auto { omega_dt: 0.1 };
    // The reference as issue 14 measured it (sessions 7-11): also the
    // implicit viscosity the scenes used before they took the explicit
    // step (session 12; ν Δt / h² ≈ 6e-6 there).
    let mut reference = paper.clone();
    if let Some(f) = reference.fluid.as_mut() {
        f.params.viscosity_scheme = ViscosityScheme::Implicit;
    }
    let paper_dt = Session::new(paper.clone()).world.params().dt;
    let shipped = Session::new(scene.clone()).world.params();
    let fabric_dt = shipped.dt;
    println!(
        "fabric dt {fabric_dt:.4e} s (cross parachute as shipped, {:?}); the paper's RK4 at ωΔt = 0.1: {paper_dt:.4e} s",
        shipped.scheme
    );
    println!(
        "cells | solver | h (m) | ms/step fluid | ms advection | ms viscosity | ms pressure | ms exchange | pressure CG iters | viscous CG iters | fabric sub-steps | fluid step pcg/fft"
    );
    for &c in &sizes {
        let mut pcg_ms = 0.0;
        for solver in [PressureSolver::Pcg, PressureSolver::Fft] {
            let params = FluidParams {
                cells: [c, c, c],
                cell_size: 3.2 / c as f64,
                pressure_solver: solver,
                ..FluidParams::default()
            };
            let mut fluid = Fluid::new(params).expect("fluid");
            let mut ib = IbCoupler::new(IbParams::default()).expect("ib");
            let mut vel = vec![0.0; 3 * n];
            let mut impulse = vec![0.0; 3 * n];
            let mut jump = vec![0.0; n];
            let steps = match c {
                0..=40 => 8,
                41..=70 => 4,
                _ => 3,
            };
            let mut ms: [Vec<f64>; 5] = Default::default();
            let (mut p_iters, mut v_iters) = (0, 0);
            for s in 0..steps + 2 {
                let dt = fluid.stable_dt();
                let t0 = Instant::now();
                let vi = fluid.advance_momentum(dt).expect("dt");
                let t1 = Instant::now();
                let surf = Surface {
                    positions: &pos,
                    velocities: &mut vel,
                    inv_mass: &inv_mass,
                    normals: &normals,
                    areas: &areas,
                    verts: &verts,
                };
                ib.exchange(&mut fluid, dt, surf, &mut impulse, &mut jump)
                    .expect("exchange");
                vel.fill(0.0);
                let t2 = Instant::now();
                let r = fluid.project(dt).expect("dt");
                let t3 = Instant::now();
                if s >= 2 {
                    let [adv, visc] = fluid.momentum_wall_s();
                    // The projection less the solve: divergence, gradient, checks.
                    let rest = (t3 - t2).as_secs_f64() - r.pressure_wall_s;
                    ms[0].push(((t1 - t0) + (t3 - t2)).as_secs_f64() * 1e3);
                    ms[1].push(adv * 1e3);
                    ms[2].push(visc * 1e3);
                    ms[3].push((r.pressure_wall_s + rest) * 1e3);
                    ms[4].push((t2 - t1).as_secs_f64() * 1e3);
                    p_iters += r.pressure_iters;
                    v_iters += vi;
                }
            }
            let median = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let m: Vec<f64> = ms.iter_mut().map(median).collect();
            if solver == PressureSolver::Pcg {
                pcg_ms = m[0];
            }
            // 5 m/s here; the sub-step count scales with the CFL step h / U.
            let n_sub = (fluid.stable_dt() / fabric_dt).floor().max(1.0);
            let name = if solver == PressureSolver::Pcg {
                "pcg"
            } else {
                "fft"
            };
            println!(
                "{c}³ | {name} | {:.4} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} | {:.0} | {n_sub:.0} | {:.2}",
                3.2 / c as f64,
                m[0],
                m[1],
                m[2],
                m[3],
                m[4],
                p_iters as f64 / steps as f64,
                v_iters as f64 / steps as f64,
                pcg_ms / m[0]
            );
        }
    }
    // One simulated second of the coupled cross parachute, as shipped.
    let sim_s: f64 = std::env::var("DRAPE_BENCH_CHUTE_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let mut pcg_wall = 0.0;
    let runs = [
        (
            "pcg, RK4 ωΔt 0.1, implicit viscosity",
            PressureSolver::Pcg,
            &reference,
        ),
        ("fft, RK4 ωΔt 0.1", PressureSolver::Fft, &paper),
        ("fft, as shipped", PressureSolver::Fft, &scene),
    ];
    for (name, solver, base) in runs {
        let mut sc = base.clone();
        if let Some(f) = sc.fluid.as_mut() {
            f.params.pressure_solver = solver;
        }
        let mut s = Session::new(sc);
        let steps = (sim_s / s.world.params().dt).round() as u64;
        let t0 = Instant::now();
        let rep = s.step_n(steps);
        let wall = t0.elapsed().as_secs_f64();
        let cp = s.coupling.as_ref().expect("fluid");
        let t = &cp.totals;
        if solver == PressureSolver::Pcg {
            pcg_wall = wall / s.world.state.t;
        }
        println!(
            "parachute_cross [{name}] ({:?} cells, {} m/s): {:.3} s simulated in {:.1} s wall = {:.1} s wall per simulated s (pcg/this {:.2}); {} fluid steps, {} fabric steps ({:.1} per fluid step); split s: advection {:.2}, viscosity {:.2}, pressure {:.2}, exchange {:.2}, fabric sub-steps {:.2}; stable {}",
            cp.fluid.cells(),
            cp.stream_speed(),
            s.world.state.t,
            wall,
            wall / s.world.state.t,
            pcg_wall / (wall / s.world.state.t),
            t.fluid_steps,
            rep.steps,
            rep.steps as f64 / t.fluid_steps.max(1) as f64,
            t.advection_wall_s,
            t.viscosity_wall_s,
            t.pressure_wall_s,
            t.exchange_wall_s,
            t.fabric_wall_s,
            rep.stable
        );
    }
}
