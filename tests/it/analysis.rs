//! Eigen-frequency bound, automatic step, spectra, stability stress and the
//! parallel kernel's determinism (issue 3). Each test stays well under 30 s in
//! the debug profile (opt-level 1).

use std::path::Path;

use drape::run::session::Session;
use drape::scene::{self, Built};
use drape::sim::integrate::Scheme;
use drape::study::spectrum;
use drape::study::stress::{self, Case, StressOptions};

fn parse(json: &str) -> scene::Scene {
    scene::parse_str(json, "test", Path::new(".")).expect("test scene is valid")
}

fn square(cells: usize, k: f64, m: f64, scheme: &str) -> scene::Scene {
    parse(&format!(
        r#"{{"name": "sq{cells}", "mesh": {{"kind": "grid", "size": [1.0, 1.0], "cells": [{cells}, {cells}]}},
            "material": {{"model": "fabric", "k": {k}, "m": {m}}}, "pin": {{"boundary": true}},
            "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.02}}}},
            "integrator": {{"scheme": "{scheme}", "dt": "auto"}}, "duration": 1.0}}"#
    ))
}

#[test]
fn auto_dt_grows_linearly_with_mesh_spacing_at_fixed_k_and_areal_density() {
    // Areal density ρ = 1 kg/m²: vertex mass m = ρ h² with spacing h = 1/cells.
    let k = 1000.0;
    let mut pts = Vec::new();
    for cells in [8usize, 16, 32, 64] {
        let h = 1.0 / cells as f64;
        let built = scene::build(&square(cells, k, h * h, "rk4"));
        let dt = built.world.params().dt;
        assert!(dt > 0.0 && dt.is_finite());
        pts.push((h.ln(), dt.ln()));
        // Δt / h is the same constant at every resolution.
        let ratio = dt / h;
        let first = pts[0].1.exp() / pts[0].0.exp();
        assert!(
            (ratio / first - 1.0).abs() < 0.05,
            "Δt/h = {ratio:.4e} at {cells} cells vs {first:.4e} at 8 cells"
        );
    }
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
        / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
    assert!((slope - 1.0).abs() < 0.02, "log Δt vs log h slope {slope}");
}

#[test]
fn measured_rk4_stability_limit_on_the_drum_is_within_10_percent_of_2_sqrt_2() {
    let drum = scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/drum.json")).unwrap();
    let bench = stress::Bench::new(&drum);
    let opts = StressOptions {
        periods: 50.0,
        iters: 8,
        min_omega_dt: 1.0,
        ..Default::default()
    };
    let lim = bench.stable_limit(Scheme::Rk4, &opts);
    let theory = 2.0 * std::f64::consts::SQRT_2;
    assert!(!lim.capped && !lim.none, "{lim:?}");
    assert!(
        (lim.value / theory - 1.0).abs() < 0.10,
        "measured RK4 limit {} vs 2√2 = {theory}",
        lim.value
    );
    // Just below the limit the run is stable, well above it is not.
    assert!(bench.trial(Scheme::Rk4, 0.95 * theory, &opts, None).stable);
    assert!(!bench.trial(Scheme::Rk4, 1.15 * theory, &opts, None).stable);
}

#[test]
fn fft_peak_of_a_small_oscillation_matches_the_eigen_analysis_within_one_bin() {
    // A fixed–fixed chain of 15 moving masses, displaced along itself in its
    // highest mode: the probe's spectrum must peak at the Lanczos ω_max, which
    // for this chain is the exact ω_15 = 2 sqrt(k/m) sin(15π/32).
    let segments = 16;
    let sc = parse(&format!(
        r#"{{"name": "chain", "mesh": {{"kind": "chain", "start": [0, 0, 0], "end": [1, 0, 0], "segments": {segments}}},
            "material": {{"model": "fabric", "k": 100, "m": 0.01}}, "pin": {{"vertices": [0, {segments}]}},
            "integrator": {{"scheme": "rk4", "dt": "auto", "omega_dt": 0.05}},
            "probes": [{{"vertex": 5, "name": "p"}}], "duration": 1.0}}"#
    ));
    let mut session = Session::new(sc);
    let n_moving = segments - 1;
    let mut x = session.world.state.x.clone();
    let amp = 1e-5;
    for i in 1..segments {
        let phase = std::f64::consts::PI * (i * n_moving) as f64 / segments as f64;
        x[3 * i] += amp * phase.sin();
    }
    session.world.set_initial_positions(x);
    let omega = session.world.omega_max();
    let exact = drape::sim::analysis::chain_frequency(100.0, 0.01, n_moving, n_moving);
    assert!(
        (omega / exact - 1.0).abs() < 1e-6,
        "Lanczos {omega} vs exact {exact}"
    );
    let period_steps = (std::f64::consts::TAU / omega / session.world.params().dt).round() as u64;
    let series = spectrum::record(&mut session, 0, 300 * period_steps, 1);
    assert!(series.stable);
    let (freqs, amps) = spectrum::amplitude_spectrum(&series.d_t1, series.dt);
    let peak = spectrum::peak_frequency(&freqs, &amps);
    let df = freqs[1];
    let predicted = omega / std::f64::consts::TAU;
    assert!(
        (peak - predicted).abs() <= df,
        "FFT peak {peak} Hz vs eigen {predicted} Hz (bin {df} Hz)"
    );
    // The transverse (normal) direction was not excited.
    let (_, an) = spectrum::amplitude_spectrum(&series.d_n, series.dt);
    assert!(an.iter().cloned().fold(0.0, f64::max) < 1e-3 * amps.iter().cloned().fold(0.0, f64::max));
}

