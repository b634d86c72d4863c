//! Collision cost per step (issue 6). For a square cloth of n × n cells
//! (n = 32 … 256) lying in a crumpled state on the ground:
//! - `self/n`: one `Collider::apply` with obstacles and self-collision
//!   (hash rebuild, broad phase, continuous check and proximity);
//! - `obstacles/n`: `Collider::apply` with the ground plane only;
//! - `step_plain/n` vs `step_session_no_collision/n`: a scene without a
//!   collision block steps through `Session::step_n` at the cost of the bare
//!   stepper: collision off pays nothing.
//!
//! - `scene_plain/NAME` vs `scene_self/NAME` vs `scene_self_rebuild/NAME`:
//!   one `Session::step_n(1)` of the shipped fold, sphere_drape and
//!   tablecloth scenes, 0.5 s into the run (folded, in contact), without
//!   self-collision, with it (candidate list kept across steps), and with the
//!   list rebuilt every step; the ratios self / plain are printed. The table
//!   cloth ships without self-collision; its `self` rows turn it on
//!   (h = 1 cm, μ = 0.3).
//!
//! `cargo bench --bench collision` (add `-- --quick` for a short run).

use std::path::Path;
use std::time::Instant;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

use drape::run::session::Session;
use drape::scene;

fn scene_text(n: usize, collision: bool) -> String {
    let col = if collision {
        r#", "collision": {"thickness": 0.002, "friction": 0.3, "self_collision": true, "self_thickness": THICK,
            "obstacles": [{"kind": "plane", "point": [0, 0, -0.05]}]}"#
            .replace("THICK", &format!("{}", 0.25 / n as f64))
    } else {
        String::new()
    };
    format!(
        r#"{{"name": "bench{n}", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [{n}, {n}]}},
        "material": {{"k": 100, "m": 0.001, "kappa": 0.2}},
        "initial": {{"perturb": {{"kind": "random", "amplitude": {amp}, "seed": 7}}}},
        "drive": {{"gravity": [0, 0, -9.81]}},
        "integrator": {{"scheme": "verlet", "dt": "auto", "omega_dt": 0.5}}{col}}}"#,
        amp = 0.1 / n as f64
    )
}

fn session(n: usize, collision: bool) -> Session {
    let text = scene_text(n, collision);
    let sc = scene::parse_str(&text, "bench", Path::new(".")).expect("bench scene");
    Session::new(sc)
}

fn bench(c: &mut Criterion) {
    let sizes = [32usize, 64, 128, 256];
    let mut g = c.benchmark_group("collision");
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(3));
    g.warm_up_time(std::time::Duration::from_millis(500));
    for &n in &sizes {
        let mut s = session(n, true);
        // Let it fall onto the ground and wrinkle so contacts are real.
        s.step_n(200);
        let verts = s.world.n_verts();
        let mut collider = s.collider.take().expect("collider");
        g.bench_with_input(BenchmarkId::new("self", verts), &n, |b, _| {
            b.iter(|| {
                // Each apply sees the state one step later, as in a run.
                s.world.state.step += 1;
                collider.apply(&mut s.world)
            })
        });
        let mut ground_only = collider.clone();
        ground_only.spec.self_collision = None;
        let mut ground_only = drape::collide::Collider::new(&ground_only.spec, &s.world);
        g.bench_with_input(BenchmarkId::new("obstacles", verts), &n, |b, _| {
            b.iter(|| ground_only.apply(&mut s.world))
        });
        let ((vt, ee), (vt_kept, ee_kept)) = collider.last_candidates();
        eprintln!(
            "n = {n}: {verts} vertices, hash candidates {vt} vertex–triangle + {ee} edge–edge, \
             {vt_kept} + {ee_kept} after the distance filter, {} self-contacts",
            collider.last_self_contacts
        );

        let mut plain = session(n, false);
        g.bench_with_input(BenchmarkId::new("step_plain", verts), &n, |b, _| {
            b.iter(|| plain.stepper.advance(&mut plain.world, 1))
        });
        let mut through_session = session(n, false);
        g.bench_with_input(
            BenchmarkId::new("step_session_no_collision", verts),
            &n,
            |b, _| b.iter(|| through_session.step_n(1)),
        );
    }
    g.finish();
}

fn shipped(name: &str) -> scene::Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(format!("{name}.json"));
    scene::load(&path).expect("shipped scene")
}

/// A shipped scene with self-collision on: as shipped, or (the table cloth,
/// which ships without it) with h = 1 cm and μ = 0.3 as in the tests.
fn with_self(name: &str) -> scene::Scene {
    let mut sc = shipped(name);
    let col = sc.collision.as_mut().expect("collision block");
    col.self_collision
        .get_or_insert(drape::collide::SelfCollisionSpec {
            thickness: 0.01,
            friction: 0.3,
        });
    sc
}

/// Mean wall time of one step over `steps` steps, s.
fn time_steps(s: &mut Session, steps: u64) -> f64 {
    let t0 = Instant::now();
    s.step_n(steps);
    t0.elapsed().as_secs_f64() / steps as f64
}

