//! Cost of recording to Rerun, as the solver sees it: steps/s of the drum
//! scene with a `RerunSink` attached vs without, measured in one process,
//! interleaved (off, on, on, off, ...) so drifting machine load hits both
//! sides alike. Goal (issue 5): recording on within 15 % of off.
//!
//! `cargo bench --bench rerun_overhead` measures and prints the ratio;
//! `DRAPE_BENCH_STRICT=1` makes a missed goal exit with code 1. Under
//! `cargo test --all-targets` (no `--bench` argument) it runs one short round
//! as a smoke test.

use std::path::{Path, PathBuf};
use std::time::Instant;

use drape::io::rerun::RerunSink;
use drape::run::session::Session;
use drape::run::sink::FrameSink;
use drape::scene::{self, Scene};

/// Slowest acceptable recording-on/off steps/s ratio.
const GOAL: f64 = 0.85;

/// One timed run of `steps` steps, frames at output rate exactly as
/// `Session::run` paces them. Returns (steps/s of the loop, seconds spent in
/// `finish`, frames dropped).
fn timed_run(scene: &Scene, steps: u64, rrd: Option<&Path>) -> (f64, f64, u64) {
    let mut session = Session::new(scene.clone());
    let mut sink = rrd.map(|p| RerunSink::create(p, &session).expect("create the recording"));
    let per = session.steps_per_frame();
    let start = Instant::now();
    let f = session.frame();
    if let Some(s) = &mut sink {
        s.frame(&session, &f).expect("log frame");
    }
    let mut done = 0;
    while done < steps {
        done += session.step_n(per.min(steps - done)).steps;
        let f = session.frame();
        if let Some(s) = &mut sink {
            s.frame(&session, &f).expect("log frame");
        }
    }
    let loop_s = start.elapsed().as_secs_f64();
    let (finish_s, dropped) = match &mut sink {
        Some(s) => {
            let t = Instant::now();
            s.finish(&session).expect("finish the recording");
            (t.elapsed().as_secs_f64(), s.dropped_frames())
        }
        None => (0.0, 0),
    };
    (done as f64 / loop_s, finish_s, dropped)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let bench_mode = std::env::args().any(|a| a == "--bench");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = scene::load(&root.join("scenes/drum.json")).expect("load scenes/drum.json");
    let dir: PathBuf = Path::new(env!("CARGO_TARGET_TMPDIR")).join("rerun_overhead");
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    let rrd = dir.join("drum.rrd");

    if !bench_mode {
        let (sps, _, _) = timed_run(&scene, 200, Some(&rrd));
        assert!(sps > 0.0);
        println!("rerun_overhead: smoke run ok (pass --bench to measure)");
        return;
    }

    // Calibrate: about 1.5 s of stepping per run without recording.
    let (probe_sps, _, _) = timed_run(&scene, 500, None);
    let steps = ((1.5 * probe_sps) as u64).max(1000);
    let rounds = 5;
    let (mut off, mut on) = (Vec::new(), Vec::new());
    let (mut finish_s, mut dropped) = (0.0f64, 0);
    for r in 0..rounds {
        // Alternate the order so neither side always runs second.
        for recording in if r % 2 == 0 { [false, true] } else { [true, false] } {
            let (sps, fin, drop) = timed_run(&scene, steps, recording.then_some(rrd.as_path()));
            if recording {
                on.push(sps);
                finish_s = finish_s.max(fin);
                dropped += drop;
            } else {
                off.push(sps);
            }
        }
    }
    let range = |v: &[f64]| {
        let (lo, hi) = v
            .iter()
            .fold((f64::MAX, 0.0f64), |(lo, hi), &x| (lo.min(x), hi.max(x)));
        format!("{lo:.0}..{hi:.0}")
    };
    let (r_off, r_on) = (range(&off), range(&on));
    let (m_off, m_on) = (median(&mut off), median(&mut on));
    let ratio = m_on / m_off;
    let per = Session::new(scene.clone()).steps_per_frame();
    println!(
        "rerun_overhead: drum, {steps} steps per run ({per} steps per output frame), {rounds} rounds interleaved"
    );
    println!("  recording off: {m_off:.0} steps/s (median; runs {r_off})");
    println!("  recording on:  {m_on:.0} steps/s (median; runs {r_on}); slowest final flush {finish_s:.3} s");
    println!("  frames dropped by the bounded queue: {dropped}");
    let verdict = if ratio >= GOAL { "goal met" } else { "GOAL MISSED" };
    println!("  ratio on/off = {ratio:.3} ({verdict}: >= {GOAL})");
    if ratio < GOAL && std::env::var_os("DRAPE_BENCH_STRICT").is_some() {
        std::process::exit(1);
    }
}
