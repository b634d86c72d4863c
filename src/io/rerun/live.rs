//! Live Rerun: the recorder's entities streamed to a running viewer over
//! the SDK's gRPC connection (`drape run|serve --rerun-connect ADDR`).
//!
//! What the SDK (0.36.3) does with an unreachable viewer decides the design.
//! Its gRPC client retries to connect forever and, meanwhile, queues up to
//! 100 messages, then *blocks* the thread that logs; its batcher in front
//! blocks too once 50 MB are in flight. Dropping a stream that never
//! connected waits ~5 s, and a stream connected to a viewer that stalls can
//! block for good. Hence:
//! - the writer thread, not the caller, connects: a TCP probe first (a
//!   refused port is known at once), then the SDK's client, waited for
//!   [`CONNECT_WAIT`]; the stream (its store info, the static topology) is
//!   built only once connected, so nothing ever queues for a viewer that is
//!   not there;
//! - after each message the writer reads the client's state; a viewer that
//!   went away (the SDK never reconnects) ends the writer, and the sink then
//!   stops copying frames;
//! - either is reported once through [`LiveStatus`] (stderr for `drape run`,
//!   the log and `GET /api/stats` for the server), and again only after a
//!   later stream reached a viewer;
//! - memory stays bounded by the sink's queue ([`super::QUEUE_FRAMES`]
//!   frames, dropped and counted when full) plus the SDK's own bounds;
//! - `finish` waits at most [`FINISH_WAIT`] for the writer to flush, then
//!   leaves it behind with a warning.

use std::net::{TcpStream, ToSocketAddrs};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rerun::RecordingStream;
use rerun::external::re_uri::{ProxyUri, RedapUri};
use rerun::log::{ChunkBatcherConfig, LogMsg};
use rerun::sink::{GrpcSink, GrpcSinkConnectionState, LogSink, SinkFlushError};

use super::{APP_ID, Msg, QUEUE_FRAMES, RerunSink, Statics, Writer, log_static, probe_paths};
use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::run::sink::{FrameSink, SinkError};
use crate::sim::Params;

/// How long the writer waits for a viewer to accept the connection.
pub const CONNECT_WAIT: Duration = Duration::from_secs(3);

/// How long the writer's final flush may take.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(5);

/// How long `finish` waits for the writer (its queue, the flush, closing).
pub const FINISH_WAIT: Duration = Duration::from_secs(10);

/// The gRPC port a Rerun viewer listens on by default.
const DEFAULT_PORT: u16 = 9876;

/// Where a live stream goes: the message proxy of a Rerun viewer or of a
/// `rerun --serve-grpc` server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveTarget {
    uri: ProxyUri,
}

impl LiveTarget {
    /// Parses `--rerun-connect`'s ADDR: `HOST:PORT` (e.g. `127.0.0.1:9876`,
    /// `[::1]:9876`, `viewer.lan:9876`), or a Rerun gRPC URL with the
    /// `/proxy` path (`rerun+http://HOST:PORT/proxy`; `rerun://` and
    /// `rerun+https://` for TLS). The error says what is wrong, without the
    /// flag's name (the caller adds it).
    pub fn parse(addr: &str) -> Result<LiveTarget, String> {
        let addr = addr.trim();
        let example =
            format!("expected HOST:PORT or rerun+http://HOST:PORT/proxy, e.g. 127.0.0.1:{DEFAULT_PORT}");
        if addr.is_empty() {
            return Err(format!("empty address ({example})"));
        }
        let url = if addr.contains("://") {
            addr.to_string()
        } else {
            let (host, port) = addr
                .rsplit_once(':')
                .ok_or_else(|| format!("'{addr}' has no port ({example})"))?;
            let port_ok = port.parse::<u16>().is_ok_and(|p| p > 0);
            if !port_ok {
                return Err(format!(
                    "'{addr}': the port must be a number from 1 to 65535 (got '{port}')"
                ));
            }
            if host.is_empty() || host.contains(['/', '?', '#', '@', ' ']) {
                return Err(format!(
                    "'{addr}': '{host}' is not a host name or IP address ({example})"
                ));
            }
            format!("rerun+http://{addr}/proxy")
        };
        match url.parse::<RedapUri>() {
            Ok(RedapUri::Proxy(uri)) => Ok(LiveTarget { uri }),
            Ok(_) => Err(format!(
                "'{addr}' is not a viewer's gRPC proxy URL: the path must be /proxy ({example})"
            )),
            Err(e) => Err(format!("'{addr}': {e} ({example})")),
        }
    }

