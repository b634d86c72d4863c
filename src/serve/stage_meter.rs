//! What the step's stages cost in the live server: the collision stage's
//! counters since the scene was loaded or reset (`GET /api/stats` →
//! `collision`), and a recent view over the last ≈ 1 s of stepping
//! (`collision.recent` and `step_split`): contacts per step and the share of
//! the step's wall time spent in obstacle contact, self-collision and the
//! fluid, so a user sees why a scene runs below real time.
//!
//! The sim thread owns a [`StageMeter`]: it adds the wall time of every
//! `Session::step_n` call ([`StageMeter::stepped`]) and, after each chunk,
//! lets the meter close its window ([`StageMeter::tick`]). Everything read
//! here is a monotone counter the core keeps anyway (`CollisionTotals`,
//! `ImpactStats`, `CouplingTotals`), so the meter costs a few copies per
//! chunk and nothing per step.

use std::time::{Duration, Instant};

use crate::collide::{CollisionTotals, ImpactStats};
use crate::run::session::Session;

/// Wall time over which the recent view is measured, s.
pub const STAGE_WINDOW_S: f64 = 1.0;

/// The monotone counters of a session's stages at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageCounters {
    pub collision: CollisionTotals,
    /// The self-collision's robust pass, summed (zeros without it).
    pub impact: ImpactStats,
    pub self_rebuilds: u64,
    /// Fluid steps and the wall time of the fluid and the exchange, s (zeros
    /// without a fluid; the coupling zeroes them itself on a reset).
    pub fluid_steps: u64,
    pub fluid_wall_s: f64,
}

impl StageCounters {
    pub fn of(session: &Session) -> Self {
        let mut c = StageCounters::default();
        if let Some(col) = &session.collider {
            c.collision = col.totals;
            c.impact = col.self_impact().1;
            c.self_rebuilds = col.self_rebuilds();
        }
        if let Some(cp) = &session.coupling {
            c.fluid_steps = cp.totals.fluid_steps;
            c.fluid_wall_s = cp.totals.fluid_wall_s;
        }
        c
    }

    /// `self − base`, counter by counter (a counter that went down, e.g. the
    /// coupling's after a reset, counts from zero).
    pub fn since(&self, base: &StageCounters) -> StageCounters {
        use crate::collide::counted_since;
        StageCounters {
            collision: self.collision.since(&base.collision),
            impact: self.impact.since(&base.impact),
            self_rebuilds: counted_since(self.self_rebuilds, base.self_rebuilds),
            fluid_steps: counted_since(self.fluid_steps, base.fluid_steps),
            fluid_wall_s: counted_since(self.fluid_wall_s, base.fluid_wall_s),
        }
    }

    /// Contacts of every kind the collision stage resolved (obstacle
    /// contacts, self-contacts and continuous-check crossings).
    pub fn contacts(&self) -> u64 {
        let c = &self.collision;
        c.obstacle_contacts + c.self_contacts + c.ccd_hits
    }
}

/// One closed window of the recent view.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageWindow {
    /// Wall time the window spanned, s.
    pub window_s: f64,
    /// Steps taken in it, and the wall time spent inside them, s.
    pub steps: u64,
    pub step_wall_s: f64,
    /// What the stages did in it.
    pub delta: StageCounters,
}

impl StageWindow {
    /// Share of the window's wall time the sim thread spent stepping (the
    /// rest: waiting for the next frame in real time, publishing, commands,
    /// or a core taken by something else).
    pub fn stepping_share(&self) -> f64 {
        ratio(self.step_wall_s, self.window_s)
    }

    /// Shares of the step wall time: obstacle contact, self-collision, fluid
    /// (and exchange); the fabric step is the rest.
    pub fn obstacle_share(&self) -> f64 {
        ratio(self.delta.collision.obstacle_wall_s, self.step_wall_s)
    }

    pub fn self_share(&self) -> f64 {
        ratio(self.delta.collision.self_wall_s, self.step_wall_s)
    }

    pub fn fluid_share(&self) -> f64 {
        ratio(self.delta.fluid_wall_s, self.step_wall_s)
    }

