//! The sim thread: one plain `std::thread` owns the running [`Session`] and
//! steps it; everything else talks to it by message.
//!
//! Channels, and what a slow party does to them:
//! - **commands in**: a `std::sync::mpsc` channel of [`Command`]s (the closed
//!   set of everything this thread accepts, `command.rs`), each carrying a
//!   `tokio::sync::oneshot` for its reply. The sim thread drains every pending
//!   command before the next chunk, so a command waits at most one chunk (the
//!   steps that fit before the next frame deadline, at most one output
//!   interval). A caller that stops waiting only drops its reply.
//! - **frames out**: a `tokio::sync::watch` holding the latest [`Published`]
//!   frame, encoded once into `Bytes` that every WebSocket client shares
//!   (cloning is a reference count). Latest wins: a client that reads slowly
//!   (or never) just skips frames; the sim thread never waits for anyone.
//! - **stats out**: a second `watch` with the latest [`Stats`], refreshed after
//!   every command and every published frame, so `GET /api/stats` never waits for
//!   the sim thread.
//!
//! Frame schedule while playing: frame k is due at the wall instant
//! t0 + k·P (fixed deadlines, so the rate does not drift). The thread steps in
//! chunks sized from the measured cost of a step so that a chunk ends just
//! before the next deadline, publishes the frame when it is due (never late
//! by more than about half a step, unless the OS preempted the thread), and
//! skips the deadlines it missed instead of bunching frames up. Guard and
//! recording stay at the scene's output rate in simulated time (every
//! `steps_per_frame` steps): chunks never cross such a point.
//!
//! - **flow slice out** (scenes with a fluid only): a third `watch` with the
//!   latest [`FlowSlice`], the flow speed on the fluid box's mid-y plane,
//!   sampled on the sim thread when a frame is published and at least
//!   [`FLOW_SLICE_PERIOD`] of wall time has passed since the last sample
//!   (and at once after a command: load, reset, step, pause). Scenes without
//!   a fluid never sample and never touch this watch.
//!
//! Pacing: [`Pacing::Fast`] steps flat out and publishes at P = 1/60 s
//! ([`MAX_PUBLISH_HZ`]). [`Pacing::RealTime`] uses P = one output interval
//! of simulated time (1/fps, at most 60 Hz) and steps only up to the step
//! the frame due next should show, so simulated time follows wall time; when
//! the machine is too slow it runs flat out, still publishes at every
//! deadline, drops debts above [`MAX_LAG`], and
//! [`Stats::keeping_real_time`] turns false. Paused, the thread blocks on the
//! command channel and moves only by `step` commands (manual stepping).
//!
//! This file is the thread's loop, its pacing and its command handling; what
//! the stats measure (and their JSON) is in `stats.rs`, the Rerun recording
//! and live stream the thread feeds in `recorder.rs`.

use std::path::PathBuf;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use bytes::Bytes;
use tokio::sync::{oneshot, watch};

use crate::run::flow_slice::FlowSlice;
use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::serve::command::{Command, Loaded, NewScene, ParamsReply, Reply, SceneInfo, SceneReply, SimClock};
pub use crate::serve::command::{Pacing, RunnerGone, SimError};
use crate::serve::recorder::Recorder;
pub use crate::serve::stats::Stats;
use crate::serve::stats::StatsMeter;
use crate::sim::{Diagnostics, ParamError, ParamsUpdate};

/// Publications per wall second in [`Pacing::Fast`], and the cap in
/// [`Pacing::RealTime`]: no client shows more, so encoding more is waste.
pub const MAX_PUBLISH_HZ: f64 = 60.0;

/// Weight of the newest chunk in the running step-cost estimate.
const COST_SMOOTHING: f64 = 0.25;

/// Share of the time left before a deadline that a chunk of several steps
/// is sized to fill.
const AIM: f64 = 0.75;

/// When real-time pacing falls this far behind, the debt is dropped instead
/// of being caught up in a burst.
pub const MAX_LAG: Duration = Duration::from_millis(100);

/// Least wall time between two flow-slice samples while playing (≤ 10 Hz).
pub const FLOW_SLICE_PERIOD: Duration = Duration::from_millis(100);

