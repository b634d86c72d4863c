//! The live stats: what `GET /api/stats` and the WebSocket `{"type":"stats"}`
//! message report, how the sim thread measures it, and its JSON.
//!
//! The sim thread owns a [`StatsMeter`] (rates over a short window, frame
//! punctuality, and the stages' [`StageMeter`]) and, after every command and
//! every published frame, assembles a [`Stats`] from it and from its own
//! state, then replaces the stats `watch` with it. The async side only reads
//! that watch and shapes it into JSON here ([`stats_json`]), so a stats
//! request never waits for the sim thread.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Instant;

use serde::Serialize;
use serde_json::{Value, json};

use crate::run::collision_report::{CollisionCounts, CollisionReport};
use crate::run::session::Session;
use crate::scene::StepPolicy;
use crate::serve::Inner;
use crate::serve::command::{Pacing, live_policy};
use crate::serve::names::file_name;
use crate::serve::stage_meter::{CollisionStats, StageMeter, StageWindow, StepSplit};
use crate::sim::Diagnostics;

/// Real time counts as kept while the simulated/wall ratio stays above this.
const REAL_TIME_TOLERANCE: f64 = 0.95;

/// Window over which steps/s and the real-time factor are measured, s.
const RATE_WINDOW_S: f64 = 0.5;

/// What `GET /api/stats` reports; refreshed by the sim thread.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub scene_gen: u32,
    /// Simulated time, s.
    pub time: f64,
    pub steps: u64,
    /// Steps per wall second over the last measuring window (0 when paused).
    pub steps_per_second: f64,
    /// Energies of the state at `steps`.
    pub diag: Diagnostics,
    /// ω_max for the current k and m, rad/s.
    pub omega_max: f64,
    pub dt: f64,
    pub dt_limit: f64,
    /// The step the simulation takes now, and why.
    pub step_policy: StepPolicy,
    /// False once the blow-up guard tripped (the last good state is kept).
    pub stable: bool,
    pub trip: Option<String>,
    pub running: bool,
    pub pacing: Pacing,
    /// Simulated seconds per wall second over the last window while playing.
    pub real_time_factor: f64,
    /// False when real-time pacing cannot keep up with wall time.
    pub keeping_real_time: bool,
    /// Wall time since the runner started, s (the clock of `steps_per_second`).
    pub uptime_s: f64,
    /// Frames published so far (all scenes).
    pub frames_published: u64,
    /// Frame deadlines passed without a frame because the thread was busy
    /// past a whole frame period (a step longer than the period, a job, the
    /// OS), so far.
    pub frames_missed: u64,
    /// Largest lateness of a published frame against its deadline over the
    /// last measuring window, s.
    pub frame_late_max_s: f64,
    /// Frames published later than one step after their deadline (the
    /// schedule's own tolerance; beyond it the thread was preempted or a
    /// step took much longer than measured), so far.
    pub frames_late: u64,
    /// The measured wall time of one step (chunk-averaged), s; 0 until measured.
    pub step_cost_s: f64,
    /// Flow slices sampled so far (0 for scenes without a fluid).
    pub flow_slices: u64,
    /// Wall time of the last flow-slice sample on the sim thread, s.
    pub flow_slice_cost_s: f64,
    /// File being recorded to, if any.
    pub recording: Option<PathBuf>,
    /// The last recording error, if the sink failed.
    pub record_error: Option<String>,
    /// Why the last recording stopped by itself (it reached its size cap).
    pub record_stopped: Option<String>,
    /// The collision stage since the scene was loaded or reset, and its last
    /// window (`None`: the scene has no collision stage).
    pub collision: Option<CollisionStats>,
    /// Where the step's wall time went over the last window (`None` until
    /// one closed).
    pub step_split: Option<StepSplit>,
}

impl Stats {
    /// The stats of a session before its runner has measured anything.
    pub(super) fn of(session: &mut Session, running: bool, pacing: Pacing) -> Self {
        let step_policy = live_policy(session);
        let w = &mut session.world;
        let diag = w.diagnostics();
        Stats {
            scene_gen: session.scene_gen,
            time: w.state.t,
            steps: w.state.step,
            steps_per_second: 0.0,
            diag,
            omega_max: w.omega_max(),
            dt: w.params().dt,
            dt_limit: w.dt_limit(),
            step_policy,
            stable: w.stable,
            trip: w.trip.map(|t| t.to_string()),
            running,
            pacing,
            real_time_factor: 0.0,
            keeping_real_time: true,
            uptime_s: 0.0,
            frames_published: 0,
            frames_missed: 0,
            frame_late_max_s: 0.0,
            frames_late: 0,
            step_cost_s: 0.0,
            flow_slices: 0,
            flow_slice_cost_s: 0.0,
            recording: None,
            record_error: None,
            record_stopped: None,
            collision: StageMeter::new(session).collision(session),
            step_split: None,
        }
    }
}

