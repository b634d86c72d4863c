//! Validation of a raw `SceneFile` into a typed `Scene`, one module per
//! block of the file. Every validator takes the same `Ctx`, which names the
//! file and builds the `SceneError`s; the first error found is the one
//! reported, so the blocks are checked in a fixed order (the order below).

pub mod collision;
mod drive;
mod fluid;
mod initial;
mod integrator;
mod lines;
mod material;
mod mesh;
mod output;
mod pins;
mod vertices;

use std::path::Path;

use crate::scene::SceneError;
use crate::scene::file::SceneFile;
use crate::scene::typed::Scene;
use crate::sim::ParamRange;

/// What every block validator shares: the file name for the errors, and
/// the path of the block being checked (empty at the top level; fields are
/// named from the top of the file).
struct Ctx<'a> {
    file: &'a str,
    /// Prefix of every field named through this context, e.g. `collision.`.
    within: &'a str,
}

impl<'a> Ctx<'a> {
    fn new(file: &'a str) -> Self {
        Ctx { file, within: "" }
    }

    /// The same file, with fields named inside the block at `prefix`.
    fn within(&self, prefix: &'a str) -> Ctx<'a> {
        Ctx {
            file: self.file,
            within: prefix,
        }
    }

    fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.to_string(),
            field: format!("{}{}", self.within, field.into()),
            reason: reason.into(),
        }
    }

    /// `v` when it lies in `range`, else an error naming `field`.
    fn in_range(&self, field: &str, range: ParamRange, v: f64) -> Result<f64, SceneError> {
        if range.admits(v) {
            Ok(v)
        } else {
            Err(self.err(
                field,
                format!("must be a finite number {} (got {v})", range.bound()),
            ))
        }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        self.in_range(field, ParamRange::Positive, v)
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        self.in_range(field, ParamRange::NonNegative, v)
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be finite (got {v})")))
        }
    }

    fn finite3(&self, field: &str, v: [f64; 3]) -> Result<[f64; 3], SceneError> {
        if v.iter().all(|c| c.is_finite()) {
            Ok(v)
        } else {
            Err(self.err(field, "every component must be finite"))
        }
    }
}

/// Checks every block of `raw`; `file` names it in errors and `base` is the
/// folder OBJ paths are relative to.
pub(super) fn validate(raw: SceneFile, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let ctx = Ctx::new(file);
    if raw.name.trim().is_empty() {
        return Err(ctx.err("name", "must not be empty"));
    }
    let mesh::Surface {
        mut mesh,
        plane,
        canopy: canopy_built,
    } = mesh::validate(&ctx, &raw.mesh, base)?;
    let mut scales = lines::attach(&ctx, &mut mesh, &raw.lines)?;
    let material = material::validate(&ctx, &raw.material)?;
    let canopy = canopy_built.as_ref().map(|c| c.roles(material.m, &mut scales));
    let pinned = pins::validate(&ctx, raw.pin.as_ref(), raw.fluid.is_some(), &mesh, plane)?;
    let mut drive = drive::validate(&ctx, raw.drive.as_ref(), &mesh, plane, &pinned)?;
    let initial = initial::validate(&ctx, raw.initial.as_ref(), canopy_built.as_ref(), &mesh)?;
    if initial.velocity.is_some() {
        drive.initial_velocity = initial.velocity;
    }
    let (scheme, dt) = integrator::validate(&ctx, raw.integrator.as_ref())?;
    let collision = match &raw.collision {
        None => None,
        Some(c) => Some(collision::validate_in(&ctx.within("collision."), c)?),
    };
    let fluid = match &raw.fluid {
        None => None,
        Some(f) => Some(fluid::validate(&ctx, f, &mesh, canopy.as_ref())?),
    };
    let output = output::validate(&ctx, &raw, &mesh)?;
    let n_moving = (0..mesh.n_verts() as u32)
        .filter(|v| pinned.binary_search(v).is_err())
        .count();
    // A surface held rigidly in a stream is a valid scene: the flow moves.
    if n_moving == 0 && fluid.is_none() {
        return Err(ctx.err("pin", "pins every vertex: nothing can move"));
    }

    Ok(Scene {
        name: raw.name,
        description: raw.description,
        source: None,
        mesh,
        model: material.model,
        k: material.k,
        m: material.m,
        kappa: material.kappa,
        rest_scale: material.rest_scale,
        damping: material.damping,
        drive,
        relax: initial.relax,
        perturb: initial.perturb,
        scheme,
        dt,
        collision,
        mass_scale: scales.mass,
        kappa_scale: scales.kappa,
        probes: output.probes,
        duration: output.duration,
        fps: output.fps,
        initial_positions: initial.positions,
        canopy,
        fluid,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::file::DtFile;
    use crate::sim::ParamsUpdate;

    const SHEET: &str = r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [3, 3]},
        "pin": {"boundary": true}, "integrator": {"dt": 1e-4}}"#;

    fn sheet() -> SceneFile {
        serde_json::from_str(SHEET).expect("valid test scene")
    }

    /// k, m, κ and Δt are refused by the scene file exactly when the live
    /// update (`PATCH /api/params`) refuses them, and the scene's error names
    /// the scene field.
    #[test]
    fn scene_and_live_updates_share_the_parameter_ranges() {
        let scene = validate(sheet(), "t.json", Path::new(".")).expect("valid");
        let world = crate::scene::build(&scene).world;
        for v in [
            -1.0,
            -0.0,
            0.0,
            1e-12,
            0.5,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            type Set = fn(&mut SceneFile, f64);
            // Live updates of k, m, κ come with a Δt far below the
            // stability limit, and a live Δt is scaled down, so only the
            // range can refuse them.
            let tiny_dt = Some(1e-15);
            let cases: [(&str, Set, ParamsUpdate); 4] = [
                (
                    "material.k",
                    |r, v| r.material.k = v,
                    ParamsUpdate {
                        k: Some(v),
                        dt: tiny_dt,
                        ..Default::default()
                    },
                ),
                (
                    "material.m",
                    |r, v| r.material.m = v,
                    ParamsUpdate {
                        m: Some(v),
                        dt: tiny_dt,
                        ..Default::default()
                    },
                ),
                (
                    "material.kappa",
                    |r, v| r.material.kappa = v,
                    ParamsUpdate {
                        kappa: Some(v),
                        dt: tiny_dt,
                        ..Default::default()
                    },
                ),
                (
                    "integrator.dt",
                    |r, v| r.integrator.as_mut().expect("has integrator").dt = Some(DtFile::Seconds(v)),
                    ParamsUpdate {
                        dt: Some(if v > 0.0 { v * 1e-6 } else { v }),
                        ..Default::default()
                    },
                ),
            ];
            for (field, set, update) in cases {
                let mut raw = sheet();
                set(&mut raw, v);
                let from_file = validate(raw, "t.json", Path::new("."));
                let live = world.clone().apply_params(&update);
                assert_eq!(
                    from_file.is_ok(),
                    live.is_ok(),
                    "{field} = {v}: {from_file:?} vs {live:?}"
                );
                if let Err(e) = from_file {
                    assert_eq!(e.field, field);
                    assert!(e.reason.contains("must be a finite number"), "{e}");
                }
            }
        }
    }
}