    /// The URL the SDK connects to, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    pub fn url(&self) -> String {
        self.uri.to_string()
    }

    /// `host:port` for the TCP probe (IPv6 without brackets for the resolver).
    fn host_port(&self) -> (String, u16) {
        let origin = self.uri.origin.to_string();
        let host = origin
            .split_once("://")
            .map_or(origin.as_str(), |(_, rest)| rest)
            .rsplit_once(':')
            .map_or("", |(h, _)| h)
            .trim_start_matches('[')
            .trim_end_matches(']')
            .to_string();
        (host, self.uri.origin.port)
    }
}

/// Where a live stream stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveState {
    /// Connecting to the viewer (at most [`CONNECT_WAIT`]).
    Connecting,
    /// Connected; frames are streamed.
    Streaming,
    /// No viewer accepted the connection; nothing is streamed.
    Unreachable,
    /// The viewer went away (or stalled past the final flush); nothing more
    /// is streamed to it.
    Lost,
    /// The stream was finished and flushed.
    Closed,
}

impl LiveState {
    /// The state's name in `GET /api/stats` (`rerun_live.state`).
    pub fn name(self) -> &'static str {
        match self {
            LiveState::Connecting => "connecting",
            LiveState::Streaming => "streaming",
            LiveState::Unreachable => "unreachable",
            LiveState::Lost => "lost",
            LiveState::Closed => "closed",
        }
    }
}

/// A snapshot of a [`LiveStatus`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveReport {
    /// The viewer's URL.
    pub url: String,
    /// The latest stream's state.
    pub state: LiveState,
    /// Why the latest stream is unreachable or lost.
    pub error: Option<String>,
    /// Streams opened so far (one per scene in the server).
    pub streams: u64,
    /// Frames handed to the SDK for the viewer, all streams.
    pub frames_sent: u64,
    /// Frames dropped because the viewer (or the SDK) fell behind, all streams.
    pub frames_dropped: u64,
}

/// How the live streams to one viewer are doing, shared by the sinks'
/// writer threads and whoever reports (the CLI, the server's stats).
/// Failures are passed to `warn` once, and again only after a later stream
/// reached the viewer. Updates from a stream that was replaced (a scene
/// load) do not overwrite the newer stream's state.
#[derive(Debug)]
pub struct LiveStatus {
    warn: fn(&str),
    inner: Mutex<StatusInner>,
}

#[derive(Debug)]
struct StatusInner {
    report: LiveReport,
    /// The number of the latest stream (1, 2, …).
    stream: u64,
    /// A failure was passed to `warn` and no stream reached the viewer since.
    warned: bool,
}

impl LiveStatus {
    /// Status for streams to `target`; `warn` gets each one-time message
    /// (one line, naming the URL).
    pub fn new(target: &LiveTarget, warn: fn(&str)) -> LiveStatus {
        LiveStatus {
            warn,
            inner: Mutex::new(StatusInner {
                report: LiveReport {
                    url: target.url(),
                    state: LiveState::Connecting,
                    error: None,
                    streams: 0,
                    frames_sent: 0,
                    frames_dropped: 0,
                },
                stream: 0,
                warned: false,
            }),
        }
    }

    /// The current state and counters.
    pub fn report(&self) -> LiveReport {
        self.lock().report.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, StatusInner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new stream begins; returns its number.
    fn begin(&self) -> u64 {
        let mut g = self.lock();
        g.stream += 1;
        g.report.streams += 1;
        g.report.state = LiveState::Connecting;
        g.report.error = None;
        g.stream
    }

    /// Sets stream `n`'s state, if it is still the latest.
    fn set(&self, n: u64, state: LiveState) {
        let mut g = self.lock();
        if g.stream == n {
            g.report.state = state;
            if state == LiveState::Streaming {
                g.warned = false;
            }
        }
    }

    /// Whether stream `n` is the latest and in `state`.
    fn is(&self, n: u64, state: LiveState) -> bool {
        let g = self.lock();
        g.stream == n && g.report.state == state
    }

    /// Stream `n` failed (`state` is `Unreachable` or `Lost`) for `why`;
    /// warns unless a warning is still standing.
    fn fail(&self, n: u64, state: LiveState, why: String) {
        let mut g = self.lock();
        if g.stream != n {
            return;
        }
        g.report.state = state;
        g.report.error = Some(why.clone());
        let first = !g.warned;
        g.warned = true;
        drop(g);
        if first {
            (self.warn)(&why);
        }
    }

    /// A warning that is not a change of state (dropped frames at the end).
    fn note(&self, what: &str) {
        (self.warn)(what);
    }

    fn sent(&self) {
        self.lock().report.frames_sent += 1;
    }

    fn dropped(&self) {
        self.lock().report.frames_dropped += 1;
    }
}

/// A live sink's side of its status: the stream's number, and a way to
/// tell when the writer thread has ended.
#[derive(Debug)]
pub(super) struct Link {
    status: Arc<LiveStatus>,
    stream: u64,
    /// Disconnected when the writer thread ends (its sender is dropped).
    done: Receiver<()>,
}

impl Link {
    pub(super) fn dropped(&self) {
        self.status.dropped();
    }

