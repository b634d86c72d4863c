//! `drape serve`: the live server until Ctrl-C.

use std::path::PathBuf;

use super::{ServeArgs, bad};

pub(super) fn cmd_serve(a: ServeArgs) -> anyhow::Result<()> {
    use std::io::Write;
    use tracing_subscriber::EnvFilter;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,tower_http=info")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    if !a.scene.is_file() {
        return Err(bad(format!("{}: (file): no such scene file", a.scene.display())));
    }
    let scene_dir = match a.scene.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut config = crate::serve::Config::new(scene_dir, a.scene.clone());
    config.addr = a.addr;
    config.rrd = a.rrd;
    config.cors_origin = a.cors_origin;
    if let Some(r) = a.recordings {
        config.recordings_dir = r;
    }
    if let Some(w) = a.web {
        config.web_dir = w;
    }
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
        out.flush()?;
        drop(out);
        tokio::signal::ctrl_c().await?;
        tracing::info!("Ctrl-C: shutting down");
        server.shutdown().await?;
        Ok(())
    })
}