/// One output frame as published to every client.
#[derive(Debug, Clone)]
pub struct Published {
    /// Publication counter, 1, 2, …; a reader that sees a jump skipped frames.
    pub seq: u64,
    pub scene_gen: u32,
    pub step: u64,
    pub sim_time: f64,
    /// The wire message (`Frame::encode`), encoded once and shared.
    pub bytes: Bytes,
    /// The compact (kind 2) message, encoded from `bytes` on first use by
    /// the first compact client (off the sim thread), then shared.
    pub compact: std::sync::OnceLock<Bytes>,
    /// The packed (kind 3) message, likewise encoded once on first use.
    pub packed: std::sync::OnceLock<Bytes>,
}

impl Published {
    /// The compact (kind 2) message of this frame, encoded once.
    pub fn compact_bytes(&self) -> Bytes {
        self.compact
            .get_or_init(|| Bytes::from(crate::run::frame::compact_of(&self.bytes).unwrap_or_default()))
            .clone()
    }

    /// The packed (kind 3) message of this frame, encoded once.
    pub fn packed_bytes(&self) -> Bytes {
        self.packed
            .get_or_init(|| {
                let d = crate::run::frame::decode(&self.bytes).ok();
                Bytes::from(
                    d.map(|d| {
                        crate::run::frame::encode_packed(d.scene_gen, d.step, d.sim_time, &d.positions)
                    })
                    .unwrap_or_default(),
                )
            })
            .clone()
    }
}

/// How to start the runner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunnerOptions {
    /// Start playing (true) or paused for manual stepping (false).
    pub running: bool,
    pub pacing: Pacing,
}

impl Default for RunnerOptions {
    fn default() -> Self {
        Self {
            running: true,
            pacing: Pacing::RealTime,
        }
    }
}

/// The async side's handle to the sim thread. Cheap to clone; the thread
/// ends when the last handle is dropped or [`Runner::shutdown`] is called.
#[derive(Debug, Clone)]
pub struct Runner {
    commands: mpsc::Sender<Command>,
    frames: watch::Receiver<Arc<Published>>,
    stats: watch::Receiver<Stats>,
    flow: watch::Receiver<Option<Arc<FlowSlice>>>,
    thread: Arc<std::sync::Mutex<Option<std::thread::JoinHandle<()>>>>,
}

impl Runner {
    /// Starts the sim thread with `session` and publishes its first frame.
    pub fn spawn(mut session: Session, opts: RunnerOptions) -> Self {
        let first = Arc::new(Published {
            seq: 0,
            scene_gen: session.scene_gen,
            step: session.world.state.step,
            sim_time: session.world.state.t,
            bytes: Bytes::from(session.frame().encode()),
            compact: Default::default(),
            packed: Default::default(),
        });
        let (frames_tx, frames) = watch::channel(first);
        let stats0 = Stats::of(&mut session, opts.running, opts.pacing);
        let (stats_tx, stats) = watch::channel(stats0);
        let (flow_tx, flow) = watch::channel(None);
        let (commands, rx) = mpsc::channel::<Command>();
        let info = Arc::new(SceneInfo::of(&session));
        let thread = std::thread::Builder::new()
            .name("drape-sim".into())
            .spawn(move || {
                // The `Sim` is built here so that nothing it owns (a Rerun
                // stream, later) ever has to cross threads.
                let now = Instant::now();
                let meter = StatsMeter::new(now, &session);
                let mut sim = Sim {
                    session,
                    info,
                    running: opts.running,
                    pacing: opts.pacing,
                    frames_tx,
                    stats_tx,
                    flow: FlowState {
                        tx: flow_tx,
                        last: None,
                        at: None,
                        count: 0,
                        cost_s: 0.0,
                    },
                    seq: 0,
                    started: now,
                    sched: Schedule::new(now, 0, 1.0 / MAX_PUBLISH_HZ),
                    step_cost: None,
                    since_output: 0,
                    meter,
                    recorder: Recorder::default(),
                    quit: false,
                };
                sim.reschedule();
                sim.publish_now();
                sim.refresh_stats();
                sim.run(rx);
            })
            .expect("the OS refused to start the sim thread");
        Self {
            commands,
            frames,
            stats,
            flow,
            thread: Arc::new(std::sync::Mutex::new(Some(thread))),
        }
    }

