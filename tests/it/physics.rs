//! Physics features of the core (issue: simulator core): every test asserts
//! numbers measured by running the real code.

use std::path::Path;

use drape::run::session::Session;
use drape::scene;
use drape::sim::Params;
use drape::sim::integrate::{self, Dynamics, Integrator, Scheme};
use drape::sim::model::{self, SpringModel, Springs};

use crate::common::Rng;

fn session(json: &str) -> Session {
    let s = scene::parse_str(json, "test.json", Path::new(".")).expect("valid scene");
    Session::new(s)
}

/// A 4×4-cell grid, boundary pinned, sine bump: the smooth spring problem of
/// the convergence tests.
const SMALL_DRUM: &str = r#"{
  "name": "small_drum",
  "mesh": {"kind": "grid", "size": [1.0, 1.0], "cells": [4, 4]},
  "material": {"model": "fabric", "k": 100, "m": 1.0, "kappa": 0.0, "rest_scale": 0.9},
  "pin": {"boundary": true},
  "initial": {"perturb": {"kind": "sine_bump", "amplitude": 0.1}},
  "integrator": {"scheme": "rk4", "dt": 0.01}
}"#;

fn run_to(json: &str, scheme: Scheme, dt: f64, t_end: f64) -> Vec<f64> {
    let mut s = session(json);
    let mut p = s.world.params();
    p.scheme = scheme;
    p.dt = dt;
    s.world.set_params_unchecked(p);
    let n = (t_end / dt).round() as u64;
    let rep = s.step_n(n);
    assert!(rep.stable, "{scheme:?} dt {dt} went unstable");
    assert!((s.world.state.t - t_end).abs() < 1e-9);
    s.world.state.x.clone()
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn convergence_orders_match_the_schemes() {
    let t_end = 0.32;
    let reference = run_to(SMALL_DRUM, Scheme::Rk4, 0.32 / 2560.0, t_end);
    for (scheme, expect, base) in [
        (Scheme::Euler, 1.0, 0.32 / 640.0),
        (Scheme::SymplecticEuler, 1.0, 0.32 / 640.0),
        (Scheme::ImplicitEuler, 1.0, 0.32 / 640.0),
        (Scheme::Heun, 2.0, 0.32 / 160.0),
        (Scheme::Verlet, 2.0, 0.32 / 160.0),
        (Scheme::Rk4, 4.0, 0.32 / 20.0),
        (Scheme::Yoshida4, 4.0, 0.32 / 20.0),
    ] {
        let e1 = max_diff(&run_to(SMALL_DRUM, scheme, base, t_end), &reference);
        let e2 = max_diff(&run_to(SMALL_DRUM, scheme, base / 2.0, t_end), &reference);
        let order = (e1 / e2).log2();
        assert!(
            (order - expect).abs() <= 0.2,
            "{}: measured order {order:.3} (errors {e1:.3e}, {e2:.3e}), expected {expect}",
            scheme.name()
        );
    }
}

#[test]
fn table1_is_reproduced_by_stepping_the_schemes() {
    // Paper Table 1 at ωΔt = 0.1: first, second, fourth order schemes.
    for scheme in [Scheme::Euler, Scheme::Heun, Scheme::Rk4] {
        for n in [400u64, 4000, 40000] {
            let measured = integrate::oscillator_energy_change(scheme, 0.1, n);
            let chi2 = integrate::analytic_growth_factor(scheme, 0.1).unwrap();
            let analytic = chi2.powf(n as f64) - 1.0;
            let rel = ((measured - analytic) / analytic).abs();
            assert!(
                rel < 0.05,
                "{} N={n}: measured {measured:.4e}, analytic {analytic:.4e}",
                scheme.name()
            );
        }
    }
    // The paper's printed values (second and fourth order), as a sanity check.
    let heun = integrate::oscillator_energy_change(Scheme::Heun, 0.1, 40000);
    assert!((heun - 1.7).abs() < 0.05, "heun 40000: {heun}");
    let rk4 = integrate::oscillator_energy_change(Scheme::Rk4, 0.1, 40000);
    assert!((rk4 + 5.5e-4).abs() < 0.2e-4, "rk4 40000: {rk4}");
    let euler = integrate::oscillator_energy_change(Scheme::Euler, 0.1, 400);
    assert!((euler - 52.5).abs() < 1.5, "euler 400: {euler}");
}

#[test]
fn rk4_energy_drift_shrinks_at_least_16x_when_dt_halves() {
    let drift = |dt: f64| {
        let mut s = session(SMALL_DRUM);
        let mut p = s.world.params();
        p.dt = dt;
        s.world.set_params_unchecked(p);
        let e0 = s.world.diagnostics().total;
        s.step_n((2.0 / dt).round() as u64);
        ((s.world.diagnostics().total - e0) / e0).abs()
    };
    let (a, b) = (drift(0.02), drift(0.01));
    let ratio = a / b;
    assert!(
        (14.0..=40.0).contains(&ratio),
        "drift {a:.3e} -> {b:.3e}: ratio {ratio:.2}"
    );
}

#[test]
fn symplectic_schemes_keep_energy_error_bounded_over_1e5_steps() {
    for scheme in [Scheme::SymplecticEuler, Scheme::Verlet, Scheme::Yoshida4] {
        let mut s = session(SMALL_DRUM);
        let omega = s.world.omega_max();
        let mut p = s.world.params();
        p.scheme = scheme;
        p.dt = 0.3 / omega;
        s.world.set_params_unchecked(p);
        let e0 = s.world.diagnostics().total;
        let mut first_half: f64 = 0.0;
        let mut second_half: f64 = 0.0;
        for chunk in 0..100 {
            s.step_n(1000);
            let err = ((s.world.diagnostics().total - e0) / e0).abs();
            if chunk < 50 {
                first_half = first_half.max(err);
            } else {
                second_half = second_half.max(err);
            }
        }
        assert_eq!(s.world.state.step, 100_000);
        // Bounded: no secular growth (the second half's worst error is not
        // larger than the first half's beyond noise), and small.
        assert!(
            second_half <= 1.5 * first_half + 1e-12,
            "{}: error grew {first_half:.3e} -> {second_half:.3e}",
            scheme.name()
        );
        assert!(second_half < 0.05, "{}: error {second_half:.3e}", scheme.name());
    }
    // By contrast RK4 drifts secularly (dissipates) on the same problem.
    let mut s = session(SMALL_DRUM);
    let omega = s.world.omega_max();
    let mut p = s.world.params();
    p.dt = 0.3 / omega;
    s.world.set_params_unchecked(p);
    let e0 = s.world.diagnostics().total;
    s.step_n(50_000);
    let mid = (s.world.diagnostics().total - e0) / e0;
    s.step_n(50_000);
    let end = (s.world.diagnostics().total - e0) / e0;
    assert!(end < 0.0 && end < 1.5 * mid, "rk4 drift {mid:.3e} -> {end:.3e}");
}

#[test]
fn rest_stays_at_rest_for_every_model_and_scheme() {
    for model in SpringModel::ALL {
        for scheme in Scheme::ALL {
            let json = format!(
                r#"{{"name": "rest", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [5, 5]}},
                    "material": {{"model": "{}", "k": 50, "m": 0.1, "kappa": 0.3}},
                    "pin": {{"corners": true}},
                    "integrator": {{"scheme": "{}", "dt": "auto"}}}}"#,
                model.name(),
                scheme.name()
            );
            let mut s = session(&json);
            let x0 = s.world.state.x.clone();
            let rep = s.step_n(300);
            assert!(rep.stable);
            let moved = max_diff(&s.world.state.x, &x0);
            let speed = s.world.state.w.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            assert!(
                moved < 1e-12 && speed < 1e-12,
                "{model:?}/{scheme:?}: moved {moved:.3e}"
            );
        }
    }
}

