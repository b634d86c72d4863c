//! Accuracy at rest and under every parameter (issue: accurate at rest):
//! the default damping leaves equilibria fixed, Choi–Ko and damping get real
//! step limits, impulses are booked at their own time, collapsed springs and
//! stiffness multipliers are guarded.

use std::path::Path;

use drape::run::session::Session;
use drape::scene;
use drape::sim::integrate::{Dynamics, Scheme, damped_stable};
use drape::sim::{ClothRhs, Damping, ParamsUpdate};

use crate::common::repo;

fn session(json: &str) -> Session {
    let s = scene::parse_str(json, "test.json", Path::new(".")).expect("valid scene");
    Session::new(s)
}

/// A small edge-loaded sheet (the Young's modulus set-up), relaxed to rest.
fn loaded_sheet(damping: Option<&str>) -> String {
    let d = damping.map_or(String::new(), |d| format!(r#", "damping": "{d}""#));
    format!(
        r#"{{"name": "sheet", "mesh": {{"kind": "grid", "size": [0.5, 1.0], "cells": [4, 8]}},
            "material": {{"model": "fabric", "k": 1000, "m": 0.01, "kappa": 0.1{d}}},
            "pin": {{"edge": "top"}},
            "drive": {{"edge_force": [{{"edge": "bottom", "force": [0, -50, 0]}}]}},
            "initial": {{"relax": {{"tolerance": 1e-9}}}},
            "integrator": {{"scheme": "rk4", "dt": "auto"}}}}"#
    )
}

fn max_move(s: &Session) -> f64 {
    s.world
        .state
        .x
        .iter()
        .zip(&s.world.initial.x)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

/// The default damping (dashpots) keeps a statically loaded sheet where it
/// is; the paper's form, kept as `"paper"`, pulls it further every second.
#[test]
fn default_damping_keeps_a_loaded_sheet_at_rest_and_paper_creeps() {
    let mut s = session(&loaded_sheet(None));
    assert_eq!(s.world.damping, Damping::Dashpot);
    let steps = (1.0 / s.world.params().dt).round() as u64;
    assert!(s.step_n(steps).stable);
    let moved = max_move(&s);
    assert!(
        moved < 1e-7,
        "default damping: the sheet moved {moved:e} m in 1 s"
    );

    let mut p = session(&loaded_sheet(Some("paper")));
    assert_eq!(p.world.damping, Damping::Paper);
    assert!(p.step_n(steps).stable);
    let crept = max_move(&p);
    assert!(
        crept > 1e-3,
        "paper damping: the sheet crept only {crept:e} m in 1 s"
    );
}

/// Free fall with an initial velocity is exact under the default damping
/// (zero for rigid motion), however large κ.
#[test]
fn default_damping_spares_free_fall() {
    let mut s = session(
        r#"{"name": "fall", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
            "material": {"k": 100, "m": 0.1, "kappa": 20},
            "drive": {"gravity": [0, 0, -9.81]}, "initial": {"velocity": [1, 0, 0]},
            "integrator": {"scheme": "rk4", "dt": 0.001}}"#,
    );
    s.step_n(1000);
    let (vx, vz) = (s.world.state.w[0], s.world.state.w[2]);
    assert!(
        (vx - 1.0).abs() < 1e-12 && (vz + 9.81).abs() < 1e-9,
        "v = ({vx}, {vz})"
    );
}

#[test]
fn damping_names_paper_internal_and_dashpot() {
    for (name, want) in [
        ("paper", Damping::Paper),
        ("internal", Damping::Paper),
        ("dashpot", Damping::Dashpot),
    ] {
        assert_eq!(session(&loaded_sheet(Some(name))).world.damping, want, "{name}");
    }
    let err = scene::parse_str(&loaded_sheet(Some("viscous")), "t.json", Path::new("."))
        .map(|_| ())
        .expect_err("unknown damping is an error")
        .to_string();
    assert!(
        err.contains("material.damping") && err.contains("viscous"),
        "{err}"
    );
}

/// `youngs_modulus` is a static property: the same E_s after 1 s and 4 s
/// (to 0.1 %), and the same as the relaxed state at t = 0.
#[test]
fn youngs_modulus_is_the_same_whatever_the_duration() {
    let sc = scene::load(&repo().join("scenes/youngs_modulus.json")).expect("scene");
    let mut s = Session::new(sc);
    let ratio = |s: &Session| drape::study::measure::youngs_modulus(s).expect("E_s").ratio_to_k;
    let r0 = ratio(&s);
    let per_s = (1.0 / s.world.params().dt).round() as u64;
    assert!(s.step_n(per_s).stable);
    let r1 = ratio(&s);
    assert!(s.step_n(3 * per_s).stable);
    let r4 = ratio(&s);
    assert!(
        (r1 - r4).abs() < 1e-3 * r1,
        "E_s/k {r1} after 1 s, {r4} after 4 s"
    );
    assert!((r0 - r1).abs() < 1e-3 * r0, "E_s/k {r0} at rest, {r1} after 1 s");
    assert!(r1 > 1.0 && r1 < 1.3, "E_s/k = {r1}");
}