    /// Waits up to [`FINISH_WAIT`] for the writer; a writer that does not
    /// end by then (a stalled viewer) is left behind, and reported.
    pub(super) fn wait(&self, handle: JoinHandle<Result<(), String>>, dropped: u64) {
        match self.done.recv_timeout(FINISH_WAIT) {
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let url = self.status.report().url;
                self.status.fail(
                    self.stream,
                    LiveState::Lost,
                    format!(
                        "live Rerun: the viewer at {url} did not take the last frames within {} s; not waiting for it",
                        FINISH_WAIT.as_secs()
                    ),
                );
                return;
            }
            Ok(()) | Err(mpsc::RecvTimeoutError::Disconnected) => {
                // The writer reports its own failures; its result is only
                // the file writer's business.
                let _ = handle.join();
            }
        }
        // After a failure (already reported) the count would only be noise.
        if dropped > 0 && self.status.is(self.stream, LiveState::Closed) {
            let url = self.status.report().url;
            self.status.note(&format!(
                "live Rerun: {dropped} frames were not streamed to {url} because the viewer fell behind"
            ));
        }
    }
}

/// [`RerunSink::connect`]: starts the writer thread, which connects.
pub(super) fn connect(
    target: &LiveTarget,
    status: Arc<LiveStatus>,
    session: &Session,
) -> Result<RerunSink, SinkError> {
    let stream = status.begin();
    let job = Job {
        target: target.clone(),
        status: status.clone(),
        stream,
        name: session.scene.name.clone(),
        statics: Statics::of(session),
        writer_parts: (session.world.topo.mesh.clone(), probe_paths(session)),
    };
    let (tx, rx) = mpsc::sync_channel(QUEUE_FRAMES);
    let (done_tx, done) = mpsc::channel::<()>();
    let handle = std::thread::Builder::new()
        .name("rerun-live".into())
        .spawn(move || {
            let _done = done_tx;
            job.run(rx);
            Ok(())
        })
        .map_err(|e| SinkError {
            path: target.url(),
            reason: format!("cannot start the Rerun writer thread: {e}"),
        })?;
    let link = Link { status, stream, done };
    Ok(RerunSink::with_writer(target.url(), None, tx, handle, Some(link)))
}

/// What the live writer thread needs, copied out of the session.
struct Job {
    target: LiveTarget,
    status: Arc<LiveStatus>,
    stream: u64,
    /// The recording's name in the viewer (the scene's).
    name: String,
    statics: Statics,
    writer_parts: (crate::sim::mesh::Mesh, Vec<[rerun::EntityPath; 3]>),
}

impl Job {
    /// Connects, then logs messages until the channel closes or the viewer
    /// goes away; every failure goes to the status.
    fn run(self, rx: Receiver<Msg>) {
        let url = self.target.url();
        let (rec, grpc) = match open(&self.target, &self.name) {
            Ok(v) => v,
            Err(why) => {
                let msg =
                    format!("live Rerun: no viewer at {url} ({why}); the simulation goes on without it");
                self.status.fail(self.stream, LiveState::Unreachable, msg);
                return;
            }
        };
        let (mesh, probe_paths) = self.writer_parts;
        let mut w = Writer {
            rec,
            mesh,
            probe_paths,
            x64: Vec::new(),
        };
        let lost = |why: String| {
            let msg =
                format!("live Rerun: lost the viewer at {url} ({why}); the simulation goes on without it");
            self.status.fail(self.stream, LiveState::Lost, msg);
        };
        if let Err(e) = log_static(&w.rec, &self.statics, &w.mesh) {
            return lost(e.to_string());
        }
        self.status.set(self.stream, LiveState::Streaming);
        for msg in rx {
            let is_frame = matches!(msg, Msg::Frame(_));
            let res = match msg {
                Msg::Frame(f) => w.frame(&f),
                Msg::Params(p) => w.params(&p),
            };
            if let Err(e) = res {
                return lost(e.to_string());
            }
            if let GrpcSinkConnectionState::Disconnected(r) = grpc.status() {
                return lost(disconnect_reason(r));
            }
            if is_frame {
                self.status.sent();
            }
        }
        match w.rec.flush_with_timeout(FLUSH_TIMEOUT) {
            Ok(()) => self.status.set(self.stream, LiveState::Closed),
            Err(e) => lost(format!("final flush: {e}")),
        }
        // Dropping `w` closes the stream; after a flush that is quick.
    }
}

