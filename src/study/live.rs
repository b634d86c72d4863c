//! The real-time report behind `drape bench live`: each shipped scene run
//! headless exactly as `drape run SCENE --duration S` runs it (the same
//! `Session`, the same `headless::run` with its frames and diagnostics at
//! output rate, no sinks), and what that run measured: the real-time factor
//! sim_time / wall_s, spring evaluations per second, the stages its step
//! runs and its step policy (scheme, ωΔt and why, `scene::StepPolicy`).
//!
//! The wall time is the run summary's own (`RunSummary::wall_s`: the
//! stepping loop with its output frames, not the scene's build or relax), so
//! a row's factor is the one `drape run --json` reports for the same run.

use std::path::{Path, PathBuf};

use crate::run::headless::{self, RunSummary};
use crate::run::session::Session;
use crate::run::sink::SinkError;
use crate::scene::{DtChoice, Scene, StepPolicy};
use crate::sim::integrate::Scheme;

/// Headless real-time factor a non-fluid scene should reach, so that the
/// server and a browser sharing the same two cores still keep real time
/// (issue 15: ≥ 1.5× headless for ≥ 1× in the client).
pub const TARGET_RTF: f64 = 1.5;

/// Longest simulated time a non-fluid scene runs by default, s (a scene
/// whose own duration is shorter runs its own duration).
pub const DEFAULT_DURATION: f64 = 2.0;

/// Simulated time a fluid scene runs by default, s: the coupled flow is
/// orders of magnitude slower than real time, so a short run measures its
/// rate well enough and keeps the report quick.
pub const FLUID_DEFAULT_DURATION: f64 = 0.05;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("{dir}: cannot list scenes: {reason}")]
    ListDir { dir: String, reason: String },
    #[error("{dir}: holds no scene files (*.json)")]
    NoScenes { dir: String },
    #[error("scene '{name}': no {name}.json in {dir} (have: {known})")]
    UnknownScene {
        name: String,
        dir: String,
        known: String,
    },
}

/// How a scene's Δt (and scheme) were chosen, from its `integrator` block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepChoice {
    /// A Δt in seconds, written in the scene.
    Seconds,
    /// Δt = ωΔt / ω_max for the scene's scheme and ωΔt (given, or the
    /// scheme's default).
    OmegaDt,
    /// Scheme `"auto"`: the cheapest scheme and ωΔt reaching this relative
    /// position error by the work–precision fits.
    Tolerance(f64),
}

impl StepChoice {
    pub fn of(scene: &Scene) -> Self {
        match scene.dt {
            DtChoice::Seconds(_) => StepChoice::Seconds,
            DtChoice::Auto { .. } => StepChoice::OmegaDt,
            DtChoice::Tolerance { tolerance } => StepChoice::Tolerance(tolerance),
        }
    }

    /// A short name: `dt`, `omega_dt` or `tolerance`.
    pub fn name(self) -> &'static str {
        match self {
            StepChoice::Seconds => "dt",
            StepChoice::OmegaDt => "omega_dt",
            StepChoice::Tolerance(_) => "tolerance",
        }
    }

    /// One phrase saying why the run uses its scheme and Δt.
    pub fn why(self, scheme: Scheme, omega_dt: f64) -> String {
        match self {
            StepChoice::Seconds => format!("the scene fixes Δt for {}", scheme.name()),
            StepChoice::OmegaDt => format!("the scene asks {} at ωΔt = {omega_dt:.3}", scheme.name()),
            StepChoice::Tolerance(t) => format!(
                "cheapest for error ≤ {t:e} by the work–precision fits: {} at ωΔt = {omega_dt:.3}",
                scheme.name()
            ),
        }
    }
}

/// How long a scene runs in the report and why.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLength {
    /// Simulated time asked for, s.
    pub duration: f64,
    /// Set when the default was shortened from the scene's own duration
    /// (fluid scenes, and long scenes capped at [`DEFAULT_DURATION`]).
    pub note: Option<String>,
}

/// The simulated time a scene runs: `requested` when given (every scene
/// alike), else the scene's own duration capped at [`DEFAULT_DURATION`], or
/// [`FLUID_DEFAULT_DURATION`] for a scene with a fluid.
pub fn run_length(scene: &Scene, requested: Option<f64>) -> RunLength {
    if let Some(d) = requested {
        return RunLength {
            duration: d,
            note: None,
        };
    }
    let (cap, what) = if scene.fluid.is_some() {
        (FLUID_DEFAULT_DURATION, "fluid scene")
    } else {
        (DEFAULT_DURATION, "default cap")
    };
    if scene.duration > cap {
        RunLength {
            duration: cap,
            note: Some(format!("{what}: {cap} s of the scene's {} s", scene.duration)),
        }
    } else {
        RunLength {
            duration: scene.duration,
            note: None,
        }
    }
}