fn bench_scenes(c: &mut Criterion) {
    let mut g = c.benchmark_group("collision");
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(3));
    g.warm_up_time(std::time::Duration::from_millis(500));
    for name in ["fold", "sphere_drape", "tablecloth"] {
        // All three start from the state 0.5 s in, reached with
        // self-collision on, so the same folded cloth is timed each way.
        let mut base = Session::new(with_self(name));
        let warm = (0.5 / base.world.params().dt).round() as u64;
        base.step_n(warm);
        let variant = |self_on: bool, rebuild: bool| {
            let mut sc = with_self(name);
            if !self_on {
                sc.collision.as_mut().expect("collision block").self_collision = None;
            }
            let mut s = Session::new(sc);
            s.world.state = base.world.state.clone();
            s.stepper.integrator.invalidate();
            if let Some(col) = &mut s.collider {
                col.set_self_rebuild_every_step(rebuild);
            }
            s
        };
        let mut plain = variant(false, false);
        let mut kept = variant(true, false);
        let mut rebuild = variant(true, true);
        // A quick ratio in one sitting, alternating, besides criterion's rows.
        let (rounds, per_round) = (3, 200);
        let (mut tp, mut tk, mut tr) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for _ in 0..rounds {
            tp = tp.min(time_steps(&mut plain, per_round));
            tk = tk.min(time_steps(&mut kept, per_round));
            tr = tr.min(time_steps(&mut rebuild, per_round));
        }
        eprintln!(
            "{name}: step {:.1} µs plain, {:.1} µs with self-collision ({:.2}× plain, list built {} times in {} steps), \
             {:.1} µs rebuilding every step ({:.2}× plain)",
            1e6 * tp,
            1e6 * tk,
            tk / tp,
            kept.collider.as_ref().map_or(0, |c| c.self_rebuilds()),
            rounds * per_round,
            1e6 * tr,
            tr / tp
        );
        g.bench_function(BenchmarkId::new("scene_plain", name), |b| {
            b.iter(|| plain.step_n(1))
        });
        g.bench_function(BenchmarkId::new("scene_self", name), |b| {
            b.iter(|| kept.step_n(1))
        });
        g.bench_function(BenchmarkId::new("scene_self_rebuild", name), |b| {
            b.iter(|| rebuild.step_n(1))
        });
    }
    g.finish();
}

// ------------------------------------------------------------------ obstacle edge and face contact

/// Obstacle contact cost (issue 15 item 4) on a settled table cloth
/// (`scenes/tablecloth.json`, 1 s) and the 32 × 32 sheet draped over a box
/// turned 45° (400 steps): one `Collider::apply` on the state right after an
/// integration step (each iteration on a fresh copy of it), with
/// `edge_contact` off (`vertex_only`) and on (`edge_face`); and one whole
/// `Session::step_n(1)` (step + contact) either way. The `apply` rows run
/// with the temporal-coherence skips off: applied again and again to one
/// state, the skips would see no motion and skip nearly everything, which
/// no running scene does. The `step` rows run the scene on, so they show
/// what the skips save; `step/NAME/edge_face_exact` is the same run with
/// them off (every vertex, edge and face checked exactly every step).
fn obstacle_contact(c: &mut Criterion) {
    let ridge = r#"{"name": "ridge", "mesh": {"kind": "grid", "size": [1, 1], "cells": [32, 32]},
        "material": {"model": "fabric", "k": 100, "m": 0.001, "kappa": 0.2},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto", "omega_dt": 1.0},
        "collision": {"thickness": 0.005, "friction": 0.3, "obstacles": [
            {"kind": "box", "center": [0, 0, -0.25], "half_extents": [0.8, 0.15, 0.15],
             "axis": [1, 0, 0], "angle_deg": 45}]}}"#;
    let table_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/tablecloth.json");
    let table = std::fs::read_to_string(&table_path).expect("scenes/tablecloth.json");
    let mut g = c.benchmark_group("obstacle_contact");
    g.sample_size(20);
    g.measurement_time(std::time::Duration::from_secs(3));
    g.warm_up_time(std::time::Duration::from_millis(500));
    for (name, text, settle) in [
        ("tablecloth", table.as_str(), None),
        ("ridge", ridge, Some(400u64)),
    ] {
        let sc = scene::parse_str(text, name, Path::new(".")).expect("bench scene");
        let mut s = Session::new(sc);
        let steps = settle.unwrap_or_else(|| (1.0 / s.world.params().dt).round() as u64);
        s.step_n(steps);
        let mut pre = s.world.clone();
        s.stepper.step(&mut pre);
        let spec = s.collider.as_ref().expect("collider").spec.clone();
        for (label, on) in [("vertex_only", false), ("edge_face", true)] {
            let mut spec = spec.clone();
            spec.edge_contact = on;
            let mut collider = drape::collide::Collider::new(&spec, &pre);
            collider.set_obstacle_coherence(false);
            g.bench_function(BenchmarkId::new(format!("apply/{name}"), label), |b| {
                b.iter_batched_ref(
                    || pre.clone(),
                    |w| collider.apply(w),
                    criterion::BatchSize::SmallInput,
                )
            });
            let mut w = pre.clone();
            let n = collider.apply(&mut w);
            eprintln!(
                "{name} ({label}): {n} contacts, {} edge and {} face contacts in one apply",
                collider.last_edge_contacts(),
                collider.last_face_contacts()
            );
            let mut run = Session::new(scene::parse_str(text, name, Path::new(".")).expect("bench scene"));
            run.collider = Some(drape::collide::Collider::new(&spec, &run.world));
            run.step_n(steps);
            g.bench_function(BenchmarkId::new(format!("step/{name}"), label), |b| {
                b.iter(|| run.step_n(1))
            });
            if on {
                let mut exact =
                    Session::new(scene::parse_str(text, name, Path::new(".")).expect("bench scene"));
                let mut collider = drape::collide::Collider::new(&spec, &exact.world);
                collider.set_obstacle_coherence(false);
                exact.collider = Some(collider);
                exact.step_n(steps);
                g.bench_function(BenchmarkId::new(format!("step/{name}"), "edge_face_exact"), |b| {
                    b.iter(|| exact.step_n(1))
                });
            }
        }
    }
    g.finish();
}

criterion_group!(benches, bench, bench_scenes);
criterion_group!(contact_benches, obstacle_contact);
criterion_main!(benches, contact_benches);
