//! Implicit Euler solves a symmetric positive-definite system (issue 13,
//! item 6): the mass-weighted (M + Δt C + Δt² H) Δv = Δt (f₀ − Δt H u) with
//! the negative lateral stiffness of compressed springs clamped, checked
//! against the same matrix assembled densely here and solved by Cholesky,
//! on a chain with a 10⁴ mass ratio and on a compressed sheet at a large Δt;
//! solves that stop short are reported, in the step and in `drape run --json`.

use std::path::Path;
use std::process::Command;

use drape::run::session::Session;
use drape::scene;
use drape::sim::drive::Drive;
use drape::sim::integrate::{Dynamics, Integrator, LinearStop, Scheme, StepInfo};
use drape::sim::mesh;
use drape::sim::model::{SpringModel, Springs};
use drape::sim::{ClothRhs, Damping, Params, World};

use crate::common::repo;

// ------------------------------------------------------------ dense algebra

/// Cholesky factor L (row-major, lower) of the n×n matrix `a`, or None when
/// `a` is not positive definite (a pivot ≤ 0).
fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}

fn cholesky_solve(l: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= l[i * n + k] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= l[k * n + i] * y[k];
        }
        y[i] /= l[i * n + i];
    }
    y
}

fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// max |A − Aᵀ| / max |A|.
fn asymmetry(a: &[f64], n: usize) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..n {
        for j in 0..n {
            d = d.max((a[i * n + j] - a[j * n + i]).abs());
        }
    }
    d / max_abs(a)
}

// ------------------------------------------------------------ test systems

/// A hanging chain of line vertices (m = 0.01 kg) ending in a payload 10⁴
/// times heavier, pinned at the top, bent into a zig-zag (some springs
/// stretched, some compressed) and moving, under gravity and air drag.
fn chain_world(damping: Damping, kappa: f64) -> World {
    let segs = 8;
    let mesh = mesh::chain([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], segs).expect("chain");
    let springs = Springs::from_rest(&mesh.unique_edges(), &mesh.positions, 1.0);
    let n = mesh.n_verts();
    let mut x0 = mesh.positions.clone();
    for i in 1..n {
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        x0[3 * i] += 0.04 * s;
        x0[3 * i + 1] += 0.01 * ((i * 7) % 5) as f64;
        x0[3 * i + 2] *= 1.0 + 0.08 * ((i % 3) as f64 - 1.0);
    }
    let drive = Drive {
        pinned: vec![0],
        gravity: Some([0.0, 0.0, -9.81]),
        air_drag: Some(0.3),
        ..Default::default()
    };
    let params = Params {
        model: SpringModel::Fabric,
        k: 1000.0,
        m: 0.01,
        kappa,
        dt: 0.05,
        scheme: Scheme::ImplicitEuler,
    };
    let mut w = World::new_unanalysed(mesh, springs, drive, params, x0);
    let mut mass_scale = vec![1.0; n];
    mass_scale[n - 1] = 1e4;
    w.set_scales(mass_scale, vec![1.0; n]);
    w.damping = damping;
    for i in 3..3 * n {
        w.state.w[i] = 0.2 * (1.7 * i as f64).sin();
    }
    w
}

fn scene_world(json: &str) -> World {
    let s = scene::parse_str(json, "test.json", Path::new(".")).expect("valid scene");
    scene::build(&s).world
}

/// A pinned sheet whose rest lengths are 10 % longer than its springs
/// (`rest_scale` 1.1): every spring is compressed, so the exact Model-II
/// lateral stiffness k (1 − l0/l) is negative everywhere.
fn compressed_sheet(damping: &str) -> World {
    let mut w = scene_world(&format!(
        r#"{{"name": "compressed", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [6, 6]}},
            "material": {{"model": "fabric", "k": 1000, "m": 0.01, "kappa": 0.2,
                          "rest_scale": 1.1, "damping": "{damping}"}},
            "pin": {{"boundary": true}},
            "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.05}}}},
            "integrator": {{"scheme": "implicit-euler", "dt": 0.05}}}}"#
    ));
    let n3 = 3 * w.n_verts();
    for i in 0..n3 {
        if !w.topo.is_fixed[i / 3] {
            w.state.w[i] = 0.1 * (0.9 * i as f64).cos();
        }
    }
    w
}

