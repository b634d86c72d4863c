//! Rerun recordings (cargo feature `rerun`): a `FrameSink` that writes an
//! `.rrd` file for the Rerun viewer (contract in DESIGN.md, "Contract: Rerun").
//!
//! What a recording holds:
//!
//! | entity | archetype | when |
//! |---|---|---|
//! | `/` | `ViewCoordinates` (right-handed, z up) | static |
//! | `/cloth` | `Mesh3D`: triangle indices | static |
//! | `/cloth` | `Mesh3D`: vertex positions and normals | every output frame |
//! | `/lines` | `LineStrips3D`: one strip per curve | every output frame (if the mesh has curves) |
//! | `/obstacles/<kind>_<i>` | `Mesh3D` (the obstacle's display mesh) | static |
//! | `/energy/{kinetic,potential,total}` | `Scalars`, J | every output frame |
//! | `/probes/<name>/{d_t1,d_t2,d_n}` | `Scalars`, m | every output frame |
//! | `/params/{k,m,kappa,dt}` | `Scalars` (N/m, kg, damping, s) | first frame, and whenever they change |
//! | `/flow/speed_slice` | `Points3D`: cell centres of the fluid's mid-y slice coloured by speed (blue 0 → red at the slice's top speed, as the live server's `flow_slice`) | every output frame (scenes with a fluid) |
//! | `/parachute/{projected_area,drag,payload_airspeed,line_tension_mean}` | `Scalars` (m², N, m/s, N) | every output frame (fluid or canopy scenes) |
//! | `/collision/{obstacle_contacts,edge_contacts,face_contacts,obstacle_wall_s}` | `Scalars`: what the collision stage did over the steps since the previous output frame (contacts; wall time, s) | every output frame (scenes with a collision block) |
//! | `/collision/{self_contacts,ccd_hits,requery_hits,zones,self_wall_s}` | `Scalars`, the same for the self-collision | every output frame (scenes with self-collision) |
//!
//! Timelines: `step` (sequence: steps since t = 0) and `sim_time` (duration,
//! simulated seconds).
//!
//! # Threads
//!
//! The Rerun SDK keeps the "current time" per thread, and encoding a frame
//! (Arrow serialisation, normals) costs real time. So the sink owns one
//! dedicated writer thread that owns the `RecordingStream` and is the only
//! thread that sets time and logs temporal data. The caller (the headless run
//! loop, or the server's sim thread) only copies the frame into a message and
//! `try_send`s it on a bounded channel of `QUEUE_FRAMES` messages. A slow
//! consumer (slow disk) therefore never stalls the solver: when the queue is
//! full the frame is dropped and counted (`dropped_frames`, reported by
//! `finish`). Parameter changes are rare and must not be lost: one that finds
//! the queue full is kept and re-sent before the next frame.
//!
//! `finish` (or dropping the sink) closes the channel and joins the writer,
//! which flushes the SDK's pipeline; when it returns the file is complete.
//!
//! # Live streams
//!
//! [`RerunSink::connect`] streams the same entities to a running Rerun viewer
//! (or `rerun --serve-grpc`) over the SDK's gRPC connection instead of a
//! file; only the stream's construction differs (module `live`). The writer
//! thread connects, so the caller never waits for the network, and a viewer
//! that is not there or goes away is reported once through a
//! [`LiveStatus`] while the caller goes on at full speed: frames then stop
//! being copied at all. `finish` waits for the viewer a bounded time.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

use rerun::{EntityPath, EntityPathPart, RecordingStream};

mod live;
pub use live::{CONNECT_WAIT, FINISH_WAIT, LiveReport, LiveState, LiveStatus, LiveStream, LiveTarget};

use crate::collide::{CollisionTotals, ImpactStats};
use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::run::sink::{FrameSink, SinkError};
use crate::sim::Params;
use crate::sim::mesh::Mesh;

/// Frames the writer may lag behind before frames are dropped. At 60 fps
/// output this is about a second of simulated output.
const QUEUE_FRAMES: usize = 64;

/// How long `finish` waits for the SDK to write everything out.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(60);

