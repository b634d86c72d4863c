//! Who may do what (DESIGN.md, "Access"): one middleware in front of every
//! route checks the `Host` header (DNS rebinding), the `Origin` of browser
//! requests and WebSocket upgrades, the caller's role, and the rate of
//! mutating calls.
//!
//! Roles: a **viewer** may `GET` and open `/ws`; a **controller** may also
//! `POST`/`PATCH` (load scenes, change parameters, control, record). On a
//! loopback address with no token configured everyone is a controller (one
//! person, one machine). Otherwise the server has a control token (given,
//! or generated at start) and a caller is a controller only with it, as
//! `Authorization: Bearer TOKEN` or `?token=TOKEN`. Refusals are JSON
//! errors: 401 when no token was given, 403 when it was wrong, and nothing
//! changes. With `--viewers token` viewing needs the token too (the static
//! client files and `/api/health` stay open, so the page can load and read
//! its token from the URL).

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::extract::{ConnectInfo, Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::serve::errors::ApiError;

/// Whether viewing (GET, `/ws`) needs the token too.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Viewers {
    /// Anyone who can reach the server may watch (default).
    #[default]
    Open,
    /// Watching needs the control token as well.
    Token,
}

impl Viewers {
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "open" => Some(Viewers::Open),
            "token" => Some(Viewers::Token),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Viewers::Open => "open",
            Viewers::Token => "token",
        }
    }
}

/// The access settings of [`Config`](crate::serve::Config).
#[derive(Debug, Clone, PartialEq)]
pub struct Access {
    /// The control token (`--token`, or the `DRAPE_TOKEN` environment
    /// variable read by the CLI). `None` on loopback: everyone controls;
    /// `None` elsewhere: one is generated at start.
    pub token: Option<String>,
    pub viewers: Viewers,
    /// Host names besides the bound address that requests may name in
    /// `Host` (and browsers in `Origin`), e.g. the machine's DNS name.
    pub allow_hosts: Vec<String>,
    /// Trust `X-Forwarded-Host` / `X-Forwarded-For` from a reverse proxy
    /// in front (for the Host check and the per-client rate limit). Behind
    /// a proxy the server cannot tell local from remote callers, so a
    /// token is required even when it listens on loopback.
    pub behind_proxy: bool,
    /// Mutating calls per second each client may make (sustained), and the
    /// burst it may make at once; beyond that 429.
    pub mutations_per_s: f64,
    pub mutation_burst: f64,
}

impl Default for Access {
    fn default() -> Self {
        Self {
            token: None,
            viewers: Viewers::Open,
            allow_hosts: Vec::new(),
            behind_proxy: false,
            mutations_per_s: 20.0,
            mutation_burst: 60.0,
        }
    }
}

/// Least length of a `--token`.
pub const MIN_TOKEN_LEN: usize = 16;

/// Checks a configured token: long enough and URL-safe (it travels in
/// `?token=` unescaped).
pub fn check_token(t: &str) -> Result<(), String> {
    if t.len() < MIN_TOKEN_LEN {
        return Err(format!(
            "must be at least {MIN_TOKEN_LEN} characters (got {})",
            t.len()
        ));
    }
    if !t
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-_.~".contains(&b))
    {
        return Err("may hold only letters, digits, '-', '_', '.' and '~'".into());
    }
    Ok(())
}

/// A fresh 128-bit token as 32 hex digits, from the OS's random source.
pub fn generate_token() -> String {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    let from_os = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes));
    if from_os.is_err() {
        // No /dev/urandom: std's per-process random hash keys, mixed with
        // the clock, are the next best source without another crate.
        use std::hash::{BuildHasher, Hasher};
        for chunk in bytes.chunks_mut(8) {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u128(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos())
                    .unwrap_or(0),
            );
            chunk.copy_from_slice(&h.finish().to_le_bytes()[..chunk.len()]);
        }
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Compares two byte strings in time that depends only on their lengths.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let diff = a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y));
    std::hint::black_box(diff) == 0
}

/// What a caller may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Viewer,
    Controller,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Controller => "controller",
        }
    }
}

/// The token a request carried, checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presented {
    None,
    Valid,
    Wrong,
}

/// The resolved access rules of a running server.
#[derive(Debug)]
pub struct Guard {
    /// `None`: open (loopback, no token): everyone controls.
    pub token: Option<String>,
    pub viewers: Viewers,
    bound: SocketAddr,
    allow_hosts: Vec<String>,
    /// Also allowed as `Origin` (`--cors-origin`).
    cors_origin: Option<String>,
    behind_proxy: bool,
    limiter: Limiter,
}