/// The step size the tests take: ωΔt ≈ 40 on the sheet, far beyond every
/// explicit scheme's limit.
const DT: f64 = 0.05;

/// The Δt of the tests times the sheet's ω_max: a large step.
#[test]
fn the_test_step_is_large() {
    let w = compressed_sheet("dashpot");
    assert!(w.omega_max() * DT > 20.0, "ωΔt = {}", w.omega_max() * DT);
}

// ------------------------------------------------------------ the dense system

/// The free (moving) components and their index in the reduced system.
fn free_components(w: &World) -> Vec<usize> {
    (0..3 * w.n_verts())
        .filter(|&i| !w.topo.is_fixed[i / 3])
        .collect()
}

/// The system of the implicit step assembled densely from the formulas of
/// issue 13 (not from the library's operator), on the free components:
/// A = M + Δt C + Δt² H and b = Δt (M a₀ − Δt H u), with per spring
/// H_s = k_s [e eᵀ + max(0, 1 − l0/l)(I − e eᵀ)] (or, `clamp: false`, the
/// exact Hessian with the negative lateral part kept), the dashpots
/// C_s = κ m s_s e eᵀ, the paper's damping κ_i m_i I and air drag c m_i I.
fn dense_system(w: &World, dt: f64, clamp: bool) -> (Vec<f64>, Vec<f64>) {
    let p = w.params();
    let n3 = 3 * w.n_verts();
    let x = &w.state.x;
    let mut a = vec![0.0; n3 * n3];
    let mut h = vec![0.0; n3 * n3];
    let mass = |i: usize| p.m * w.topo.mass_scale[i];
    for i in 0..w.n_verts() {
        let mut c = w.drive.air_drag.unwrap_or(0.0);
        if w.damping == Damping::Paper {
            c += p.kappa * w.topo.kappa_scale[i];
        }
        for k in 0..3 {
            a[(3 * i + k) * n3 + 3 * i + k] += mass(i) * (1.0 + dt * c);
        }
    }
    let springs = &w.topo.springs;
    for s in 0..springs.len() {
        let [i, j] = springs.ends[s];
        let (i, j) = (i as usize, j as usize);
        let d: Vec<f64> = (0..3).map(|k| x[3 * i + k] - x[3 * j + k]).collect();
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let e: Vec<f64> = d.iter().map(|v| v / l).collect();
        let ks = p.k * springs.stiffness[s];
        let mut lateral = 1.0 - springs.rest_len[s] / l;
        if clamp {
            lateral = lateral.max(0.0);
        }
        let dash = if w.damping == Damping::Dashpot {
            p.kappa * p.m * springs.stiffness[s]
        } else {
            0.0
        };
        for r in 0..3 {
            for c in 0..3 {
                let eye = if r == c { 1.0 } else { 0.0 };
                let hs = ks * (e[r] * e[c] + lateral * (eye - e[r] * e[c]));
                let blk = dt * dash * e[r] * e[c] + dt * dt * hs;
                for (u, v, sign) in [(i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)] {
                    a[(3 * u + r) * n3 + 3 * v + c] += sign * blk;
                    h[(3 * u + r) * n3 + 3 * v + c] += sign * hs;
                }
            }
        }
    }
    let mut a0 = vec![0.0; n3];
    let t1 = w.state.t + dt;
    ClothRhs { world: w }.acceleration(t1, x, &w.state.w, &mut a0);
    let free = free_components(w);
    let nf = free.len();
    let mut af = vec![0.0; nf * nf];
    let mut bf = vec![0.0; nf];
    for (r, &gi) in free.iter().enumerate() {
        let hu: f64 = (0..n3).map(|c| h[gi * n3 + c] * w.state.w[c]).sum();
        bf[r] = dt * (mass(gi / 3) * a0[gi] - dt * hu);
        for (c, &gj) in free.iter().enumerate() {
            af[r * nf + c] = a[gi * n3 + gj];
        }
    }
    (af, bf)
}

