//! WebSocket load: 0, 1, 10 and 50 loopback clients reading the frame
//! stream of the drum scene while the solver runs as fast as it can.
//! Reports frames/s delivered per client and the solver's steps/s, both as
//! ratios against the zero-client run. Goal: 50 clients at 60 fps with the
//! solver slowed by less than 10 %.
//!
//!   cargo bench --bench ws_load                 # 3 s per configuration
//!   WS_LOAD_SECONDS=10 cargo bench --bench ws_load
//!
//! Frames are published at most `runner::MAX_PUBLISH_HZ` (60) times per wall
//! second, so 60 frames/s per client is the ceiling.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::Message;

use drape::runner::{Pacing, RunnerOptions};
use drape::server::{self, Config, Server};

const CLIENTS: [usize; 4] = [0, 1, 10, 50];

struct Row {
    clients: usize,
    steps_per_s: f64,
    published_per_s: f64,
    fps_mean: f64,
    fps_min: f64,
}

/// Solver steps and published frames per second over `window`, from the
/// runner's own clock.
async fn solver_rate(server: &Server, window: Duration) -> (f64, f64) {
    let a = server.runner.stats();
    tokio::time::sleep(window).await;
    let b = server.runner.stats();
    let el = b.uptime_s - a.uptime_s;
    (
        (b.steps - a.steps) as f64 / el,
        (b.frames_published - a.frames_published) as f64 / el,
    )
}

async fn measure(server: &Server, n: usize, window: Duration) -> Row {
    let stop = Arc::new(AtomicBool::new(false));
    let counters: Vec<Arc<AtomicU64>> = (0..n).map(|_| Arc::new(AtomicU64::new(0))).collect();
    let mut tasks = Vec::new();
    for c in &counters {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server.addr))
            .await
            .expect("connect");
        let (c, stop) = (c.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
                    Ok(Some(Ok(Message::Binary(b)))) => {
                        // Decode like a real client would.
                        let d = drape::frame::decode(&b).expect("valid frame");
                        std::hint::black_box(d.positions.len());
                        c.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(Some(Ok(_))) | Err(_) => {}
                    Ok(None) | Ok(Some(Err(_))) => break,
                }
            }
            let _ = ws.close(None).await;
        }));
    }
    // Warm up: every client has its first frame, buffers settle.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before: Vec<u64> = counters.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    let t0 = Instant::now();
    let (steps_per_s, published_per_s) = solver_rate(server, window).await;
    let el = t0.elapsed().as_secs_f64();
    let fps: Vec<f64> = counters
        .iter()
        .zip(&before)
        .map(|(c, b)| (c.load(Ordering::Relaxed) - b) as f64 / el)
        .collect();
    stop.store(true, Ordering::Relaxed);
    for t in tasks {
        let _ = t.await;
    }
    let fps_mean = if fps.is_empty() {
        0.0
    } else {
        fps.iter().sum::<f64>() / fps.len() as f64
    };
    let fps_min = fps.iter().cloned().fold(f64::INFINITY, f64::min);
    Row {
        clients: n,
        steps_per_s,
        published_per_s,
        fps_mean,
        fps_min: if fps.is_empty() { 0.0 } else { fps_min },
    }
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else to parse.
    let seconds: f64 = std::env::var("WS_LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let window = Duration::from_secs_f64(seconds);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let mut cfg = Config::new(root.join("scenes"), root.join("scenes/drum.json"));
        cfg.runner = RunnerOptions {
            running: true,
            pacing: Pacing::Fast,
        };
        let server = server::spawn(cfg).await.expect("server starts");
        let mut rows = Vec::new();
        for n in CLIENTS {
            rows.push(measure(&server, n, window).await);
        }
        // The zero-client baseline once more, so drift on a shared machine shows.
        let again = measure(&server, 0, window).await;
        let base = (rows[0].steps_per_s + again.steps_per_s) / 2.0;
        let n_verts = server
            .runner
            .call(|sim| sim.session.world.n_verts())
            .await
            .expect("runner");
        println!("ws_load: drum ({n_verts} vertices), fast pacing, {seconds} s per row");
        println!(
            "{:>7} {:>10} {:>12} {:>11} {:>15} {:>13} {:>12}",
            "clients",
            "steps/s",
            "steps ratio",
            "published/s",
            "frames/s/client",
            "min frames/s",
            "frames ratio"
        );
        for r in &rows {
            // Frames delivered per client against frames published (the
            // zero-client rate of frames is the publication rate).
            let frames_ratio = if r.clients == 0 {
                "-".to_string()
            } else {
                format!("{:.3}", r.fps_mean / rows[0].published_per_s.max(1e-9))
            };
            println!(
                "{:>7} {:>10.0} {:>12.3} {:>11.1} {:>15.1} {:>13.1} {:>12}",
                r.clients,
                r.steps_per_s,
                r.steps_per_s / base,
                r.published_per_s,
                r.fps_mean,
                r.fps_min,
                frames_ratio
            );
        }
        println!(
            "baseline drift: zero clients {:.0} steps/s first, {:.0} last",
            rows[0].steps_per_s, again.steps_per_s
        );
        server.shutdown().await.expect("shutdown");
    });
}
