//! Parachutes coupled to the flow (issue 7): the scene schema of the fluid
//! block and canopy meshes, the coupled fluid/fabric step (divergence-free
//! every step, impulse exchange equal and opposite, lines and payload not
//! pushed by the flow), and the cross and G-11 parachutes inflating to a
//! steady state.
//!
//! Debug-profile cost: the two inflation tests step lower-resolution
//! canopies in 24×24×32 boxes for 0.5 s (cross) and 0.7 s (G-11), ≈ 22 s
//! each on 2 shared cores; the whole file ≈ 43 s. The others run small boxes.

use crate::common::repo;
use std::path::Path;
use std::process::Command;

use drape::run::session::Session;
use drape::scene::{self, SceneError};

fn parse(json: &str) -> Result<scene::Scene, SceneError> {
    scene::parse_str(json, "test.json", Path::new("."))
}

/// A small cross parachute (12 cells per span) in a 12×12×16 box of
/// 0.16 m: cheap enough to check every fluid step in debug.
fn small_cross(extra_fluid: &str) -> String {
    format!(
        r#"{{
  "name": "small_cross",
  "mesh": {{"kind": "canopy", "shape": "cross", "cells": 12, "lines_per_arm": 2, "line_segments": 4,
            "payload_mass": 5.0}},
  "material": {{"k": 5000, "m": 0.1, "kappa": 0.001}},
  "initial": {{"fold": {{"kind": "arms", "angle": 0.8}}}},
  "fluid": {{"cells": [12, 12, 16], "cell_size": 0.16, "origin": [-0.96, -0.96, -1.6],
            "inflow_speed": 10.0, "pressure_tol": 1e-6 {extra_fluid}}}
}}"#
    )
}

#[test]
fn coupled_steps_are_divergence_free_and_the_exchange_is_equal_and_opposite() {
    for extra in [
        "",
        r#", "coupling": {"rounds": 2, "sweeps": 6, "porosity": {"velocity": 0.5, "pressure": 125}}"#,
        r#", "coupling": {"added_mass": 40}"#,
    ] {
        let sc = parse(&small_cross(extra)).unwrap();
        let roles = sc.canopy.clone().unwrap();
        let mut s = Session::new(sc);
        let n = s.world.n_verts();
        let mut fluid_steps = 0;
        let mut moved_any = false;
        while fluid_steps < 12 {
            assert!(s.coupling.as_ref().unwrap().due());
            // Line and payload vertices are not pushed by the flow: a fluid
            // step changes the velocity of canopy vertices only.
            let w0 = s.world.state.w.clone();
            {
                let cp = s.coupling.as_mut().unwrap();
                assert!(cp.fluid_step(&mut s.world), "fluid step {fluid_steps} failed");
            }
            for v in roles.canopy_verts..n {
                for c in 0..3 {
                    assert_eq!(
                        s.world.state.w[3 * v + c],
                        w0[3 * v + c],
                        "vertex {v} is not coupled"
                    );
                }
            }
            moved_any |= (0..3 * roles.canopy_verts).any(|i| s.world.state.w[i] != w0[i]);
            let cp = s.coupling.as_ref().unwrap();
            let r = cp.last;
            // Divergence-free to the solver's tolerance after every coupled step.
            assert!(
                r.fluid.pressure_converged,
                "step {fluid_steps}: projection did not converge"
            );
            assert!(
                r.fluid.div_after <= r.fluid.div_tolerance * (1.0 + 1e-9),
                "step {fluid_steps}: max|div u| {:.3e} > tolerance {:.3e}",
                r.fluid.div_after,
                r.fluid.div_tolerance
            );
            assert!(r.div_ratio <= 1.0 + 1e-9);
            // Equal and opposite: the points' impulse plus the fluid's change.
            let scale: f64 = r
                .impulse_on_points
                .iter()
                .map(|v| v.abs())
                .sum::<f64>()
                .max(1e-300);
            for c in 0..3 {
                let bal = r.impulse_on_points[c] + r.fluid_momentum_change[c];
                assert!(
                    bal.abs() <= 1e-10 * scale.max(1e-3),
                    "step {fluid_steps}, axis {c}: imbalance {bal:.3e} of {scale:.3e}"
                );
                // Every coupled canopy vertex moves here, so the fabric's
                // momentum change Σ m Δw is the whole impulse.
                // (With added mass the points also gave the flow what the
                // sub-steps banked: `added_mass_impulse`.)
                assert!(
                    (r.impulse_on_fabric[c] - r.added_mass_impulse[c] - r.impulse_on_points[c]).abs()
                        <= 1e-9 * scale,
                    "fabric got {:.6e}, points {:.6e}",
                    r.impulse_on_fabric[c],
                    r.impulse_on_points[c]
                );
            }
            assert!(r.substeps >= 1);
            assert!((r.dt_fluid - r.substeps as f64 * s.world.params().dt).abs() < 1e-15);
            // The fabric sub-steps of this fluid step.
            let before = s.world.state.step;
            let rep = s.step_n(r.substeps);
            assert!(rep.stable);
            assert_eq!(s.world.state.step - before, r.substeps);
            fluid_steps += 1;
            // step_n ran exactly the sub-steps: the next fluid step is due
            // (step_n would have run it itself otherwise, so undo nothing).
            assert_eq!(
                s.coupling.as_ref().unwrap().totals.fluid_steps,
                fluid_steps as u64
            );
        }
        assert!(moved_any, "the flow pushed no canopy vertex");
        // A drag along +z (the stream) builds up on the folded canopy.
        assert!(s.chute_diag().unwrap().drag > 0.0);
        let t = s.coupling.as_ref().unwrap().totals;
        for c in 0..3 {
            assert!((t.impulse_on_points[c] + t.fluid_momentum_change[c]).abs() <= 1e-10 * t.impulse_abs);
        }
        assert_eq!(t.unconverged, 0);
    }
}