/// The library's operator as a dense matrix on the free components: its
/// products with unit vectors.
fn operator_matrix(w: &World, dt: f64) -> Vec<f64> {
    let rhs = ClothRhs { world: w };
    let op = rhs
        .implicit_operator()
        .expect("the cloth has an analytic operator");
    let mut scratch = vec![0.0; op.scratch_len()];
    op.prepare(dt, &w.state.x, &mut scratch);
    let free = free_components(w);
    let n3 = 3 * w.n_verts();
    let nf = free.len();
    let mut a = vec![0.0; nf * nf];
    let (mut e, mut out) = (vec![0.0; n3], vec![0.0; n3]);
    for (c, &gj) in free.iter().enumerate() {
        e.fill(0.0);
        e[gj] = 1.0;
        op.system_mul(&scratch, &e, &mut out);
        for (r, &gi) in free.iter().enumerate() {
            a[r * nf + c] = out[gi];
        }
    }
    a
}

/// One implicit Euler step of `w` through `sys`: (Δv on the free
/// components, the step's report). Fixed (here: pinned) vertices keep
/// their velocity and position exactly.
fn implicit_step<D: Dynamics>(w: &World, sys: &mut D, dt: f64, tol: f64) -> (Vec<f64>, StepInfo) {
    let n3 = 3 * w.n_verts();
    let mut integ = Integrator::new(n3);
    integ.options.cg_tolerance = tol;
    integ.options.cg_max_iters = 2000;
    let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
    let (x, v) = (&w.state.x, &w.state.w);
    let info = integ.step(Scheme::ImplicitEuler, sys, w.state.t, dt, x, v, &mut xo, &mut vo);
    for &f in &w.topo.fixed {
        let f = 3 * f as usize;
        assert_eq!(&vo[f..f + 3], &v[f..f + 3], "a fixed vertex keeps its velocity");
        assert_eq!(&xo[f..f + 3], &x[f..f + 3], "a pinned vertex does not move");
    }
    let dv = free_components(w).iter().map(|&i| vo[i] - v[i]).collect();
    (dv, info)
}

/// Checks the step against the dense Cholesky solve of the same system.
fn assert_step_is_the_dense_solve(w: &World, what: &str) {
    let (a, b) = dense_system(w, DT, true);
    let nf = b.len();
    let l = cholesky(&a, nf).unwrap_or_else(|| panic!("{what}: the dense system is not positive definite"));
    let exact = cholesky_solve(&l, nf, &b);
    let (dv, info) = implicit_step(w, &mut ClothRhs { world: w }, DT, 1e-13);
    assert_eq!(info.linear_stop, LinearStop::Converged, "{what}: {info:?}");
    assert!(info.linear_residual <= 1e-13, "{what}: {info:?}");
    let err: Vec<f64> = dv.iter().zip(&exact).map(|(p, q)| p - q).collect();
    let rel = max_abs(&err) / max_abs(&exact);
    assert!(max_abs(&exact) > 1e-6, "{what}: the step changes the velocity");
    assert!(
        rel < 1e-8,
        "{what}: Δv differs from the dense solve by {rel:.3e} (relative)"
    );
    // The residual of the step's Δv in the dense system itself.
    let res: Vec<f64> = (0..nf)
        .map(|r| (0..nf).map(|c| a[r * nf + c] * dv[c]).sum::<f64>() - b[r])
        .collect();
    let rel_res = max_abs(&res) / max_abs(&b);
    assert!(rel_res < 1e-10, "{what}: dense residual {rel_res:.3e}");
}

#[test]
fn implicit_step_is_the_dense_solve_on_a_chain_with_a_10000_mass_ratio() {
    for (damping, kappa) in [
        (Damping::Dashpot, 0.5),
        (Damping::Paper, 0.5),
        (Damping::Dashpot, 0.0),
    ] {
        let w = chain_world(damping, kappa);
        let ratio = w.topo.mass_scale.iter().fold(0.0f64, |m, s| m.max(*s))
            / w.topo.mass_scale.iter().fold(f64::INFINITY, |m, s| m.min(*s));
        assert_eq!(ratio, 1e4);
        assert_step_is_the_dense_solve(&w, &format!("chain, {} κ = {kappa}", damping.name()));
    }
}