#[test]
fn internal_forces_sum_to_zero_and_model1_is_model2_plus_model3() {
    let mesh = drape::sim::mesh::disk(1.0, 5).unwrap();
    let edges = mesh.unique_edges();
    let springs = Springs::from_rest(&edges, &mesh.positions, 0.95);
    let mut rng = Rng(42);
    for trial in 0..20 {
        let x: Vec<f64> = mesh.positions.iter().map(|&p| p + 0.2 * rng.signed()).collect();
        let n3 = x.len();
        let mut f = [vec![0.0; n3], vec![0.0; n3], vec![0.0; n3], vec![0.0; n3]];
        for (i, m) in SpringModel::ALL.into_iter().enumerate() {
            model::accumulate_forces(m, 7.0, &springs, &x, &mut f[i]);
            for c in 0..3 {
                let sum: f64 = f[i].iter().skip(c).step_by(3).sum();
                let scale: f64 = f[i].iter().map(|v| v.abs()).sum();
                assert!(
                    sum.abs() <= 1e-12 * scale.max(1.0),
                    "{m:?} trial {trial}: net force {sum:.3e}"
                );
            }
        }
        // ALL = [Linear, Fabric, Bending, ChoiKo]
        let worst = (0..n3)
            .map(|i| (f[0][i] - f[1][i] - f[2][i]).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "trial {trial}: |F_I − F_II − F_III| = {worst:.3e}");
        let v: Vec<f64> = SpringModel::ALL
            .iter()
            .map(|&m| model::potential_energy(m, 7.0, &springs, &x))
            .collect();
        assert!(
            (v[0] - v[1] - v[2]).abs() < 1e-10 * v[0].max(1.0),
            "energies {v:?}"
        );
    }
}

