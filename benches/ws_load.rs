//! WebSocket load: 0, 1, 10 and 50 loopback clients reading the frame
//! stream of the drum scene while the solver runs as fast as it can (fast
//! pacing: frames due every 1/60 s of wall time). Reports frames/s delivered
//! per client (min and median over the clients) and the solver's steps/s as
//! a ratio against zero clients. Goal: 50 clients at 60 fps with the solver
//! slowed by less than 10 %.
//!
//!   cargo bench --no-default-features --bench ws_load
//!   WS_LOAD_SECONDS=3 WS_LOAD_ROUNDS=5 cargo bench --no-default-features --bench ws_load
//!
//! WS_LOAD_WORKERS=N gives the server's tokio runtime N worker threads
//! (default: one per core, as `drape serve`).
//!
//! How it measures, so that it measures the server and not itself:
//! - The server runs as `drape serve` does (a multi-thread tokio runtime, the
//!   sim thread). The clients run on one extra thread with a current-thread
//!   runtime. Each client is a minimal WebSocket reader: it does the
//!   handshake, then parses frame headers and counts the binary messages of
//!   the contract's length (28 + 12 n bytes) without decoding or copying
//!   their payload.
//! - Rounds: every round measures every client count once (in a rotated
//!   order), so a change of load on a shared machine hits all rows alike; a
//!   row's steps ratio is the median over the rounds of its steps/s against
//!   the zero-client measurement of the same round.
//! - Steps/s come from the runner's stats (step count and runner clock
//!   sampled together); CPU time per thread group from
//!   `/proc/self/task/*/schedstat` (Linux), which also tells how long the
//!   sim thread was runnable but waiting for a core.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use drape::serve::command::Command;
use drape::serve::sim_thread::{Pacing, RunnerOptions, Stats};
use drape::serve::{self, Config};

const CLIENTS: [usize; 4] = [0, 1, 10, 50];
const WARM_UP: Duration = Duration::from_millis(500);

/// Counts complete binary messages in a server-to-client WebSocket byte
/// stream (RFC 6455 framing, unmasked) without keeping their payload.
struct FrameCounter {
    /// Payload bytes still to skip in the current frame.
    skip: u64,
    /// The current frame is the last of a binary message (count it when its
    /// payload is through).
    ends_binary: bool,
    /// Bytes of a frame header seen so far.
    head: Vec<u8>,
    /// The message being continued is binary.
    in_binary: bool,
    /// Payload bytes of the binary message so far.
    msg_len: u64,
    /// Expected binary message length.
    expect: u64,
    count: Arc<AtomicU64>,
    closed: bool,
}

impl FrameCounter {
    fn new(expect: u64, count: Arc<AtomicU64>) -> Self {
        Self {
            skip: 0,
            ends_binary: false,
            head: Vec::with_capacity(14),
            in_binary: false,
            msg_len: 0,
            expect,
            count,
            closed: false,
        }
    }

    fn header_len(h: &[u8]) -> Option<usize> {
        if h.len() < 2 {
            return None;
        }
        let ext = match h[1] & 0x7f {
            126 => 2,
            127 => 8,
            _ => 0,
        };
        let mask = if h[1] & 0x80 != 0 { 4 } else { 0 };
        Some(2 + ext + mask)
    }

    fn feed(&mut self, mut data: &[u8]) {
        while !data.is_empty() {
            if self.skip > 0 {
                let k = (self.skip.min(data.len() as u64)) as usize;
                self.skip -= k as u64;
                data = &data[k..];
                if self.skip == 0 {
                    self.frame_done();
                }
                continue;
            }
            self.head.push(data[0]);
            data = &data[1..];
            if Self::header_len(&self.head) != Some(self.head.len()) {
                continue;
            }
            let h = std::mem::take(&mut self.head);
            assert_eq!(h[1] & 0x80, 0, "server frames are not masked");
            let len = match h[1] & 0x7f {
                126 => u64::from(u16::from_be_bytes([h[2], h[3]])),
                127 => u64::from_be_bytes(h[2..10].try_into().expect("8 bytes")),
                l => u64::from(l),
            };
            let (fin, opcode) = (h[0] & 0x80 != 0, h[0] & 0x0f);
            match opcode {
                2 => {
                    self.in_binary = true;
                    self.msg_len = 0;
                }
                0 => {}
                1 => self.in_binary = false,
                8 => self.closed = true,
                // Control frames may come between the fragments of a message.
                _ => {}
            }
            let binary = self.in_binary && (opcode == 2 || opcode == 0);
            if binary {
                self.msg_len += len;
            }
            self.ends_binary = binary && fin;
            self.skip = len;
            self.head = h;
            self.head.clear();
            if len == 0 {
                self.frame_done();
            }
        }
    }