fn pinned_sheet(model: &str) -> String {
    format!(
        r#"{{"name": "sheet", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [10, 10]}},
            "material": {{"model": "{model}", "k": 1000, "m": 0.01}},
            "pin": {{"boundary": true}},
            "integrator": {{"scheme": "rk4", "dt": "auto"}}}}"#
    )
}

/// Choi–Ko at rest sits at the kink: its ω_max and Δt come from the tension
/// side (Model-II), not from the zero Hessian of the compressed side.
#[test]
fn choi_ko_sheet_at_rest_gets_its_step_from_the_tension_side() {
    let ck = session(&pinned_sheet("choi-ko"));
    let fabric = session(&pinned_sheet("fabric"));
    let (wc, wf) = (ck.world.omega_max(), fabric.world.omega_max());
    assert!(
        wc > 0.0 && (wc - wf).abs() < 1e-9 * wf,
        "ω_max {wc} vs fabric {wf}"
    );
    assert_eq!(ck.world.params().dt, fabric.world.params().dt);
    assert!(ck.world.dt_limit().is_finite());
}

/// The live Δt check uses Model-I's ω_max, a bound for Models II and
/// Choi–Ko in any state: a Δt between the two limits is refused.
#[test]
fn live_dt_check_uses_the_model1_bound() {
    let mut fabric = session(&pinned_sheet("fabric"));
    let linear = session(&pinned_sheet("linear"));
    let (w2, w1) = (fabric.world.omega_max(), linear.world.omega_max());
    assert!(w1 > 1.05 * w2, "Model-I ω {w1} vs Model-II ω {w2} at rest");
    assert!((fabric.world.omega_limit() - w1).abs() < 1e-9 * w1);
    let lim = Scheme::Rk4.imaginary_axis_limit();
    let between = 0.5 * (lim / w1 + lim / w2);
    let err = fabric
        .world
        .apply_params(&ParamsUpdate {
            dt: Some(between),
            ..Default::default()
        })
        .expect_err("Δt above the Model-I limit");
    assert_eq!(err.field, "dt");
    assert!(
        fabric
            .world
            .apply_params(&ParamsUpdate {
                dt: Some(0.99 * lim / w1),
                ..Default::default()
            })
            .is_ok()
    );
}

/// The damped oscillator's stability region: RK4's real-axis interval is
/// [−2.785, 0]; velocity Verlet's and symplectic Euler's [−2, 0].
#[test]
fn damped_stability_regions_match_the_known_intervals() {
    assert!(damped_stable(Scheme::Rk4, 0.0, 2.78) && !damped_stable(Scheme::Rk4, 0.0, 2.79));
    for s in [Scheme::SymplecticEuler, Scheme::Euler] {
        assert!(
            damped_stable(s, 0.0, 1.99) && !damped_stable(s, 0.0, 2.01),
            "{s:?}"
        );
    }
    // Undamped: the imaginary-axis limits.
    assert!(damped_stable(Scheme::Rk4, 2.82, 0.0) && !damped_stable(Scheme::Rk4, 2.84, 0.0));
    assert!(damped_stable(Scheme::Verlet, 1.99, 0.0) && !damped_stable(Scheme::Verlet, 2.01, 0.0));
    // Light damping at a small step is stable: the eigenvalues 1 and
    // R(−cΔt) of the ω = 0 map are close, which a careless ρ misreads.
    for s in [
        Scheme::Rk4,
        Scheme::Verlet,
        Scheme::SymplecticEuler,
        Scheme::Yoshida4,
    ] {
        for h in [0.0, 0.1, 0.5] {
            for z in [1e-9, 1e-5, 1e-2] {
                assert!(damped_stable(s, h, z), "{s:?} at ωΔt = {h}, cΔt = {z}");
            }
        }
    }
}

/// The shipped scenes are inside their own damping limit, under either form.
#[test]
fn shipped_scenes_are_inside_the_damping_limit() {
    for entry in std::fs::read_dir(repo().join("scenes")).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        for damping in ["dashpot", "paper"] {
            let json = text.replace(r#""kappa":"#, &format!(r#""damping": "{damping}", "kappa":"#));
            let Ok(sc) = scene::parse_str(&json, "t.json", &repo().join("scenes")) else {
                continue; // a scene that already names its damping
            };
            let built = scene::build(&sc); // the cloth only
            if let Err(e) = built.world.check_damping_limit() {
                panic!("{} with {damping}: {}", path.display(), e.reason);
            }
        }
    }
}