    /// Per step of the window.
    pub fn per_step(&self, n: u64) -> f64 {
        ratio(n as f64, self.steps as f64)
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { (a / b).max(0.0) } else { 0.0 }
}

/// The collision part of the stats: what the scene has and what its stage
/// did since the scene was loaded or reset, and the last window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionStats {
    pub obstacles: usize,
    pub self_collision: bool,
    pub edge_contact: bool,
    pub totals: StageCounters,
    /// Candidate pairs of the last step: ((vertex–triangle, edge–edge) from
    /// the kept list, the same after the distance filter).
    pub candidates_last: ((usize, usize), (usize, usize)),
    pub recent: Option<StageWindow>,
}

/// Where the step's wall time went over the last window, for every scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSplit {
    pub window: StageWindow,
    pub collision: bool,
    pub self_collision: bool,
    pub fluid: bool,
}

/// The sim thread's meter; see the module docs.
#[derive(Debug, Clone)]
pub struct StageMeter {
    /// Counters at the last load or reset.
    origin: StageCounters,
    /// Counters and the instant at the start of the open window.
    base: StageCounters,
    since: Instant,
    steps: u64,
    step_wall: Duration,
    last: Option<StageWindow>,
}

impl StageMeter {
    /// A meter for a scene just loaded or reset: totals from now on, no
    /// window yet.
    pub fn new(session: &Session) -> Self {
        let now = StageCounters::of(session);
        Self {
            origin: now,
            base: now,
            since: Instant::now(),
            steps: 0,
            step_wall: Duration::ZERO,
            last: None,
        }
    }

    /// `steps` steps took `wall` (one `Session::step_n` call).
    pub fn stepped(&mut self, steps: u64, wall: Duration) {
        self.steps += steps;
        self.step_wall += wall;
    }

    /// Closes the open window once it spans [`STAGE_WINDOW_S`] and holds a
    /// step (a paused scene keeps its last window).
    pub fn tick(&mut self, now: Instant, session: &Session) {
        let el = now.saturating_duration_since(self.since).as_secs_f64();
        if el >= STAGE_WINDOW_S {
            self.close_window(now, session);
        }
    }

    /// Closes the open window at `now`, however short, if it holds a step,
    /// and opens the next. A manual step while paused does this (after
    /// [`StageMeter::restart_window`] at its start), so its window is that
    /// step alone: its own cost, not a share averaged over the pause.
    pub fn close_window(&mut self, now: Instant, session: &Session) {
        let el = now.saturating_duration_since(self.since).as_secs_f64();
        let counters = StageCounters::of(session);
        if self.steps > 0 {
            self.last = Some(StageWindow {
                window_s: el,
                steps: self.steps,
                step_wall_s: self.step_wall.as_secs_f64(),
                delta: counters.since(&self.base),
            });
        }
        self.base = counters;
        self.since = now;
        self.steps = 0;
        self.step_wall = Duration::ZERO;
    }

    /// Starts the open window afresh at `now` (play after a pause), so the
    /// first window after a resume does not span the pause. Totals and the
    /// last closed window are kept.
    pub fn restart_window(&mut self, now: Instant, session: &Session) {
        self.base = StageCounters::of(session);
        self.since = now;
        self.steps = 0;
        self.step_wall = Duration::ZERO;
    }

    /// The last closed window, if any.
    pub fn window(&self) -> Option<StageWindow> {
        self.last
    }

    /// `collision` of the stats: `None` when the scene has no collision stage.
    pub fn collision(&self, session: &Session) -> Option<CollisionStats> {
        let c = session.collider.as_ref()?;
        Some(CollisionStats {
            obstacles: c.spec.obstacles.len(),
            self_collision: c.self_collision(),
            edge_contact: c.spec.edge_contact,
            totals: StageCounters::of(session).since(&self.origin),
            candidates_last: c.last_candidates(),
            recent: self.last,
        })
    }

