//! Fluid solver, immersed-boundary coupling and parachute geometry (issue 7).

use drape::fluid::canopy::{CircularCanopy, CrossCanopy, Parachute};
use drape::fluid::ib::{IbCoupler, IbParams};
use drape::fluid::{
    Advection, Boundary, DeltaKernel, FACE_NAMES, Fluid, FluidParams, PressureSolver, ViscosityScheme, X_LO,
    Y_HI, Y_LO, Z_HI, Z_LO,
};
use drape::sim::mesh::{self, Adjacency, Mesh};
use drape::study::drag::{
    self, DragCase, Markers, clift_disk_cd, clift_sphere_cd, disk_surface, literature_disk,
    literature_sphere, tunnel,
};

use crate::common::Rng;

// ---------------------------------------------------------------- projection

#[test]
fn projected_velocity_is_divergence_free_at_every_step() {
    let mut walls = tunnel([12, 10, 8], 0.1, 1.0, 1e-3, Boundary::Wall);
    walls.faces[Z_LO] = Boundary::Slip;
    walls.faces[Z_HI] = Boundary::Slip;
    let closed = FluidParams {
        faces: [Boundary::Wall; 6],
        initial_velocity: [0.0; 3],
        ..walls.clone()
    };
    let explicit = FluidParams {
        viscosity_scheme: ViscosityScheme::Explicit,
        pressure_tol: 1e-9,
        ..walls.clone()
    };
    for (name, params) in [("tunnel", walls), ("closed box", closed), ("explicit", explicit)] {
        let mut fluid = Fluid::new(params).unwrap();
        // A swirling, strongly divergent start so the first projection has work.
        fluid.set_velocity(|c, x| (3.0 * x[0] + c as f64).sin() * (5.0 * x[1]).cos() + (4.0 * x[2]).sin());
        // An immersed plate pushes divergence into every step.
        let (m, p) = disk_surface(0.25, 4, [0.6, 0.5, 0.4]).unwrap();
        let mut body = Markers::new(&m, p, 0.0);
        let mut ib = IbCoupler::new(IbParams::default()).unwrap();
        for step in 0..8 {
            let dt = fluid.stable_dt().min(0.05);
            fluid.advance_momentum(dt).unwrap();
            body.exchange(&mut ib, &mut fluid, dt).unwrap();
            let r = fluid.project(dt).unwrap();
            assert!(r.pressure_converged, "{name} step {step}: {r:?}");
            assert!(!r.non_finite, "{name} step {step}");
            assert!(
                r.div_before > 1e-3,
                "{name} step {step}: nothing to project ({r:?})"
            );
            // Recomputed from the field, not taken from the solver.
            let div = fluid.max_divergence();
            assert!(
                div <= r.div_tolerance * (1.0 + 1e-6) + 1e-13,
                "{name} step {step}: max|div u| = {div:e} > tol {:e}",
                r.div_tolerance
            );
            assert!(
                div < 1e-5 * r.div_before,
                "{name} step {step}: {div:e} vs {:e}",
                r.div_before
            );
        }
    }
}

/// Every face-condition combination the scene format accepts (each face
/// wall, slip, inflow or outflow; an inflow needs an outflow): the transform
/// solve and the CG reference project the same random field to the same
/// velocity, and the transform leaves no more divergence than CG.
#[test]
fn fft_and_pcg_project_alike_on_every_face_combination() {
    let kinds = 4usize;
    let mut rng = Rng(7);
    let mut checked = 0;
    for cells in [[6, 5, 4], [1, 3, 2]] {
        for code in 0..kinds.pow(6) {
            let mut faces = [Boundary::Wall; 6];
            for (f, face) in faces.iter_mut().enumerate() {
                *face = match code / kinds.pow(f as u32) % kinds {
                    0 => Boundary::Wall,
                    1 => Boundary::Slip,
                    2 => Boundary::Inflow([0.3 * f as f64 - 0.5, 0.2, 0.7 - 0.1 * f as f64]),
                    _ => Boundary::Outflow,
                };
            }
            let params = FluidParams {
                cells,
                cell_size: 0.1,
                origin: [0.0; 3],
                faces,
                initial_velocity: [0.0; 3],
                pressure_tol: 1e-12,
                max_cg_iters: 5000,
                ..FluidParams::default()
            };
            if params.validate().is_err() {
                continue;
            }
            let field: Vec<[f64; 3]> = (0..64).map(|_| [rng.unit(), rng.unit(), rng.unit()]).collect();
            let start = |c: usize, x: [f64; 3]| {
                let i = ((x[0] * 37.0 + x[1] * 53.0 + x[2] * 71.0) * 10.0) as usize % field.len();
                field[i][c] - 0.5
            };
            let mut fft = Fluid::new(FluidParams {
                pressure_solver: PressureSolver::Fft,
                ..params.clone()
            })
            .unwrap();
            let mut pcg = Fluid::new(FluidParams {
                pressure_solver: PressureSolver::Pcg,
                ..params
            })
            .unwrap();
            fft.set_velocity(start);
            pcg.set_velocity(start);
            let rf = fft.project(0.01).unwrap();
            let rp = pcg.project(0.01).unwrap();
            assert!(rp.pressure_converged, "{faces:?} {cells:?}: {rp:?}");
            assert!(rf.pressure_converged && !rf.non_finite, "{faces:?}: {rf:?}");
            assert_eq!(rf.div_before, rp.div_before, "{faces:?}");
            assert!(
                rf.div_after <= rp.div_after.max(1e-13 * rp.div_before),
                "{faces:?} {cells:?}: divergence fft {:e} > pcg {:e}",
                rf.div_after,
                rp.div_after
            );
            let mut diff = 0.0f64;
            for c in 0..3 {
                for (a, b) in fft.velocity(c).iter().zip(pcg.velocity(c)) {
                    diff = diff.max((a - b).abs());
                }
            }
            // CG stops at max|div| <= 1e-12 max|div*|; on these few cells
            // that bounds the velocity error well below 1e-9 m/s.
            assert!(diff < 1e-9, "{faces:?} {cells:?}: velocities differ by {diff:e}");
            checked += 1;
        }
    }
    // 4^6 combinations minus those with an inflow and no outflow, per grid.
    let per_grid = 4usize.pow(6) - (3usize.pow(6) - 2usize.pow(6));
    assert_eq!(checked, 2 * per_grid);
}