/// κ has a stability limit: PATCH κ = 1e300 is refused naming it, a κ just
/// inside the stated limit runs stable, and one well outside blows up.
#[test]
fn kappa_step_limit_is_enforced_and_real() {
    for damping in ["dashpot", "paper"] {
        let json = std::fs::read_to_string(repo().join("scenes/drum.json"))
            .unwrap()
            .replace(
                r#""kappa": 0.0"#,
                &format!(r#""kappa": 0.0, "damping": "{damping}""#),
            );
        let mut s = session(&json);
        assert_eq!(s.world.damping.name(), damping);
        let kappa = |v: f64| ParamsUpdate {
            kappa: Some(v),
            ..Default::default()
        };
        let err = s.world.apply_params(&kappa(1e300)).expect_err("κ = 1e300");
        assert_eq!(err.field, "kappa");
        assert!(err.reason.contains("stability limit κ ≤"), "{}", err.reason);
        let limit: f64 = err
            .reason
            .split("κ ≤ ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            s.world.apply_params(&kappa(1.01 * limit)).is_err(),
            "{damping}: 1.01 × limit"
        );
        assert!(
            s.world.apply_params(&kappa(0.95 * limit)).is_ok(),
            "{damping}: 0.95 × limit"
        );
        let rep = s.step_n(3000);
        assert!(
            rep.stable,
            "{damping}: stable at 0.95 × the κ limit {limit:e}: {:?}, {}",
            rep.tripped, err.reason
        );
        let mut p = s.world.params();
        p.kappa = 3.0 * limit;
        s.world.set_params_unchecked(p);
        let rep = s.step_n(3000);
        let e = s.frame().diag.kinetic;
        assert!(
            !rep.stable || e.is_nan() || e >= 1e3,
            "{damping}: 3 × the κ limit still bounded (T = {e:e})"
        );
    }
}

/// An impulse at t = 5 s under air drag is booked at its own time: a rigid
/// kick then feels no paper damping, so κ = 1 and κ = 0 move alike.
#[test]
fn external_impulse_is_booked_at_its_own_time_under_air_drag() {
    let run = |kappa: f64| {
        let mut s = session(&format!(
            r#"{{"name": "kick", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [4, 4]}},
                "material": {{"k": 100, "m": 0.1, "kappa": {kappa}, "damping": "paper"}},
                "drive": {{"air_drag": 0.5}},
                "integrator": {{"scheme": "rk4", "dt": 0.001}}}}"#
        ));
        s.step_n(5000);
        for v in 0..s.world.n_verts() {
            s.world.add_external_velocity(v, [0.0, 0.0, 2.0]);
        }
        s.step_n(500);
        s.world.state.w[2]
    };
    let (damped, free) = (run(1.0), run(0.0));
    let want = 2.0 * (-0.5f64 * 0.5).exp();
    assert!(
        (free - want).abs() < 1e-9,
        "κ = 0: w_z {free}, e^(−c t) gives {want}"
    );
    assert!(
        (damped - free).abs() < 1e-9,
        "κ = 1: w_z {damped} vs κ = 0: {free}"
    );
}

/// A collapsed spring (l = 0) on the Model-II fast path gives no force, not NaN.
#[test]
fn collapsed_spring_on_the_fast_path_gives_zero_force() {
    let mut s = session(&pinned_sheet("fabric"));
    let mut x = s.world.state.x.clone();
    let (a, b) = (12, 13); // neighbours in the grid's first inner row
    for c in 0..3 {
        x[3 * b + c] = x[3 * a + c];
    }
    s.world.set_initial_positions(x.clone());
    let mut dv = vec![0.0; x.len()];
    let w = s.world.state.w.clone();
    ClothRhs { world: &s.world }.acceleration(0.0, &x, &w, &mut dv);
    assert!(dv.iter().all(|v| v.is_finite()), "NaN acceleration");
    assert!(s.step_n(10).stable);
}

/// The Gershgorin bound counts per-spring stiffness multipliers.
#[test]
fn gershgorin_bound_counts_stiffness_multipliers() {
    let mut s = session(&pinned_sheet("fabric"));
    s.world.topo.springs.stiffness.fill(4.0);
    s.world.topo.rebuild_plan();
    s.world.refresh_omega();
    let (w, g) = (s.world.omega_max(), s.world.omega_bound_gershgorin());
    assert!(g >= w, "Gershgorin {g} below ω_max {w}");
    let uniform = session(&pinned_sheet("fabric")).world.omega_bound_gershgorin();
    assert!((g - 2.0 * uniform).abs() < 1e-9 * g, "{g} vs 2 × {uniform}");
}