    fn frame_done(&mut self) {
        if self.ends_binary {
            assert_eq!(
                self.msg_len, self.expect,
                "a positions frame of the contract's length"
            );
            self.count.fetch_add(1, Ordering::Relaxed);
            self.ends_binary = false;
            self.in_binary = false;
        }
    }
}

/// One reading client: handshake, then count frames until the runtime stops.
async fn client(addr: SocketAddr, expect: u64, count: Arc<AtomicU64>) {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    let req = format!(
        "GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: ZHJhcGUtd3MtbG9hZC1iZW5jaA==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    );
    s.write_all(req.as_bytes()).await.expect("handshake request");
    let mut buf = vec![0u8; 256 * 1024];
    let mut have = 0;
    let body_at = loop {
        let n = s.read(&mut buf[have..]).await.expect("handshake answer");
        assert!(n > 0, "server closed during the handshake");
        have += n;
        if let Some(i) = buf[..have].windows(4).position(|w| w == b"\r\n\r\n") {
            break i + 4;
        }
    };
    assert!(
        buf.starts_with(b"HTTP/1.1 101"),
        "upgrade refused: {}",
        String::from_utf8_lossy(&buf[..body_at])
    );
    let mut counter = FrameCounter::new(expect, count);
    counter.feed(&buf[body_at..have]);
    while !counter.closed {
        match s.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => counter.feed(&buf[..n]),
        }
    }
}

/// CPU time (running, waiting for a core) per thread name, ns, from
/// `/proc/self/task/*/schedstat` (empty where that does not exist).
fn thread_times() -> HashMap<String, (u64, u64)> {
    let mut out: HashMap<String, (u64, u64)> = HashMap::new();
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    for e in dir.flatten() {
        let p = e.path();
        let (Ok(comm), Ok(st)) = (
            std::fs::read_to_string(p.join("comm")),
            std::fs::read_to_string(p.join("schedstat")),
        ) else {
            continue;
        };
        let mut f = st.split_whitespace().map(|v| v.parse::<u64>().unwrap_or(0));
        let (run, wait) = (f.next().unwrap_or(0), f.next().unwrap_or(0));
        let slot = out.entry(comm.trim().to_string()).or_default();
        slot.0 += run;
        slot.1 += wait;
    }
    out
}

struct Sample {
    clients: usize,
    steps_per_s: f64,
    published_per_s: f64,
    fps: Vec<f64>,
    frames_missed: u64,
    /// Frames later than one step after their deadline, and all frames.
    frames_late: u64,
    frames: u64,
    late_max_ms: f64,
    /// Share of one core over the window: sim thread, server workers, clients.
    cpu: [f64; 3],
    /// Share of the window the sim thread was runnable but not running.
    sim_wait: f64,
    /// Steps per second of the window less the sim thread's wait for a core.
    steps_per_uncontended_s: f64,
}

fn delta(a: &HashMap<String, (u64, u64)>, b: &HashMap<String, (u64, u64)>, name: &str) -> (f64, f64) {
    let x = a.get(name).copied().unwrap_or_default();
    let y = b.get(name).copied().unwrap_or_default();
    (y.0.saturating_sub(x.0) as f64, y.1.saturating_sub(x.1) as f64)
}

