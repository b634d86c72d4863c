//! `drape serve`: the live server until SIGINT or SIGTERM.

use super::{ServeArgs, bad};
use crate::scene::builtin::{self, Catalog, SceneRef};

pub(super) fn cmd_serve(a: ServeArgs) -> anyhow::Result<()> {
    use std::io::Write;
    use tracing_subscriber::EnvFilter;
    // The Rerun SDK's gRPC client logs its own error when a live viewer
    // goes away; the live stream reports that once itself (`rerun_live`).
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| EnvFilter::new("info,tower_http=info,re_grpc_client=off")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    let initial = SceneRef::parse(&a.scene);
    // The folder whose scenes load by name: --scenes, else that of a scene
    // file given, else none (the built-in scenes only).
    let dir = match (&a.scenes, &initial) {
        (Some(d), _) => {
            if !d.is_dir() {
                return Err(bad(format!("--scenes: {}: no such folder", d.display())));
            }
            Some(d.clone())
        }
        (None, SceneRef::File(p)) => Some(match p.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => ".".into(),
        }),
        (None, SceneRef::Name(_)) => None,
    };
    let scenes = Catalog::new(dir);
    match &initial {
        SceneRef::File(p) if !p.is_file() => {
            return Err(bad(format!("{}: (file): no such scene file", p.display())));
        }
        SceneRef::Name(n) if scenes.file(n).is_none() && builtin::get(n).is_none() => {
            return Err(bad(format!(
                "{n}: no such scene (built-in: {}; a file needs a '/' or the .json suffix)",
                scenes.names().join(", ")
            )));
        }
        _ => {}
    }
    let mut config = crate::serve::Config::new(".", ".");
    config.scenes = scenes;
    config.initial_scene = initial;
    config.addr = a.addr;
    config.rrd = a.rrd;
    config.rerun_connect = a.rerun_connect;
    config.cors_origin = a.cors_origin;
    config.access.token = a
        .token
        .or_else(|| std::env::var("DRAPE_TOKEN").ok().filter(|t| !t.is_empty()));
    config.access.viewers = crate::serve::auth::Viewers::from_name(&a.viewers).unwrap_or_default();
    config.access.allow_hosts = a.allow_host;
    config.access.behind_proxy = a.behind_proxy;
    config.limits.record_file_bytes = a.max_recording_mb.saturating_mul(1 << 20);
    config.limits.record_total_bytes = a.max_recordings_total_mb.saturating_mul(1 << 20);
    config.limits.scene_max_verts = a.max_scene_verts;
    config.limits.max_ws_clients = a.max_clients;
    config.recordings_dir = a.recordings;
    config.web_dir = a.web;
    config.runner.running = !a.paused;
    if a.fast {
        config.runner.pacing = crate::serve::sim_thread::Pacing::Fast;
    }
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let server = crate::serve::spawn(config).await.map_err(|e| match e {
            crate::serve::ServerError::Bind { .. } => anyhow::Error::new(e),
            other => bad(other.to_string()),
        })?;
        // Tests and scripts read this line to learn the port.
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on http://{}", server.addr)?;
        if let Some(url) = server.control_url() {
            writeln!(out, "control (keep it private): {url}")?;
        }
        out.flush()?;
        drop(out);
        crate::serve::shutdown_signal().await;
        tracing::info!("SIGINT/SIGTERM: shutting down");
        server.shutdown().await?;
        Ok(())
    })
}