impl Guard {
    /// The rules for a server bound to `bound` (the real address, port 0
    /// resolved). Off loopback (or behind a proxy) without a token, one is
    /// generated.
    pub fn new(access: &Access, bound: SocketAddr, cors_origin: Option<String>) -> Self {
        let needs_token = access.behind_proxy || !bound.ip().is_loopback();
        let token = match &access.token {
            Some(t) => Some(t.clone()),
            None if needs_token || access.viewers == Viewers::Token => Some(generate_token()),
            None => None,
        };
        Self {
            token,
            viewers: access.viewers,
            bound,
            allow_hosts: access
                .allow_hosts
                .iter()
                .map(|h| h.to_ascii_lowercase())
                .collect(),
            cors_origin,
            behind_proxy: access.behind_proxy,
            limiter: Limiter::new(access.mutations_per_s, access.mutation_burst),
        }
    }

    fn presented(&self, req: &Request) -> Presented {
        let Some(expected) = &self.token else {
            return Presented::None;
        };
        let given = bearer(req.headers()).or_else(|| query_token(req.uri().query()));
        match given {
            None => Presented::None,
            Some(t) if constant_time_eq(t.as_bytes(), expected.as_bytes()) => Presented::Valid,
            Some(_) => Presented::Wrong,
        }
    }

    /// Is `host` (a `Host` header value or an origin's authority) a name
    /// this server answers to? The bound address (any loopback name when
    /// bound to loopback; any IP literal when bound to all interfaces,
    /// since an IP literal cannot be rebound), and the allowed names.
    pub fn host_ok(&self, host: &str) -> bool {
        let host = host.trim().to_ascii_lowercase();
        let name = strip_port(&host);
        if self.allow_hosts.iter().any(|h| h == &host || h == name) {
            return true;
        }
        let ip = self.bound.ip();
        if name == "localhost" {
            return ip.is_loopback() || ip.is_unspecified();
        }
        let literal = name.trim_start_matches('[').trim_end_matches(']');
        match literal.parse::<IpAddr>() {
            Ok(a) => ip.is_unspecified() || a == ip || (ip.is_loopback() && a.is_loopback()),
            Err(_) => false,
        }
    }

    fn origin_ok(&self, origin: &str) -> bool {
        if self.cors_origin.as_deref() == Some(origin) {
            return true;
        }
        let Some(rest) = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
        else {
            return false;
        };
        self.host_ok(rest.trim_end_matches('/'))
    }

    /// The role of a caller.
    pub fn role(&self, p: Presented) -> Role {
        if self.token.is_none() || p == Presented::Valid {
            Role::Controller
        } else {
            Role::Viewer
        }
    }

    fn client_ip(&self, req: &Request) -> Option<IpAddr> {
        if self.behind_proxy
            && let Some(ip) = forwarded_for(req.headers())
        {
            return Some(ip);
        }
        req.extensions()
            .get::<ConnectInfo<SocketAddr>>()
            .map(|c| c.0.ip())
    }
}

/// What the middleware found out about a request, for the handlers
/// (`GET /api/session`).
#[derive(Debug, Clone, Copy)]
pub struct Caller {
    pub role: Role,
    pub presented: Presented,
}

fn refuse(status: StatusCode, msg: impl Into<String>) -> Response {
    ApiError::new(status, msg).into_response()
}

/// The access middleware (see the module docs).
pub async fn check(State(g): State<Arc<Guard>>, mut req: Request, next: Next) -> Response {
    let headers = req.headers();
    let forwarded = g
        .behind_proxy
        .then(|| header_str(headers, "x-forwarded-host"))
        .flatten();
    let host = forwarded.or_else(|| header_str(headers, header::HOST.as_str()));
    match host {
        None => return refuse(StatusCode::FORBIDDEN, "Host: missing"),
        Some(h) if !g.host_ok(h) => {
            return refuse(
                StatusCode::FORBIDDEN,
                format!(
                    "Host: '{h}' is not this server's address ({}); start the server with --allow-host NAME to allow it",
                    g.bound
                ),
            );
        }
        Some(_) => {}
    }
    if let Some(origin) = header_str(headers, header::ORIGIN.as_str())
        && !g.origin_ok(origin)
    {
        return refuse(
            StatusCode::FORBIDDEN,
            format!(
                "Origin: '{origin}' is not this server; start the server with --allow-host NAME to allow it"
            ),
        );
    }
    let presented = g.presented(&req);
    let role = g.role(presented);
    let path = req.uri().path();
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    let viewing = path == "/ws" || (path.starts_with("/api/") && path != "/api/health");
    let needs_token = (mutating && path.starts_with("/api/")) || (viewing && g.viewers == Viewers::Token);
    if needs_token && role != Role::Controller {
        let what = if mutating {
            "this call changes the simulation"
        } else {
            "viewing"
        };
        return match presented {
            Presented::Wrong => refuse(StatusCode::FORBIDDEN, "token: wrong token"),
            _ => refuse(
                StatusCode::UNAUTHORIZED,
                format!(
                    "token: {what} needs the control token (Authorization: Bearer TOKEN or ?token=TOKEN)"
                ),
            ),
        };
    }
    if mutating
        && path.starts_with("/api/")
        && let Some(ip) = g.client_ip(&req)
        && !g.limiter.allow(ip)
    {
        return refuse(
            StatusCode::TOO_MANY_REQUESTS,
            format!(
                "rate: more than {} changes per second from {ip}; slow down",
                g.limiter.rate
            ),
        );
    }
    req.extensions_mut().insert(Caller { role, presented });
    next.run(req).await
}