/// The scene's `fluid.pressure` selects the solver; a bad value is named.
#[test]
fn scene_fluid_pressure_is_parsed_and_checked() {
    let solver = |s: drape::scene::Scene| s.fluid.unwrap().params.pressure_solver;
    assert_eq!(solver(held_disk_scene("").unwrap()), PressureSolver::Fft);
    assert_eq!(
        solver(held_disk_scene(r#", "pressure": "fft""#).unwrap()),
        PressureSolver::Fft
    );
    assert_eq!(
        solver(held_disk_scene(r#", "pressure": "pcg""#).unwrap()),
        PressureSolver::Pcg
    );
    let e = held_disk_scene(r#", "pressure": "multigrid""#).unwrap_err();
    assert_eq!(e.field, "fluid.pressure");
    assert!(e.reason.contains("multigrid"), "{e}");
}

#[test]
fn rest_stays_at_rest_and_uniform_stream_is_preserved() {
    let mut fluid = Fluid::new(tunnel([10, 6, 6], 0.1, 2.0, 1e-3, Boundary::Slip)).unwrap();
    for _ in 0..5 {
        let r = fluid.step(0.04).unwrap();
        assert!(r.div_after < 1e-10, "{r:?}");
    }
    for c in 0..3 {
        let want = if c == 0 { 2.0 } else { 0.0 };
        let err = fluid
            .velocity(c)
            .iter()
            .fold(0.0f64, |m, v| m.max((v - want).abs()));
        assert!(err < 1e-10, "component {c}: deviation {err:e}");
    }
}

// ---------------------------------------------------------------- Poiseuille

/// Plane channel between no-slip walls y = 0 and y = H, uniform inflow U at
/// x = 0, outflow at x = 3H, slip in z (one cell: 2-D flow). At Re = U H/ν = 1
/// the entrance length is ≈ 0.6 H; at x = 2H the profile must be the
/// Poiseuille parabola u = 6 U y (H − y)/H² of the same flux.
#[test]
fn channel_flow_develops_the_poiseuille_profile() {
    let (h_chan, u_in, nu) = (1.0, 0.01, 0.01);
    let ny = 16;
    let h = h_chan / ny as f64;
    let mut params = tunnel([3 * ny, ny, 1], h, u_in, nu, Boundary::Wall);
    params.faces[Z_LO] = Boundary::Slip;
    params.faces[Z_HI] = Boundary::Slip;
    params.viscous_tol = 1e-10;
    params.pressure_tol = 1e-10;
    let mut fluid = Fluid::new(params).unwrap();
    let dt = 2.0; // CFL 0.32; ν dt / h² = 5 (implicit viscosity).
    let profile = |f: &Fluid| -> Vec<f64> {
        let d = f.component_dims(0);
        let i = 2 * ny; // x = 2H
        (0..ny).map(|j| f.velocity(0)[i + d[0] * j]).collect()
    };
    let mut last = profile(&fluid);
    let mut change = f64::INFINITY;
    for _ in 0..80 {
        let r = fluid.step(dt).unwrap();
        assert!(r.pressure_converged && !r.non_finite, "{r:?}");
        let now = profile(&fluid);
        change = now
            .iter()
            .zip(&last)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        last = now;
    }
    let u_max = 1.5 * u_in;
    assert!(change < 1e-4 * u_max, "not steady: last change {change:e}");
    let mut worst = 0.0f64;
    for (j, u) in last.iter().enumerate() {
        let y = (j as f64 + 0.5) * h;
        let exact = 6.0 * u_in * y * (h_chan - y) / (h_chan * h_chan);
        worst = worst.max((u - exact).abs() / u_max);
    }
    assert!(worst < 0.02, "profile error {:.3} % of u_max", 100.0 * worst);
}

// ---------------------------------------------------------------- coupling

#[test]
fn momentum_exchange_is_equal_and_opposite() {
    let mut params = tunnel([14, 12, 12], 0.1, 1.5, 1e-3, Boundary::Wall);
    params.faces[Y_LO] = Boundary::Slip;
    let mut fluid = Fluid::new(params).unwrap();
    fluid.set_velocity(|c, x| 1.0 + (2.0 * x[1] + c as f64).sin() * (3.0 * x[2]).cos());
    let mut rng = Rng(7);
    // A tilted, randomly moving sheet; one corner reaches out of the box and
    // past a wall, where stencils are truncated and renormalised.
    let sheet = mesh::grid(0.9, 0.8, 9, 8, mesh::Plane::Xy).unwrap();
    let mut pos = sheet.positions.clone();
    for v in pos.chunks_exact_mut(3) {
        let (x, y) = (v[0], v[1]);
        v[0] = 0.7 + 0.3 * y;
        v[1] = 0.6 + x;
        v[2] = 0.6 + 0.8 * y + 0.05 * x;
    }
    // Root-mean-square relative velocity along the surface, fluid minus point.
    let tangential_slip = |fluid: &Fluid, body: &Markers| -> f64 {
        let mut sum = 0.0f64;
        for v in 0..body.normals.len() {
            let p = [body.pos[3 * v], body.pos[3 * v + 1], body.pos[3 * v + 2]];
            let u = fluid.interpolate_velocity(p);
            let rel: Vec<f64> = (0..3).map(|c| u[c] - body.vel[3 * v + c]).collect();
            let n = body.normals[v];
            let rn: f64 = (0..3).map(|c| rel[c] * n[c]).sum();
            sum += (0..3).map(|c| (rel[c] - rn * n[c]).powi(2)).sum::<f64>();
        }
        (sum / body.normals.len() as f64).sqrt()
    };
    for (permeability, no_slip) in [(0.0, false), (0.05, false), (0.0, true), (0.05, true)] {
        let mut body = Markers::new(&sheet, pos.clone(), 0.0);
        for (i, im) in body.inv_mass.iter_mut().enumerate() {
            // Rigid points, light points and heavy ones.
            *im = if i % 5 == 0 { 0.0 } else { 10.0 * rng.unit() };
        }
        for v in &mut body.vel {
            *v = rng.signed();
        }
        let vel_before = body.vel.clone();
        let mut ib = IbCoupler::new(IbParams {
            permeability,
            sweeps: 6,
            no_slip,
            ..IbParams::default()
        })
        .unwrap();
        let before = fluid.momentum();
        let slide_before = tangential_slip(&fluid, &body);
        let rep = body.exchange(&mut ib, &mut fluid, 0.02).unwrap();
        let after = fluid.momentum();
        let slide_after = tangential_slip(&fluid, &body);
        assert!(rep.points_coupled > 50);
        assert!(rep.max_slip_after < 0.5 * rep.max_slip_before, "{rep:?}");
        if no_slip {
            assert!(
                slide_after < 0.5 * slide_before,
                "σ = {permeability}: tangential slip {slide_before} → {slide_after}"
            );
        }
        let scale: f64 = body.impulse.iter().map(|j| j.abs()).sum();
        assert!(scale > 1e-3, "no exchange happened");
        for c in 0..3 {
            let balance = rep.impulse_on_points[c] + (after[c] - before[c]);
            assert!(
                balance.abs() <= 1e-12 * scale.max(after[c].abs()),
                "σ = {permeability}, component {c}: imbalance {balance:e} (scale {scale:e})"
            );
        }
        // The points' momentum changed by exactly the impulse they received.
        for v in 0..sheet.n_verts() {
            for c in 0..3 {
                let dv = body.vel[3 * v + c] - vel_before[3 * v + c];
                let want = body.impulse[3 * v + c] * body.inv_mass[v];
                assert!((dv - want).abs() < 1e-12, "vertex {v}: Δv {dv} vs J/m {want}");
            }
            if no_slip {
                continue;
            }
            // Without no-slip the impulse is normal: J × n = 0.
            let (j, n) = (&body.impulse[3 * v..3 * v + 3], body.normals[v]);
            let cross = [
                j[1] * n[2] - j[2] * n[1],
                j[2] * n[0] - j[0] * n[2],
                j[0] * n[1] - j[1] * n[0],
            ];
            assert!(
                cross.iter().all(|c| c.abs() < 1e-12),
                "vertex {v}: impulse not normal"
            );
        }
    }
}

#[test]
fn spread_and_interpolate_are_adjoint_and_conservative() {
    let fluid_params = tunnel([10, 9, 8], 0.1, 0.0, 1e-3, Boundary::Wall);
    let mut fluid = Fluid::new(fluid_params).unwrap();
    let mut rng = Rng(3);
    for _ in 0..20 {
        let x = [rng.unit(), 0.9 * rng.unit(), 0.8 * rng.unit()];
        let j = [rng.unit() - 0.5, rng.unit() - 0.5, rng.unit() - 0.5];
        let before = fluid.momentum();
        let given = fluid.spread_impulse(x, j);
        let after = fluid.momentum();
        for c in 0..3 {
            assert_eq!(given[c], j[c], "point {x:?} inside the box must be reachable");
            assert!((after[c] - before[c] - j[c]).abs() < 1e-14, "component {c}");
        }
    }
    // A uniform field interpolates exactly (weights are a partition of unity).
    let mut uniform = Fluid::new(tunnel([10, 9, 8], 0.1, 0.7, 1e-3, Boundary::Slip)).unwrap();
    uniform.set_velocity(|c, _| [0.7, -0.2, 0.3][c]);
    for _ in 0..20 {
        let x = [rng.unit(), 0.9 * rng.unit(), 0.8 * rng.unit()];
        let u = uniform.interpolate_velocity(x);
        for (c, want) in [0.7, -0.2, 0.3].into_iter().enumerate() {
            // Fixed slip-wall nodes (0) are left out, so only interior nodes count.
            assert!((u[c] - want).abs() < 1e-12, "at {x:?}: {u:?}");
        }
    }
}

/// The disk's drag from the impulse it exchanged equals the drag from a
/// control volume around it (momentum flux and pressure through planes
/// 1 D upstream and 2 D downstream, minus the CV's momentum growth): the
/// force definition (impulse per fluid step / Δt_f, +x = downstream,
/// reference area π R²) is the momentum the flow loses. Re = 100,
/// D = 8 h, markers on the disk (no retraction), the default short tunnel
/// (8.7 % blockage, free slip, 4 sweeps), t ∈ [4, 8] D/U. Measured: C_d
/// 3.596 vs 3.705 (3.0 %); the literature set-up at D = 8 h gives 2.252
/// vs 2.348 (4.1 %) over the same window.
#[test]
fn fixed_disk_drag_matches_the_control_volume_momentum_deficit() {
    let r = drag::run(&DragCase {
        t0: 4.0,
        t1: 8.0,
        ..DragCase::default()
    })
    .unwrap();
    eprintln!("C_d {:.3}, control volume {:.3}", r.cd, r.cd_cv);
    assert!(r.cd > 0.5 && r.cd.is_finite(), "C_d = {}", r.cd);
    assert!(
        (r.cd - r.cd_cv).abs() < 0.06 * r.cd,
        "impulse C_d {:.3} vs control volume {:.3}",
        r.cd,
        r.cd_cv
    );
}

/// The held body's drag is converged in the fluid time step: the default
/// case (free slip, D = 8 h, Re = 100, t ∈ [4, 8] D/U) at Courant 0.4
/// and 0.8 gives the same C_d to within 4 % (measured 3.687 / 3.597, 2.5 %;
/// ≈ 8 s in debug). This is the first half of
/// the bisection in docs/parachute_opening.md ("Convergence in the fluid
/// time step"): the fluid solver and the exchange with still markers
/// converge in Δt; the parachutes' dependence on `fluid.cfl` comes from
/// the moving, light fabric between two exchanges.
#[test]
fn held_disk_drag_is_converged_in_the_fluid_time_step() {
    let run = |cfl: f64| {
        drag::run(&DragCase {
            t0: 4.0,
            t1: 8.0,
            cfl,
            ..DragCase::default()
        })
        .unwrap()
        .cd
    };
    let (fine, coarse) = (run(0.4), run(0.8));
    eprintln!("held disk C_d at Courant 0.4 / 0.8: {fine:.4} / {coarse:.4}");
    assert!(fine > 0.5 && fine.is_finite(), "C_d = {fine}");
    assert!(
        (fine - coarse).abs() <= 0.04 * fine,
        "C_d {fine:.4} at Courant 0.4 vs {coarse:.4} at 0.8"
    );
}

/// The literature set-up (`literature_disk` / `literature_sphere`: no-slip,
/// markers about h apart on the body itself, no retraction, tunnel
/// 6.5 D × 5 D × 5 D) at Re = 20 on D = 4, 6 and 8 h, C_d averaged over
/// t ∈ [4, 6] D/U (at Re = 20 the drag is within 0.5 % of its t = 12 D/U
/// value by t = 4). The drag must fall monotonically toward Clift, Grace &
/// Weber's value with h, at an observed order in [1, 2.5], and its
/// Richardson limit must lie within 15 % of it, where the finest grid is
/// 28 % (sphere) and 50 % (disk) above. One band for both bodies, from the
/// study (docs/fluid.md, "Disk and sphere drag under grid refinement"):
/// this coarse chain, pre-asymptotic at D = 4 h, gives orders 1.59 (disk)
/// and 2.23 (sphere) and limits +13.8 % and +13.5 % (measured here; over
/// t ∈ [6, 12] D/U 1.58 / 2.24 and +13.3 % for both); the finer 6/8/12 h
/// chain of the `disk_drag` example (too slow for a debug test) gives
/// orders 1.2–1.45 and limits +6 % (disk) and −0.5 % (sphere). ≈ 15 s CPU
/// each in debug.
fn assert_drag_converges_toward_clift(what: &str, case: DragCase, clift: f64) {
    let case = DragCase {
        t0: 4.0,
        t1: 6.0,
        ..case
    };
    let r = drag::refine(&case, &[4, 6, 8]).unwrap();
    let cd = r.cd();
    eprintln!(
        "{what}: C_d at D/h = 4 / 6 / 8: {:.3} / {:.3} / {:.3}, fit {:?}, Clift {clift:.3}",
        cd[0], cd[1], cd[2], r.fit
    );
    assert!(
        cd[0] > cd[1] && cd[1] > cd[2] && cd[2] > clift,
        "{what}: C_d must fall toward Clift's {clift:.3} with h, got {cd:?}"
    );
    let fit = r
        .fit
        .unwrap_or_else(|| panic!("{what}: no monotone fit through {cd:?}"));
    assert!(
        (1.0..=2.5).contains(&fit.order),
        "{what}: observed order {:.2} outside [1, 2.5]",
        fit.order
    );
    let err = fit.limit / clift - 1.0;
    assert!(
        err.abs() <= 0.15,
        "{what}: extrapolated C_d {:.3} is {:+.1} % from Clift's {clift:.3}",
        fit.limit,
        100.0 * err
    );
}

#[test]
fn fixed_disk_drag_at_re_20_converges_toward_the_literature() {
    assert_drag_converges_toward_clift("disk, Re = 20", literature_disk(20.0), clift_disk_cd(20.0));
}

#[test]
fn fixed_sphere_drag_at_re_20_converges_toward_the_literature() {
    assert_drag_converges_toward_clift("sphere, Re = 20", literature_sphere(20.0), clift_sphere_cd(20.0));
}

/// A transverse wave v = A sin(2π x / 8h) carried by a uniform stream U
/// (ν = 0, advection only): after the stream has moved it by one wavelength
/// the plain semi-Lagrangian step has damped it (amplitude factor
/// |cos(k h / 2)| per step at Courant 0.5, 0.278 after 16 steps, measured
/// 0.278); the limited MacCormack step keeps more than twice as much
/// (measured 0.647; the limiter clips the crests of so short a wave) and
/// creates no new extrema.
#[test]
fn maccormack_advection_is_less_diffusive_and_bounded() {
    let (h, u, amp) = (0.1, 1.0, 0.01);
    let k = std::f64::consts::TAU / (8.0 * h);
    let mut kept = [0.0; 2];
    for (n, advection) in [Advection::SemiLagrangian, Advection::MacCormack]
        .into_iter()
        .enumerate()
    {
        let mut fluid = Fluid::new(FluidParams {
            kinematic_viscosity: 0.0,
            advection,
            ..tunnel([48, 4, 4], h, u, 0.0, Boundary::Slip)
        })
        .unwrap();
        fluid.set_velocity(|c, x| match c {
            0 => u,
            1 => amp * (k * x[0]).sin(),
            _ => 0.0,
        });
        let dt = 0.5 * h / u;
        for _ in 0..16 {
            fluid.advance_momentum(dt).unwrap();
        }
        // Exact: v(x) = A sin(k (x − 0.8)); fit the amplitude on interior
        // y-face nodes well inside the box (x in [2, 4]).
        let dims = fluid.component_dims(1);
        let (mut dot, mut norm, mut vmax) = (0.0, 0.0, 0.0f64);
        for kk in 0..dims[2] {
            for j in 1..dims[1] - 1 {
                for i in 20..40 {
                    let x = fluid.node_position(1, [i, j, kk]);
                    let v = fluid.velocity(1)[i + dims[0] * (j + dims[1] * kk)];
                    let e = (k * (x[0] - u * 16.0 * dt)).sin();
                    dot += v * e;
                    norm += e * e;
                    vmax = vmax.max(v.abs());
                }
            }
        }
        kept[n] = dot / norm / amp;
        assert!(vmax <= amp * (1.0 + 1e-12), "{advection:?}: new extremum {vmax}");
        let w_max = fluid.velocity(2).iter().fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(w_max < 1e-12, "{advection:?}: w = {w_max}");
    }
    eprintln!(
        "amplitude kept after one wavelength: semi-Lagrangian {:.3}, MacCormack {:.3}",
        kept[0], kept[1]
    );
    assert!(kept[0] < 0.4, "semi-Lagrangian kept {:.3}", kept[0]);
    assert!(
        kept[1] > 0.6 && kept[1] > 2.0 * kept[0],
        "MacCormack kept {:.3}",
        kept[1]
    );
}

/// MacCormack steps with an immersed disk give bit-identical flows on 1, 2
/// and 3 rayon threads, with either tracing velocity (the advection's slab
/// parts, its row groups with their overlapping last group — rows of 17
/// and 16 nodes — and the projection's passes).
#[test]
fn maccormack_steps_do_not_depend_on_the_thread_count() {
    for advection in [Advection::MacCormack, Advection::MacCormackColocated] {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let params = FluidParams {
                    advection,
                    ..tunnel([16, 8, 8], 0.1, 1.0, 1e-3, Boundary::Slip)
                };
                let mut fluid = Fluid::new(params).unwrap();
                let (m, p) = disk_surface(0.2, 3, [0.5, 0.4, 0.4]).unwrap();
                let mut body = Markers::new(&m, p, 0.0);
                let mut ib = IbCoupler::new(IbParams::default()).unwrap();
                for _ in 0..4 {
                    let dt = fluid.stable_dt();
                    fluid.advance_momentum(dt).unwrap();
                    body.exchange(&mut ib, &mut fluid, dt).unwrap();
                    fluid.project(dt).unwrap();
                }
                (0..3).map(|c| fluid.velocity(c).to_vec()).collect::<Vec<_>>()
            })
        };
        let a = run(1);
        assert!(
            a[0].iter().any(|&u| (u - 1.0).abs() > 1e-3),
            "{advection:?}: the disk did nothing"
        );
        for threads in [2, 3] {
            assert!(
                a == run(threads),
                "{advection:?}: {threads} threads differ from 1"
            );
        }
    }
}

/// A held disk in a small fluid box; `fluid_fields` is appended to the
/// fluid block (starting with a comma).
fn held_disk_scene(fluid_fields: &str) -> Result<drape::scene::Scene, drape::scene::SceneError> {
    let json = format!(
        r#"{{"name": "a", "mesh": {{"kind": "disk", "radius": 0.5, "rings": 3}}, "pin": {{"all": true}},
           "fluid": {{"cells": [8, 8, 8], "cell_size": 0.2{fluid_fields}}}}}"#
    );
    drape::scene::parse_str(&json, "test.json", std::path::Path::new("."))
}

