//! Everything the sim thread accepts, in one place: the closed [`Command`]
//! enum, and the plain-data replies it sends back.
//!
//! Each command carries a `tokio::sync::oneshot` sender for its reply. The
//! replies are data, not JSON: the REST handlers shape them into the API's
//! JSON on the async side, so the sim thread spends its time between two
//! chunks of steps only on reading or changing the simulation.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use tokio::sync::oneshot;

use crate::run::session::Session;
use crate::scene::StepPolicy;
use crate::sim::{ParamError, Params, ParamsUpdate};

/// Where a command's answer goes. A caller that stopped waiting (a cancelled
/// request) has dropped its receiver; the sim thread then drops the answer.
pub type Reply<T> = oneshot::Sender<T>;

/// A request to the sim thread. It runs between two chunks of steps, in the
/// order sent; the stats watch is refreshed before the reply goes out.
#[derive(Debug)]
pub enum Command {
    /// The running scene: its fixed description and its current state.
    Scene(Reply<SceneReply>),
    /// The current parameters with ω_max and the Δt limit.
    Params(Reply<ParamsReply>),
    /// Validate and apply a parameter change between two steps.
    SetParams(ParamsUpdate, Reply<Result<ParamsReply, ParamError>>),
    /// Start (or keep) playing, optionally switching the pacing.
    Play(Option<Pacing>, Reply<Result<(), SimError>>),
    /// Stop playing (manual stepping from then on).
    Pause(Reply<()>),
    /// Back to t = 0 with the current parameters.
    Reset(Reply<()>),
    /// Manual stepping: that many steps now, then a frame; replies the steps taken.
    Step(u64, Reply<Result<u64, SimError>>),
    /// Replace the running scene by one built off the sim thread.
    Load(Box<NewScene>, Reply<Loaded>),
    /// Start a Rerun recording (one at a time), stopping by itself once the
    /// file reaches the cap (bytes), if one is given.
    StartRecording(RecordTo, Option<u64>, Reply<Result<PathBuf, SimError>>),
    /// Stop the recording and flush its file; replies the file.
    StopRecording(Reply<Result<PathBuf, SimError>>),
    /// Stream to a running Rerun viewer from now on, a new recording per
    /// scene, reporting to the status (`drape serve --rerun-connect`).
    #[cfg(feature = "rerun")]
    StreamRerun(
        crate::io::rerun::LiveTarget,
        Arc<crate::io::rerun::LiveStatus>,
        Reply<()>,
    ),
    /// The sim thread's step count, clock and CPU accounting, sampled on
    /// the thread itself (used to measure the solver's rate apart from
    /// contention).
    Clock(Reply<SimClock>),
    /// End the thread (finishing a recording). No reply: the caller joins.
    Quit,
}

/// The sim thread's live Rerun stream (none can exist without the `rerun`
/// feature).
#[cfg(feature = "rerun")]
pub type LiveSlot = crate::io::rerun::LiveStream;
#[cfg(not(feature = "rerun"))]
pub type LiveSlot = std::convert::Infallible;

/// A scene built off the sim thread, with its fixed description.
#[derive(Debug)]
pub struct NewScene {
    pub session: Session,
    pub info: Arc<SceneInfo>,
}

impl NewScene {
    pub fn new(session: Session) -> Self {
        let info = Arc::new(SceneInfo::of(&session));
        Self { session, info }
    }
}

/// Where a recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RecordTo {
    /// This file (`drape serve --rrd FILE`).
    File(PathBuf),
    /// A new `<scene>-<UTC time>.rrd` in this folder (`POST /api/record`);
    /// the name is chosen on the sim thread, which knows the running scene.
    Folder(PathBuf),
}

/// What does not change while a scene runs: topology, obstacles, sizes.
/// Built once per scene, shared by every `GET /api/scene`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneInfo {
    pub name: String,
    pub description: String,
    pub n_verts: usize,
    pub springs: usize,
    pub triangles: Vec<[u32; 3]>,
    /// Vertex indices of each curve (`LineStrips`).
    pub lines: Vec<Vec<u32>>,
    pub line_segments: usize,
    /// Pinned vertex indices.
    pub pinned: Vec<u32>,
    pub obstacles: Vec<ObstacleInfo>,
    /// Output frames per simulated second.
    pub fps: f64,
    pub fluid: Option<FluidInfo>,
}

