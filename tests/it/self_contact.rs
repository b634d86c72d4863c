//! Self-contact that stays intersection-free at every step (issue 15 item 4):
//! a sheet shot onto a pinned sheet at several cells per step, checked with
//! an exact triangle–triangle test after every step; the re-query after the
//! sweeps and the impact-zone fallback (`collide/impact.rs`) are counted.

use crate::collision::{self_check, shoot, two_sheets};
use drape::collide::ImpactStats;
use drape::run::session::Session;
use drape::sim::integrate::Scheme;

/// 16 × 16 cells of 3.1 cm, Δt = 1 ms, h = 1 cm, 5 cm apart (as `shoot`).
const CELLS: usize = 16;
const DT: f64 = 1e-3;
const H: f64 = 0.01;
const GAP: f64 = 0.05;

/// What a shot did, besides staying apart.
struct Shot {
    session: Session,
    /// Vertices of the pinned sheet (the upper sheet follows).
    n_lower: usize,
    /// Robust-pass counters summed over the run.
    total: ImpactStats,
    /// Steps in which a rigid or reverted zone was needed.
    zone_steps: usize,
}

/// Shoots the upper sheet down at `speed` with `scheme` onto the lower one
/// (pinned when `pin`), the re-query limited to `requery` passes, and checks
/// after every step that no two triangles intersect (exact test) and that
/// the upper sheet did not pass the lower one: no vertex of the upper sheet
/// over the pinned sheet's footprint below it, or (free) the upper sheet's
/// centre above the lower one's.
fn fire(speed: f64, steps: usize, scheme: Scheme, requery: usize, pin: bool) -> Shot {
    let (mut s, n) = two_sheets(CELLS, DT, H, GAP, speed, pin);
    let p = s.world.params();
    s.world.set_params_unchecked(drape::sim::Params { scheme, ..p });
    s.collider.as_mut().unwrap().set_self_requery_passes(requery);
    let mut zone_steps = 0;
    for step in 0..steps {
        let rep = s.step_n(1);
        assert!(
            rep.stable,
            "{speed} m/s, {}: unstable at step {step}",
            scheme.name()
        );
        let (last, _) = s.collider.as_ref().unwrap().self_impact();
        assert_eq!(last.unresolved, 0, "step {step}: crossings left: {last:?}");
        if last.zones + last.zones_reverted > 0 {
            zone_steps += 1;
        }
        let c = self_check(&s, 0.0);
        assert_eq!(
            c.intersections,
            0,
            "{speed} m/s, {}, step {step}: the sheets intersect (first {:?}); robust pass {last:?}",
            scheme.name(),
            c.first
        );
        let x = &s.world.state.x;
        if pin {
            let (lo, hi) = drape::sim::mesh::bounds_of(&x[..3 * n]);
            let over = |i: usize| (0..2).all(|c| x[3 * i + c] > lo[c] && x[3 * i + c] < hi[c]);
            let min_upper = (n..s.world.n_verts())
                .filter(|&i| over(i))
                .map(|i| x[3 * i + 2])
                .fold(f64::INFINITY, f64::min);
            assert!(
                min_upper > 0.0,
                "{speed} m/s, step {step}: a vertex of the upper sheet went through: z = {min_upper}"
            );
        } else {
            // The centre vertices of the two sheets (within a cell of each
            // other in x and y): the upper one stays above.
            let mid = CELLS / 2 * (CELLS + 1) + CELLS / 2;
            let (lower, upper) = (x[3 * mid + 2], x[3 * (n + mid) + 2]);
            assert!(
                upper > lower,
                "{speed} m/s, step {step}: tunnelled: upper centre at {upper}, lower at {lower}"
            );
        }
    }
    let (_, total) = s.collider.as_ref().unwrap().self_impact();
    Shot {
        session: s,
        n_lower: n,
        total,
        zone_steps,
    }
}

#[test]
fn a_sheet_shot_at_100_m_s_onto_a_pinned_sheet_stays_apart_at_every_step() {
    // 10 cm (3.2 cells, 10 h) per step.
    let ccd = shoot(100.0, 20);
    assert!(ccd > 0, "the continuous check caught nothing");
}

#[test]
fn a_sheet_shot_at_200_m_s_onto_a_pinned_sheet_stays_apart_at_every_step() {
    // 20 cm (6.4 cells, 20 h) per step: the whole sheet passes the pinned
    // one within a single step.
    let ccd = shoot(200.0, 20);
    assert!(ccd > 0, "the continuous check caught nothing");
}

#[test]
fn the_re_query_catches_crossings_the_sweeps_leave() {
    // A sheet shot at 200 m/s onto a free one: the sweeps' corrections push
    // pairs across others the sweeps do not check again, and crossings are
    // left when they stop. The re-query finds and resolves them.
    let shot = fire(
        200.0,
        12,
        Scheme::Verlet,
        drape::collide::DEFAULT_REQUERY_PASSES,
        false,
    );
    println!(
        "200 m/s, default passes: {:?}, zone steps {}",
        shot.total, shot.zone_steps
    );
    assert!(shot.total.requery_passes > 0);
    assert!(
        shot.total.requery_hits > 0,
        "the re-query found nothing to do: {:?}",
        shot.total
    );
}