/// The recording's application id (what the viewer groups recordings by).
const APP_ID: &str = "drape";

/// Timeline names (DESIGN.md).
const TIMELINE_STEP: &str = "step";
const TIMELINE_SIM_TIME: &str = "sim_time";

/// One output frame, copied out of the caller's state.
#[derive(Debug)]
struct FrameMsg {
    step: u64,
    sim_time: f64,
    /// 3 per vertex, metres.
    positions: Vec<f32>,
    kinetic: f64,
    potential: f64,
    total: f64,
    /// Per probe (in scene order): `[d_t1, d_t2, d_n]`, metres.
    probes: Vec<[f64; 3]>,
    /// Fluid scenes: the mid-y slice's cell centres and RGB speed colours.
    flow: Option<FlowSlice>,
    /// Parachute measurements (area, drag, payload airspeed, line tension).
    chute: Option<[f64; 4]>,
    /// `/collision/*` scalars: the collision stage over the frame's steps.
    collision: Vec<(&'static str, f64)>,
}

/// The collision stage's monotone counters (`Collider::totals` and the
/// self-collision's robust pass) at one output frame.
type CollisionCounters = (CollisionTotals, ImpactStats);

/// The `/collision/*` scalars of a frame: what the stage did since `last`
/// (the previous frame's counters; the first frame of a recording logs
/// zeros, so a recording started mid-run does not book the run so far),
/// and the counters now. Empty for scenes without a collision stage.
fn collision_scalars(
    session: &Session,
    last: Option<CollisionCounters>,
) -> (Vec<(&'static str, f64)>, Option<CollisionCounters>) {
    let Some(c) = &session.collider else {
        return (Vec::new(), None);
    };
    let now = (c.totals, c.self_impact().1);
    let (bt, bi) = last.unwrap_or(now);
    let (t, i) = (now.0.since(&bt), now.1.since(&bi));
    let mut v = vec![
        ("/collision/obstacle_contacts", t.obstacle_contacts as f64),
        ("/collision/edge_contacts", t.edge_contacts as f64),
        ("/collision/face_contacts", t.face_contacts as f64),
        ("/collision/obstacle_wall_s", t.obstacle_wall_s),
    ];
    if c.self_collision() {
        v.extend([
            ("/collision/self_contacts", t.self_contacts as f64),
            ("/collision/ccd_hits", t.ccd_hits as f64),
            ("/collision/requery_hits", i.requery_hits as f64),
            ("/collision/zones", i.zones as f64),
            ("/collision/self_wall_s", t.self_wall_s),
        ]);
    }
    (v, Some(now))
}

/// Points (m) and RGB colours of a flow slice.
type FlowSlice = (Vec<[f32; 3]>, Vec<[u8; 3]>);

/// The fluid's speed on its mid-y plane (`run::flow_slice::FlowSlice`, the slice the
/// live server streams): sample points and colours on a blue → red ramp from
/// 0 to the slice's `speed_max`. Output rate only.
fn flow_slice(session: &Session) -> Option<FlowSlice> {
    let s = crate::run::flow_slice::FlowSlice::sample(session)?;
    let mut pts = Vec::with_capacity(s.nx * s.nz);
    let mut cols = Vec::with_capacity(s.nx * s.nz);
    for k in 0..s.nz {
        for i in 0..s.nx {
            let x = [
                s.origin[0] + i as f64 * s.cell_size,
                s.origin[1],
                s.origin[2] + k as f64 * s.cell_size,
            ];
            let sp = s.speed[i + s.nx * k] as f64 / 255.0;
            pts.push(to_f32(x));
            cols.push([
                (255.0 * sp) as u8,
                (80.0 * (1.0 - (2.0 * sp - 1.0).abs())) as u8,
                (255.0 * (1.0 - sp)) as u8,
            ]);
        }
    }
    Some((pts, cols))
}

/// Simulation parameters at a point in time.
#[derive(Debug, Clone, Copy)]
struct ParamsMsg {
    step: u64,
    sim_time: f64,
    params: Params,
}

#[derive(Debug)]
enum Msg {
    Frame(FrameMsg),
    Params(ParamsMsg),
}

/// Writes a Rerun recording of a session to a file or a live viewer; see
/// the module docs.
#[derive(Debug)]
pub struct RerunSink {
    /// What errors and warnings name: the file, or the viewer's URL.
    label: String,
    /// The `.rrd` file; `None` for a live stream.
    path: Option<PathBuf>,
    /// `None` once finished, or once a live stream's writer gave up.
    tx: Option<SyncSender<Msg>>,
    writer: Option<JoinHandle<Result<(), String>>>,
    /// Live streams: where the stream's fate is reported.
    live: Option<live::Link>,
    /// Set by `finish`: frames after it are an error.
    finished: bool,
    /// Parameters last handed to the writer (or waiting in `pending_params`).
    last_params: Option<Params>,
    /// A parameter change that found the queue full; sent before the next frame.
    pending_params: Option<ParamsMsg>,
    dropped: u64,
    /// The collision counters at the last frame (`/collision/*` logs the
    /// difference).
    last_collision: Option<CollisionCounters>,
}

impl RerunSink {
    /// Creates the `.rrd` file at `path` (an error, before any simulation,
    /// if it cannot be written), logs the static topology of `session`
    /// (triangle indices, obstacles, view coordinates) and starts the writer
    /// thread.
    pub fn create(path: &Path, session: &Session) -> Result<RerunSink, SinkError> {
        let err = |reason: String| SinkError {
            path: path.display().to_string(),
            reason,
        };
        // The SDK would also fail here, but with a message about its own
        // internals; check the path ourselves for a clear one.
        std::fs::File::create(path).map_err(|e| err(format!("cannot create: {e}")))?;
        let rec = rerun::RecordingStreamBuilder::new(APP_ID)
            .recording_name(session.scene.name.clone())
            // `enabled(true)`: the user asked for this file, so the `RERUN`
            // environment variable must not silently turn it off.
            .enabled(true)
            .save(path)
            .map_err(|e| err(format!("cannot start Rerun recording: {e}")))?;
        // The contract's timelines are `step` and `sim_time`; the SDK's
        // wall-clock `log_time` would only make recordings of the same run
        // differ.
        rec.set_log_time_enabled(false);

        let mesh = session.world.topo.mesh.clone();
        log_static(&rec, &Statics::of(session), &mesh)
            .map_err(|e| err(format!("cannot log topology: {e}")))?;

        let writer = Writer {
            rec,
            mesh,
            probe_paths: probe_paths(session),
            x64: Vec::new(),
        };
        let (tx, rx) = mpsc::sync_channel(QUEUE_FRAMES);
        let handle = std::thread::Builder::new()
            .name("rerun-writer".into())
            .spawn(move || writer.run(rx))
            .map_err(|e| err(format!("cannot start the Rerun writer thread: {e}")))?;
        Ok(RerunSink::with_writer(
            path.display().to_string(),
            Some(path.to_path_buf()),
            tx,
            handle,
            None,
        ))
    }

    /// Streams the session to the Rerun viewer at `target`, reporting how
    /// that goes to `status` (see [`LiveStatus`]). Connecting happens on
    /// the writer thread: this returns at once, and a viewer that is not
    /// there is reported by `status`, never an error here (the only error
    /// is a thread the OS refuses to start).
    pub fn connect(
        target: &LiveTarget,
        status: Arc<LiveStatus>,
        session: &Session,
    ) -> Result<RerunSink, SinkError> {
        live::connect(target, status, session)
    }

    fn with_writer(
        label: String,
        path: Option<PathBuf>,
        tx: SyncSender<Msg>,
        handle: JoinHandle<Result<(), String>>,
        live: Option<live::Link>,
    ) -> RerunSink {
        RerunSink {
            label,
            path,
            tx: Some(tx),
            writer: Some(handle),
            live,
            finished: false,
            last_params: None,
            pending_params: None,
            dropped: 0,
            last_collision: None,
        }
    }

    /// Logs `/params/{k,m,kappa,dt}` at (`sim_time`, `step`). Called by the
    /// server on every accepted parameter change; frames also log the
    /// parameters when they differ from the last ones logged.
    pub fn log_params(&mut self, params: &crate::sim::Params, sim_time: f64, step: u64) {
        self.last_params = Some(*params);
        let msg = ParamsMsg {
            step,
            sim_time,
            params: *params,
        };
        // A newer change supersedes one still waiting.
        self.pending_params = None;
        self.send_params(msg);
    }

    /// Frames dropped so far because the writer was behind.
    pub fn dropped_frames(&self) -> u64 {
        self.dropped
    }

    /// The recording's file (`None` for a live stream).
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    fn send_params(&mut self, msg: ParamsMsg) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Msg::Params(msg)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.pending_params = Some(msg),
            // The writer stopped: its error is reported by the next `frame`
            // or `finish`.
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    fn sink_err(&self, reason: String) -> SinkError {
        SinkError {
            path: self.label.clone(),
            reason,
        }
    }

    /// Lets the writer finish on its own: closes the channel and does not
    /// wait (the server's live stream at a scene load).
    fn detach(&mut self) {
        self.tx = None;
        self.finished = true;
        // Dropping the handle detaches the thread; it ends after its flush.
        self.writer = None;
    }

    /// Closes the channel and waits for the writer; its error, if any. A
    /// live stream's writer is waited for a bounded time and reports its
    /// own troubles (never an error: the simulation goes on without it).
    fn close(&mut self) -> Result<(), SinkError> {
        self.tx = None;
        self.finished = true;
        let Some(handle) = self.writer.take() else {
            return Ok(());
        };
        if let Some(link) = &self.live {
            link.wait(handle, self.dropped);
            return Ok(());
        }
        match handle.join() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(self.sink_err(e)),
            Err(_) => Err(self.sink_err("the Rerun writer thread panicked".into())),
        }
    }
}

impl FrameSink for RerunSink {
    fn frame(&mut self, session: &Session, frame: &Frame) -> Result<(), SinkError> {
        if self.finished {
            return Err(self.sink_err("recording already finished".into()));
        }
        if self.tx.is_none() {
            // A live stream whose viewer is gone (reported once by the
            // writer): nothing to copy, nothing to fail.
            return Ok(());
        }
        if let Some(p) = self.pending_params.take() {
            self.send_params(p);
        }
        let params = session.world.params();
        if self.last_params != Some(params) {
            self.log_params(&params, frame.sim_time, frame.step);
        }
        // A frame dropped below keeps the counters: the next one books them.
        let (collision, counters) = collision_scalars(session, self.last_collision);
        let msg = FrameMsg {
            step: frame.step,
            sim_time: frame.sim_time,
            positions: frame.positions.clone(),
            kinetic: frame.diag.kinetic,
            potential: frame.diag.potential,
            total: frame.diag.total,
            probes: session
                .probe_samples()
                .iter()
                .map(|s| [s.d_t1, s.d_t2, s.d_n])
                .collect(),
            flow: flow_slice(session),
            chute: session
                .chute_diag()
                .map(|d| [d.projected_area, d.drag, d.payload_airspeed, d.line_tension_mean]),
            collision,
        };
        let tx = self.tx.as_ref().expect("checked above");
        match tx.try_send(Msg::Frame(msg)) {
            Ok(()) => {
                self.last_collision = counters;
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                if let Some(link) = &self.live {
                    link.dropped();
                }
                Ok(())
            }
            Err(TrySendError::Disconnected(_)) if self.live.is_some() => {
                // The live writer gave up (and said why); go on without it.
                self.tx = None;
                Ok(())
            }
            Err(TrySendError::Disconnected(_)) => Err(match self.close() {
                Err(e) => e,
                Ok(()) => self.sink_err("the Rerun writer stopped".into()),
            }),
        }
    }