/// One scene's row of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveRow {
    pub scene: String,
    /// The scene file.
    pub path: PathBuf,
    pub vertices: usize,
    pub springs: usize,
    pub scheme: Scheme,
    pub step_choice: StepChoice,
    /// The scheme and ωΔt the run stepped with and why (as `drape run
    /// --json` reports it in `step_policy`).
    pub step_policy: StepPolicy,
    /// ω_max Δt.
    pub omega_dt: f64,
    /// s.
    pub dt: f64,
    pub length: RunLength,
    /// Output frames per simulated second.
    pub fps: f64,
    pub steps: u64,
    pub frames: u64,
    /// Simulated time reached, s.
    pub sim_time: f64,
    /// Wall time of the run (its summary's), s.
    pub wall_s: f64,
    pub spring_evals_per_s: f64,
    /// What the step runs (`Session::stages`, as `drape run --json` lists).
    pub stages: Vec<String>,
    /// Wall time of the obstacle passes and of the self-collision over the
    /// run, s (scenes with a collision block; `CollisionTotals`).
    pub obstacle_wall_s: Option<f64>,
    pub self_collision_wall_s: Option<f64>,
    /// The scene couples a fluid (no real-time target).
    pub fluid: bool,
    /// False when the guard tripped (the run stopped early).
    pub stable: bool,
}

impl LiveRow {
    /// Share of the run's wall time spent in the collision stage (obstacles
    /// and self-collision), or None without a collision block.
    pub fn contact_share(&self) -> Option<f64> {
        let t = self.obstacle_wall_s? + self.self_collision_wall_s.unwrap_or(0.0);
        Some(if self.wall_s > 0.0 { t / self.wall_s } else { 0.0 })
    }

    /// Real-time factor sim_time / wall_s (infinite when no wall time was
    /// measured).
    pub fn rtf(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.sim_time / self.wall_s
        } else {
            f64::INFINITY
        }
    }

    /// The headless real-time factor this scene should reach: [`TARGET_RTF`]
    /// for a cloth scene, none for a fluid one.
    pub fn target(&self) -> Option<f64> {
        (!self.fluid).then_some(TARGET_RTF)
    }

    /// Whether the run met its target (None without one). An unstable run
    /// never does.
    pub fn meets_target(&self) -> Option<bool> {
        self.target().map(|t| self.stable && self.rtf() >= t)
    }
}

/// The scene files of `dir` to report on: every `*.json` in it (sorted)
/// when `names` is empty, else `dir/NAME.json` for each name, in order.
pub fn scene_paths(dir: &Path, names: &[String]) -> Result<Vec<PathBuf>, LiveError> {
    let shown = dir.display().to_string();
    let entries = std::fs::read_dir(dir).map_err(|e| LiveError::ListDir {
        dir: shown.clone(),
        reason: e.to_string(),
    })?;
    let mut all: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "json"))
        .collect();
    all.sort();
    if all.is_empty() {
        return Err(LiveError::NoScenes { dir: shown });
    }
    if names.is_empty() {
        return Ok(all);
    }
    let stem = |p: &Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    names
        .iter()
        .map(|name| {
            let want = name.strip_suffix(".json").unwrap_or(name);
            all.iter()
                .find(|p| stem(p) == want)
                .cloned()
                .ok_or_else(|| LiveError::UnknownScene {
                    name: name.clone(),
                    dir: shown.clone(),
                    known: all.iter().map(|p| stem(p)).collect::<Vec<_>>().join(", "),
                })
        })
        .collect()
}

/// Runs `scene` headless for `length` (as `drape run --duration` does:
/// the same step count, frames at output rate, no sinks) and reports it.
pub fn measure(path: &Path, scene: Scene, length: RunLength) -> Result<LiveRow, SinkError> {
    let step_choice = StepChoice::of(&scene);
    let fluid = scene.fluid.is_some();
    let mut session = Session::new(scene);
    let steps = headless::steps_for(length.duration, session.world.params().dt);
    let summary = headless::run(&mut session, steps, &mut [], |_| {})?;
    Ok(row(path, &session, &summary, step_choice, fluid, length))
}