    /// Sends the command `make` builds around a reply sender and waits for
    /// the reply, e.g. `runner.request(Command::Scene)` or
    /// `runner.request(|r| Command::Step(10, r))`.
    pub async fn request<T>(&self, make: impl FnOnce(Reply<T>) -> Command) -> Result<T, RunnerGone> {
        let (tx, rx) = oneshot::channel();
        self.commands.send(make(tx)).map_err(|_| RunnerGone)?;
        rx.await.map_err(|_| RunnerGone)
    }

    /// A receiver of the latest published frame.
    pub fn frames(&self) -> watch::Receiver<Arc<Published>> {
        self.frames.clone()
    }

    /// A receiver of the latest flow slice: `None` while the scene has no
    /// fluid (and then it never changes).
    pub fn flow_slices(&self) -> watch::Receiver<Option<Arc<FlowSlice>>> {
        self.flow.clone()
    }

    /// A receiver of the latest stats.
    pub fn stats_watch(&self) -> watch::Receiver<Stats> {
        self.stats.clone()
    }

    /// The latest stats, without waiting for the sim thread.
    pub fn stats(&self) -> Stats {
        self.stats.borrow().clone()
    }

    /// Stops the sim thread (finishing any recording) and waits for it.
    /// Blocks for at most one chunk; call it from a blocking context.
    pub fn shutdown(&self) {
        let handle = self.thread.lock().ok().and_then(|mut h| h.take());
        if let Some(h) = handle {
            let _ = self.commands.send(Command::Quit);
            let _ = h.join();
        }
    }
}

/// Fixed wall-clock deadlines: frame k is due at `t0 + k·period`.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    t0: Instant,
    /// Wall seconds between frames.
    period: f64,
    /// Index of the frame due next.
    k: u64,
    /// [`Pacing::RealTime`]: the step count at `t0` (frame k shows step
    /// `step0 + round(k·period/dt)`).
    step0: u64,
}

impl Schedule {
    fn new(t0: Instant, step0: u64, period: f64) -> Self {
        Self {
            t0,
            period,
            k: 1,
            step0,
        }
    }

    fn due(&self) -> Instant {
        self.at(self.k)
    }

    fn at(&self, k: u64) -> Instant {
        self.t0 + Duration::from_secs_f64(k as f64 * self.period)
    }

    /// The step the frame due next should show in real time.
    fn target_step(&self, dt: f64) -> u64 {
        self.step0 + (self.k as f64 * self.period / dt).round() as u64
    }

    /// Moves to the first deadline after `now` (a frame was just published
    /// for the current one); returns how many deadlines were skipped.
    fn advance_past(&mut self, now: Instant) -> u64 {
        let el = now.saturating_duration_since(self.t0).as_secs_f64();
        let next = ((el / self.period).floor() as u64 + 1).max(self.k + 1);
        let missed = next - self.k - 1;
        self.k = next;
        missed
    }
}

/// The flow-slice output of the sim thread.
struct FlowState {
    tx: watch::Sender<Option<Arc<FlowSlice>>>,
    /// (scene_gen, step) of the last sample; `None` when the watch holds none.
    last: Option<(u32, u64)>,
    /// When the last sample was taken.
    at: Option<Instant>,
    count: u64,
    cost_s: f64,
}

/// The state the sim thread owns. Reached only through [`Command`]s.
struct Sim {
    /// The running scene.
    session: Session,
    /// Its fixed description (`GET /api/scene`).
    info: Arc<SceneInfo>,
    running: bool,
    pacing: Pacing,
    frames_tx: watch::Sender<Arc<Published>>,
    stats_tx: watch::Sender<Stats>,
    flow: FlowState,
    seq: u64,
    started: Instant,
    /// When the next frames are due.
    sched: Schedule,
    /// Running estimate of the wall time of one step, s (`None` until a
    /// chunk was measured; reset whenever the scene or Δt changes).
    step_cost: Option<f64>,
    /// Steps since the last output point (guard and recording).
    since_output: u64,
    /// Rates, frame punctuality and the stages, for the stats.
    meter: StatsMeter,
    /// The Rerun recording and live stream.
    recorder: Recorder,
    quit: bool,
}

impl std::fmt::Debug for Sim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sim")
            .field("scene", &self.session.scene.name)
            .field("running", &self.running)
            .field("pacing", &self.pacing)
            .finish_non_exhaustive()
    }
}