#[test]
fn the_guard_catches_every_stress_blow_up_and_no_nan_reaches_an_output() {
    let sc = square(12, 1000.0, 0.625, "rk4");
    for case in Case::ALL {
        for scheme in Scheme::ALL {
            let r = stress::run_case(&sc, case, scheme, 240);
            assert!(
                r.finite_state,
                "{case:?} {scheme:?}: non-finite state kept: {r:?}"
            );
            assert!(r.finite_outputs, "{case:?} {scheme:?}: non-finite output: {r:?}");
            assert!(r.frames >= 1, "{case:?} {scheme:?}: no frame");
            if !r.stable {
                assert!(r.trip.is_some(), "{case:?} {scheme:?}: unstable without a trip");
            }
        }
    }
    // Raising k and Δt ×10 together multiplies ωΔt by 31.6: every scheme
    // whose default step then exceeds its imaginary-axis limit must blow up
    // and be caught (Euler and Heun have limit 0).
    let factor = 10.0 * 10f64.sqrt();
    for scheme in Scheme::ALL {
        let h = drape::sim::analysis::default_omega_dt(scheme) * factor;
        if h <= scheme.imaginary_axis_limit() || scheme == Scheme::Euler {
            continue;
        }
        let r = stress::run_case(&sc, Case::KAndDtTimes10, scheme, 240);
        assert!(
            !r.stable && r.trip.is_some(),
            "{scheme:?} at ωΔt {h}: blow-up not caught: {r:?}"
        );
        assert!(r.steps < 240, "{scheme:?}: ran to the end while unstable");
    }
    // Re-deriving Δt from the rescaled ω_max keeps k/m = 10⁶ stable.
    let r = stress::run_case(&sc, Case::StiffAutoDt, Scheme::Rk4, 240);
    assert!(r.stable, "{r:?}");
}

#[test]
fn one_and_two_threads_give_the_same_bits() {
    // 110 × 110 vertices: large enough for the kernel and the vector updates
    // to take their parallel paths.
    let sc = square(109, 1000.0, 0.625, "rk4");
    let run = |threads: usize, scheme: Scheme| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let Built {
                mut world,
                mut stepper,
                ..
            } = scene::build(&sc);
            let mut p = world.params();
            p.scheme = scheme;
            world.set_params_unchecked(p);
            let rep = stepper.advance(&mut world, 3);
            assert!(rep.stable);
            world.state
        })
    };
    for scheme in [Scheme::Rk4, Scheme::Verlet] {
        let (a, b) = (run(1, scheme), run(2, scheme));
        assert_eq!(a.step, 3);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&a.x) == bits(&b.x),
            "{scheme:?}: positions differ between 1 and 2 threads"
        );
        assert!(
            bits(&a.w) == bits(&b.w),
            "{scheme:?}: velocities differ between 1 and 2 threads"
        );
        assert!(a.x != sc.mesh.positions, "the state moved");
    }
}

#[test]
fn scheme_auto_meets_its_tolerance_on_the_drum_more_cheaply_than_rk4_at_0_1() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/drum.json");
    let text = std::fs::read_to_string(&path).unwrap().replace(
        r#""integrator": {"scheme": "rk4", "dt": "auto", "omega_dt": 0.1}"#,
        r#""integrator": {"scheme": "auto", "tolerance": 1e-6}"#,
    );
    let sc = scene::parse_str(&text, "drum-auto", Path::new(".")).unwrap();
    assert_eq!(sc.dt, scene::DtChoice::Tolerance { tolerance: 1e-6 });
    let built = scene::build(&sc);
    let (scheme, omega_dt) = (
        built.world.params().scheme,
        built.world.params().dt * built.world.omega_max(),
    );
    let (s6, h6) = scene::choose_for_tolerance(1e-6);
    assert_eq!(scheme, s6);
    assert!(
        (omega_dt / h6 - 1.0).abs() < 1e-12,
        "ωΔt {omega_dt} vs chosen {h6}"
    );
    // Measure it: error against the RK4 reference over 0.3 s.
    let wp = drape::study::work_precision::WorkPrecision::new(&sc, 0.3);
    let chosen = wp.point(scheme, omega_dt);
    let paper = wp.point(Scheme::Rk4, 0.1);
    assert!(chosen.stable && chosen.error <= 1e-6, "{chosen:?}");
    assert!(
        chosen.evals < paper.evals,
        "auto {chosen:?} vs RK4 at 0.1 {paper:?}"
    );
    // A looser tolerance never costs more.
    let (s3, h3) = scene::choose_for_tolerance(1e-3);
    assert!(s3.evals_per_step() as f64 / h3 <= scheme.evals_per_step() as f64 / omega_dt);
}