    fn finish(&mut self, _session: &Session) -> Result<(), SinkError> {
        if let Some(p) = self.pending_params.take()
            && let Some(tx) = &self.tx
        {
            // At the end a blocking send is fine for a file: nothing is
            // left to stall. A live viewer may have stalled: never wait for it.
            let _ = if self.live.is_some() {
                tx.try_send(Msg::Params(p)).map_err(|_| ())
            } else {
                tx.send(Msg::Params(p)).map_err(|_| ())
            };
        }
        self.close()?;
        if self.dropped > 0 && self.live.is_none() {
            tracing::warn!(
                "{}: {} frames were dropped because the Rerun writer fell behind",
                self.label,
                self.dropped
            );
        }
        Ok(())
    }
}

impl Drop for RerunSink {
    /// Completes the file even when `finish` was not called (a server
    /// session that ends abruptly).
    fn drop(&mut self) {
        if let Err(e) = self.close() {
            tracing::error!("{e}");
        }
    }
}

fn to_f32(a: [f64; 3]) -> [f32; 3] {
    [a[0] as f32, a[1] as f32, a[2] as f32]
}

/// `/probes/<name>/{d_t1,d_t2,d_n}` for each of the session's probes.
fn probe_paths(session: &Session) -> Vec<[EntityPath; 3]> {
    session
        .scene
        .probes
        .iter()
        .map(|p| {
            ["d_t1", "d_t2", "d_n"].map(|c| {
                EntityPath::new(vec![
                    EntityPathPart::new("probes"),
                    EntityPathPart::new(p.name.as_str()),
                    EntityPathPart::new(c),
                ])
            })
        })
        .collect()
}

/// What a session logs once, besides its mesh: the obstacles' display
/// meshes (entity, vertex positions, triangles). Copied out of the session
/// so that a live writer can log it after connecting, on its own thread.
#[derive(Debug, Clone, Default)]
struct Statics {
    obstacles: Vec<ObstacleMesh>,
}

/// An obstacle's entity, vertex positions (m) and triangles.
type ObstacleMesh = (EntityPath, Vec<[f32; 3]>, Vec<[u32; 3]>);

impl Statics {
    fn of(session: &Session) -> Statics {
        let mut obstacles = Vec::new();
        if let Some(c) = &session.collider {
            for (i, o) in c.spec.obstacles.iter().enumerate() {
                let (pos, tris) = o.render_mesh();
                let path = EntityPath::new(vec![
                    EntityPathPart::new("obstacles"),
                    EntityPathPart::new(format!("{}_{i}", o.kind_name())),
                ]);
                obstacles.push((path, pos, tris));
            }
        }
        Statics { obstacles }
    }
}

/// Logs what never changes during a session.
fn log_static(rec: &RecordingStream, statics: &Statics, mesh: &Mesh) -> rerun::RecordingStreamResult<()> {
    rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
    if !mesh.triangles.is_empty() {
        // Only the indices are static; positions and normals are logged per
        // frame as a partial update of the same archetype, so the viewer
        // combines them.
        rec.log_static(
            "/cloth",
            &rerun::Mesh3D::update_fields()
                .with_triangle_indices(mesh.triangles.iter().copied())
                .with_albedo_factor(rerun::Rgba32::from_rgb(0x4a, 0x90, 0xd9)),
        )?;
    }
    if !mesh.curves.is_empty() {
        rec.log_static(
            "/lines",
            &rerun::LineStrips3D::update_fields()
                .with_radii([rerun::Radius::new_ui_points(1.5)])
                .with_colors([rerun::Rgba32::from_rgb(0xe0, 0x80, 0x30)]),
        )?;
    }
    for (path, pos, tris) in &statics.obstacles {
        rec.log_static(
            path.clone(),
            &rerun::Mesh3D::new(pos.iter().copied())
                .with_triangle_indices(tris.iter().copied())
                .with_albedo_factor(rerun::Rgba32::from_rgb(0x99, 0x99, 0x99)),
        )?;
    }
    Ok(())
}

/// The writer thread's state: owns the recording.
struct Writer {
    rec: RecordingStream,
    /// For normals and curves (the topology never changes in a session).
    mesh: Mesh,
    probe_paths: Vec<[EntityPath; 3]>,
    /// Scratch: the frame's positions as f64 for `Mesh::vertex_normals`.
    x64: Vec<f64>,
}

impl Writer {
    /// Logs messages until the channel closes, then flushes the recording.
    /// Stops at the first error.
    fn run(mut self, rx: mpsc::Receiver<Msg>) -> Result<(), String> {
        for msg in rx {
            let res = match msg {
                Msg::Frame(f) => self.frame(&f),
                Msg::Params(p) => self.params(&p),
            };
            res.map_err(|e| format!("Rerun logging failed: {e}"))?;
        }
        self.rec
            .flush_with_timeout(FLUSH_TIMEOUT)
            .map_err(|e| format!("Rerun flush failed: {e}"))?;
        // Dropping the stream joins the SDK's threads, which write the footer.
        Ok(())
    }

