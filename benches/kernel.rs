//! Force-kernel and step benchmarks (README "Performance", docs/analysis.md).
//!
//! `cargo bench --bench kernel` reports, as criterion throughput, spring
//! evaluations per second (springs × force evaluations per step):
//! - `rk4_step/{n}x{n}/{threads}t`: one RK4 Model-II step of the n×n-vertex
//!   square drum (boundary pinned), n = 32, 64, 128, 256, 512, on 1 and 2 threads;
//! - `force_kernel/...`: the block-plan kernel (`kernel::ForcePlan`) against the serial
//!   scatter loop `model::accumulate_forces` on the same 128×128 state;
//! - `rk4_form/128x128/{classical,nystrom}_{threads}t`: the bare RK4 step
//!   in its two equivalent forms, the classical tableau with stage velocities
//!   and the Nyström form drape takes for position-only forces (fewer
//!   vector sweeps), measured side by side;
//! - `damping/128x128/{accel,rk4}_{form}_{threads}t`: the 128×128 square drum
//!   under gravity in each damping form of the scene format (`none`,
//!   `dashpot`, `paper`, `air_drag`, `dashpot_air_drag`; κ = 2 /s, air drag
//!   0.5 /s): one force evaluation (`ClothRhs::acceleration`: springs,
//!   dashpots and per-vertex terms in one blocked pass) and one RK4 step;
//! - `drum_step/...`: the drum scene stepped bare, through a `Session` (the
//!   path with collision support compiled in, scene without obstacles), and
//!   with an obstacle that is never touched, to show what the stage costs.
//!
//! Filter with e.g. `cargo bench --bench kernel -- rk4_step`.

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

use drape::run::session::Session;
use drape::scene::{self, Built};
use drape::sim::ClothRhs;
use drape::sim::integrate::{Dynamics, Integrator, Restricted, Scheme};
use drape::sim::model;

fn square_drum_json(n: usize) -> String {
    square_drum_damped_json(n, r#""kappa": 0.0"#, "")
}

/// The n×n square drum with `material` (κ and damping form) and `drive`
/// fragments.
fn square_drum_damped_json(n: usize, material: &str, drive: &str) -> String {
    format!(
        r#"{{"name": "square_drum_{n}", "mesh": {{"kind": "grid", "size": [1.0, 1.0], "cells": [{c}, {c}]}},
            "material": {{"model": "fabric", "k": 1000, "m": 0.625, {material}}},
            "pin": {{"boundary": true}}, "drive": {{{drive}}},
            "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.05}}}},
            "integrator": {{"scheme": "rk4", "dt": "auto", "omega_dt": 0.1}}, "duration": 1.0}}"#,
        c = n - 1
    )
}

fn build_square(n: usize) -> Built {
    build_json(&square_drum_json(n))
}

fn build_json(json: &str) -> Built {
    let scene = scene::parse_str(json, "bench", std::path::Path::new(".")).expect("bench scene is valid");
    scene::build(&scene)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

fn rk4_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("rk4_step");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for n in [32usize, 64, 128, 256, 512] {
        for threads in [1usize, 2] {
            let Built {
                mut world,
                mut stepper,
                ..
            } = build_square(n);
            g.throughput(Throughput::Elements(4 * world.topo.springs.len() as u64));
            let p = pool(threads);
            g.bench_with_input(
                BenchmarkId::new(format!("{n}x{n}"), format!("{threads}t")),
                &threads,
                |b, _| {
                    p.install(|| {
                        b.iter(|| {
                            let r = stepper.step(&mut world);
                            assert!(r.stable);
                        })
                    })
                },
            );
        }
    }
    g.finish();
}

fn force_kernel(c: &mut Criterion) {
    let mut g = c.benchmark_group("force_kernel");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    let Built { world, .. } = build_square(128);
    let topo = &world.topo;
    let (k, x) = (world.params().k / world.params().m, world.state.x.clone());
    let mut out = vec![0.0; x.len()];
    g.throughput(Throughput::Elements(topo.springs.len() as u64));
    g.bench_function("128x128/serial_scatter", |b| {
        b.iter(|| model::accumulate_forces(model::SpringModel::Fabric, k, &topo.springs, &x, &mut out))
    });
    for threads in [1usize, 2] {
        let p = pool(threads);
        g.bench_function(format!("128x128/plan_{threads}t"), |b| {
            p.install(|| {
                b.iter(|| {
                    topo.plan.accel(
                        model::SpringModel::Fabric,
                        k,
                        &topo.springs,
                        &topo.is_fixed,
                        None,
                        &x,
                        &mut out,
                    )
                })
            })
        });
    }
    g.finish();
}