/// The scene's `fluid.advection` selects the scheme; a bad value is named.
#[test]
fn scene_fluid_advection_is_parsed_and_checked() {
    let scene = held_disk_scene;
    let adv = |s: drape::scene::Scene| s.fluid.unwrap().params.advection;
    assert_eq!(adv(scene("").unwrap()), Advection::MacCormack);
    assert_eq!(
        adv(scene(r#", "advection": "maccormack""#).unwrap()),
        Advection::MacCormack
    );
    assert_eq!(
        adv(scene(r#", "advection": "semi-lagrangian""#).unwrap()),
        Advection::SemiLagrangian
    );
    assert_eq!(
        adv(scene(r#", "advection": "maccormack-colocated""#).unwrap()),
        Advection::MacCormackColocated
    );
    assert_eq!(
        adv(scene(r#", "advection": "semi-lagrangian-colocated""#).unwrap()),
        Advection::SemiLagrangianColocated
    );
    let e = scene(r#", "advection": "upwind""#).unwrap_err();
    assert_eq!(e.field, "fluid.advection");
    assert!(e.reason.contains("unknown"), "{e}");
}

/// The scene's `fluid.coupling.delta` selects the exchange stencil; a bad
/// value is named.
#[test]
fn scene_coupling_delta_is_parsed_and_checked() {
    let scene = |delta: &str| held_disk_scene(&format!(r#", "coupling": {{"sweeps": 4{delta}}}"#));
    let kernel = |s: drape::scene::Scene| s.fluid.unwrap().ib.kernel;
    assert_eq!(kernel(scene("").unwrap()), DeltaKernel::Peskin4);
    assert_eq!(
        kernel(scene(r#", "delta": "peskin4""#).unwrap()),
        DeltaKernel::Peskin4
    );
    assert_eq!(
        kernel(scene(r#", "delta": "roma3""#).unwrap()),
        DeltaKernel::Roma3
    );
    let e = scene(r#", "delta": "gauss""#).unwrap_err();
    assert_eq!(e.field, "fluid.coupling.delta");
    assert!(e.reason.contains("unknown"), "{e}");
    let no_slip = |s: drape::scene::Scene| s.fluid.unwrap().ib.no_slip;
    assert!(!no_slip(scene("").unwrap()));
    assert!(no_slip(scene(r#", "no_slip": true"#).unwrap()));
    let e = scene(r#", "no_slip": "yes""#).unwrap_err();
    assert_eq!(e.field, "fluid.coupling.no_slip");
}

// ---------------------------------------------------------------- errors

#[test]
fn bad_parameters_name_the_field() {
    let base = FluidParams::default();
    let cases: Vec<(FluidParams, &str)> = vec![
        (
            FluidParams {
                cell_size: -1.0,
                ..base.clone()
            },
            "cell_size",
        ),
        (
            FluidParams {
                cells: [4, 0, 4],
                ..base.clone()
            },
            "cells",
        ),
        (
            FluidParams {
                density: f64::NAN,
                ..base.clone()
            },
            "density",
        ),
        (
            FluidParams {
                kinematic_viscosity: -1e-5,
                ..base.clone()
            },
            "kinematic_viscosity",
        ),
        (
            FluidParams {
                cells: [1 << 20, 1 << 20, 1 << 20],
                ..base.clone()
            },
            "cells",
        ),
        (
            FluidParams {
                faces: [
                    Boundary::Inflow([1.0, 0.0, 0.0]),
                    Boundary::Wall,
                    Boundary::Wall,
                    Boundary::Wall,
                    Boundary::Wall,
                    Boundary::Wall,
                ],
                ..base.clone()
            },
            "faces",
        ),
        (
            FluidParams {
                faces: [
                    Boundary::Inflow([f64::INFINITY, 0.0, 0.0]),
                    Boundary::Outflow,
                    Boundary::Wall,
                    Boundary::Wall,
                    Boundary::Wall,
                    Boundary::Wall,
                ],
                ..base.clone()
            },
            "faces.x_lo",
        ),
        (
            FluidParams {
                pressure_tol: 0.0,
                ..base.clone()
            },
            "pressure_tol",
        ),
    ];
    for (p, field) in cases {
        assert_eq!(Fluid::new(p).unwrap_err().field, field);
    }
    assert_eq!(FACE_NAMES[X_LO], "x_lo");
    assert_eq!(FACE_NAMES[Y_HI], "y_hi");
    let mut f = Fluid::new(tunnel([4, 4, 4], 0.1, 1.0, 1e-3, Boundary::Slip)).unwrap();
    assert_eq!(f.step(f64::NAN).unwrap_err().field, "dt");
    assert_eq!(f.step(0.0).unwrap_err().field, "dt");
    assert!(
        IbCoupler::new(IbParams {
            permeability: -1.0,
            ..IbParams::default()
        })
        .is_err()
    );
}

// ---------------------------------------------------------------- canopies

fn check_lines(chute: &Parachute, n_lines: usize, length: f64, positions: &[f64], tol: f64) {
    let m = &chute.mesh;
    assert_eq!(chute.lines.len(), n_lines);
    assert_eq!(chute.attachments.len(), n_lines);
    let boundary = m.boundary_vertices();
    for (l, &ci) in chute.lines.iter().enumerate() {
        let verts = &m.curves[ci].verts;
        assert_eq!(
            verts[0], chute.attachments[l],
            "line {l} starts at its attachment"
        );
        assert_eq!(
            *verts.last().unwrap(),
            chute.payload,
            "line {l} ends at the payload"
        );
        assert!(
            boundary.contains(&verts[0]),
            "line {l} attaches to the canopy boundary"
        );
        assert!((verts[0] as usize) < chute.canopy_verts);
        for &v in &verts[1..verts.len() - 1] {
            assert!(
                v as usize >= chute.canopy_verts,
                "line vertices are not canopy vertices"
            );
        }
        let len = chute.line_length_in(l, positions);
        assert!(
            (len - length).abs() <= tol * length,
            "line {l}: length {len} vs {length}"
        );
    }
    let mut distinct = chute.attachments.clone();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), n_lines, "one line per attachment");
    let adj = Adjacency::from_edges(m.n_verts(), &m.unique_edges());
    assert_eq!(adj.valence(chute.payload as usize), n_lines, "payload valence");
}

fn projected_area(mesh: &Mesh, positions: &[f64]) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let p = |i: u32| (positions[3 * i as usize], positions[3 * i as usize + 1]);
            let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
            0.5 * ((b.0 - a.0) * (c.1 - a.1) - (c.0 - a.0) * (b.1 - a.1))
        })
        .sum::<f64>()
        .abs()
}

fn min_vertex_distance(positions: &[f64]) -> f64 {
    let n = positions.len() / 3;
    let mut best = f64::INFINITY;
    for i in 0..n {
        for j in i + 1..n {
            let d2: f64 = (0..3)
                .map(|k| (positions[3 * i + k] - positions[3 * j + k]).powi(2))
                .sum();
            best = best.min(d2);
        }
    }
    best.sqrt()
}

#[test]
fn g11_canopy_counts_lines_and_valence() {
    for cap_height in [0.0, 0.3] {
        let spec = CircularCanopy {
            cap_height,
            ..CircularCanopy::default()
        };
        let chute = spec.build().unwrap();
        let m = &chute.mesh;
        let around = spec.gores * spec.cells_per_gore;
        assert_eq!(chute.canopy_verts, (spec.rings + 1) * around);
        assert_eq!(m.triangles.len(), 2 * spec.rings * around);
        assert_eq!(
            m.n_verts(),
            chute.canopy_verts + 1 + spec.gores * (spec.line_segments - 1)
        );
        // An annulus: V − E + F = 0.
        let canopy_edges = m
            .unique_edges()
            .iter()
            .filter(|e| (e[1] as usize) < chute.canopy_verts)
            .count() as i64;
        assert_eq!(
            chute.canopy_verts as i64 - canopy_edges + m.triangles.len() as i64,
            0
        );
        // Vent and rim are the boundary.
        assert_eq!(m.boundary_vertices().len(), 2 * around);
        check_lines(&chute, spec.gores, spec.line_length, &m.positions, 1e-12);
        // Lines hang from the gore seams at the rim, every cells_per_gore-th vertex.
        for (g, &a) in chute.attachments.iter().enumerate() {
            assert_eq!(a as usize, spec.rings * around + g * spec.cells_per_gore);
        }
        // Canopy interior valence 6, the rim attachments 6 + 1 line; payload aside.
        let adj = Adjacency::from_edges(m.n_verts(), &m.unique_edges());
        let max_canopy = (0..chute.canopy_verts).map(|v| adj.valence(v)).max().unwrap();
        assert_eq!(max_canopy, 6);
        // The fabric arc radius is the constructed radius, flat or cap.
        let normals = m.vertex_normals(&m.positions);
        assert!(
            normals[..chute.canopy_verts].iter().all(|n| n[2] > 0.0),
            "normals point +z"
        );
        // Half-folded: same topology, half the footprint, lines at rest length.
        let folded = spec.half_folded(&chute, 0.15).unwrap();
        assert_eq!(folded.len(), m.positions.len());
        let a0 = projected_area(m, &m.positions);
        let a1 = {
            // Footprint of the folded canopy = area of the upper-half disk.
            let mut half = 0.0;
            for t in &m.triangles {
                let p = |i: u32| [folded[3 * i as usize], folded[3 * i as usize + 1]];
                let c = [
                    (p(t[0])[0] + p(t[1])[0] + p(t[2])[0]) / 3.0,
                    (p(t[0])[1] + p(t[1])[1] + p(t[2])[1]) / 3.0,
                ];
                if c[1] >= 0.0 && folded[3 * t[0] as usize + 2] < 1e-9 {
                    half += mesh::triangle_area(&folded, t);
                }
            }
            half
        };
        assert!((a1 / a0 - 0.5).abs() < 0.1, "bottom layer {a1} of {a0}");
        if cap_height == 0.0 {
            // Rolling a flat sheet is an isometry away from the fold line.
            for [i, j] in m.unique_edges() {
                if (i as usize) < chute.canopy_verts && (j as usize) < chute.canopy_verts {
                    let l0 = dist(&m.positions, i, j);
                    let l1 = dist(&folded, i, j);
                    assert!((l1 - l0).abs() < 0.05 * l0 + 1e-3, "edge {i}-{j}: {l0} → {l1}");
                }
            }
        }
        for (l, &len) in chute.line_lengths.iter().enumerate() {
            let now = chute.line_length_in(l, &folded);
            assert!((now - len).abs() < 0.01 * len, "folded line {l}: {now} vs {len}");
        }
        assert!(min_vertex_distance(&folded) > 1e-4);
    }
}

fn dist(p: &[f64], i: u32, j: u32) -> f64 {
    let (i, j) = (3 * i as usize, 3 * j as usize);
    ((p[i] - p[j]).powi(2) + (p[i + 1] - p[j + 1]).powi(2) + (p[i + 2] - p[j + 2]).powi(2)).sqrt()
}

#[test]
fn cross_parachute_has_twenty_lines_of_1_27_m() {
    let spec = CrossCanopy::default();
    let chute = spec.build().unwrap();
    let m = &chute.mesh;
    let cross = mesh::cross(spec.span, spec.arm_width, spec.cells).unwrap();
    assert_eq!(chute.canopy_verts, cross.n_verts());
    assert_eq!(m.triangles, cross.triangles);
    assert_eq!(m.n_verts(), cross.n_verts() + 1 + 20 * (spec.line_segments - 1));
    check_lines(&chute, 20, 1.27, &m.positions, 1e-9);
    // Five attachments on each arm tip, spanning the tip edge.
    let half = spec.span / 2.0;
    for arm in 0..4 {
        let tips = &chute.attachments[5 * arm..5 * arm + 5];
        for &a in tips {
            let p = m.pos(a as usize);
            assert!(
                (p[0].abs().max(p[1].abs()) - half).abs() < 1e-9,
                "vertex {a} at {p:?}"
            );
        }
    }
    // The payload is straight below the centre.
    let pl = m.pos(chute.payload as usize);
    assert!(pl[0].abs() < 1e-12 && pl[1].abs() < 1e-12 && pl[2] < -1.0);
    let adj = Adjacency::from_edges(m.n_verts(), &m.unique_edges());
    assert!(adj.max_valence() == 20);
    let canopy_max = (0..chute.canopy_verts).map(|v| adj.valence(v)).max().unwrap();
    assert!(canopy_max <= 7, "canopy valence {canopy_max}");
    // Folded: the arms hang down, the footprint shrinks, lengths stay.
    let folded = spec.folded(&chute, 1.2).unwrap();
    let a0 = projected_area(m, &m.positions);
    let a1 = projected_area(m, &folded);
    assert!(a1 < 0.5 * a0, "projected area {a1} of {a0}");
    for [i, j] in m.unique_edges() {
        if (j as usize) < chute.canopy_verts {
            let (l0, l1) = (dist(&m.positions, i, j), dist(&folded, i, j));
            assert!((l1 - l0).abs() < 0.2 * l0, "edge {i}-{j}: {l0} → {l1}");
        }
    }
    for (l, &len) in chute.line_lengths.iter().enumerate() {
        let now = chute.line_length_in(l, &folded);
        assert!((now - len).abs() < 0.01 * len, "folded line {l}: {now} vs {len}");
    }
    assert!(min_vertex_distance(&folded) > 1e-4);
    assert_eq!(
        CrossCanopy {
            lines_per_arm: 50,
            ..spec.clone()
        }
        .build()
        .unwrap_err()
        .field,
        "lines_per_arm"
    );
    assert_eq!(
        CrossCanopy {
            line_length: 0.5,
            ..spec
        }
        .build()
        .unwrap_err()
        .field,
        "line_length"
    );
}

// ------------------------------------------------- advection accuracy (s9-advect)

/// Initial field of the pressureless test below: varies in x and y only,
/// all three components non-zero, m/s.
fn pressureless_u0(p: [f64; 2]) -> [f64; 3] {
    let tau = std::f64::consts::TAU;
    [
        0.6 + 0.2 * (tau * p[1]).sin(),
        0.3 + 0.2 * (tau * p[0]).sin(),
        0.2 + 0.2 * (tau * (p[0] + p[1])).sin(),
    ]
}

/// Exact pressureless flow at time t (every particle keeps its velocity):
/// u(x, t) = u₀(ξ) with ξ + t u₀(ξ) = x, ξ by Newton in the x-y plane.
fn pressureless_exact(x: [f64; 3], t: f64) -> [f64; 3] {
    let tau = std::f64::consts::TAU;
    let mut xi = [x[0], x[1]];
    for _ in 0..30 {
        let u = pressureless_u0(xi);
        let f = [xi[0] + t * u[0] - x[0], xi[1] + t * u[1] - x[1]];
        // Jacobian I + t ∇u₀ (u depends on y, v on x).
        let (a, b) = (1.0, t * 0.2 * tau * (tau * xi[1]).cos());
        let (c, d) = (t * 0.2 * tau * (tau * xi[0]).cos(), 1.0);
        let det = a * d - b * c;
        xi[0] -= (d * f[0] - b * f[1]) / det;
        xi[1] -= (a * f[1] - c * f[0]) / det;
    }
    pressureless_u0(xi)
}

/// Max error of the advection alone (ν = 0, no projection: the pressureless
/// Euler equations, whose exact solution is known) at t = 0.1 s over the
/// nodes of the central [0.3, 0.7]² of a unit box of n × n × 4 cells, open
/// faces, n/8 steps (Courant number ≤ 0.64).
fn pressureless_error(n: usize, advection: Advection) -> f64 {
    let t_end = 0.1;
    let mut fluid = Fluid::new(FluidParams {
        cells: [n, n, 4],
        cell_size: 1.0 / n as f64,
        origin: [0.0; 3],
        kinematic_viscosity: 0.0,
        advection,
        faces: [Boundary::Outflow; 6],
        initial_velocity: [0.0; 3],
        ..FluidParams::default()
    })
    .unwrap();
    fluid.set_velocity(|c, x| pressureless_u0([x[0], x[1]])[c]);
    let steps = n / 8;
    for _ in 0..steps {
        fluid.advance_momentum(t_end / steps as f64).unwrap();
    }
    let mut err = 0.0f64;
    for c in 0..3 {
        let d = fluid.component_dims(c);
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let x = fluid.node_position(c, [i, j, k]);
                    if !(0.3..=0.7).contains(&x[0]) || !(0.3..=0.7).contains(&x[1]) {
                        continue;
                    }
                    let got = fluid.velocity(c)[i + d[0] * (j + d[1] * k)];
                    err = err.max((got - pressureless_exact(x, t_end)[c]).abs());
                }
            }
        }
    }
    err
}

/// The co-located tracing velocity (`Advection::*Colocated`) against the
/// staggered one (the default) on a smooth nonlinear flow with an exact solution, grid and
/// step refined together at a fixed Courant number: the same errors (to
/// 2 %) and the same observed order for MacCormack and for the plain
/// semi-Lagrangian step. Both schemes trace through the velocity frozen at
/// the start of the step, a first-order error in time for a field that
/// advects itself, so neither reaches order 2 here; MacCormack is still
/// several times more accurate than the plain step.
#[test]
fn colocated_tracing_is_as_accurate_as_the_staggered_reference() {
    let ns = [16, 32, 64];
    let schemes = [
        Advection::MacCormack,
        Advection::MacCormackColocated,
        Advection::SemiLagrangian,
        Advection::SemiLagrangianColocated,
    ];
    let errs = schemes.map(|a| ns.map(|n| pressureless_error(n, a)));
    let orders = errs.map(|e| [(e[0] / e[1]).log2(), (e[1] / e[2]).log2()]);
    for (s, a) in schemes.iter().enumerate() {
        eprintln!(
            "{a:?}: max error {:.3e} {:.3e} {:.3e}, observed order {:.2} {:.2}",
            errs[s][0], errs[s][1], errs[s][2], orders[s][0], orders[s][1]
        );
    }
    for (new, old) in [(1, 0), (3, 2)] {
        for l in 0..3 {
            assert!(
                errs[new][l] <= 1.02 * errs[old][l],
                "{:?} at n = {}: {:e} against {:e}",
                schemes[new],
                ns[l],
                errs[new][l],
                errs[old][l]
            );
        }
        assert!(
            (orders[new][1] - orders[old][1]).abs() < 0.1,
            "orders {:?} against {:?}",
            orders[new],
            orders[old]
        );
    }
    assert!(
        errs[1][2] < 0.5 * errs[3][2],
        "MacCormack {:e}, semi-Lagrangian {:e}",
        errs[1][2],
        errs[3][2]
    );
}