    fn set_time(&self, step: u64, sim_time: f64) {
        self.rec.set_time_sequence(TIMELINE_STEP, step as i64);
        self.rec.set_duration_secs(TIMELINE_SIM_TIME, sim_time);
    }

    fn frame(&mut self, f: &FrameMsg) -> rerun::RecordingStreamResult<()> {
        self.set_time(f.step, f.sim_time);
        let pos: &[[f32; 3]] = as_vec3(&f.positions);
        if !self.mesh.triangles.is_empty() {
            self.x64.clear();
            self.x64.extend(f.positions.iter().map(|&v| v as f64));
            let normals = self.mesh.vertex_normals(&self.x64);
            self.rec.log(
                "/cloth",
                &rerun::Mesh3D::update_fields()
                    .with_vertex_positions(pos.iter().copied())
                    .with_vertex_normals(normals.into_iter().map(to_f32)),
            )?;
        }
        if !self.mesh.curves.is_empty() {
            let strips = self.mesh.curves.iter().map(|c| {
                rerun::components::LineStrip3D::from_iter(
                    c.verts.iter().filter_map(|&v| pos.get(v as usize).copied()),
                )
            });
            self.rec.log(
                "/lines",
                &rerun::LineStrips3D::update_fields().with_strips(strips),
            )?;
        }
        for (name, v) in [
            ("/energy/kinetic", f.kinetic),
            ("/energy/potential", f.potential),
            ("/energy/total", f.total),
        ] {
            self.rec.log(name, &rerun::Scalars::single(v))?;
        }
        if let Some((pts, cols)) = &f.flow {
            self.rec.log(
                "/flow/speed_slice",
                &rerun::Points3D::new(pts.iter().copied())
                    .with_colors(cols.iter().map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])))
                    .with_radii([0.02f32]),
            )?;
        }
        if let Some(c) = f.chute {
            for (name, v) in [
                ("/parachute/projected_area", c[0]),
                ("/parachute/drag", c[1]),
                ("/parachute/payload_airspeed", c[2]),
                ("/parachute/line_tension_mean", c[3]),
            ] {
                self.rec.log(name, &rerun::Scalars::single(v))?;
            }
        }
        for &(name, v) in &f.collision {
            self.rec.log(name, &rerun::Scalars::single(v))?;
        }
        for (paths, d) in self.probe_paths.iter().zip(&f.probes) {
            for (path, v) in paths.iter().zip(d) {
                self.rec.log(path.clone(), &rerun::Scalars::single(*v))?;
            }
        }
        Ok(())
    }

    fn params(&self, p: &ParamsMsg) -> rerun::RecordingStreamResult<()> {
        self.set_time(p.step, p.sim_time);
        for (name, v) in [
            ("/params/k", p.params.k),
            ("/params/m", p.params.m),
            ("/params/kappa", p.params.kappa),
            ("/params/dt", p.params.dt),
        ] {
            self.rec.log(name, &rerun::Scalars::single(v))?;
        }
        Ok(())
    }
}

/// Flat `[x0, y0, z0, x1, ...]` as points (a trailing partial vertex is ignored).
fn as_vec3(flat: &[f32]) -> &[[f32; 3]] {
    let (chunks, _) = flat.as_chunks::<3>();
    chunks
}