    /// `step_split` of the stats: `None` until a window closed.
    pub fn split(&self, session: &Session) -> Option<StepSplit> {
        let window = self.last?;
        Some(StepSplit {
            window,
            collision: session.collider.is_some(),
            self_collision: session.collider.as_ref().is_some_and(|c| c.self_collision()),
            fluid: session.coupling.is_some(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn since_subtracts_and_restarts_counters_that_went_down() {
        let mut a = StageCounters::default();
        a.collision.applies = 10;
        a.collision.obstacle_wall_s = 2.0;
        a.fluid_steps = 3;
        let mut b = a;
        b.collision.applies = 25;
        b.collision.obstacle_wall_s = 2.5;
        // The coupling's totals were zeroed by a reset, then counted 1.
        b.fluid_steps = 1;
        let d = b.since(&a);
        assert_eq!(d.collision.applies, 15);
        assert!((d.collision.obstacle_wall_s - 0.5).abs() < 1e-12);
        assert_eq!(d.fluid_steps, 1);
    }

    #[test]
    fn window_shares_are_of_the_step_wall_time() {
        let mut w = StageWindow {
            window_s: 1.0,
            steps: 100,
            step_wall_s: 0.8,
            ..Default::default()
        };
        w.delta.collision.obstacle_wall_s = 0.2;
        w.delta.collision.self_wall_s = 0.4;
        w.delta.collision.obstacle_contacts = 250;
        assert!((w.stepping_share() - 0.8).abs() < 1e-12);
        assert!((w.obstacle_share() - 0.25).abs() < 1e-12);
        assert!((w.self_share() - 0.5).abs() < 1e-12);
        assert_eq!(w.fluid_share(), 0.0);
        assert!((w.per_step(w.delta.collision.obstacle_contacts) - 2.5).abs() < 1e-12);
        let empty = StageWindow::default();
        assert_eq!((empty.self_share(), empty.per_step(5)), (0.0, 0.0));
    }

    /// A window restarted at play (after a pause) spans only the time since
    /// the restart, not the pause.
    #[test]
    fn a_restarted_window_does_not_span_the_pause() {
        let json = r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
                        "material": {"k": 100, "m": 0.01}}"#;
        let scene = crate::scene::parse_str(json, "test", std::path::Path::new(".")).expect("valid scene");
        let session = Session::new(scene);
        let mut m = StageMeter::new(&session);
        let t0 = m.since;
        // Paused for 5 s, then play: the window restarts.
        m.restart_window(t0 + Duration::from_secs(5), &session);
        m.stepped(10, Duration::from_millis(300));
        m.tick(t0 + Duration::from_millis(6500), &session);
        let w = m.window().expect("a window closed");
        assert!((w.window_s - 1.5).abs() < 1e-9, "window {}", w.window_s);
        assert!((w.stepping_share() - 0.2).abs() < 1e-9);
        // Without the restart the same steps would have looked like 4.6 %.
        let mut n = StageMeter::new(&session);
        let t1 = n.since;
        n.stepped(10, Duration::from_millis(300));
        n.tick(t1 + Duration::from_millis(6500), &session);
        assert!(n.window().unwrap().stepping_share() < 0.05);
    }

    /// A manual step while paused reports its own cost: its window starts
    /// at the step and closes at its end, however short, so the pause
    /// before it is not averaged in (the sim thread's `step` does this).
    #[test]
    fn a_manual_step_while_paused_is_its_own_window() {
        let json = r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [4, 4]},
                        "material": {"k": 100, "m": 0.01}}"#;
        let scene = crate::scene::parse_str(json, "test", std::path::Path::new(".")).expect("valid scene");
        let mut session = Session::new(scene);
        let mut m = StageMeter::new(&session);
        let t0 = m.since;
        // Paused for 5 s, then a manual step of 20 steps that takes 40 ms,
        // of which 38 ms inside `step_n`.
        let start = t0 + Duration::from_secs(5);
        m.restart_window(start, &session);
        let taken = session.step_n(20).steps;
        m.stepped(taken, Duration::from_millis(38));
        m.close_window(start + Duration::from_millis(40), &session);
        let w = m.window().expect("the step closed a window");
        assert_eq!(w.steps, 20);
        assert!((w.window_s - 0.040).abs() < 1e-9, "window {}", w.window_s);
        assert!((w.stepping_share() - 0.95).abs() < 1e-9, "{}", w.stepping_share());
        // A second step after another pause replaces it with its own.
        let start = start + Duration::from_secs(3);
        m.restart_window(start, &session);
        let taken = session.step_n(5).steps;
        m.stepped(taken, Duration::from_millis(10));
        m.close_window(start + Duration::from_millis(10), &session);
        let w = m.window().unwrap();
        assert_eq!((w.steps, w.stepping_share()), (5, 1.0));
        // Closing a window without a step keeps the last one.
        m.close_window(start + Duration::from_secs(9), &session);
        assert_eq!(m.window().unwrap().steps, 5);
    }
}