fn row(
    path: &Path,
    session: &Session,
    summary: &RunSummary,
    step_choice: StepChoice,
    fluid: bool,
    length: RunLength,
) -> LiveRow {
    let w = &session.world;
    let p = w.params();
    LiveRow {
        scene: session.scene.name.clone(),
        path: path.to_path_buf(),
        vertices: w.n_verts(),
        springs: w.topo.springs.len(),
        scheme: p.scheme,
        step_choice,
        step_policy: StepPolicy::current(&session.scene, p.scheme, p.dt, w.omega_max(), "changed"),
        omega_dt: w.omega_max() * p.dt,
        dt: p.dt,
        length,
        fps: session.scene.fps,
        steps: summary.steps,
        frames: summary.frames,
        sim_time: w.state.t,
        wall_s: summary.wall_s,
        spring_evals_per_s: summary.spring_evals_per_s(w.topo.springs.len()),
        stages: session.stages(),
        obstacle_wall_s: session.collider.as_ref().map(|c| c.totals.obstacle_wall_s),
        self_collision_wall_s: session
            .collider
            .as_ref()
            .filter(|c| c.self_collision())
            .map(|c| c.totals.self_wall_s),
        fluid,
        stable: w.stable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_scene(name: &str) -> (PathBuf, Scene) {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenes")
            .join(format!("{name}.json"));
        let s = crate::scene::load(&p).unwrap();
        (p, s)
    }

    #[test]
    fn default_lengths_cap_long_scenes_and_shorten_fluid_ones() {
        let (_, drum) = repo_scene("drum");
        assert!(drum.duration > DEFAULT_DURATION);
        let l = run_length(&drum, None);
        assert_eq!(l.duration, DEFAULT_DURATION);
        assert!(l.note.as_deref().unwrap().contains("default cap"));
        let (_, young) = repo_scene("youngs_modulus");
        assert!(young.duration <= DEFAULT_DURATION);
        assert_eq!(
            run_length(&young, None),
            RunLength {
                duration: young.duration,
                note: None
            }
        );
        let (_, chute) = repo_scene("parachute_g11");
        let l = run_length(&chute, None);
        assert_eq!(l.duration, FLUID_DEFAULT_DURATION);
        assert!(l.note.as_deref().unwrap().starts_with("fluid scene"));
        // An explicit duration applies to every scene, unannotated.
        assert_eq!(
            run_length(&chute, Some(0.3)),
            RunLength {
                duration: 0.3,
                note: None
            }
        );
    }

    #[test]
    fn scene_paths_lists_all_or_resolves_names_in_order() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        let all = scene_paths(&dir, &[]).unwrap();
        assert!(all.len() >= 2 && all.windows(2).all(|w| w[0] < w[1]));
        let two = scene_paths(&dir, &["wrinkle".into(), "drum.json".into()]).unwrap();
        assert_eq!(two, vec![dir.join("wrinkle.json"), dir.join("drum.json")]);
        let err = scene_paths(&dir, &["nope".into()]).unwrap_err().to_string();
        assert!(err.contains("scene 'nope'") && err.contains("drum"), "{err}");
        let err = scene_paths(&dir.join("missing"), &[]).unwrap_err().to_string();
        assert!(err.contains("cannot list scenes"), "{err}");
    }

    #[test]
    fn a_row_reports_the_run_it_measured() {
        let (p, s) = repo_scene("youngs_modulus");
        let expected_steps = headless::steps_for(0.01, Session::new(s.clone()).world.params().dt);
        let r = measure(
            &p,
            s,
            RunLength {
                duration: 0.01,
                note: None,
            },
        )
        .unwrap();
        assert_eq!(r.steps, expected_steps);
        assert!((r.sim_time - r.steps as f64 * r.dt).abs() < 1e-9);
        assert_eq!(r.step_choice, StepChoice::OmegaDt);
        assert_eq!(r.step_policy.source, "scene");
        assert_eq!(r.step_policy.scheme, r.scheme);
        assert!((r.step_policy.omega_dt - r.omega_dt).abs() < 1e-12);
        assert!(r.stages.iter().any(|s| s.starts_with("integrate:")));
        assert_eq!(r.target(), Some(TARGET_RTF));
        assert_eq!(r.meets_target(), Some(r.rtf() >= TARGET_RTF));
        assert!(r.frames >= 2 && r.stable && !r.fluid);
    }
}