impl Sim {
    /// The thread's loop: every pending command first, then one chunk of
    /// steps or a due frame; waits for commands only when there is nothing
    /// to step.
    fn run(&mut self, rx: mpsc::Receiver<Command>) {
        use mpsc::RecvTimeoutError::{Disconnected, Timeout};
        while !self.quit {
            if !self.running {
                // Paused: nothing to do until someone asks.
                match rx.recv() {
                    Ok(cmd) => self.handle(cmd),
                    Err(_) => break,
                }
                continue;
            }
            match rx.try_recv() {
                Ok(cmd) => {
                    self.handle(cmd);
                    continue;
                }
                Err(mpsc::TryRecvError::Disconnected) => break,
                Err(mpsc::TryRecvError::Empty) => {}
            }
            let wait = self.advance();
            if !wait.is_zero() {
                match rx.recv_timeout(wait) {
                    Ok(cmd) => self.handle(cmd),
                    Err(Timeout) => {}
                    Err(Disconnected) => break,
                }
            }
        }
        self.recorder.close(&self.session);
    }

    /// Runs one command between two chunks of steps. The stats watch is
    /// refreshed before the reply goes out, so a caller that reads
    /// `GET /api/stats` after its answer sees the change.
    fn handle(&mut self, cmd: Command) {
        /// Refreshes the stats, then answers (a caller that went away only
        /// loses its answer).
        fn answer<T>(sim: &mut Sim, reply: Reply<T>, value: T) {
            sim.refresh_stats();
            let _ = reply.send(value);
        }
        match cmd {
            Command::Scene(r) => {
                let v = self.scene_reply();
                answer(self, r, v);
            }
            Command::Params(r) => {
                let v = self.params_reply();
                answer(self, r, v);
            }
            Command::SetParams(up, r) => {
                let v = self.set_params(&up);
                answer(self, r, v);
            }
            Command::Play(pacing, r) => {
                let v = self.play(pacing);
                answer(self, r, v);
            }
            Command::Pause(r) => {
                self.pause();
                answer(self, r, ());
            }
            Command::Reset(r) => {
                self.reset();
                answer(self, r, ());
            }
            Command::Step(n, r) => {
                let v = self.step(n);
                answer(self, r, v);
            }
            Command::Load(new, r) => {
                let recording_stopped = self.load(*new);
                let scene = self.scene_reply();
                answer(
                    self,
                    r,
                    Loaded {
                        scene,
                        recording_stopped,
                    },
                );
            }
            Command::StartRecording(to, max_bytes, r) => {
                let v = self.recorder.start(&self.session, to, max_bytes);
                answer(self, r, v);
            }
            Command::StopRecording(r) => {
                let v = self.recorder.stop(&self.session);
                answer(self, r, v);
            }
            #[cfg(feature = "rerun")]
            Command::StreamRerun(target, status, r) => {
                self.recorder.stream(target, status, &mut self.session);
                answer(self, r, ());
            }
            Command::Clock(r) => {
                let v = self.clock();
                let _ = r.send(v);
            }
            Command::Quit => self.quit = true,
        }
    }

    fn params_reply(&self) -> ParamsReply {
        let w = &self.session.world;
        let scene = &self.session.scene;
        ParamsReply {
            params: w.params(),
            omega_max: w.omega_max(),
            dt_limit: w.dt_limit(),
            step_policy: super::command::live_policy(&self.session),
            scene_policy: crate::scene::StepPolicy::of_scene(scene.dt, scene.scheme, w.omega_max()),
        }
    }

    fn scene_reply(&self) -> SceneReply {
        SceneReply {
            scene_gen: self.session.scene_gen,
            info: self.info.clone(),
            bounds: crate::sim::mesh::bounds_of(&self.session.world.state.x),
            stages: self.session.stages(),
            params: self.params_reply(),
        }
    }