fn rk4_form(c: &mut Criterion) {
    let mut g = c.benchmark_group("rk4_form");
    g.sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    let Built { world, .. } = build_square(128);
    let n3 = 3 * world.n_verts();
    let dt = world.params().dt;
    g.throughput(Throughput::Elements(4 * world.topo.springs.len() as u64));
    for threads in [1usize, 2] {
        let p = pool(threads);
        for form in ["classical", "nystrom"] {
            let mut integ = Integrator::new(n3);
            let (x, v) = (world.state.x.clone(), world.state.w.clone());
            let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
            g.bench_function(format!("128x128/{form}_{threads}t"), |b| {
                p.install(|| {
                    b.iter(|| {
                        let mut sys = Restricted {
                            sys: ClothRhs { world: &world },
                            fused: true,
                            x_only: form == "nystrom",
                        };
                        integ.step(Scheme::Rk4, &mut sys, 0.0, dt, &x, &v, &mut xo, &mut vo);
                    })
                })
            });
        }
    }
    g.finish();
}

/// The damping forms of the scene format, as (row name, `material`
/// fragment, `drive` fragment); every form runs under gravity.
const DAMPING_FORMS: [(&str, &str, &str); 5] = [
    ("none", r#""kappa": 0.0"#, r#""gravity": [0, 0, -9.81]"#),
    (
        "dashpot",
        r#""kappa": 2.0, "damping": "dashpot""#,
        r#""gravity": [0, 0, -9.81]"#,
    ),
    (
        "paper",
        r#""kappa": 2.0, "damping": "paper""#,
        r#""gravity": [0, 0, -9.81]"#,
    ),
    (
        "air_drag",
        r#""kappa": 0.0"#,
        r#""gravity": [0, 0, -9.81], "air_drag": 0.5"#,
    ),
    (
        "dashpot_air_drag",
        r#""kappa": 2.0, "damping": "dashpot""#,
        r#""gravity": [0, 0, -9.81], "air_drag": 0.5"#,
    ),
];

fn damping(c: &mut Criterion) {
    let mut g = c.benchmark_group("damping");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for threads in [1usize, 2] {
        let p = pool(threads);
        for (form, material, drive) in DAMPING_FORMS {
            let Built {
                mut world,
                mut stepper,
                ..
            } = build_json(&square_drum_damped_json(128, material, drive));
            let springs = world.topo.springs.len() as u64;
            // A few steps first, so the velocities the damping reads are not 0.
            stepper.advance(&mut world, 20);
            let (x, v) = (world.state.x.clone(), world.state.w.clone());
            let mut dv = vec![0.0; x.len()];
            g.throughput(Throughput::Elements(springs));
            g.bench_function(format!("128x128/accel_{form}_{threads}t"), |b| {
                p.install(|| {
                    b.iter(|| {
                        let mut rhs = ClothRhs { world: &world };
                        rhs.acceleration(0.0, &x, &v, &mut dv);
                    })
                })
            });
            g.throughput(Throughput::Elements(4 * springs));
            g.bench_function(format!("128x128/rk4_{form}_{threads}t"), |b| {
                p.install(|| {
                    b.iter(|| {
                        let r = stepper.step(&mut world);
                        assert!(r.stable);
                    })
                })
            });
        }
    }
    g.finish();
}

fn drum_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("drum_step");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/drum.json");
    let drum = scene::load(&path).expect("scenes/drum.json");
    const STEPS: u64 = 10;
    {
        let Built {
            mut world,
            mut stepper,
            ..
        } = scene::build(&drum);
        g.throughput(Throughput::Elements(4 * STEPS * world.topo.springs.len() as u64));
        g.bench_function("bare_stepper", |b| b.iter(|| stepper.advance(&mut world, STEPS)));
    }
    let mut session = Session::new(drum.clone());
    g.bench_function("session_no_obstacles", |b| b.iter(|| session.step_n(STEPS)));
    // A ground plane far below the drum: the collision stage runs every step
    // but never fires.
    let mut with_plane = drum.clone();
    let spec: drape::scene::collision::CollisionFile = serde_json::from_value(serde_json::json!({
        "obstacles": [{"kind": "plane", "point": [0.0, 0.0, -10.0], "normal": [0.0, 0.0, 1.0]}],
        "thickness": 0.005
    }))
    .expect("valid collision block");
    with_plane.collision = Some(drape::scene::collision::validate(&spec).expect("valid plane"));
    let mut session = Session::new(with_plane);
    g.bench_function("session_with_far_plane", |b| b.iter(|| session.step_n(STEPS)));
    g.finish();
}

criterion_group!(benches, rk4_step, force_kernel, rk4_form, damping, drum_step);
criterion_main!(benches);