/// One obstacle as clients draw it.
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleInfo {
    pub kind: &'static str,
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Named shape parameters (SI units; scalars as one-element lists).
    pub parameters: Vec<(&'static str, Vec<f64>)>,
}

/// The fluid box of a scene with a fluid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FluidInfo {
    pub cells: [usize; 3],
    /// Cell edge, m.
    pub cell_size: f64,
    /// Lower corner of the box, m.
    pub origin: [f64; 3],
}

impl SceneInfo {
    pub fn of(s: &Session) -> Self {
        let w = &s.world;
        let mesh = &w.topo.mesh;
        let obstacles = s
            .collider
            .as_ref()
            .map(|c| c.spec.obstacles.as_slice())
            .unwrap_or_default()
            .iter()
            .map(|o| {
                let (positions, triangles) = o.render_mesh();
                ObstacleInfo {
                    kind: o.kind_name(),
                    positions,
                    triangles,
                    parameters: o.parameters(),
                }
            })
            .collect();
        Self {
            name: s.scene.name.clone(),
            description: s.scene.description.clone(),
            n_verts: w.n_verts(),
            springs: w.topo.springs.len(),
            triangles: mesh.triangles.clone(),
            lines: mesh.curves.iter().map(|c| c.verts.clone()).collect(),
            line_segments: mesh.curves.iter().map(|c| c.verts.len().saturating_sub(1)).sum(),
            pinned: w.topo.fixed.clone(),
            obstacles,
            fps: s.scene.fps,
            fluid: s.coupling.as_ref().map(|cp| FluidInfo {
                cells: cp.fluid.cells(),
                cell_size: cp.fluid.cell_size(),
                origin: cp.fluid.origin(),
            }),
        }
    }
}

/// The answer to [`Command::Scene`].
#[derive(Debug, Clone, PartialEq)]
pub struct SceneReply {
    pub scene_gen: u32,
    pub info: Arc<SceneInfo>,
    /// Bounding box of the current positions, m.
    pub bounds: ([f64; 3], [f64; 3]),
    /// The step's stages actually run (they follow the parameters).
    pub stages: Vec<String>,
    pub params: ParamsReply,
}

/// The answer to [`Command::Params`] and [`Command::SetParams`].
#[derive(Debug, Clone, PartialEq)]
pub struct ParamsReply {
    pub params: Params,
    /// ω_max for the current k and m, rad/s.
    pub omega_max: f64,
    /// Largest stable Δt of the scheme, s.
    pub dt_limit: f64,
    /// The step the simulation takes now, and why.
    pub step_policy: StepPolicy,
    /// The scene file's own step policy at the current ω_max, with its Δt
    /// in seconds (what the client's "scene policy" choice PATCHes back).
    pub scene_policy: (StepPolicy, f64),
}

/// The answer to [`Command::Load`].
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    pub scene: SceneReply,
    /// The recording of the old scene, finished before the switch.
    pub recording_stopped: Option<PathBuf>,
}

/// The answer to [`Command::Clock`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimClock {
    pub steps: u64,
    /// When the sample was taken (on the sim thread).
    pub at: Instant,
    /// The sim thread's (ns on a core, ns runnable but waiting) from
    /// `/proc/thread-self/schedstat`; `None` where that does not exist.
    pub sched_ns: Option<(u64, u64)>,
}

/// How a playing simulation advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Simulated time follows wall time (or runs flat out when it cannot).
    RealTime,
    /// As fast as possible.
    Fast,
}

impl Pacing {
    pub fn name(self) -> &'static str {
        match self {
            Pacing::RealTime => "realtime",
            Pacing::Fast => "fast",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "realtime" => Some(Pacing::RealTime),
            "fast" => Some(Pacing::Fast),
            _ => None,
        }
    }
}

/// Why a control command or a recording request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("the simulation stopped ({0}); reset or load a scene to go on")]
    Unstable(String),
    #[error("already recording to {0}")]
    AlreadyRecording(String),
    #[error("not recording")]
    NotRecording,
    #[error("recording failed: {0}")]
    Sink(String),
}

/// The sim thread has ended (the server is shutting down or it panicked).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the simulation thread has stopped")]
pub struct RunnerGone;

/// The step the running scene takes now: its file's policy until a PATCH
/// changes the scheme, Δt, k or m (any of which moves ωΔt off it).
pub(super) fn live_policy(session: &Session) -> StepPolicy {
    let w = &session.world;
    let p = w.params();
    StepPolicy::current(
        &session.scene,
        p.scheme,
        p.dt,
        w.omega_max(),
        "changed live by PATCH",
    )
}