    fn clock(&self) -> SimClock {
        let sched_ns = std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|st| {
                let mut f = st.split_whitespace().map(|v| v.parse::<u64>().ok());
                Some((f.next()??, f.next()??))
            });
        SimClock {
            steps: self.session.world.state.step,
            at: Instant::now(),
            sched_ns,
        }
    }

    /// While playing: publishes the frame if it is due, else steps one chunk
    /// that ends before the deadline. Returns how long to wait before the
    /// next call (zero: call again at once).
    fn advance(&mut self) -> Duration {
        let now = Instant::now();
        let until_due = self.sched.due().saturating_duration_since(now).as_secs_f64();
        let dt = self.session.world.params().dt;
        let step = self.session.world.state.step;
        // Steps wanted before the frame due next (real time), or no limit.
        let wanted = match self.pacing {
            Pacing::Fast => u64::MAX,
            Pacing::RealTime => self.sched.target_step(dt).saturating_sub(step),
        };
        let cost = self.step_cost.unwrap_or(0.0);
        // Due: the deadline has passed, or one more step would end further
        // past it than we are before it now.
        if until_due <= 0.0 || (wanted > 0 && until_due < 0.5 * cost) {
            self.publish_due(now);
            return Duration::ZERO;
        }
        if wanted == 0 {
            // Real time and ahead: sleep (listening for jobs) until due.
            return Duration::from_secs_f64(until_due);
        }
        let per = self.session.steps_per_frame();
        let fit = match self.step_cost {
            // The first chunk of a scene measures the cost with one step.
            None => 1,
            Some(c) => {
                // Aim a long chunk at 3/4 of the time left and the next ones
                // at 3/4 of what is left then, so that an estimate a little
                // too low never makes the frame late by much.
                let fits = until_due / c;
                let aimed = (AIM * fits) as u64;
                if aimed >= 2 { aimed } else { (fits as u64).max(1) }
            }
        };
        let n = fit.min(wanted).min(per.saturating_sub(self.since_output).max(1));
        let t = Instant::now();
        let rep = self.session.step_n(n);
        self.meter.stages.stepped(rep.steps, t.elapsed());
        self.since_output += rep.steps;
        let mut good = rep.stable;
        if good && self.since_output >= per {
            self.output_point();
            good = self.session.world.stable;
        }
        let end = Instant::now();
        if rep.steps > 0 {
            let c = end.duration_since(t).as_secs_f64() / rep.steps as f64;
            self.step_cost = Some(match self.step_cost {
                None => c,
                Some(old) => old + COST_SMOOTHING * (c - old),
            });
        }
        self.meter.measure(end, &self.session);
        if !good {
            // The guard restored the last good state: stop there.
            self.running = false;
            self.meter.stopped();
            self.publish_now();
            self.refresh_stats();
        }
        Duration::ZERO
    }

    /// Every `steps_per_frame` steps (the scene's output rate in simulated
    /// time): the guard, and the frame for the recording.
    fn output_point(&mut self) {
        self.since_output = 0;
        if !self.recorder.wants_frames() {
            self.session.world.check_and_snapshot();
            return;
        }
        // Guard and the frame's diagnostics in one measurement of the state
        // (the strain is not measured twice); no frame once the guard tripped.
        let diag = self.session.world.check_and_diagnose();
        if self.session.world.stable {
            let frame = self.session.frame_with(diag);
            self.recorder.frame(&self.session, &frame);
        }
    }

    /// Publishes the frame due now and moves the schedule on.
    fn publish_due(&mut self, now: Instant) {
        let late = now.saturating_duration_since(self.sched.due()).as_secs_f64();
        let diag = self.session.world.diagnostics();
        let frame = self.session.frame_with(diag);
        self.publish(&frame);
        self.sample_flow(false);
        let missed = self.sched.advance_past(now);
        self.meter
            .frame_published(late, self.step_cost.unwrap_or(0.0), missed);
        if self.pacing == Pacing::RealTime {
            let dt = self.session.world.params().dt;
            let behind = self.sched.target_step(dt).saturating_sub(frame.step) as f64 * dt;
            if behind > MAX_LAG.as_secs_f64() + self.sched.period {
                // Too slow for real time: drop the debt (keep the deadlines'
                // phase) instead of catching up in a burst.
                let k = self.sched.k - 1;
                self.sched = Schedule::new(self.sched.at(k), frame.step, self.sched.period);
            }
        }
        self.refresh_stats_with(diag);
    }

    /// Restarts the frame schedule from now (play, reset, a new scene or Δt)
    /// and forgets the step cost when the work per step may have changed.
    fn reschedule(&mut self) {
        let period = match self.pacing {
            Pacing::Fast => 1.0 / MAX_PUBLISH_HZ,
            Pacing::RealTime => {
                let interval = self.session.steps_per_frame() as f64 * self.session.world.params().dt;
                interval.max(1.0 / MAX_PUBLISH_HZ)
            }
        };
        self.sched = Schedule::new(Instant::now(), self.session.world.state.step, period);
        self.since_output = 0;
    }

    fn restart_clocks(&mut self) {
        self.meter.restart(Instant::now(), &self.session);
        self.reschedule();
    }

    fn publish(&mut self, frame: &Frame) {
        self.seq += 1;
        let p = Published {
            seq: self.seq,
            scene_gen: frame.scene_gen,
            step: frame.step,
            sim_time: frame.sim_time,
            bytes: Bytes::from(frame.encode()),
            compact: Default::default(),
            packed: Default::default(),
        };
        // `send_replace` works with or without receivers and never waits.
        self.frames_tx.send_replace(Arc::new(p));
    }

    /// Publishes (and records) the current state right away.
    fn publish_now(&mut self) {
        let diag = self.session.world.diagnostics();
        let frame = self.session.frame_with(diag);
        self.recorder.frame(&self.session, &frame);
        self.publish(&frame);
        self.sample_flow(true);
    }

    /// Publishes a flow slice of the current state if the scene has a fluid,
    /// the state is not the one sampled last, and (unless `now_anyway`)
    /// [`FLOW_SLICE_PERIOD`] has passed since the last sample. A scene
    /// without a fluid only clears the watch, once.
    fn sample_flow(&mut self, now_anyway: bool) {
        let fl = &mut self.flow;
        if self.session.coupling.is_none() {
            if fl.last.take().is_some() {
                fl.tx.send_replace(None);
            }
            return;
        }
        let key = (self.session.scene_gen, self.session.world.state.step);
        if fl.last == Some(key) {
            return;
        }
        let t = Instant::now();
        if !now_anyway
            && fl
                .at
                .is_some_and(|a| t.saturating_duration_since(a) < FLOW_SLICE_PERIOD)
        {
            return;
        }
        let slice = FlowSlice::sample(&self.session).map(Arc::new);
        fl.cost_s = t.elapsed().as_secs_f64();
        fl.at = Some(t);
        fl.last = Some(key);
        fl.count += 1;
        fl.tx.send_replace(slice);
    }

    fn refresh_stats(&mut self) {
        let diag = self.session.world.diagnostics();
        self.refresh_stats_with(diag);
    }

    fn refresh_stats_with(&mut self, diag: Diagnostics) {
        let w = &self.session.world;
        let s = Stats {
            scene_gen: self.session.scene_gen,
            time: w.state.t,
            steps: w.state.step,
            steps_per_second: self.meter.steps_per_second(self.running),
            diag,
            omega_max: w.omega_max(),
            dt: w.params().dt,
            dt_limit: w.dt_limit(),
            step_policy: super::command::live_policy(&self.session),
            stable: w.stable,
            trip: self.trip_text(),
            running: self.running,
            pacing: self.pacing,
            real_time_factor: self.meter.real_time_factor,
            keeping_real_time: self.meter.keeping_real_time,
            uptime_s: self.started.elapsed().as_secs_f64(),
            frames_published: self.seq,
            frames_missed: self.meter.frames_missed,
            frame_late_max_s: self.meter.frame_late_max_s(),
            frames_late: self.meter.frames_late,
            step_cost_s: self.step_cost.unwrap_or(0.0),
            flow_slices: self.flow.count,
            flow_slice_cost_s: self.flow.cost_s,
            recording: self.recorder.path(),
            record_error: self.recorder.error.clone(),
            record_stopped: self.recorder.stopped.clone(),
            collision: self.meter.stages.collision(&self.session),
            step_split: self.meter.stages.split(&self.session),
        };
        self.stats_tx.send_replace(s);
    }

    /// Why the guard stopped the scene, naming it (`None` while stable).
    fn trip_text(&self) -> Option<String> {
        let t = self.session.world.trip?;
        Some(format!("scene {}: {t}", self.session.scene.name))
    }

    /// Starts (or keeps) playing, optionally switching the pacing.
    fn play(&mut self, pacing: Option<Pacing>) -> Result<(), SimError> {
        if let Some(t) = self.trip_text() {
            return Err(SimError::Unstable(t));
        }
        if let Some(p) = pacing {
            self.pacing = p;
        }
        if !self.running {
            self.running = true;
            self.meter.resumed();
        }
        self.restart_clocks();
        Ok(())
    }

    fn pause(&mut self) {
        self.running = false;
        self.meter.stopped();
        self.publish_now();
    }

    /// Manual stepping: `n` steps now, then a frame.
    fn step(&mut self, n: u64) -> Result<u64, SimError> {
        if let Some(t) = self.trip_text() {
            return Err(SimError::Unstable(t));
        }
        let t = Instant::now();
        let stages = &mut self.meter.stages;
        // Paused, the step is a window of its own (its cost, not a share
        // averaged over the pause before it); playing, it joins the window.
        let alone = !self.running;
        if alone {
            stages.restart_window(t, &self.session);
        }
        let rep = self.session.step_n(n);
        stages.stepped(rep.steps, t.elapsed());
        if alone {
            stages.close_window(Instant::now(), &self.session);
        } else {
            stages.tick(Instant::now(), &self.session);
        }
        self.session.world.check_and_snapshot();
        self.since_output = 0;
        if !self.session.world.stable {
            self.running = false;
        }
        self.publish_now();
        Ok(rep.steps)
    }

    /// Back to t = 0 with the current parameters; the guard is re-armed.
    fn reset(&mut self) {
        self.session.reset();
        self.meter.new_scene(&self.session);
        self.restart_clocks();
        self.publish_now();
    }

    /// Validates and applies a parameter change between two steps.
    fn set_params(&mut self, up: &ParamsUpdate) -> Result<ParamsReply, ParamError> {
        let p = self.session.world.apply_params(up)?;
        self.recorder.params(&p, &self.session);
        // Δt sets the real-time period; the scheme and k the cost of a step.
        self.step_cost = None;
        self.reschedule();
        Ok(self.params_reply())
    }

    /// Replaces the running scene (built off-thread by the caller). Any
    /// recording of the old scene is finished first; returns its file.
    fn load(&mut self, new: NewScene) -> Option<PathBuf> {
        let NewScene { mut session, info } = new;
        let finished = self.recorder.finish(&self.session).ok().flatten();
        session.scene_gen = self.session.scene_gen.wrapping_add(1);
        self.session = session;
        self.info = info;
        self.meter.new_scene(&self.session);
        self.recorder.new_scene(&self.session);
        self.step_cost = None;
        self.restart_clocks();
        self.publish_now();
        finished
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: f64 = 1.0 / 60.0;

    fn at(t0: Instant, s: f64) -> Instant {
        t0 + Duration::from_secs_f64(s)
    }

    /// Deadlines stay on the grid t0 + k·P whatever happened before: a late
    /// frame does not push the next ones, missed deadlines are skipped and
    /// counted, an early frame does not publish twice for one deadline.
    #[test]
    fn schedule_keeps_fixed_deadlines() {
        let t0 = Instant::now();
        let mut s = Schedule::new(t0, 0, P);
        assert_eq!(s.due(), at(t0, P));
        // Published 3 ms late: the next deadline is still 2P.
        assert_eq!(s.advance_past(at(t0, P + 0.003)), 0);
        assert_eq!((s.k, s.due()), (2, at(t0, 2.0 * P)));
        // Busy until 5.5 P: the frame for deadline 2 went out then; 3, 4 and
        // 5 are skipped, 6 is next.
        assert_eq!(s.advance_past(at(t0, 5.5 * P)), 3);
        assert_eq!(s.due(), at(t0, 6.0 * P));
        // Published a little early for deadline 6: 7 is next, nothing missed.
        assert_eq!(s.advance_past(at(t0, 5.9 * P)), 0);
        assert_eq!(s.due(), at(t0, 7.0 * P));
        // After many frames the deadline has not drifted.
        for k in 7..10_000u64 {
            s.advance_past(at(t0, k as f64 * P + 1e-4));
        }
        assert_eq!(s.due(), at(t0, 10_000.0 * P));
    }

    /// Real time: frame k shows the step k output intervals after the start.
    #[test]
    fn real_time_targets_follow_the_deadlines() {
        let dt = 1e-3;
        let per = 17;
        let mut s = Schedule::new(Instant::now(), 100, per as f64 * dt);
        assert_eq!(s.target_step(dt), 100 + per);
        s.k = 1000;
        assert_eq!(s.target_step(dt), 100 + 1000 * per);
    }
}