fn measure(server: &serve::Server, n: usize, expect: u64, window: Duration) -> Sample {
    let counters: Vec<Arc<AtomicU64>> = (0..n).map(|_| Arc::new(AtomicU64::new(0))).collect();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let addr = server.addr;
    let cs = counters.clone();
    let clients = std::thread::Builder::new()
        .name("ws-clients".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("client runtime");
            rt.block_on(async move {
                for c in cs {
                    tokio::spawn(client(addr, expect, c));
                }
                ready_tx.send(()).expect("main thread waits");
                let _ = stop_rx.wait_for(|s| *s).await;
            });
            // Dropping the runtime drops every client and closes its socket.
        })
        .expect("client thread");
    ready_rx.recv().expect("clients started");
    std::thread::sleep(WARM_UP);
    let before: Vec<u64> = counters.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    let (t0, s0, c0) = (Instant::now(), server.runner.stats(), thread_times());
    let mut late_max: f64 = 0.0;
    let end = t0 + window;
    while Instant::now() < end {
        std::thread::sleep(Duration::from_millis(200).min(end.saturating_duration_since(Instant::now())));
        late_max = late_max.max(server.runner.stats().frame_late_max_s);
    }
    let (s1, c1) = (server.runner.stats(), thread_times());
    let el = t0.elapsed().as_secs_f64();
    let fps: Vec<f64> = counters
        .iter()
        .zip(&before)
        .map(|(c, b)| (c.load(Ordering::Relaxed) - b) as f64 / el)
        .collect();
    stop_tx.send_replace(true);
    clients.join().expect("client thread");
    let rate = |f: fn(&Stats) -> u64| (f(&s1) - f(&s0)) as f64 / (s1.uptime_s - s0.uptime_s);
    let ns = el * 1e9;
    let (sim_run, sim_wait) = delta(&c0, &c1, "drape-sim");
    let (srv, _) = delta(&c0, &c1, "drape-server");
    let (cli, _) = delta(&c0, &c1, "ws-clients");
    let steps_per_s = rate(|s| s.steps);
    Sample {
        clients: n,
        steps_per_s,
        steps_per_uncontended_s: steps_per_s * ns / (ns - sim_wait).max(1.0),
        published_per_s: rate(|s| s.frames_published),
        fps,
        frames_missed: s1.frames_missed - s0.frames_missed,
        frames_late: s1.frames_late - s0.frames_late,
        frames: s1.frames_published - s0.frames_published,
        late_max_ms: late_max * 1e3,
        cpu: [sim_run / ns, srv / ns, cli / ns],
        sim_wait: sim_wait / ns,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

fn env_num(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Bytes per frame of the two frame kinds (kind 1 f32, kind 2 compact) on
/// the drum and a 128 × 128-cell cloth, after some steps so the cloth has
/// moved; printed as a table before the load measurement.
fn frame_bytes(root: &Path) {
    use drape::run::frame;
    use drape::run::session::Session;
    let cloth = serde_json::json!({
        "name": "cloth128",
        "mesh": {"kind": "grid", "size": [1.0, 1.0], "cells": [128, 128]},
        "material": {"model": "fabric", "k": 500, "m": 0.001},
        "pin": {"edge": "top"},
        "drive": {"gravity": [0, 0, -9.81]},
        "integrator": {"scheme": "verlet", "dt": "auto"},
        "output": {"fps": 60}
    });
    let scenes = [
        (
            "drum",
            drape::scene::load(&root.join("scenes/drum.json")).expect("drum"),
        ),
        (
            "cloth 128x128",
            drape::scene::from_value(cloth, "cloth128", root).expect("cloth"),
        ),
    ];
    println!("| scene | vertices | kind 1 (f32) bytes | kind 2 (compact) bytes | ratio |");
    println!("|---|---|---|---|---|");
    for (name, scene) in scenes {
        let mut s = Session::new(scene);
        s.step_n(50);
        let f = s.frame();
        let (k1, k2) = (
            f.encode().len(),
            frame::encode_compact(0, 0, 0.0, &f.positions).len(),
        );
        println!(
            "| {name} | {} | {k1} | {k2} | {:.2} |",
            f.n_verts(),
            k1 as f64 / k2 as f64
        );
    }
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else to parse.
    frame_bytes(Path::new(env!("CARGO_MANIFEST_DIR")));
    let seconds = env_num("WS_LOAD_SECONDS", 2.0);
    let rounds = env_num("WS_LOAD_ROUNDS", 4.0).max(1.0) as usize;
    let window = Duration::from_secs_f64(seconds);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The server's runtime as `drape serve` builds it (one worker per core),
    // unless WS_LOAD_WORKERS says how many.
    let mut builder = tokio::runtime::Builder::new_multi_thread();
    let workers = env_num("WS_LOAD_WORKERS", 0.0) as usize;
    if workers > 0 {
        builder.worker_threads(workers);
    }
    let rt = builder
        .enable_all()
        .thread_name("drape-server")
        .build()
        .expect("runtime");
    let mut cfg = Config::new(root.join("scenes"), root.join("scenes/drum.json"));
    cfg.runner = RunnerOptions {
        running: true,
        pacing: Pacing::Fast,
    };
    let server = rt.block_on(serve::spawn(cfg)).expect("server starts");
    let n_verts = rt
        .block_on(server.runner.request(Command::Scene))
        .expect("runner")
        .info
        .n_verts;
    let expect = (28 + 12 * n_verts) as u64;
    std::thread::sleep(Duration::from_millis(500));

    let mut samples: Vec<Vec<Sample>> = (0..CLIENTS.len()).map(|_| Vec::new()).collect();
    for r in 0..rounds {
        for j in 0..CLIENTS.len() {
            let i = (j + r) % CLIENTS.len();
            samples[i].push(measure(&server, CLIENTS[i], expect, window));
        }
    }

    println!(
        "ws_load: drum ({n_verts} vertices, {expect}-byte frames), fast pacing, {rounds} rounds × \
         {seconds} s per client count, {} cores, server runtime with {} workers",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        rt.metrics().num_workers()
    );
    println!(
        "{:>7} {:>8} {:>11} {:>8} {:>11} {:>8} {:>10} {:>9} {:>10} {:>6} {:>7} {:>7} {:>7} {:>8}",
        "clients",
        "steps/s",
        "steps ratio",
        "w/o wait",
        "published/s",
        "fps min",
        "fps median",
        "late max",
        "late/all",
        "missed",
        "cpu sim",
        "cpu srv",
        "cpu cli",
        "sim wait"
    );
    let base: Vec<f64> = samples[0].iter().map(|s| s.steps_per_s).collect();
    let base_free: Vec<f64> = samples[0].iter().map(|s| s.steps_per_uncontended_s).collect();
    for row in &samples {
        let ratio = median(row.iter().zip(&base).map(|(s, b)| s.steps_per_s / b).collect());
        let ratio_free = median(
            row.iter()
                .zip(&base_free)
                .map(|(s, b)| s.steps_per_uncontended_s / b)
                .collect(),
        );
        let all_fps: Vec<f64> = row.iter().flat_map(|s| s.fps.iter().copied()).collect();
        let fps_min = all_fps.iter().copied().fold(f64::INFINITY, f64::min);
        let (fmin, fmed) = if all_fps.is_empty() {
            ("-".to_string(), "-".to_string())
        } else {
            (format!("{fps_min:.1}"), format!("{:.1}", median(all_fps)))
        };
        let med = |f: fn(&Sample) -> f64| median(row.iter().map(f).collect());
        println!(
            "{:>7} {:>8.0} {:>11.3} {:>8.3} {:>11.1} {:>8} {:>10} {:>6.1} ms {:>10} {:>6} {:>6.0}% {:>6.0}% {:>6.0}% {:>7.1}%",
            row[0].clients,
            med(|s| s.steps_per_s),
            ratio,
            ratio_free,
            med(|s| s.published_per_s),
            fmin,
            fmed,
            row.iter().map(|s| s.late_max_ms).fold(0.0, f64::max),
            format!(
                "{}/{}",
                row.iter().map(|s| s.frames_late).sum::<u64>(),
                row.iter().map(|s| s.frames).sum::<u64>()
            ),
            row.iter().map(|s| s.frames_missed).sum::<u64>(),
            100.0 * med(|s| s.cpu[0]),
            100.0 * med(|s| s.cpu[1]),
            100.0 * med(|s| s.cpu[2]),
            100.0 * med(|s| s.sim_wait),
        );
    }
    println!(
        "steps ratio: median over rounds of steps/s against zero clients in the same round \
         (zero-client rounds: {:.0?} steps/s); w/o wait: the same with the time the sim thread \
         waited for a core left out (CPU contention); fps over all clients of all rounds; late \
         max: worst frame lateness against its 1/60 s deadline; late/all: frames published more \
         than one step after their deadline; missed: deadlines without a frame; cpu: share of \
         one core (sim thread, server runtime, bench clients); sim wait: sim thread runnable but \
         not running",
        base
    );
    rt.block_on(server.shutdown()).expect("shutdown");
}