#[test]
fn implicit_step_is_the_dense_solve_on_a_compressed_sheet_at_a_large_dt() {
    for damping in ["dashpot", "paper"] {
        let w = compressed_sheet(damping);
        let compressed = (0..w.topo.springs.len())
            .filter(|&s| {
                let [i, j] = w.topo.springs.ends[s];
                let d: f64 = (0..3)
                    .map(|k| (w.state.x[3 * i as usize + k] - w.state.x[3 * j as usize + k]).powi(2))
                    .sum();
                d.sqrt() < w.topo.springs.rest_len[s]
            })
            .count();
        assert_eq!(compressed, w.topo.springs.len(), "every spring is compressed");
        // Without the clamp the same system is indefinite at this Δt: CG on
        // it is not defined, which is why the negative part is dropped.
        let (exact_h, b) = dense_system(&w, DT, false);
        assert!(
            cholesky(&exact_h, b.len()).is_none(),
            "{damping}: the unclamped system is indefinite"
        );
        assert_step_is_the_dense_solve(&w, &format!("compressed sheet, {damping}"));
    }
}

/// The operator the step uses is the dense matrix above, symmetric and
/// positive definite, on both systems; the acceleration-form operator of the
/// finite-difference path (what the step used before) is not symmetric
/// with mixed masses.
#[test]
fn the_operator_is_symmetric_positive_definite_and_the_old_one_was_not_symmetric() {
    let systems = [
        ("chain", chain_world(Damping::Dashpot, 0.5)),
        ("chain paper", chain_world(Damping::Paper, 0.5)),
        ("compressed sheet", compressed_sheet("dashpot")),
    ];
    for (what, w) in &systems {
        let op = operator_matrix(w, DT);
        let (dense, b) = dense_system(w, DT, true);
        let nf = b.len();
        let diff: Vec<f64> = op.iter().zip(&dense).map(|(p, q)| p - q).collect();
        let rel = max_abs(&diff) / max_abs(&dense);
        assert!(rel < 1e-12, "{what}: operator vs dense matrix {rel:.3e}");
        let asym = asymmetry(&op, nf);
        assert!(asym < 1e-14, "{what}: asymmetry {asym:.3e}");
        assert!(cholesky(&op, nf).is_some(), "{what}: not positive definite");
    }
    // The finite-difference operator I − Δt J_v − Δt² J_x on the chain.
    let w = &systems[0].1;
    let fd = fd_operator(w, DT);
    let asym = asymmetry(&fd, free_components(w).len());
    assert!(
        asym > 1e-3,
        "the acceleration-form operator's asymmetry is {asym:.3e}"
    );
}

/// I − Δt J_v − Δt² J_x on the free components, by central differences of
/// the acceleration (the Jacobians the finite-difference path uses).
fn fd_operator(w: &World, dt: f64) -> Vec<f64> {
    let n3 = 3 * w.n_verts();
    let free = free_components(w);
    let nf = free.len();
    let t1 = w.state.t + dt;
    let mut rhs = ClothRhs { world: w };
    let mut a = vec![0.0; nf * nf];
    let (mut ap, mut am) = (vec![0.0; n3], vec![0.0; n3]);
    let eps = 1e-6;
    for (c, &gj) in free.iter().enumerate() {
        let (mut xp, mut xm, mut vp, mut vm) = (
            w.state.x.clone(),
            w.state.x.clone(),
            w.state.w.clone(),
            w.state.w.clone(),
        );
        xp[gj] += eps * dt * dt;
        xm[gj] -= eps * dt * dt;
        vp[gj] += eps * dt;
        vm[gj] -= eps * dt;
        rhs.acceleration(t1, &xp, &vp, &mut ap);
        rhs.acceleration(t1, &xm, &vm, &mut am);
        for (r, &gi) in free.iter().enumerate() {
            let j = (ap[gi] - am[gi]) / (2.0 * eps);
            a[r * nf + c] = if r == c { 1.0 } else { 0.0 } - j;
        }
    }
    a
}

/// Where nothing is clamped (every spring stretched) and the velocity is
/// zero (so the dashpots' dependence on x vanishes), M⁻¹ A is exactly the
/// Jacobian form I − Δt J_v − Δt² J_x of the dynamics: the signs and the mass
/// weighting of the operator are those of `acceleration`.
#[test]
fn the_operator_is_the_mass_weighted_jacobian_where_nothing_is_clamped() {
    for damping in [Damping::Dashpot, Damping::Paper] {
        let mut w = chain_world(damping, 0.5);
        let n = w.n_verts();
        // Straight down, every spring 5 % long, at rest.
        for i in 0..n {
            w.state.x[3 * i..3 * i + 3].copy_from_slice(&[0.0, 0.0, -1.05 * i as f64 / (n - 1) as f64]);
        }
        w.state.w.fill(0.0);
        let op = operator_matrix(&w, DT);
        let fd = fd_operator(&w, DT);
        let free = free_components(&w);
        let nf = free.len();
        let mut worst: f64 = 0.0;
        for (r, &gi) in free.iter().enumerate() {
            let m = w.params().m * w.topo.mass_scale[gi / 3];
            for c in 0..nf {
                worst = worst.max((op[r * nf + c] / m - fd[r * nf + c]).abs());
            }
        }
        let rel = worst / max_abs(&fd);
        assert!(
            rel < 1e-6,
            "{}: M⁻¹A vs the Jacobian form: {rel:.3e}",
            damping.name()
        );
    }
}

