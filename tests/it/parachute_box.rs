//! Parachutes and the edges of their fluid box (session 11): fabric that
//! drifts into a face's stop margin stops the run with a clear reason (the
//! same path as the blow-up guard: headless, `drape run --json`, and the
//! server, which pauses and keeps the last good state), and the shipped
//! configuration (the box follows the payload, an outflow buffer damps the
//! wake before the open face) keeps a canopy inside and its flow bounded
//! well past the old tunnel frame's drift limit.
//!
//! Debug-profile cost: a few seconds each (coarse boxes, small canopies).

use crate::common::repo;
use std::path::Path;
use std::process::Command;

use drape::run::session::Session;
use drape::scene;
use drape::sim::Trip;

/// The small cross of `parachute.rs` in a box that ends 0.64 m downstream
/// of the canopy's centre, in the tunnel frame: the canopy drifts into the
/// outflow face's margin (2 h = 0.32 m) within a few tenths of a second.
fn short_box_cross() -> serde_json::Value {
    serde_json::json!({
        "name": "short_box_cross",
        "mesh": {"kind": "canopy", "shape": "cross", "cells": 12, "lines_per_arm": 2, "line_segments": 4,
                 "payload_mass": 5.0},
        "material": {"k": 5000, "m": 0.1, "kappa": 0.001},
        "initial": {"fold": {"kind": "arms", "angle": 0.8}},
        "fluid": {"cells": [12, 12, 14], "cell_size": 0.16, "origin": [-0.96, -0.96, -1.6],
                  "inflow_speed": 10.0, "pressure_tol": 1e-6},
        "output": {"fps": 100}
    })
}

fn parse(v: &serde_json::Value) -> scene::Scene {
    scene::parse_str(&v.to_string(), "test.json", Path::new(".")).unwrap()
}

/// Steps `s` frame by frame (the guard's snapshot at each, as the runners
/// do) until it stops or `t_end`; returns the frames' times.
fn run_frames(s: &mut Session, t_end: f64) -> Vec<f64> {
    let per = s.steps_per_frame();
    let mut times = Vec::new();
    while s.world.state.t < t_end && s.world.stable {
        s.step_n(per);
        if s.world.check_and_snapshot() {
            times.push(s.world.state.t);
        }
    }
    times
}

#[test]
fn fabric_drifting_into_the_outflow_face_stops_the_run_naming_the_face() {
    let mut s = Session::new(parse(&short_box_cross()));
    let frames = run_frames(&mut s, 2.0);
    assert!(
        !s.world.stable,
        "the canopy never reached the outflow face's margin"
    );
    let Some(Trip::LeftFluidBox {
        time,
        face,
        condition,
        inside,
        margin,
        vertex,
        ..
    }) = s.world.trip
    else {
        panic!("tripped for another reason: {:?}", s.world.trip);
    };
    assert_eq!((face, condition), ("z_hi", "outflow"));
    assert!((margin - 0.32).abs() < 1e-12, "margin {margin}");
    assert!(inside < margin && inside > 0.0, "{inside}");
    let roles = s.scene.canopy.clone().unwrap();
    assert!(
        (vertex as usize) < roles.canopy_verts,
        "a coupled (canopy) vertex"
    );
    // It got there by drifting: not at the start.
    assert!(time > 0.05 && time < 2.0, "t = {time}");
    // The last good state is kept: the last frame the guard passed, every
    // coupled vertex of it still outside the margin.
    let last = *frames.last().unwrap();
    assert_eq!(s.world.state.t, last);
    assert!(s.world.state.t <= time);
    let cp = s.coupling.as_ref().unwrap();
    let (_, _, kept) = cp.box_clearance(&s.world.state.x).unwrap();
    assert!(kept > 0.0, "{kept}");
    // Stepping on does nothing.
    let step = s.world.state.step;
    assert!(!s.step_n(10).stable);
    assert_eq!(s.world.state.step, step);
    let text = s.world.trip.unwrap().to_string();
    for want in ["z_hi face (outflow)", "t = ", "fluid.frame"] {
        assert!(text.contains(want), "{want:?} not in {text:?}");
    }
    // `reset` re-arms it.
    s.reset();
    assert!(s.world.stable && s.world.trip.is_none());
}