/// `fluid.frame: "payload"` is a Galilean change of the tunnel frame: the
/// small cross (a heavy canopy on a 5 kg payload, slowed from 10 to 4 m/s
/// airspeed in 0.3 s) loses the same airspeed in both frames (within 2 %)
/// and ends with the same projected area (within 5 %; the grid sits
/// differently under the canopy); the payload stays put in its own frame
/// while it drifts 0.87 m downstream in the tunnel's, and the frame's
/// velocity is the tunnel-frame payload velocity (within 2 %).
#[test]
fn the_payload_frame_is_a_galilean_change_of_the_tunnel_frame() {
    let run = |frame: &str| {
        // Four cells longer than `small_cross` downstream (to z = 1.6 m):
        // in the tunnel frame the canopy drifts 0.9 m in 0.3 s, and the
        // short box's outflow face would stop it (`parachute_box.rs`).
        let json = small_cross(&format!(r#", "frame": "{frame}""#)).replace("[12, 12, 16]", "[12, 12, 20]");
        let sc = parse(&json).unwrap();
        assert_eq!(sc.fluid.as_ref().unwrap().params.cells, [12, 12, 20]);
        let payload = sc.canopy.as_ref().unwrap().payload as usize;
        let mut s = Session::new(sc);
        let z0 = s.world.state.x[3 * payload + 2];
        while s.world.state.t < 0.3 {
            assert!(s.step_n(50).stable, "{:?}", s.world.trip);
        }
        let d = s.chute_diag().unwrap();
        let cp = s.coupling.as_ref().unwrap();
        (
            d,
            cp.frame_velocity,
            s.world.state.x[3 * payload + 2] - z0,
            cp.stream_speed(),
        )
    };
    let (dt, ft, zt, ut) = run("tunnel");
    let (dp, fp, zp, up) = run("payload");
    eprintln!(
        "tunnel: airspeed {:.4}, area {:.4}, payload dz {zt:.4}, inflow {ut:.3}; \
         payload frame: airspeed {:.4}, area {:.4}, dz {zp:.4}, frame velocity {:.4}, inflow {up:.3}",
        dt.payload_airspeed, dt.projected_area, dp.payload_airspeed, dp.projected_area, fp[2]
    );
    assert_eq!(ft, [0.0; 3]);
    assert_eq!(ut, 10.0);
    assert!(dt.payload_airspeed < 9.9, "the payload was not slowed");
    // Speed lost through the air: 6.03 against 5.97 m/s, measured.
    let (lost_t, lost_p) = (10.0 - dt.payload_airspeed, 10.0 - dp.payload_airspeed);
    assert!(
        (lost_p - lost_t).abs() <= 0.02 * lost_t,
        "lost {lost_t:.4} vs {lost_p:.4} m/s"
    );
    assert!((dp.projected_area - dt.projected_area).abs() <= 0.05 * dt.projected_area);
    assert!(
        zt > 0.02 && zp.abs() < 0.1 * zt,
        "tunnel drift {zt:.4} m, payload frame {zp:.4} m"
    );
    // The frame's velocity plus what the payload gained since the last
    // fluid step is its tunnel-frame velocity.
    let v_p = fp[2] + dp.payload_velocity[2];
    assert!(
        (v_p - dt.payload_velocity[2]).abs() <= 0.02 * dt.payload_velocity[2].abs(),
        "frame + residual {v_p:.4} vs tunnel payload velocity {:.4}",
        dt.payload_velocity[2]
    );
    // The inflow is the payload's airspeed in its own frame.
    assert!((up - (10.0 - fp[2])).abs() < 1e-9);
}

#[test]
fn step_n_interleaves_fluid_steps_and_reset_restarts_the_flow() {
    let mut s = Session::new(parse(&small_cross(r#", "substeps": 7"#)).unwrap());
    let rep = s.step_n(100);
    assert!(rep.stable);
    assert_eq!(s.world.state.step, 100);
    let t = s.coupling.as_ref().unwrap().totals;
    assert_eq!(s.coupling.as_ref().unwrap().last.substeps, 7);
    assert_eq!(
        t.fluid_steps,
        100u64.div_ceil(7),
        "one fluid step per 7 fabric steps"
    );
    assert!(s.coupling.as_ref().unwrap().fluid.time() >= s.world.state.t);
    assert!(s.stages().iter().any(|st| st == "fluid:12x12x16"));
    s.reset();
    assert_eq!(s.world.state.step, 0);
    let cp = s.coupling.as_ref().unwrap();
    assert_eq!(cp.totals.fluid_steps, 0);
    assert_eq!(cp.fluid.time(), 0.0);
    // Scenes without a fluid block build no coupling.
    let drum = scene::load(&repo().join("scenes/drum.json")).unwrap();
    assert!(Session::new(drum).coupling.is_none());
}

/// `drape run --json` on a fluid scene splits the wall time into the
/// stages of the coupled step and counts the fabric sub-steps.
#[test]
fn run_json_reports_the_coupled_step_profile() {
    let d = std::env::temp_dir().join(format!("drape-profile-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("small_cross.json");
    std::fs::write(&p, small_cross(r#", "substeps": 5"#)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("run")
        .arg(&p)
        .args(["--steps", "23", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = &v["fluid"];
    assert_eq!(f["fluid_steps"], 5, "{f}");
    assert_eq!(f["fabric_steps"], 23, "{f}");
    let part = |k: &str| {
        let x = f[k].as_f64().unwrap_or_else(|| panic!("{k} missing in {f}"));
        assert!(x >= 0.0, "{k} = {x}");
        x
    };
    let stages = [
        "advection_wall_s",
        "viscosity_wall_s",
        "pressure_wall_s",
        "exchange_wall_s",
    ];
    let fluid_parts: f64 = stages.iter().map(|k| part(k)).sum();
    assert!(
        part("advection_wall_s") > 0.0 && part("pressure_wall_s") > 0.0,
        "{f}"
    );
    // The stages are parts of the fluid's wall time, and with the fabric
    // parts of the run's.
    assert!(fluid_parts <= part("fluid_wall_s") * (1.0 + 1e-9) + 1e-9, "{f}");
    let wall = v["wall_s"].as_f64().unwrap();
    assert!(
        fluid_parts + part("fabric_wall_s") <= wall * (1.0 + 1e-9) + 1e-9,
        "{f}"
    );
    assert!(f["viscous_iters"].as_u64().is_some(), "{f}");
}

/// Bad fluid blocks and canopy meshes name the field and the reason.
#[test]
fn bad_fluid_and_canopy_fields_are_named() {
    let cross = r#""mesh": {"kind": "canopy", "shape": "cross", "cells": 12}"#;
    let fl = |body: &str| format!(r#"{{"name": "b", {cross}, "fluid": {{{body}}}}}"#);
    let ok_fluid = r#""cells": [8, 8, 8], "cell_size": 0.2"#;
    let cases: Vec<(String, &str, &str)> = vec![
        (fl(r#""cells": [8, 0, 8], "cell_size": 0.2"#), "fluid.cells", "at least 1"),
        (fl(r#""cells": [8, 8, 8], "cell_size": -0.2"#), "fluid.cell_size", "> 0"),
        (fl(r#""cells": [4096, 4096, 4096], "cell_size": 0.2"#), "fluid.cells", "more than"),
        (fl(&format!(r#"{ok_fluid}, "density": 0"#)), "fluid.density", "> 0"),
        (fl(&format!(r#"{ok_fluid}, "kinematic_viscosity": -1"#)), "fluid.kinematic_viscosity", ">= 0"),
        (fl(&format!(r#"{ok_fluid}, "viscosity_scheme": "magic""#)), "fluid.viscosity_scheme", "unknown"),
        (fl(&format!(r#"{ok_fluid}, "cfl": 0"#)), "fluid.cfl", "(0, 10]"),
        (fl(&format!(r#"{ok_fluid}, "pressure_tol": 2"#)), "fluid.pressure_tol", "(0, 1)"),
        (fl(&format!(r#"{ok_fluid}, "substeps": 0"#)), "fluid.substeps", "between 1"),
        (fl(&format!(r#"{ok_fluid}, "substeps": "fast""#)), "fluid.substeps", "auto"),
        (fl(&format!(r#"{ok_fluid}, "inflow_speed": 5, "faces": {{}}"#)), "fluid.inflow_speed", "not both"),
        (
            fl(&format!(
                r#"{ok_fluid}, "faces": {{"x_lo": "wall", "x_hi": "wall", "y_lo": "wall", "y_hi": "wall", "z_lo": {{"inflow": [0, 0, 1]}}, "z_hi": "wall"}}"#
            )),
            "fluid.faces",
            "outflow",
        ),
        (fl(&format!(r#"{ok_fluid}, "faces": {{"x_lo": "door"}}"#)), "fluid.faces.x_lo", "unknown face"),
        (fl(&format!(r#"{ok_fluid}, "faces": {{"x_lo": "wall"}}"#)), "fluid.faces.x_hi", "missing"),
        (fl(&format!(r#"{ok_fluid}, "coupling": {{"sweeps": 0}}"#)), "fluid.coupling.sweeps", "1..=1000"),
        (fl(&format!(r#"{ok_fluid}, "coupling": {{"rounds": 50}}"#)), "fluid.coupling.rounds", "between 1"),
        (
            fl(&format!(r#"{ok_fluid}, "coupling": {{"added_mass": -1}}"#)),
            "fluid.coupling.added_mass",
            "between 0 and 100",
        ),
        (fl(&format!(r#"{ok_fluid}, "frame": "orbit""#)), "fluid.frame", "unknown frame"),
        (
            fl(&format!(
                r#"{ok_fluid}, "frame": "payload", "faces": {{"x_lo": "wall", "x_hi": "slip", "y_lo": "slip", "y_hi": "slip", "z_lo": {{"inflow": [0, 0, 5]}}, "z_hi": "outflow"}}"#
            )),
            "fluid.frame",
            "face x_lo",
        ),
        (
            format!(
                r#"{{"name": "b", "mesh": {{"kind": "disk", "radius": 0.4, "rings": 4}}, "fluid": {{{ok_fluid}, "frame": "payload"}}}}"#
            ),
            "fluid.frame",
            "needs a parachute",
        ),
        (
            fl(&format!(r#"{ok_fluid}, "coupling": {{"permeability": -1}}"#)),
            "fluid.coupling.permeability",
            ">= 0",
        ),
        (
            fl(&format!(r#"{ok_fluid}, "coupling": {{"permeability": 1, "porosity": {{"velocity": 1, "pressure": 1}}}}"#)),
            "fluid.coupling.porosity",
            "not both",
        ),
        (
            fl(&format!(r#"{ok_fluid}, "coupling": {{"porosity": {{"velocity": 0.1, "pressure": 0}}}}"#)),
            "fluid.coupling.porosity.pressure",
            "> 0",
        ),
        (fl(&format!(r#"{ok_fluid}, "wind": 3"#)), "fluid", "unknown field"),
        (
            r#"{"name": "b", "mesh": {"kind": "canopy", "shape": "kite"}}"#.into(),
            "mesh.shape",
            "unknown canopy shape",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "canopy", "shape": "cross", "gores": 8}}"#.into(),
            "mesh.gores",
            "does not apply",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "canopy", "shape": "circular", "vent_radius": 2}}"#.into(),
            "mesh.vent_radius",
            "< radius",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "canopy", "shape": "cross", "line_length": 0.1}}"#.into(),
            "mesh.line_length",
            "must exceed",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "canopy", "shape": "cross", "payload_mass": -3}}"#.into(),
            "mesh.payload_mass",
            "> 0",
        ),
        (
            format!(r#"{{"name": "b", {cross}, "initial": {{"fold": {{"kind": "half", "radius": 0.1}}}}}}"#),
            "initial.fold.kind",
            "circular canopy only",
        ),
        (
            format!(r#"{{"name": "b", {cross}, "initial": {{"fold": {{"kind": "arms", "angle": 2.0}}}}}}"#),
            "initial.fold.angle",
            "[0, 1.5]",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "disk", "radius": 1, "rings": 4}, "initial": {"fold": {"kind": "arms", "angle": 1}}}"#.into(),
            "initial.fold",
            "canopy",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "disk", "radius": 1, "rings": 4}, "pin": {"all": true}}"#.into(),
            "pin.all",
            "fluid",
        ),
        (
            r#"{"name": "b", "mesh": {"kind": "chain", "start": [0,0,0], "end": [1,0,0], "segments": 4}, "fluid": {"cells": [8, 8, 8], "cell_size": 0.2}}"#.into(),
            "fluid",
            "no surface",
        ),
    ];
    for (json, field, reason) in cases {
        let e = parse(&json).expect_err(&json);
        assert_eq!(e.file, "test.json");
        assert!(
            e.field.starts_with(field),
            "{json}\n  field '{}' (want {field}): {}",
            e.field,
            e.reason
        );
        assert!(
            e.reason.contains(reason),
            "{json}\n  reason '{}' (want '{reason}')",
            e.reason
        );
    }
    // The CLI turns these into one line and exit code 2.
    let d = std::env::temp_dir().join(format!("drape-parachute-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("bad_fluid.json");
    std::fs::write(&p, fl(r#""cells": [8, 8, 8], "cell_size": 0.2, "density": -1"#)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("run")
        .arg(&p)
        .args(["--steps", "2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("bad_fluid.json") && err.contains("fluid.density"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_drape"))
        .args(["run", "scenes/drum.json", "--steps", "2", "--series-csv"])
        .arg(d.join("x.csv"))
        .current_dir(repo())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--series-csv"));
}

/// The parachute scenes load with the paper's parameters and their roles.
#[test]
fn parachute_scenes_have_the_papers_parameters() {
    let cross = scene::load(&repo().join("scenes/parachute_cross.json")).unwrap();
    // k and κ are the paper's; m is 0.001 kg per vertex instead of the
    // paper's 0.1 (docs/parachute_opening.md: at 0.1 kg per vertex the
    // canopy weighs 41 kg/m² and closes again after opening).
    assert_eq!((cross.k, cross.m, cross.kappa), (5000.0, 0.001, 0.001));
    let roles = cross.canopy.clone().unwrap();
    assert_eq!(roles.lines.len(), 20);
    for &l in &roles.line_lengths {
        assert!((l - 1.27).abs() < 1e-9);
    }
    // κ = 0.01 on the lines and payload, 0.001 on the canopy.
    for v in 0..cross.mesh.n_verts() {
        let want = if v < roles.canopy_verts { 1.0 } else { 10.0 };
        assert_eq!(cross.kappa_scale[v], want);
    }
    assert_eq!(cross.mass_scale[roles.payload as usize], 100.0 / 0.001);
    // The light variant: the paper's m = 0.1 read as kg/m² of canopy, with
    // an added-mass layer of two cells; the same cross, lines and payload.
    let light = scene::load(&repo().join("scenes/parachute_cross_light.json")).unwrap();
    assert_eq!((light.k, light.kappa), (5000.0, 0.001));
    let lr = light.canopy.clone().unwrap();
    assert_eq!((lr.canopy_verts, lr.lines.len()), (roles.canopy_verts, 20));
    let flat = light.mesh.area_of(&light.mesh.positions);
    let density = light.m * lr.canopy_verts as f64 / flat;
    assert!((density - 0.1).abs() < 0.002, "{density} kg/m²");
    assert_eq!(light.fluid.as_ref().unwrap().added_mass, 2.0);
    assert!((light.m * light.mass_scale[lr.payload as usize] - 100.0).abs() < 1e-9);
    // The descent: the cross with gravity and a 25 kg payload, in the frame
    // that follows the payload.
    let descent = scene::load(&repo().join("scenes/parachute_cross_descent.json")).unwrap();
    let dr = descent.canopy.clone().unwrap();
    assert_eq!((descent.k, descent.m, descent.kappa), (5000.0, 0.001, 0.001));
    assert_eq!(descent.drive.gravity, Some([0.0, 0.0, -9.81]));
    assert_eq!(descent.fluid.as_ref().unwrap().follow, Some(dr.payload));
    assert!((descent.m * descent.mass_scale[dr.payload as usize] - 25.0).abs() < 1e-9);
    let fl = cross.fluid.as_ref().unwrap();
    assert_eq!(fl.coupled.len(), roles.canopy_verts);
    assert!(fl.coupled.iter().all(|&v| (v as usize) < roles.canopy_verts));
    // Folded: every spring at its rest length (the fold is an isometry and
    // the lines are re-laid segment by segment).
    let x0 = cross.initial_positions.as_ref().unwrap();
    for e in cross.mesh.unique_edges() {
        let d = |p: &[f64]| {
            let (i, j) = (e[0] as usize, e[1] as usize);
            ((p[3 * i] - p[3 * j]).powi(2)
                + (p[3 * i + 1] - p[3 * j + 1]).powi(2)
                + (p[3 * i + 2] - p[3 * j + 2]).powi(2))
            .sqrt()
        };
        let (l, l0) = (d(x0), d(&cross.mesh.positions));
        assert!((l - l0).abs() <= 1e-9 * l0, "edge {e:?}: {l} vs rest {l0}");
    }
    let g11 = scene::load(&repo().join("scenes/parachute_g11.json")).unwrap();
    assert_eq!(g11.canopy.as_ref().unwrap().lines.len(), 16);
    assert!(g11.initial_positions.is_some());
    let disk = scene::load(&repo().join("scenes/canopy_fixed.json")).unwrap();
    assert_eq!(disk.fluid.as_ref().unwrap().coupled.len(), disk.mesh.n_verts());
    let s = Session::new(disk);
    assert!(
        s.world.topo.is_fixed.iter().all(|&f| f),
        "the disk is held rigidly"
    );
}

/// The cross parachute of `scenes/parachute_cross.json` at half the canopy
/// resolution (12 cells per span, 105 canopy vertices, 4 springs per line)
/// with the same canopy areal density (m scaled by 369/105) in the same
/// 0.1 m fluid grid (a shorter box), run for 0.5 s: it inflates from folded to a steady
/// state. The projected area rises from the folded value to a plateau that
/// stays within ±10 % of its mean over the last 0.3 s, every line is taut
/// there, and the payload's airspeed has fallen (decelerated by the lines).
/// docs/parachute_opening.md compares this variant with the shipped scene.
#[test]
fn cross_parachute_inflates_to_a_steady_state() {
    let m_shipped = scene_json("parachute_cross")["material"]["m"].as_f64().unwrap();
    let sc = parse(&cheap_cross(m_shipped, 0.0).to_string()).unwrap();
    let roles = sc.canopy.clone().unwrap();
    assert_eq!(roles.canopy_verts, 105);
    let m_payload = sc.m * sc.mass_scale[roles.payload as usize];
    let mut s = Session::new(sc);
    let d0 = s.chute_diag().unwrap();
    assert_eq!(d0.lines_taut, 0.0, "folded lines are slack");
    assert_eq!(d0.payload_airspeed, 20.0);
    let dt = s.world.params().dt;
    let per = ((0.01 / dt).round() as u64).max(1);
    let (t_end, window) = (0.5, 0.3);
    // The springs' pull on the payload along the stream (+z), every fabric
    // step (the lines ring fast, so frame-rate sampling is too coarse).
    let pull = |w: &drape::sim::World| {
        let p = roles.payload as usize;
        let adj = &w.topo.adjacency;
        let x = &w.state.x;
        let mut f = 0.0;
        for (k, &nb) in adj.neighbors_of(p).iter().enumerate() {
            let sp = adj.edge_ids[adj.offsets[p] as usize + k] as usize;
            let q = nb as usize;
            let d = [
                x[3 * q] - x[3 * p],
                x[3 * q + 1] - x[3 * p + 1],
                x[3 * q + 2] - x[3 * p + 2],
            ];
            let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            f += w.params().k * w.topo.springs.stiffness[sp] * (l - w.topo.springs.rest_len[sp]) * d[2] / l;
        }
        f
    };
    let (mut f_prev, mut impulse_lines) = (pull(&s.world), 0.0);
    let mut series = Vec::new();
    while s.world.state.t < t_end - 0.5 * dt {
        for _ in 0..per {
            assert!(s.step_n(1).stable);
            let f = pull(&s.world);
            impulse_lines += 0.5 * (f + f_prev) * dt;
            f_prev = f;
        }
        let d = s.chute_diag().unwrap();
        series.push((s.world.state.t, d));
    }
    eprintln!("t, projected area, drag, payload airspeed, lines taut:");
    for (t, d) in series.iter().step_by(3) {
        eprintln!(
            "{t:.3} {:.4} {:.1} {:.4} {:.2}",
            d.projected_area, d.drag, d.payload_airspeed, d.lines_taut
        );
    }
    let (last, mean, lo, hi) = plateau(&series, t_end - window);
    // Rises from folded to the plateau, and stays there.
    assert!(
        mean >= 1.2 * d0.projected_area,
        "plateau {mean:.4} m² vs folded {:.4} m²",
        d0.projected_area
    );
    assert!(
        hi <= 1.1 * mean && lo >= 0.9 * mean,
        "area over the last {window} s: {lo:.4}..{hi:.4} m² around {mean:.4}"
    );
    // Lines taut throughout the plateau.
    let taut = last.iter().map(|d| d.lines_taut).fold(1.0f64, f64::min);
    assert!(taut >= 0.9, "only {taut} of the lines taut in the window");
    // Payload decelerated through the air, and still being decelerated.
    let end = series.last().unwrap().1;
    let dv = d0.payload_airspeed - end.payload_airspeed;
    assert!(dv > 0.5, "payload airspeed fell only {dv:.4} m/s");
    assert!(last.iter().all(|d| d.drag > 0.0 && d.line_pull > 0.0));
    // ... by the lines: M Δv = ∫ pull dt (trapezoid per fabric step; the
    // payload's own damping κ m w is far smaller).
    let dp = m_payload * (end.payload_velocity[2] - d0.payload_velocity[2]);
    assert!(
        (dp - impulse_lines).abs() <= 0.02 * impulse_lines.abs(),
        "payload momentum {dp:.3} N·s vs line impulse {impulse_lines:.3} N·s"
    );
    let t = s.coupling.as_ref().unwrap().totals;
    assert_eq!(t.unconverged, 0);
    assert!(t.max_div_ratio <= 1.0 + 1e-9);
}

/// The G-11 of `scenes/parachute_g11.json` at lower resolution (6 rings, 12
/// gores, 168 canopy vertices, 4 springs per line; m scaled by 288/168 for
/// the same areal density) in a narrower, shorter box (24×24×32 cells of
/// 0.1 m), run for 0.7 s from half-folded: the canopy inflates into a dome
/// whose projected area holds within ±10 % over the last 0.3 s at ≥ 40 % of
/// the flat canopy's, every line taut, and the payload decelerated.
/// docs/parachute_opening.md compares it with the shipped scene (the
/// narrower box blocks more: its plateau is ≈ 6 % above the shipped one's).
#[test]
fn g11_parachute_inflates_to_a_steady_dome() {
    let mut sc = scene_json("parachute_g11");
    let m_shipped = sc["material"]["m"].as_f64().unwrap();
    sc["mesh"]["rings"] = 6.into();
    sc["mesh"]["gores"] = 12.into();
    sc["mesh"]["line_segments"] = 4.into();
    sc["material"]["m"] = (m_shipped * 288.0 / 168.0).into();
    sc["fluid"]["cells"] = serde_json::json!([24, 24, 32]);
    sc["fluid"]["origin"] = serde_json::json!([-1.2, -1.2, -1.7]);
    tunnel_frame(&mut sc);
    let sc = parse(&sc.to_string()).unwrap();
    let roles = sc.canopy.clone().unwrap();
    assert_eq!(roles.canopy_verts, 168);
    let flat = drape::fluid::coupling::projected_area(&sc.mesh, &sc.mesh.positions, [0.0, 0.0, 1.0], 256);
    let mut s = Session::new(sc);
    let d0 = s.chute_diag().unwrap();
    let dt = s.world.params().dt;
    let per = ((0.01 / dt).round() as u64).max(1);
    let (t_end, window) = (0.7, 0.3);
    let mut series = Vec::new();
    while s.world.state.t < t_end - 0.5 * dt {
        assert!(s.step_n(per).stable);
        series.push((s.world.state.t, s.chute_diag().unwrap()));
    }
    eprintln!("t, projected area, drag, payload airspeed, lines taut (flat {flat:.4} m²):");
    for (t, d) in series.iter().step_by(5) {
        eprintln!(
            "{t:.3} {:.4} {:.1} {:.4} {:.2}",
            d.projected_area, d.drag, d.payload_airspeed, d.lines_taut
        );
    }
    let (last, mean, lo, hi) = plateau(&series, t_end - window);
    // The half-folded sheet lies broadside, so its shadow is no lower bound
    // for the dome's; the dome's is compared with the flat canopy's.
    assert!(mean >= 0.4 * flat, "plateau {mean:.4} m² vs flat {flat:.4} m²");
    assert!(
        hi <= 1.1 * mean && lo >= 0.9 * mean,
        "area over the last {window} s: {lo:.4}..{hi:.4} m² around {mean:.4}"
    );
    let taut = last.iter().map(|d| d.lines_taut).fold(1.0f64, f64::min);
    assert!(taut >= 0.9, "only {taut} of the lines taut in the window");
    let dv = d0.payload_airspeed - last.last().unwrap().payload_airspeed;
    assert!(dv > 0.5, "payload airspeed fell only {dv:.4} m/s");
    assert!(last.iter().all(|d| d.drag > 0.0 && d.line_pull > 0.0));
    let t = s.coupling.as_ref().unwrap().totals;
    assert_eq!(t.unconverged, 0);
    assert!(t.max_div_ratio <= 1.0 + 1e-9);
}

/// The cheap variant of `scenes/parachute_cross.json` (half the canopy
/// resolution: 12 cells per span, 105 canopy vertices, 4 springs per line)
/// with the areal density of `m_shipped` kg per vertex on the shipped
/// 369-vertex canopy, in a shorter box (z from −1.5 to 1.7 m instead of
/// −1.9 to 2.9: enough for 0.5 s, in which the canopy drifts < 1 m), with
/// `fluid.coupling.added_mass` set to `added_mass`.
fn cheap_cross(m_shipped: f64, added_mass: f64) -> serde_json::Value {
    let mut sc = scene_json("parachute_cross");
    sc["mesh"]["cells"] = 12.into();
    sc["mesh"]["line_segments"] = 4.into();
    sc["material"]["m"] = (m_shipped * 369.0 / 105.0).into();
    sc["fluid"]["cells"] = serde_json::json!([24, 24, 32]);
    sc["fluid"]["origin"] = serde_json::json!([-1.2, -1.2, -1.5]);
    sc["fluid"]["coupling"]["added_mass"] = added_mass.into();
    tunnel_frame(&mut sc);
    sc
}

/// The set-up these inflation tests were calibrated in (sessions 4–10):
/// the tunnel frame without an outflow buffer. Their short boxes hold the
/// canopy for their 0.5–0.7 s; the shipped scenes follow the payload and
/// damp the wake before the outflow (tested in `parachute_box.rs`).
fn tunnel_frame(sc: &mut serde_json::Value) {
    sc["fluid"]["frame"] = "tunnel".into();
    sc["fluid"]["outflow_buffer"] = 0.0.into();
}

/// A cross at a real cloth's areal density (1e-4 kg per vertex on the
/// shipped canopy: 0.04 kg/m², ten times lighter than the shipped scene)
/// in the cheap variant, 0.6 s. With the explicit exchange alone the
/// vertices take the flow's velocity instead of blocking it and the canopy
/// shrinks to half its folded area (measured 0.51 of it over the last
/// 0.3 s: the mass window); with an added-mass layer of two cells
/// (`fluid.coupling.added_mass: 2`) it inflates to 1.30 times the folded
/// area with every line taut, and the momentum balance of the coupling
/// (fabric, fluid and what the added mass moved) holds to round-off.
#[test]
fn a_light_cross_inflates_with_added_mass_and_collapses_without() {
    let mut plateaus = [0.0; 2];
    for (k, added) in [0.0, 2.0].into_iter().enumerate() {
        // The added-mass correction acts once per fabric sub-step, and on
        // this cheap, lighter variant RK4 at ωΔt = 0.561 (the tolerance
        // policy's step) gave a plateau of 1.18× the folded area, so it
        // keeps the paper's ωΔt = 0.1. The shipped
        // scenes/parachute_cross_light.json takes the tolerance policy
        // since session 12: its area and drag over 0.5–1.5 s agree with
        // the paper step's within 1 % (docs/parachute_opening.md).
        let mut json = cheap_cross(1e-4, added);
        json["integrator"] = serde_json::json!({"scheme": "rk4", "dt": "auto"});
        let sc = parse(&json.to_string()).unwrap();
        assert_eq!(sc.fluid.as_ref().unwrap().added_mass, added);
        let mut s = Session::new(sc);
        let folded = s.chute_diag().unwrap().projected_area;
        let (t_end, window) = (0.6, 0.3);
        let per = ((0.01 / s.world.params().dt).round() as u64).max(1);
        let (mut series, mut moved) = (Vec::new(), [0.0; 3]);
        while s.world.state.t < t_end - 0.5 * s.world.params().dt {
            let steps_before = s.coupling.as_ref().unwrap().totals.fluid_steps;
            assert!(s.step_n(per).stable);
            let cp = s.coupling.as_ref().unwrap();
            if cp.totals.fluid_steps > steps_before {
                for c in 0..3 {
                    moved[c] += cp.last.added_mass_impulse[c].abs();
                }
            }
            series.push((s.world.state.t, s.chute_diag().unwrap()));
        }
        let (last, mean, lo, hi) = plateau(&series, t_end - window);
        let taut = last.iter().map(|d| d.lines_taut).fold(1.0f64, f64::min);
        eprintln!(
            "added_mass {added}: folded {folded:.3} m², last {window} s {lo:.3}..{hi:.3} around {mean:.3}, \
             lines taut ≥ {taut:.2}, |momentum moved| {:.3} N·s",
            moved.iter().sum::<f64>()
        );
        let t = s.coupling.as_ref().unwrap().totals;
        for c in 0..3 {
            assert!((t.impulse_on_points[c] + t.fluid_momentum_change[c]).abs() <= 1e-10 * t.impulse_abs);
        }
        if added > 0.0 {
            // It breathes by about ±9 % (0.520..0.625 around 0.570 m²).
            assert!(mean >= 1.2 * folded, "plateau {mean:.3} m² vs folded {folded:.3}");
            assert!(
                lo >= 0.85 * mean && hi <= 1.15 * mean,
                "{lo:.3}..{hi:.3} around {mean:.3}"
            );
            assert!(taut >= 0.9, "only {taut} of the lines taut");
            assert!(moved.iter().sum::<f64>() > 0.0);
        } else {
            assert_eq!(moved, [0.0; 3]);
        }
        plateaus[k] = mean / folded;
    }
    assert!(
        plateaus[0] < 0.6,
        "without added mass the light canopy kept {:.2} of its folded area",
        plateaus[0]
    );
}

/// A shipped scene file as JSON, to derive a cheaper test variant from.
fn scene_json(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(repo().join(format!("scenes/{name}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The diagnostics from `t0` on (at least 25 frames) and the mean, least
/// and largest projected area over them.
fn plateau(
    series: &[(f64, drape::fluid::coupling::ChuteDiag)],
    t0: f64,
) -> (Vec<drape::fluid::coupling::ChuteDiag>, f64, f64, f64) {
    let last: Vec<_> = series
        .iter()
        .filter(|(t, _)| *t >= t0 - 1e-9)
        .map(|(_, d)| *d)
        .collect();
    assert!(last.len() >= 25, "{} frames in the window", last.len());
    let mean = last.iter().map(|d| d.projected_area).sum::<f64>() / last.len() as f64;
    let (lo, hi) = last.iter().fold((f64::INFINITY, 0.0f64), |(a, b), d| {
        (a.min(d.projected_area), b.max(d.projected_area))
    });
    (last, mean, lo, hi)
}
