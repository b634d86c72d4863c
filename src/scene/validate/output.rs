//! What a run records and for how long: `"probes"`, `"duration"` and
//! `"output"`.

use super::Ctx;
use super::vertices::resolve_vertex;
use crate::scene::SceneError;
use crate::scene::file::SceneFile;
use crate::scene::typed::Probe;
use crate::sim::mesh::Mesh;

pub(super) struct Output {
    pub probes: Vec<Probe>,
    /// Simulated duration of a headless run, s (default 10).
    pub duration: f64,
    /// Frames per simulated second (default 60).
    pub fps: f64,
}

pub(super) fn validate(ctx: &Ctx, raw: &SceneFile, mesh: &Mesh) -> Result<Output, SceneError> {
    let mut probes = Vec::new();
    for (i, p) in raw.probes.iter().enumerate() {
        let v = resolve_vertex(ctx, &format!("probes[{i}].vertex"), mesh, &p.vertex, p.at)?;
        probes.push(Probe {
            name: p.name.clone().unwrap_or_else(|| format!("probe{i}")),
            vertex: v,
        });
    }
    let duration = match raw.duration {
        Some(d) => ctx.positive("duration", d)?,
        None => 10.0,
    };
    let fps = match &raw.output {
        Some(o) => {
            let f = ctx.positive("output.fps", o.fps)?;
            if f > 10_000.0 {
                return Err(ctx.err("output.fps", "at most 10000"));
            }
            f
        }
        None => 60.0,
    };
    Ok(Output {
        probes,
        duration,
        fps,
    })
}