/// What the sim thread measures for the stats: steps/s and the real-time
/// factor over [`RATE_WINDOW_S`], the punctuality of published frames, and
/// the stages' counters ([`StageMeter`]).
#[derive(Debug, Clone)]
pub(super) struct StatsMeter {
    /// Start of the open rate window: instant, step count, simulated time.
    since: Instant,
    steps0: u64,
    sim_t0: f64,
    steps_per_second: f64,
    pub(super) real_time_factor: f64,
    pub(super) keeping_real_time: bool,
    pub(super) frames_missed: u64,
    pub(super) frames_late: u64,
    /// Largest frame lateness in the open / last closed rate window, s.
    late_max: f64,
    late_max_window: f64,
    /// The stages' counters and their last ≈ 1 s (`stats.collision`).
    pub stages: StageMeter,
}

impl StatsMeter {
    pub(super) fn new(now: Instant, session: &Session) -> Self {
        Self {
            since: now,
            steps0: session.world.state.step,
            sim_t0: session.world.state.t,
            steps_per_second: 0.0,
            real_time_factor: 0.0,
            keeping_real_time: true,
            frames_missed: 0,
            frames_late: 0,
            late_max: 0.0,
            late_max_window: 0.0,
            stages: StageMeter::new(session),
        }
    }

    /// A frame went out `late` s after its deadline (late beyond
    /// `tolerance`, s, counts in `frames_late`), and `missed` deadlines
    /// passed without one.
    pub(super) fn frame_published(&mut self, late: f64, tolerance: f64, missed: u64) {
        self.late_max = self.late_max.max(late);
        if late > tolerance {
            self.frames_late += 1;
        }
        self.frames_missed += missed;
    }

    /// After a chunk of steps: lets the stage meter close its window, and
    /// closes the rate window once it spans [`RATE_WINDOW_S`].
    pub(super) fn measure(&mut self, now: Instant, session: &Session) {
        self.stages.tick(now, session);
        let el = now.duration_since(self.since).as_secs_f64();
        if el >= RATE_WINDOW_S {
            let st = &session.world.state;
            self.steps_per_second = (st.step.saturating_sub(self.steps0)) as f64 / el;
            self.real_time_factor = (st.t - self.sim_t0) / el;
            self.keeping_real_time = self.real_time_factor >= REAL_TIME_TOLERANCE;
            self.restart_rate(now, session);
            self.late_max_window = self.late_max;
            self.late_max = 0.0;
        }
    }

    fn restart_rate(&mut self, now: Instant, session: &Session) {
        self.since = now;
        self.steps0 = session.world.state.step;
        self.sim_t0 = session.world.state.t;
    }

    /// Starts the rate and stage windows afresh at `now` (play, reset, a new
    /// scene), so no window spans a pause or two scenes.
    pub(super) fn restart(&mut self, now: Instant, session: &Session) {
        self.restart_rate(now, session);
        self.stages.restart_window(now, session);
    }

    /// A scene was loaded or reset: the stage totals count from here.
    pub(super) fn new_scene(&mut self, session: &Session) {
        self.stages = StageMeter::new(session);
    }

    /// Playing starts: no rate measured yet, real time presumed kept.
    pub(super) fn resumed(&mut self) {
        self.steps_per_second = 0.0;
        self.keeping_real_time = true;
    }

    /// Playing stopped (pause, or the guard tripped).
    pub(super) fn stopped(&mut self) {
        self.steps_per_second = 0.0;
    }

    /// Steps per wall second over the last rate window; 0 when paused.
    pub(super) fn steps_per_second(&self, running: bool) -> f64 {
        if running { self.steps_per_second } else { 0.0 }
    }

    /// Largest frame lateness over the open and the last rate window, s.
    pub(super) fn frame_late_max_s(&self) -> f64 {
        self.late_max_window.max(self.late_max)
    }
}

/// The JSON of `GET /api/stats` (and, with `"type": "stats"`, of the
/// WebSocket stats message): the sim thread's [`Stats`] and the server's own
/// counters (clients, frames sent and skipped, the live Rerun stream).
pub(super) fn stats_json(inner: &Inner, s: &Stats) -> Value {
    let lagging = inner.lagging(inner.runner.frames().borrow().seq);
    json!({
        "scene_gen": s.scene_gen,
        "time": s.time,
        "steps": s.steps,
        "steps_per_second": s.steps_per_second,
        "energy": {"kinetic": s.diag.kinetic, "potential": s.diag.potential, "total": s.diag.total},
        "energy_rel_drift": s.diag.energy_rel_drift,
        "max_strain": s.diag.max_strain,
        "omega_max": s.omega_max,
        "dt": s.dt,
        "dt_limit": s.dt_limit,
        "omega_dt": s.omega_max * s.dt,
        "step_policy": step_policy_json(&s.step_policy),
        "stable": s.stable,
        "trip": s.trip,
        "running": s.running,
        "pacing": s.pacing.name(),
        "real_time_factor": s.real_time_factor,
        "keeping_real_time": s.keeping_real_time,
        "uptime_s": s.uptime_s,
        "frames_published": s.frames_published,
        "clients": inner.clients.load(Ordering::Relaxed),
        "frames_sent": inner.frames_sent.load(Ordering::Relaxed),
        "frames_skipped": inner.frames_skipped.load(Ordering::Relaxed),
        "flow_slices": s.flow_slices,
        "flow_slice_cost_s": s.flow_slice_cost_s,
        "clients_lagging": lagging.0,
        "max_frames_behind": lagging.1,
        "recording": s.recording.as_deref().map(file_name),
        "record_error": s.record_error,
        "record_stopped": s.record_stopped,
        "rerun_live": live_json(inner),
        "collision": s.collision.as_ref().map(collision_json),
        "step_split": s.step_split.as_ref().map(step_split_json),
    })
}