fn header_str<'a>(h: &'a HeaderMap, name: &str) -> Option<&'a str> {
    h.get(name).and_then(|v| v.to_str().ok())
}

fn bearer(h: &HeaderMap) -> Option<&str> {
    let v = header_str(h, header::AUTHORIZATION.as_str())?;
    let (scheme, rest) = v.split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
}

fn query_token(q: Option<&str>) -> Option<&str> {
    q?.split('&').find_map(|kv| kv.strip_prefix("token="))
}

/// The client the proxy saw: the last `X-Forwarded-For` entry (the one our
/// proxy appended; earlier ones are the client's own claims).
fn forwarded_for(h: &HeaderMap) -> Option<IpAddr> {
    header_str(h, "x-forwarded-for")?
        .rsplit(',')
        .next()?
        .trim()
        .parse()
        .ok()
}

/// `name` of `name:port` / `[v6]:port` / `name`.
fn strip_port(host: &str) -> &str {
    if let Some(end) = host.find(']') {
        return &host[..=end];
    }
    match host.rsplit_once(':') {
        Some((name, port)) if port.bytes().all(|b| b.is_ascii_digit()) => name,
        _ => host,
    }
}

/// Per-client token buckets for mutating calls.
#[derive(Debug)]
struct Limiter {
    rate: f64,
    burst: f64,
    buckets: Mutex<HashMap<IpAddr, (f64, Instant)>>,
}

/// Buckets kept before idle full ones are forgotten.
const MAX_BUCKETS: usize = 4096;

impl Limiter {
    fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate: rate.max(0.0),
            burst: burst.max(1.0),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    fn allow(&self, ip: IpAddr) -> bool {
        let now = Instant::now();
        let mut map = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        if map.len() >= MAX_BUCKETS {
            let (rate, burst) = (self.rate, self.burst);
            map.retain(|_, (level, at)| *level + rate * now.duration_since(*at).as_secs_f64() < burst);
        }
        let (level, at) = map.entry(ip).or_insert((self.burst, now));
        *level = (*level + self.rate * now.duration_since(*at).as_secs_f64()).min(self.burst);
        *at = now;
        if *level >= 1.0 {
            *level -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard(bound: &str, allow: &[&str]) -> Guard {
        let access = Access {
            allow_hosts: allow.iter().map(|s| s.to_string()).collect(),
            ..Access::default()
        };
        Guard::new(&access, bound.parse().unwrap(), None)
    }

    #[test]
    fn hosts_are_the_bound_address_or_allowed_names() {
        let g = guard("127.0.0.1:8080", &["drape.lan"]);
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "[::1]:8080",
            "drape.lan",
            "DRAPE.lan:443",
        ] {
            assert!(g.host_ok(ok), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "10.0.0.1:8080",
            "",
            "localhost.evil.example",
        ] {
            assert!(!g.host_ok(bad), "{bad}");
        }
        let all = guard("0.0.0.0:8080", &[]);
        assert!(all.host_ok("192.168.1.20:8080") && all.host_ok("localhost"));
        assert!(!all.host_ok("rebound.example:8080"));
        assert!(g.origin_ok("http://localhost:8080") && !g.origin_ok("http://evil.example"));
        assert!(!g.origin_ok("null"));
    }

    #[test]
    fn tokens_off_loopback_are_generated_and_compared_exactly() {
        assert!(guard("127.0.0.1:0", &[]).token.is_none());
        let g = guard("0.0.0.0:0", &[]);
        let t = g.token.clone().expect("generated off loopback");
        assert_eq!(t.len(), 32);
        assert_ne!(t, guard("0.0.0.0:0", &[]).token.unwrap(), "fresh each start");
        assert!(constant_time_eq(t.as_bytes(), t.as_bytes()));
        assert!(!constant_time_eq(t.as_bytes(), &t.as_bytes()[1..]));
        assert!(check_token("short").is_err() && check_token(&t).is_ok());
        assert!(check_token("sixteen chars ok").is_err(), "no spaces");
    }

    #[test]
    fn the_limiter_allows_a_burst_then_the_rate() {
        let l = Limiter::new(0.0, 3.0);
        let ip: IpAddr = "10.0.0.1".parse().unwrap();
        assert_eq!((0..5).filter(|_| l.allow(ip)).count(), 3);
        assert!(l.allow("10.0.0.2".parse().unwrap()), "per client");
    }
}