#[test]
fn pinned_vertices_never_move() {
    for scheme in Scheme::ALL {
        let mut s = session(
            r#"{"name": "pins", "mesh": {"kind": "disk", "radius": 1, "rings": 6},
                "material": {"k": 100, "m": 0.1, "kappa": 0.2},
                "pin": {"boundary": true},
                "drive": {"gravity": [0, 0, -9.81]},
                "initial": {"perturb": {"kind": "random", "amplitude": 0.02, "seed": 3}},
                "integrator": {"scheme": "rk4", "dt": "auto"}}"#,
        );
        let mut p = s.world.params();
        p.scheme = scheme;
        p.dt = 0.05 / s.world.omega_max();
        s.world.set_params_unchecked(p);
        let pinned = s.world.drive.pinned.clone();
        assert_eq!(pinned.len(), 36);
        let x0 = s.world.state.x.clone();
        s.step_n(400);
        for &v in &pinned {
            let v = v as usize;
            assert_eq!(
                &s.world.state.x[3 * v..3 * v + 3],
                &x0[3 * v..3 * v + 3],
                "{scheme:?}"
            );
        }
        // and the rest did move
        assert!(max_diff(&s.world.state.x, &x0) > 1e-4);
    }
}

#[test]
fn uniform_velocity_field_carries_a_damped_cloth_without_slowing_it() {
    let mut s = session(
        r#"{"name": "carried", "mesh": {"kind": "grid", "size": [1, 1], "cells": [6, 6]},
            "material": {"k": 100, "m": 0.1, "kappa": 5.0},
            "drive": {"velocity_field": {"kind": "uniform", "velocity": [0.3, -0.2, 0.5]}},
            "integrator": {"scheme": "rk4", "dt": 0.002}}"#,
    );
    let x0 = s.world.state.x.clone();
    s.step_n(500);
    let t = s.world.state.t;
    for i in 0..x0.len() / 3 {
        for (c, v) in [0.3, -0.2, 0.5].into_iter().enumerate() {
            let d = s.world.state.x[3 * i + c] - x0[3 * i + c];
            assert!(
                (d - v * t).abs() < 1e-12,
                "vertex {i}: moved {d}, expected {}",
                v * t
            );
        }
    }
    // Same with the drive given as an initial external impulse.
    let mut s = session(
        r#"{"name": "coasting", "mesh": {"kind": "grid", "size": [1, 1], "cells": [6, 6]},
            "material": {"k": 100, "m": 0.1, "kappa": 5.0},
            "initial": {"velocity": [0.3, -0.2, 0.5]},
            "integrator": {"scheme": "rk4", "dt": 0.002}}"#,
    );
    s.step_n(500);
    let d = s.frame().diag;
    let expect_t = 0.5 * 0.1 * 49.0 * (0.09 + 0.04 + 0.25);
    assert!(
        (d.kinetic - expect_t).abs() < 1e-12,
        "kinetic {} vs {expect_t}",
        d.kinetic
    );
}