/// A sheet 0.5 m wide and about 2 m long (`nx` cells across) clamped at the
/// top and pulled at the bottom, measured in the linear limit.
fn lattice_sheet(pattern: &str, nx: usize) -> drape::study::measure::SmallStrain {
    let a = 0.5 / nx as f64;
    let (size_y, cells_y) = match pattern {
        "equilateral" => {
            let rows = (2.0 / (a * 3f64.sqrt() / 2.0)).round();
            (rows * a * 3f64.sqrt() / 2.0, rows as usize)
        }
        _ => (2.0, 4 * nx),
    };
    let s = session(&format!(
        r#"{{"name": "lattice", "mesh": {{"kind": "grid", "pattern": "{pattern}",
              "size": [0.5, {size_y}], "cells": [{nx}, {cells_y}]}},
            "material": {{"model": "fabric", "k": 1000, "m": 0.01}},
            "pin": {{"edge": "top"}},
            "drive": {{"edge_force": [{{"edge": "bottom", "force": [0, -50, 0]}}]}},
            "integrator": {{"scheme": "rk4", "dt": "auto"}}}}"#
    ));
    drape::study::measure::youngs_modulus(&s)
        .expect("E_s")
        .small_strain
        .expect("small-strain relaxation converged")
}

/// What the lattices predict (affine deformation of a one-vertex-per-cell
/// lattice): the equilateral lattice is isotropic with E = 2k/√3 and
/// ν = 1/3; the one-diagonal grid gives E = k, ν = 0 where shear is free (as
/// on a sheet pulled at one edge: the diagonals then carry nothing) and
/// 4k/3, ν = 1/3 where it is blocked. On a grid nx cells wide, nx + 1
/// columns of vertical springs share the load, so E_s/k = (nx + 1)/nx: the
/// paper's ≈ 1.1 k is its 10-cell sheet. The equilateral sheet's free sides
/// soften it by O(a/D): refined from 10 to 20 cells across, its error must
/// fall by half (first order) and the extrapolated value match 2/√3.
#[test]
fn lattices_have_the_moduli_they_predict() {
    let want = 2.0 / 3f64.sqrt();
    let (e10, e20) = (lattice_sheet("equilateral", 10), lattice_sheet("equilateral", 20));
    eprintln!("equilateral 10: {e10:?}\nequilateral 20: {e20:?}");
    let (err10, err20) = (e10.mid_ratio_to_k - want, e20.mid_ratio_to_k - want);
    let order = (err10 / err20).log2();
    let extrapolated = 2.0 * e20.mid_ratio_to_k - e10.mid_ratio_to_k;
    eprintln!("errors {err10:.3e} {err20:.3e}, order {order:.2}, extrapolated {extrapolated:.5}");
    assert!((0.7..1.4).contains(&order), "observed order {order}");
    assert!(
        (extrapolated - want).abs() < 3e-3 * want,
        "extrapolated E/k = {extrapolated} (2/√3 = {want})"
    );
    for e in [e10, e20] {
        assert!(
            (e.mid_poisson - 1.0 / 3.0).abs() < 0.005,
            "equilateral ν = {}",
            e.mid_poisson
        );
    }
    for nx in [10, 20] {
        let d = lattice_sheet("diagonal", nx);
        eprintln!("diagonal {nx}: {d:?}");
        let want = (nx + 1) as f64 / nx as f64;
        assert!(
            (d.ratio_to_k - want).abs() < 1e-3 * want && (d.mid_ratio_to_k - want).abs() < 1e-3 * want,
            "one-diagonal grid, {nx} cells: E_s/k = {}, mid {}, predicted {want}",
            d.ratio_to_k,
            d.mid_ratio_to_k
        );
        assert!(d.mid_poisson.abs() < 0.01, "one-diagonal ν = {}", d.mid_poisson);
    }
}

#[test]
fn equilateral_pattern_checks_the_sheet_height() {
    let err = scene::parse_str(
        r#"{"name": "x", "mesh": {"kind": "grid", "pattern": "equilateral", "size": [0.5, 1.0], "cells": [10, 20]},
            "material": {"model": "fabric", "k": 1000, "m": 0.01}}"#,
        "x.json",
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("mesh.size") && err.contains("0.866025"), "{err}");
    let err = scene::parse_str(
        r#"{"name": "x", "mesh": {"kind": "grid", "pattern": "hex", "size": [1, 1], "cells": [4, 4]},
            "material": {"model": "fabric", "k": 1000, "m": 0.01}}"#,
        "x.json",
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("mesh.pattern") && err.contains("hex"), "{err}");
}