/// The cloth's dynamics without its analytic operator: implicit Euler then
/// takes the finite-difference path.
struct FdOnly<'a>(ClothRhs<'a>);

impl Dynamics for FdOnly<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn velocity(&mut self, t: f64, x: &[f64], v: &[f64], dx: &mut [f64]) {
        self.0.velocity(t, x, v, dx)
    }
    fn acceleration(&mut self, t: f64, x: &[f64], v: &[f64], dv: &mut [f64]) {
        self.0.acceleration(t, x, v, dv)
    }
    fn velocity_is_v(&self) -> bool {
        self.0.velocity_is_v()
    }
}

/// On the compressed sheet at the large Δt the finite-difference path (the
/// old step) meets an indefinite, nonsymmetric operator and its CG stops
/// short, which the step now reports; the analytic path converges. Before,
/// the step returned the partial Δv with nothing said.
#[test]
fn a_solve_that_stops_short_is_reported_not_hidden() {
    let w = compressed_sheet("dashpot");
    let (_, fd) = implicit_step(&w, &mut FdOnly(ClothRhs { world: &w }), DT, 1e-10);
    assert!(fd.linear_stop.unconverged(), "finite-difference path: {fd:?}");
    assert!(fd.linear_residual > 1e-10, "{fd:?}");
    let (_, an) = implicit_step(&w, &mut ClothRhs { world: &w }, DT, 1e-10);
    assert_eq!(an.linear_stop, LinearStop::Converged, "{an:?}");
    // An iteration cap too small for the tolerance is reported as such.
    let n3 = 3 * w.n_verts();
    let mut integ = Integrator::new(n3);
    integ.options.cg_max_iters = 2;
    let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
    let info = integ.step(
        Scheme::ImplicitEuler,
        &mut ClothRhs { world: &w },
        0.0,
        DT,
        &w.state.x,
        &w.state.w,
        &mut xo,
        &mut vo,
    );
    assert_eq!(info.linear_stop, LinearStop::IterationCap, "{info:?}");
    assert_eq!(info.linear_iters, 2);
    assert!(info.linear_residual > integ.options.cg_tolerance, "{info:?}");
}

fn drum_session(rest_scale: f64, dt: f64) -> Session {
    let text = std::fs::read_to_string(repo().join("scenes/drum.json"))
        .expect("drum scene")
        .replace("\"rest_scale\": 1.0", &format!("\"rest_scale\": {rest_scale}"));
    let s = scene::parse_str(&text, "drum.json", &repo().join("scenes")).expect("valid scene");
    let mut session = Session::new(s);
    let mut p = session.world.params();
    p.scheme = Scheme::ImplicitEuler;
    p.dt = dt;
    session.world.set_params_unchecked(p);
    session
}

/// The drum under implicit Euler at ωΔt ≈ 10 and ≈ 20, as built and
/// compressed (rest_scale 1.1): stable, every solve converged, energy never
/// above its start (backward Euler only dissipates), strain bounded. The
/// compressed drum buckles: RK4 at ωΔt = 0.1 passes through strains of 0.33
/// on its way (measured), so its bound is 0.5, still far from the guard's 10.
#[test]
fn implicit_euler_keeps_the_drum_stable_at_large_dt() {
    for (rest_scale, dt, max_strain) in [(1.0, 0.1, 0.01), (1.0, 0.2, 0.01), (1.1, 0.1, 0.5)] {
        let mut s = drum_session(rest_scale, dt);
        let omega_dt = s.world.omega_max() * dt;
        assert!(omega_dt > 9.0, "ωΔt = {omega_dt}");
        let d0 = s.frame().diag;
        let mut last = d0.total;
        for _ in 0..20 {
            let rep = s.step_n(1);
            assert!(rep.stable, "rest_scale {rest_scale}, dt {dt}: {:?}", s.world.trip);
            let d = s.frame().diag;
            assert!(
                d.total <= last + 1e-9 * d0.total.abs().max(1e-12),
                "energy grew: {last} -> {}",
                d.total
            );
            assert!(d.max_strain < max_strain, "max strain {}", d.max_strain);
            last = d.total;
        }
        let st = s.stepper.solves;
        assert_eq!(st.solves, 20);
        assert_eq!(st.unconverged, 0, "rest_scale {rest_scale}, dt {dt}: {st:?}");
        assert!(
            st.worst_residual <= s.stepper.integrator.options.cg_tolerance,
            "{st:?}"
        );
    }
}