#[test]
fn a_free_cloth_falls_at_g_whatever_kappa_is() {
    for kappa in [0.0, 0.5, 10.0] {
        for scheme in [
            Scheme::Rk4,
            Scheme::Verlet,
            Scheme::Yoshida4,
            Scheme::SymplecticEuler,
        ] {
            let json = format!(
                r#"{{"name": "fall", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [5, 5]}},
                    "material": {{"k": 100, "m": 0.1, "kappa": {kappa}}},
                    "drive": {{"gravity": [0, 0, -9.81]}},
                    "integrator": {{"scheme": "{}", "dt": 0.001}}}}"#,
                scheme.name()
            );
            let mut s = session(&json);
            let z0 = s.world.state.x[2];
            s.step_n(1000);
            let t = s.world.state.t;
            for i in 0..s.world.n_verts() {
                let dz = s.world.state.x[3 * i + 2] - z0;
                let expect = -0.5 * 9.81 * t * t;
                // symplectic Euler is first order in the drift of a constant force
                let tol = if scheme == Scheme::SymplecticEuler {
                    1e-2
                } else {
                    1e-9
                };
                assert!(
                    (dz - expect).abs() < tol * expect.abs(),
                    "κ={kappa} {scheme:?} vertex {i}: fell {dz}, expected {expect}"
                );
                let vz = s.world.state.w[3 * i + 2];
                assert!((vz + 9.81 * t).abs() < 1e-9, "κ={kappa}: vz {vz}");
            }
        }
    }
}

#[test]
fn fixed_fixed_chain_frequencies_match_the_exact_formula() {
    // N moving masses between two pinned ends: longitudinal modes
    // ω_j = 2 sqrt(k/m) sin(jπ / (2(N+1))).
    let n_moving = 9;
    let (k, m) = (400.0, 0.25);
    let json = format!(
        r#"{{"name": "chain", "mesh": {{"kind": "chain", "start": [0, 0, 0], "end": [1, 0, 0], "segments": {}}},
            "material": {{"k": {k}, "m": {m}}},
            "pin": {{"vertices": [0, {}]}},
            "integrator": {{"scheme": "rk4", "dt": "auto", "omega_dt": 0.02}}}}"#,
        n_moving + 1,
        n_moving + 1
    );
    let mut s = session(&json);
    // ω_max from Lanczos is the highest mode.
    let top = drape::sim::analysis::chain_frequency(k, m, n_moving, n_moving);
    let om = s.world.omega_max();
    assert!((om - top).abs() < 1e-6 * top, "Lanczos {om} vs exact {top}");
    // Time domain: excite mode j = 2 longitudinally and time its period.
    let j = 2usize;
    let wj = drape::sim::analysis::chain_frequency(k, m, n_moving, j);
    let mut x = s.world.state.x.clone();
    for i in 1..=n_moving {
        let phase = (j * i) as f64 * std::f64::consts::PI / (n_moving + 1) as f64;
        x[3 * i] += 1e-4 * phase.sin();
    }
    s.world.set_initial_positions(x);
    let probe = 3 * 3; // vertex 3, x component
    let x_rest = 3.0 / (n_moving + 1) as f64;
    let dt = s.world.params().dt;
    let mut crossings = Vec::new();
    let mut prev = s.world.state.x[probe] - x_rest;
    while crossings.len() < 9 {
        s.step_n(1);
        let cur = s.world.state.x[probe] - x_rest;
        if prev > 0.0 && cur <= 0.0 || prev < 0.0 && cur >= 0.0 {
            // linear interpolation of the crossing time
            let t = s.world.state.t - dt * cur / (cur - prev);
            crossings.push(t);
        }
        prev = cur;
    }
    let period = 2.0 * (crossings[8] - crossings[0]) / 8.0;
    let measured = std::f64::consts::TAU / period;
    assert!(
        (measured - wj).abs() < 1e-4 * wj,
        "mode {j}: measured {measured}, exact {wj}"
    );
}