/// `drape run --json` reports the stop as it reports a blow-up: `stable`
/// false and the reason in `trip`, exit code 0, the final state the last
/// good one.
#[test]
fn drape_run_reports_fabric_leaving_the_box_as_a_guard_trip() {
    let d = std::env::temp_dir().join(format!("drape-box-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("short_box_cross.json");
    std::fs::write(&p, short_box_cross().to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drape"))
        .arg("run")
        .arg(&p)
        .args(["--duration", "2", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["scene"], "short_box_cross");
    assert_eq!(v["stable"], false, "{v}");
    let trip = v["trip"].as_str().unwrap();
    assert!(trip.contains("z_hi face (outflow)"), "{trip}");
    assert!(v["sim_time"].as_f64().unwrap() < 2.0);
    let _ = std::fs::remove_dir_all(&d);
}

/// The server pauses at the stop with the reason (naming the scene) in its
/// status, refuses to step on, and keeps the last good state.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_pauses_when_fabric_leaves_the_box_and_says_why() {
    use crate::common::TestServer;
    use drape::serve::sim_thread::Pacing;
    let server = TestServer::start("drum", false, Pacing::Fast).await;
    let (s, v) = server
        .post("/api/scene", serde_json::json!({"scene": short_box_cross()}))
        .await;
    assert!(s.is_success(), "{v}");
    // Manual steps of one frame each until the stop (at most 2 s).
    let mut stats = serde_json::Value::Null;
    for _ in 0..200 {
        let (s, v) = server
            .post(
                "/api/control",
                serde_json::json!({"action": "step", "steps": 100}),
            )
            .await;
        assert!(s.is_success(), "{v}");
        stats = server.stats().await;
        if stats["stable"] == false {
            break;
        }
    }
    assert_eq!(stats["stable"], false, "{stats}");
    let trip = stats["trip"].as_str().unwrap_or_default();
    assert!(
        trip.contains("short_box_cross") && trip.contains("z_hi face (outflow)"),
        "{trip}"
    );
    assert_eq!(stats["running"], false, "{stats}");
    let t = stats["time"].as_f64().unwrap();
    // Stepping on and playing are refused with the reason; nothing moves.
    for body in [
        serde_json::json!({"action": "step", "steps": 10}),
        serde_json::json!({"action": "play"}),
    ] {
        let (s, v) = server.post("/api/control", body).await;
        assert!(s.is_client_error(), "{s} {v}");
        assert!(v["error"].as_str().unwrap().contains("z_hi face"), "{v}");
    }
    let again = server.stats().await;
    assert_eq!(again["time"].as_f64().unwrap(), t);
    server.stop().await;
}

/// The shipped tunnel scenes' configuration (`fluid.frame: "payload"` and
/// `fluid.outflow_buffer: 6`) on a cheap G-11 (the test variant of
/// `parachute.rs`, 168 canopy vertices, in the shipped box at twice the
/// cell size): it runs 1.5 s, past the 1 s the tunnel frame's box allowed,
/// with the canopy outside every face's margin and the flow never faster
/// than 1.5 times the stream; the same scene in the tunnel frame without
/// the buffer drifts into the outflow face's margin (at 1.76 s, measured).
#[test]
fn the_shipped_g11_configuration_stays_inside_its_box_past_the_old_drift_limit() {
    let text = std::fs::read_to_string(repo().join("scenes/parachute_g11.json")).unwrap();
    let mut sc: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(sc["fluid"]["frame"], "payload");
    assert_eq!(sc["fluid"]["outflow_buffer"], 6.0);
    let m_shipped = sc["material"]["m"].as_f64().unwrap();
    sc["mesh"]["rings"] = 6.into();
    sc["mesh"]["gores"] = 12.into();
    sc["mesh"]["line_segments"] = 4.into();
    sc["material"]["m"] = (m_shipped * 288.0 / 168.0).into();
    sc["fluid"]["cells"] = serde_json::json!([14, 14, 24]);
    sc["fluid"]["cell_size"] = 0.2.into();
    sc["fluid"]["outflow_buffer"] = 3.0.into();
    let run = |sc: &serde_json::Value, t_end: f64| {
        let mut s = Session::new(parse(sc));
        let stream = 20.0;
        let (mut fastest, mut closest) = (0.0f64, f64::INFINITY);
        let per = s.steps_per_frame();
        while s.world.state.t < t_end && s.world.stable {
            s.step_n(per);
            s.world.check_and_snapshot();
            let cp = s.coupling.as_ref().unwrap();
            fastest = fastest.max(cp.fluid.max_speed() / stream);
            let (_, f, d) = cp.box_clearance(&s.world.state.x).unwrap();
            closest = closest.min(d - cp.box_margin(f));
        }
        (s, fastest, closest)
    };
    let (s, fastest, closest) = run(&sc, 1.5);
    eprintln!(
        "payload frame + buffer: t {:.3}, trip {:?}, fastest {fastest:.3} × stream, closest {closest:.3} m outside a margin",
        s.world.state.t, s.world.trip
    );
    assert!(s.world.stable, "{:?}", s.world.trip);
    assert!(s.world.state.t >= 1.5);
    assert!(closest > 0.0);
    assert!(fastest < 1.5, "flow reached {fastest:.2} × the stream");
    let d = s.chute_diag().unwrap();
    assert!(d.lines_taut >= 0.9 && d.drag > 0.0, "{d:?}");
    // The old configuration of the same scene does not get that far.
    sc["fluid"]["frame"] = "tunnel".into();
    sc["fluid"]["outflow_buffer"] = 0.0.into();
    let (old, old_fastest, _) = run(&sc, 3.0);
    eprintln!(
        "tunnel frame, no buffer: t {:.3}, fastest {old_fastest:.3} × stream, trip {:?}",
        old.world.state.t, old.world.trip
    );
    assert!(
        matches!(old.world.trip, Some(Trip::LeftFluidBox { .. })),
        "tunnel frame: t {:.3}, {:?}",
        old.world.state.t,
        old.world.trip
    );
}

/// A bad `fluid.outflow_buffer` names the field and the reason.
#[test]
fn a_bad_outflow_buffer_is_named() {
    for (value, want) in [
        (serde_json::json!(-1.0), ">= 0"),
        (
            serde_json::json!(8),
            "more than half the 14 cells across to the z_hi face",
        ),
    ] {
        let mut sc = short_box_cross();
        sc["fluid"]["outflow_buffer"] = value;
        let err = scene::parse_str(&sc.to_string(), "test.json", Path::new(".")).expect_err("refused");
        let text = err.to_string();
        assert!(
            text.contains("fluid.outflow_buffer") && text.contains(want),
            "{text}"
        );
    }
}

/// The default z tunnel at 10 m/s.
const TUNNEL: &str = r#", "inflow_speed": 10.0"#;

/// A held disk (every vertex pinned, as in `canopy_fixed`) in a small
/// box; `fluid_fields` go into the fluid block (leading comma).
fn held_disk(fluid_fields: &str) -> scene::Scene {
    let json = format!(
        r#"{{"name": "held_disk", "mesh": {{"kind": "disk", "radius": 0.15, "rings": 2}}, "pin": {{"all": true}},
           "integrator": {{"scheme": "rk4", "dt": 0.001}},
           "fluid": {{"cells": [8, 8, 12], "cell_size": 0.1, "origin": [-0.4, -0.4, -0.5]{fluid_fields}}}, "output": {{"fps": 100}}}}"#
    );
    scene::parse_str(&json, "test.json", Path::new(".")).unwrap()
}

/// A held body has no strain for the guard to see: a runaway flow used to
/// run on until it was non-finite. A velocity component above
/// `FLOW_SPEED_LIMIT` times the stream now stops the run through the same
/// trip as fabric leaving the box, naming the speed, the time and the
/// limit; the last good state is kept and stepping on does nothing. The
/// same held disk with its ordinary flow runs on.
#[test]
fn a_runaway_flow_past_a_held_body_stops_the_run_naming_the_speed() {
    use drape::fluid::coupling::FLOW_SPEED_LIMIT;
    let mut calm = Session::new(held_disk(TUNNEL));
    let frames = run_frames(&mut calm, 0.1);
    assert!(calm.world.stable, "{:?}", calm.world.trip);
    assert_eq!(frames.len(), 10);
    let fastest = calm.coupling.as_ref().unwrap().fluid.max_speed();
    assert!(fastest < 3.0 * 10.0, "ordinary flow {fastest} m/s");
    // The same flow with one jet of 15 times the stream in the wake.
    let mut s = Session::new(held_disk(TUNNEL));
    run_frames(&mut s, 0.05);
    let t_good = s.world.state.t;
    s.coupling.as_mut().unwrap().fluid.set_velocity(|c, x| {
        let jet = c == 2 && x[0].abs() < 0.1 && x[1].abs() < 0.1 && x[2] > 0.3;
        if jet { 150.0 } else { 10.0 }
    });
    run_frames(&mut s, 0.2);
    let Some(Trip::RunawayFlow {
        time,
        speed,
        stream,
        limit,
        ..
    }) = s.world.trip
    else {
        panic!("no runaway-flow stop: {:?}", s.world.trip);
    };
    assert!(!s.world.stable);
    assert_eq!((stream, limit), (10.0, FLOW_SPEED_LIMIT * 10.0));
    assert!(speed > limit, "{speed} ≤ {limit}");
    assert!(
        time >= t_good && time < t_good + 0.011,
        "t = {time}, last good {t_good}"
    );
    assert_eq!(s.world.state.t, t_good, "the last good state is kept");
    let step = s.world.state.step;
    assert!(!s.step_n(10).stable);
    assert_eq!(s.world.state.step, step);
    // The client's badge reads "stopped" for a text naming the fluid box.
    let text = s.world.trip.unwrap().to_string();
    for want in [
        "runaway flow in the fluid box",
        "m/s",
        "t = ",
        "10 times the stream",
    ] {
        assert!(text.contains(want), "{want:?} not in {text:?}");
    }
    s.reset();
    assert!(s.world.stable && s.world.trip.is_none());
}

/// The outflow face's stop margin counts the buffer only where the buffer
/// acts: with a stream to relax toward. Without one (no inflow, still air)
/// it is the stencil's reach alone.
#[test]
fn the_outflow_margin_counts_the_buffer_only_when_it_acts() {
    let z_hi = 5;
    let with_stream = Session::new(held_disk(&format!(r#"{TUNNEL}, "outflow_buffer": 3"#)));
    let cp = with_stream.coupling.as_ref().unwrap();
    assert!(cp.fluid.outflow_buffer_active());
    assert!(
        (cp.box_margin(z_hi) - 0.5).abs() < 1e-12,
        "{}",
        cp.box_margin(z_hi)
    );
    let still = Session::new(held_disk(
        r#", "outflow_buffer": 3, "initial_velocity": [0, 0, 0],
           "faces": {"x_lo": "slip", "x_hi": "slip", "y_lo": "slip", "y_hi": "slip", "z_lo": "outflow", "z_hi": "outflow"}"#,
    ));
    let cp = still.coupling.as_ref().unwrap();
    assert!(!cp.fluid.outflow_buffer_active());
    for f in [4, z_hi] {
        assert!(
            (cp.box_margin(f) - 0.2).abs() < 1e-12,
            "face {f}: {}",
            cp.box_margin(f)
        );
    }
}