#[test]
fn the_impact_zone_fallback_resolves_what_the_sweeps_leave() {
    // No re-query passes: every crossing the sweeps leave (onto a free
    // sheet, as above) goes straight to the impact zones, which must make
    // every step intersection-free alone.
    for speed in [200.0, 300.0] {
        let shot = fire(speed, 12, Scheme::Verlet, 0, false);
        println!(
            "{speed} m/s, zones only: {:?}, zone steps {}",
            shot.total, shot.zone_steps
        );
        assert_eq!(shot.total.requery_passes, 0);
        assert!(
            shot.total.zones + shot.total.zones_reverted > 0 && shot.zone_steps > 0,
            "{speed} m/s: the fallback never ran: {:?}",
            shot.total
        );
        assert!(shot.total.zone_vertices >= 4 * (shot.total.zones + shot.total.zones_reverted));
    }
}

#[test]
fn after_the_impact_the_upper_sheet_no_longer_moves_into_the_pinned_one_for_every_scheme() {
    // The velocities follow the corrected positions: once the shot has
    // arrived, the part of the upper sheet over the pinned one has given up
    // its approach speed (the response is inelastic), whatever the scheme
    // and whether the re-query or the zones did the work.
    let speed = 200.0;
    for scheme in [Scheme::Verlet, Scheme::Rk4, Scheme::SymplecticEuler] {
        for requery in [drape::collide::DEFAULT_REQUERY_PASSES, 0] {
            let shot = fire(speed, 8, scheme, requery, true);
            let s = &shot.session;
            let n = shot.n_lower;
            let (x, w) = (&s.world.state.x, &s.world.state.w);
            let (lo, hi) = drape::sim::mesh::bounds_of(&x[..3 * n]);
            let over: Vec<usize> = (n..s.world.n_verts())
                .filter(|&i| (0..2).all(|c| x[3 * i + c] > lo[c] && x[3 * i + c] < hi[c]))
                .collect();
            assert!(!over.is_empty());
            let mean_vz = over.iter().map(|&i| w[3 * i + 2]).sum::<f64>() / over.len() as f64;
            let finite = w.iter().chain(x.iter()).all(|v| v.is_finite());
            println!(
                "{}, {requery} re-query passes: mean v_z over the footprint {mean_vz:.3} m/s, {:?}",
                scheme.name(),
                shot.total
            );
            assert!(finite, "{}: non-finite state", scheme.name());
            assert!(
                mean_vz > -0.05 * speed,
                "{}, {requery} passes: the upper sheet still moves down at {mean_vz} m/s",
                scheme.name()
            );
        }
    }
}

#[test]
fn an_obstacle_pushing_one_layer_through_another_is_caught_before_the_next_step() {
    // A fine sheet 1.5 mm under a coarse one (one cell, two triangles, its
    // corners outside the obstacle's reach), both over the top of a sphere
    // of radius 0.45 m whose contact thickness reaches to 0.5 m. The sphere
    // pushes every vertex of the fine sheet out to 0.5 m, through the
    // coarse sheet's flat face at 0.47 m; the self-collision puts them back
    // under it, and the obstacle pass after it pushes them through again.
    // That state must not become the next step's start: the robust pass
    // runs again on it (`obstacle_rechecks`) and finds the crossings
    // (`recheck_hits`); the exact triangle test runs after every step.
    // Edge contact is off: the coarse sheet's face would be pushed out too.
    let text = r#"{"name": "pressed", "mesh": {"kind": "grid", "size": [0.2, 0.2], "cells": [8, 8]},
        "material": {"k": 10, "m": 0.01},
        "integrator": {"scheme": "verlet", "dt": 1e-3},
        "collision": {"thickness": 0.05, "edge_contact": false,
            "self_collision": true, "self_thickness": 0.001,
            "obstacles": [{"kind": "sphere", "center": [0, 0, 0], "radius": 0.45}]}}"#;
    let mut sc = drape::scene::parse_str(text, "pressed", std::path::Path::new(".")).unwrap();
    let n = sc.mesh.n_verts();
    for i in 0..n {
        sc.mesh.positions[3 * i] += 0.013;
        sc.mesh.positions[3 * i + 1] += 0.021;
        sc.mesh.positions[3 * i + 2] = 0.4685;
    }
    let mut upper = drape::sim::mesh::grid(0.3, 0.3, 1, 1, drape::sim::mesh::Plane::Xy).unwrap();
    for i in 0..upper.n_verts() {
        upper.positions[3 * i + 2] = 0.47;
    }
    sc.mesh.append(&upper);
    let mut s = Session::new(sc);
    let sphere_reach = |x: &[f64], i: usize| (0..3).map(|c| x[3 * i + c].powi(2)).sum::<f64>().sqrt();
    // As built: every vertex of the fine sheet within the sphere's reach,
    // none of the coarse sheet's, and the sheets apart.
    assert!((0..n).all(|i| sphere_reach(&s.world.state.x, i) < 0.5));
    assert!((n..s.world.n_verts()).all(|i| sphere_reach(&s.world.state.x, i) > 0.5));
    assert_eq!(self_check(&s, 0.0).intersections, 0);
    for step in 0..30 {
        let rep = s.step_n(1);
        assert!(rep.stable, "unstable at step {step}");
        let (last, _) = s.collider.as_ref().unwrap().self_impact();
        assert_eq!(last.unresolved, 0, "step {step}: crossings left: {last:?}");
        let c = self_check(&s, 0.0);
        assert_eq!(
            c.intersections, 0,
            "step {step}: the sheets intersect (first {:?}); robust pass {last:?}",
            c.first
        );
    }
    let (_, total) = s.collider.as_ref().unwrap().self_impact();
    println!("pressed onto a sphere, 30 steps: robust pass {total:?}");
    assert!(
        total.obstacle_rechecks > 0,
        "the obstacle pass never moved a vertex after the self-collision: {total:?}"
    );
    assert!(
        total.recheck_hits > 0,
        "no crossing after the obstacle pass: the case tests nothing: {total:?}"
    );
}