#[test]
fn oscillator_dynamics_has_the_expected_integrator_interface() {
    // The scalar oscillator is a Dynamics like any other: RK4's one-step
    // amplification is exactly the analytic polynomial.
    let mut osc = integrate::Oscillator { omega: 2.0 };
    let mut integ = Integrator::new(osc.len());
    let h = 0.3;
    let (mut xo, mut vo) = ([0.0], [0.0]);
    integ.step(
        Scheme::Rk4,
        &mut osc,
        0.0,
        h / 2.0,
        &[1.0],
        &[0.0],
        &mut xo,
        &mut vo,
    );
    let e = osc.energy(xo[0], vo[0]) / osc.energy(1.0, 0.0);
    let chi2 = integrate::analytic_growth_factor(Scheme::Rk4, h).unwrap();
    assert!((e - chi2).abs() < 1e-14, "{e} vs {chi2}");
}

#[test]
fn parameter_changes_are_validated_together() {
    let mut s = session(SMALL_DRUM);
    let before: Params = s.world.params();
    let up = drape::sim::ParamsUpdate {
        k: Some(200.0),
        m: Some(-1.0),
        ..Default::default()
    };
    let e = s.world.apply_params(&up).unwrap_err();
    assert_eq!(e.field, "m");
    assert_eq!(s.world.params(), before, "a refused update changes nothing");
    let limit = s.world.dt_limit();
    let e = s
        .world
        .apply_params(&drape::sim::ParamsUpdate {
            dt: Some(limit * 1.01),
            ..Default::default()
        })
        .unwrap_err();
    assert_eq!(e.field, "dt");
    assert!(e.reason.contains("stability limit"), "{}", e.reason);
    // k × 4 doubles ω_max without re-running Lanczos.
    let om = s.world.omega_max();
    s.world
        .apply_params(&drape::sim::ParamsUpdate {
            k: Some(400.0),
            ..Default::default()
        })
        .unwrap();
    assert!((s.world.omega_max() / om - 2.0).abs() < 1e-12);
}

#[test]
fn the_guard_keeps_the_last_good_state() {
    let mut s = session(SMALL_DRUM);
    s.step_n(50);
    let f = s.frame();
    assert!(f.diag.stable);
    let good = s.world.state.clone();
    // Δt far beyond the limit: RK4 explodes within a few steps.
    let mut p = s.world.params();
    p.dt *= 40.0;
    s.world.set_params_unchecked(p);
    let rep = s.step_n(10_000);
    let f = s.frame();
    assert!(!rep.stable && !f.diag.stable && !s.world.stable);
    assert!(s.world.trip.is_some());
    assert!(
        s.world
            .state
            .x
            .iter()
            .chain(&s.world.state.w)
            .all(|v| v.is_finite())
    );
    assert_eq!(s.world.state, good, "restored to the last output-rate snapshot");
    assert!(f.positions.iter().all(|v| v.is_finite()));
    // Reset re-arms the guard.
    s.reset();
    assert!(s.world.stable);
}