fn disconnect_reason(r: Result<(), rerun::sink::GrpcSinkConnectionFailure>) -> String {
    match r {
        Ok(()) => "it closed the connection".into(),
        Err(e) => e.to_string(),
    }
}

/// Connects to the viewer and builds the stream on that connection.
fn open(target: &LiveTarget, name: &str) -> Result<(RecordingStream, Arc<GrpcSink>), String> {
    probe(target)?;
    let grpc = Arc::new(GrpcSink::new(target.uri.clone()));
    let t0 = Instant::now();
    loop {
        match grpc.status() {
            GrpcSinkConnectionState::Connected => break,
            GrpcSinkConnectionState::Disconnected(r) => return Err(disconnect_reason(r)),
            GrpcSinkConnectionState::Connecting { .. } if t0.elapsed() > CONNECT_WAIT => {
                return Err(format!("no gRPC connection within {} s", CONNECT_WAIT.as_secs()));
            }
            GrpcSinkConnectionState::Connecting { .. } => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    let (_, store_info, properties, batcher, hooks, _) = rerun::RecordingStreamBuilder::new(APP_ID)
        .recording_name(name.to_string())
        .enabled(true)
        .into_args();
    let rec = RecordingStream::new(
        store_info,
        properties,
        batcher,
        hooks,
        Box::new(Shared(grpc.clone())),
    )
    .map_err(|e| e.to_string())?;
    // As in files: the contract's timelines only.
    rec.set_log_time_enabled(false);
    Ok((rec, grpc))
}

/// A TCP connection to the viewer's port: a refused or unresolvable
/// address fails here at once with the OS's reason, instead of the SDK
/// retrying in silence.
fn probe(target: &LiveTarget) -> Result<(), String> {
    let (host, port) = target.host_port();
    let addrs: Vec<_> = (host.as_str(), port)
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {host}: {e}"))?
        .collect();
    let mut last = format!("{host} has no address");
    for a in addrs {
        match TcpStream::connect_timeout(&a, CONNECT_WAIT) {
            Ok(_) => return Ok(()),
            Err(e) => last = e.to_string(),
        }
    }
    Err(last)
}

/// The SDK's gRPC sink behind an `Arc`, so that the writer can read the
/// connection's state while the stream owns the sink.
struct Shared(Arc<GrpcSink>);

impl LogSink for Shared {
    fn send(&self, msg: LogMsg) {
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        self.0.flush_blocking(timeout)
    }

    fn default_batcher_config(&self) -> ChunkBatcherConfig {
        self.0.default_batcher_config()
    }
}

/// The server's live stream: one stream per scene (a new recording in the
/// viewer at every scene load, named after the scene, and a new try to
/// connect), all reporting to one [`LiveStatus`].
#[derive(Debug)]
pub struct LiveStream {
    target: LiveTarget,
    status: Arc<LiveStatus>,
    sink: Option<RerunSink>,
}

impl LiveStream {
    /// Starts streaming `session`, with its current state as the first
    /// frame (so that a paused server shows too).
    pub fn start(target: LiveTarget, status: Arc<LiveStatus>, session: &mut Session) -> LiveStream {
        let mut s = LiveStream {
            target,
            status,
            sink: None,
        };
        s.restart(session);
        let diag = session.world.diagnostics();
        s.frame(session, &session.frame_with(diag));
        s
    }

    /// A new scene: the old stream finishes on its own thread (the caller
    /// does not wait), a new one starts with `session`.
    pub fn restart(&mut self, session: &Session) {
        if let Some(mut old) = self.sink.take() {
            old.detach();
        }
        match RerunSink::connect(&self.target, self.status.clone(), session) {
            Ok(s) => {
                let st = &session.world.state;
                let mut s = s;
                s.log_params(&session.world.params(), st.t, st.step);
                self.sink = Some(s);
            }
            Err(e) => {
                let n = self.status.begin();
                self.status
                    .fail(n, LiveState::Unreachable, format!("live Rerun: {e}"));
            }
        }
    }

    /// Streams an output frame (never fails: troubles go to the status).
    pub fn frame(&mut self, session: &Session, frame: &Frame) {
        if let Some(s) = &mut self.sink {
            let _ = s.frame(session, frame);
        }
    }

    /// Streams a parameter change.
    pub fn log_params(&mut self, params: &Params, sim_time: f64, step: u64) {
        if let Some(s) = &mut self.sink {
            s.log_params(params, sim_time, step);
        }
    }

    /// Flushes and closes the stream, waiting at most [`FINISH_WAIT`].
    pub fn finish(&mut self, session: &Session) {
        if let Some(mut s) = self.sink.take() {
            let _ = s.finish(session);
        }
    }

    /// How the stream is doing.
    pub fn status(&self) -> &Arc<LiveStatus> {
        &self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    static SEEN: Mutex<Vec<String>> = Mutex::new(Vec::new());

    /// The server opens one stream per scene: a viewer that stays away is
    /// reported once, not at every load; a stream that reached the viewer
    /// re-arms the warning; a replaced stream cannot overwrite the state of
    /// the one after it.
    #[test]
    fn failures_warn_once_until_a_stream_reaches_the_viewer() {
        let t = LiveTarget::parse("127.0.0.1:9").unwrap();
        let s = LiveStatus::new(&t, |m| SEEN.lock().unwrap().push(m.to_string()));
        let a = s.begin();
        s.fail(a, LiveState::Unreachable, "a".into());
        let b = s.begin();
        assert_eq!(s.report().state, LiveState::Connecting);
        s.fail(b, LiveState::Unreachable, "b".into());
        assert_eq!(*SEEN.lock().unwrap(), ["a"]);
        let r = s.report();
        assert_eq!(
            (r.state, r.error.as_deref(), r.streams),
            (LiveState::Unreachable, Some("b"), 2)
        );

        s.fail(a, LiveState::Lost, "stale".into());
        s.set(a, LiveState::Closed);
        assert_eq!(s.report().error.as_deref(), Some("b"));
        assert_eq!(s.report().state, LiveState::Unreachable);

        let c = s.begin();
        s.set(c, LiveState::Streaming);
        assert!(s.is(c, LiveState::Streaming) && !s.is(b, LiveState::Streaming));
        s.fail(c, LiveState::Lost, "c".into());
        assert_eq!(*SEEN.lock().unwrap(), ["a", "c"]);
    }

    #[test]
    fn addresses_become_proxy_urls() {
        for (addr, url, host, port) in [
            (
                "127.0.0.1:9876",
                "rerun+http://127.0.0.1:9876/proxy",
                "127.0.0.1",
                9876,
            ),
            (
                " localhost:9000 ",
                "rerun+http://localhost:9000/proxy",
                "localhost",
                9000,
            ),
            ("[::1]:9876", "rerun+http://[::1]:9876/proxy", "::1", 9876),
            (
                "rerun+http://10.0.0.2:1234/proxy",
                "rerun+http://10.0.0.2:1234/proxy",
                "10.0.0.2",
                1234,
            ),
        ] {
            let t = LiveTarget::parse(addr).unwrap_or_else(|e| panic!("{addr}: {e}"));
            assert_eq!(t.url(), url, "{addr}");
            assert_eq!(t.host_port(), (host.to_string(), port), "{addr}");
        }
        for bad in [
            "",
            "9876",
            "host:",
            "host:70000",
            "a b:1",
            "rerun+http://h:1/catalog",
            "ftp://h:1/proxy",
        ] {
            let e = LiveTarget::parse(bad).unwrap_err();
            assert!(!e.is_empty(), "{bad}");
        }
    }

    /// Nothing listening: the probe says so at once (no SDK retry loop).
    #[test]
    fn probe_of_a_closed_port_fails_fast() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let t = LiveTarget::parse(&format!("127.0.0.1:{port}")).unwrap();
        let t0 = Instant::now();
        assert!(probe(&t).is_err());
        assert!(t0.elapsed() < CONNECT_WAIT, "{:?}", t0.elapsed());
    }
}