fn run_json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_drape"))
        .current_dir(repo())
        .args(args)
        .output()
        .expect("drape runs");
    assert!(
        out.status.success(),
        "drape {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

/// `drape run --json` carries the solves of an implicit run (none for an
/// explicit one).
#[test]
fn run_json_reports_the_linear_solves() {
    let j = run_json(&[
        "run",
        "scenes/drum.json",
        "--scheme",
        "implicit-euler",
        "--dt",
        "0.05",
        "--steps",
        "10",
        "--json",
    ]);
    let l = &j["linear_solve"];
    assert_eq!(l["solves"], 10, "{j}");
    assert_eq!(l["unconverged_steps"], 0, "{j}");
    assert_eq!(l["breakdowns"], 0, "{j}");
    let worst = l["worst_rel_residual"].as_f64().expect("a number");
    assert!(worst > 0.0 && worst <= l["tolerance"].as_f64().unwrap(), "{l}");
    assert!(l["iters_max"].as_u64().unwrap() >= 1, "{l}");
    let iters = l["iters_total"].as_u64().unwrap();
    assert_eq!(l["iters_mean"].as_f64().unwrap(), iters as f64 / 10.0);
    let j = run_json(&["run", "scenes/drum.json", "--steps", "10", "--json"]);
    assert!(j.get("linear_solve").is_none(), "rk4 solves nothing: {j}");
}

/// What the step did before, the finite-difference path on the
/// acceleration form (kept for systems without an operator), misses the
/// dense solve on both systems: by far on the chain, whose operator it sees
/// as nonsymmetric, and on the sheet, where it breaks down. The tests above
/// therefore fail on the old step.
#[test]
fn the_old_finite_difference_step_misses_the_dense_solve() {
    for (what, w) in [
        ("chain", chain_world(Damping::Dashpot, 0.5)),
        ("compressed sheet", compressed_sheet("dashpot")),
    ] {
        let (a, b) = dense_system(&w, DT, true);
        let l = cholesky(&a, b.len()).expect("positive definite");
        let exact = cholesky_solve(&l, b.len(), &b);
        let (dv, info) = implicit_step(&w, &mut FdOnly(ClothRhs { world: &w }), DT, 1e-10);
        let err: Vec<f64> = dv.iter().zip(&exact).map(|(p, q)| p - q).collect();
        let rel = max_abs(&err) / max_abs(&exact);
        assert!(
            rel > 1e-3,
            "{what}: the old step matched the dense solve ({rel:.3e}, {info:?})"
        );
        assert!(info.linear_stop.unconverged(), "{what}: and says so: {info:?}");
    }
}

/// Solves cut short by the iteration cap are counted by the stepper (what
/// `drape run --json` reports as `linear_solve.unconverged_steps`), with
/// their residual; the run itself goes on.
#[test]
fn the_stepper_counts_unconverged_solves() {
    let mut s = drum_session(1.0, 0.05);
    s.stepper.integrator.options.cg_max_iters = 3;
    let rep = s.step_n(4);
    assert!(rep.stable && rep.steps == 4, "{rep:?}");
    let st = s.stepper.solves;
    assert_eq!((st.solves, st.unconverged, st.breakdowns), (4, 4, 0), "{st:?}");
    assert_eq!((st.iters, st.iters_max), (12, 3), "{st:?}");
    assert!(st.worst_residual > 1e-3, "{st:?}");
    s.stepper.integrator.options.cg_max_iters = 500;
    s.stepper.solves = Default::default();
    s.step_n(2);
    let st = s.stepper.solves;
    assert_eq!((st.solves, st.unconverged), (2, 0), "{st:?}");
}