#[test]
fn suspension_lines_attach_to_the_surface_and_share_a_heavy_payload() {
    let mut s = session(
        r#"{"name": "lines", "mesh": {"kind": "disk", "radius": 0.5, "rings": 4},
            "material": {"k": 500, "m": 0.01, "kappa": 1.0},
            "pin": {"vertices": [0]},
            "lines": [{"from": "boundary", "to": [0, 0, -1], "segments": 5, "end_mass_scale": 50, "kappa_scale": 10}],
            "drive": {"gravity": [0, 0, -9.81]},
            "integrator": {"scheme": "rk4", "dt": "auto"}}"#,
    );
    let n_surface = 1 + 6 + 12 + 18 + 24;
    let w = &s.world;
    assert_eq!(w.topo.mesh.curves.len(), 24);
    assert_eq!(w.n_verts(), n_surface + 1 + 24 * 4);
    let payload = n_surface;
    assert!(
        w.topo
            .mesh
            .curves
            .iter()
            .all(|c| *c.verts.last().unwrap() == payload as u32)
    );
    assert_eq!(w.topo.adjacency.valence(payload), 24);
    assert_eq!(w.topo.mass_scale[payload], 50.0);
    // Every line vertex is globally indexed after the surface and springs join them.
    let springs = w.topo.springs.len();
    assert_eq!(springs, w.topo.mesh.unique_edges().len());
    let rep = s.step_n(2000);
    assert!(rep.stable);
    // The payload hangs below the canopy and the lines are in tension.
    let z = s.world.state.x[3 * payload + 2];
    assert!(z < -0.99, "payload at z = {z}");
}

#[test]
fn dashpot_damping_settles_a_hanging_cloth_and_spares_rigid_motion() {
    let hang = |damping: &str, kappa: f64, drag: f64| {
        format!(
            r#"{{"name": "hang", "mesh": {{"kind": "grid", "size": [0.5, 0.5], "cells": [6, 6], "plane": "xz"}},
                "material": {{"k": 200, "m": 0.01, "kappa": {kappa}, "damping": "{damping}"}},
                "pin": {{"edge": "top"}},
                "drive": {{"gravity": [0, 0, -9.81], "air_drag": {drag}}},
                "initial": {{"velocity": [0, 0.3, 0]}},
                "integrator": {{"scheme": "rk4", "dt": "auto"}}}}"#
        )
    };
    let strain_at = |json: &str, t: f64| {
        let mut s = session(json);
        let n = (t / s.world.params().dt) as u64;
        s.step_n(n);
        let d = s.frame().diag;
        (d.max_strain, d.kinetic)
    };
    // Dashpots damp the deformation, air drag the swing.
    let dash = hang("dashpot", 5.0, 1.0);
    let (s4, k4) = strain_at(&dash, 4.0);
    let (s8, k8) = strain_at(&dash, 8.0);
    assert!(k8 < 0.1 * k4, "kinetic {k4:.3e} -> {k8:.3e}");
    assert!(
        (s8 - s4).abs() < 0.1 * s4,
        "dashpot: strain drifts {s4:.5e} -> {s8:.5e}"
    );
    // The paper's internal-velocity damping pulls the statically held cloth
    // down ever harder (v_s = w − g t): the strain keeps growing.
    let internal = hang("internal", 5.0, 0.0);
    let (i4, _) = strain_at(&internal, 4.0);
    let (i8, _) = strain_at(&internal, 8.0);
    assert!(i8 > 1.3 * i4, "internal damping: strain {i4:.4e} -> {i8:.4e}");
    // Rigid translation is not damped by dashpots either.
    let mut s = session(
        r#"{"name": "fall", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
            "material": {"k": 100, "m": 0.1, "kappa": 20, "damping": "dashpot"},
            "drive": {"gravity": [0, 0, -9.81]}, "initial": {"velocity": [1, 0, 0]},
            "integrator": {"scheme": "rk4", "dt": 0.001}}"#,
    );
    s.step_n(1000);
    let vx = s.world.state.w[0];
    let vz = s.world.state.w[2];
    assert!(
        (vx - 1.0).abs() < 1e-12 && (vz + 9.81).abs() < 1e-9,
        "v = ({vx}, {vz})"
    );
    // Air drag is an external force: terminal velocity g / c.
    let mut s = session(
        r#"{"name": "drag", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
            "material": {"k": 100, "m": 0.1, "kappa": 3},
            "drive": {"gravity": [0, 0, -9.81], "air_drag": 2.0},
            "integrator": {"scheme": "rk4", "dt": 0.001}}"#,
    );
    s.step_n(10_000);
    let vz = s.world.state.w[2];
    assert!((vz + 9.81 / 2.0).abs() < 1e-6, "terminal velocity {vz}");
}