/// `rerun_live` in `GET /api/stats`: `null` without `--rerun-connect`, else
/// `{"url", "state", "error", "streams", "frames_sent", "frames_dropped"}`
/// (`state`: connecting, streaming, unreachable, lost or closed; `error`:
/// why it is unreachable or lost).
fn live_json(inner: &Inner) -> Value {
    #[cfg(feature = "rerun")]
    if let Some(status) = &inner.rerun_live {
        let r = status.report();
        return json!({
            "url": r.url,
            "state": r.state.name(),
            "error": r.error,
            "streams": r.streams,
            "frames_sent": r.frames_sent,
            "frames_dropped": r.frames_dropped,
        });
    }
    #[cfg(not(feature = "rerun"))]
    let _ = &inner.rerun_live;
    Value::Null
}

/// `step_policy` (of the stats, and of `GET /api/params`): the scheme and
/// ωΔt the simulation steps with, why (one line), the tolerance of scheme
/// `"auto"` (null otherwise) and what chose it (`"auto"`, `"scene"`,
/// `"changed"`).
pub(super) fn step_policy_json(p: &StepPolicy) -> Value {
    json!({
        "scheme": p.scheme.name(),
        "omega_dt": p.omega_dt,
        "reason": p.reason,
        "tolerance": p.tolerance,
        "source": p.source,
    })
}

/// `collision` of the stats: `drape run --json`'s `collision` block
/// ([`CollisionReport`], here the counters since the scene was loaded or
/// reset) with what only the live server has beside it.
#[derive(Debug, Serialize)]
struct LiveCollision {
    /// Obstacles in the scene.
    obstacles: usize,
    edge_contact: bool,
    /// Contacts of every kind (obstacle, self, continuous-check crossings).
    contacts: u64,
    #[serde(flatten)]
    report: CollisionReport,
    /// The last ≈ 1 s window (null until one closed).
    recent: Option<RecentContacts>,
}

/// `collision.recent`: contacts per step and the stage's shares of the step
/// wall time over the last window.
#[derive(Debug, Serialize)]
struct RecentContacts {
    window_s: f64,
    steps: u64,
    contacts_per_step: f64,
    obstacle_contacts_per_step: f64,
    self_contacts_per_step: f64,
    ccd_hits_per_step: f64,
    /// Obstacle and self-collision together.
    share: f64,
    obstacle_share: f64,
    self_share: f64,
}

impl RecentContacts {
    fn of(w: &StageWindow) -> Self {
        let d = &w.delta.collision;
        Self {
            window_s: w.window_s,
            steps: w.steps,
            contacts_per_step: w.per_step(w.delta.contacts()),
            obstacle_contacts_per_step: w.per_step(d.obstacle_contacts),
            self_contacts_per_step: w.per_step(d.self_contacts),
            ccd_hits_per_step: w.per_step(d.ccd_hits),
            share: w.obstacle_share() + w.self_share(),
            obstacle_share: w.obstacle_share(),
            self_share: w.self_share(),
        }
    }
}

fn collision_json(c: &CollisionStats) -> Value {
    let live = LiveCollision {
        obstacles: c.obstacles,
        edge_contact: c.edge_contact,
        contacts: c.totals.contacts(),
        report: CollisionReport::new(CollisionCounts {
            totals: &c.totals.collision,
            impact: &c.totals.impact,
            self_rebuilds: c.totals.self_rebuilds,
            self_collision: c.self_collision,
            candidates_last: c.candidates_last,
        }),
        recent: c.recent.as_ref().map(RecentContacts::of),
    };
    // Numbers, booleans and arrays only: serialising cannot fail.
    serde_json::to_value(live).unwrap_or(Value::Null)
}

/// `step_split` of the stats: over the last ≈ 1 s window, the share of the
/// wall time the sim thread spent stepping, and the shares of that step
/// time in each stage (null for stages the scene does not run); the fabric
/// step (springs, integrator) is the rest.
fn step_split_json(s: &StepSplit) -> Value {
    let w = &s.window;
    let share = |on: bool, v: f64| if on { json!(v) } else { Value::Null };
    let staged = w.obstacle_share() + w.self_share() + w.fluid_share();
    json!({
        "window_s": w.window_s,
        "steps": w.steps,
        "step_wall_s": w.step_wall_s,
        "stepping_share": w.stepping_share(),
        "collision_share": share(s.collision, w.obstacle_share() + w.self_share()),
        "obstacle_share": share(s.collision, w.obstacle_share()),
        "self_share": share(s.self_collision, w.self_share()),
        "fluid_share": share(s.fluid, w.fluid_share()),
        "fabric_share": (1.0 - staged).max(0.0),
    })
}
