//! The REST handlers of DESIGN.md's table (recordings aside, `recordings.rs`).
//! Each one validates its input, sends the sim thread one [`Command`] and
//! shapes the plain-data reply into the API's JSON here, off the sim thread.

use std::path::{Component, Path};

use axum::extract::State;
use axum::http::StatusCode;
use axum::{Extension, Json};
use serde::Deserialize;
use serde_json::{Value, json};

use crate::run::session::Session;
use crate::scene;
use crate::scene::StepPolicy;
use crate::scene::builtin::LookupError;
use crate::serve::auth::{Caller, Presented};
use crate::serve::command::{Command, NewScene, ParamsReply, SceneReply};
use crate::serve::errors::{ApiError, ApiJson};
use crate::serve::names::{check_name, file_name};
use crate::serve::sim_thread::Pacing;
use crate::serve::stats::{stats_json, step_policy_json};
use crate::serve::{AppState, MAX_MANUAL_STEPS};
use crate::sim::ParamsUpdate;
use crate::sim::integrate::Scheme;

pub(super) async fn health() -> Json<Value> {
    Json(json!({"status": "ok"}))
}

/// `GET /api/session`: what this caller may do, for the client to show a
/// read-only panel to viewers.
pub(super) async fn session(
    State(app): State<AppState>,
    Extension(caller): Extension<Caller>,
) -> Json<Value> {
    let g = &app.0.guard;
    Json(json!({
        "role": caller.role.name(),
        "token_required": g.token.is_some(),
        "token": match caller.presented {
            Presented::None => "none",
            Presented::Valid => "valid",
            Presented::Wrong => "wrong",
        },
        "viewers": g.viewers.name(),
    }))
}

/// The built-in scenes and those of the `--scenes` folder, by name.
pub(super) async fn list_scenes(State(app): State<AppState>) -> Json<Vec<String>> {
    Json(app.0.scenes.names())
}

/// The current scene: topology for drawing, obstacles, parameters.
pub(super) async fn get_scene(State(app): State<AppState>) -> Result<Json<Value>, ApiError> {
    let reply = app.0.runner.request(Command::Scene).await?;
    Ok(Json(scene_json(&reply)))
}

fn scene_json(r: &SceneReply) -> Value {
    let info = &r.info;
    let obstacles: Vec<Value> = info
        .obstacles
        .iter()
        .map(|o| {
            let mut v = json!({
                "kind": o.kind,
                "positions": o.positions,
                "triangles": o.triangles,
            });
            // Named shape parameters (scalars as numbers), whatever the kind.
            for (key, value) in &o.parameters {
                v[*key] = if value.len() == 1 {
                    json!(value[0])
                } else {
                    json!(value)
                };
            }
            v
        })
        .collect();
    let (lo, hi) = r.bounds;
    json!({
        "name": info.name,
        "description": info.description,
        "scene_gen": r.scene_gen,
        "n_verts": info.n_verts,
        "vertices": info.n_verts,
        "springs": info.springs,
        "triangles": info.triangles,
        "lines": info.lines,
        "line_segments": info.line_segments,
        "pinned": info.pinned,
        "obstacles": obstacles,
        "bounds": {"min": lo, "max": hi},
        "fps": info.fps,
        "fluid": info.fluid.map(|f| {
            json!({"cells": f.cells, "cell_size": f.cell_size, "origin": f.origin})
        }),
        "stages": r.stages,
        "params": params_json(&r.params),
    })
}

fn params_json(r: &ParamsReply) -> Value {
    let p = r.params;
    json!({
        "k": p.k,
        "m": p.m,
        "kappa": p.kappa,
        "dt": p.dt,
        "scheme": p.scheme.name(),
        "model": p.model.name(),
        "omega_max": r.omega_max,
        "dt_limit": r.dt_limit,
        "omega_dt": r.omega_max * p.dt,
        "schemes": Scheme::ALL.map(|s| s.name()),
        "step_policy": step_policy_json(&r.step_policy),
        "scene_step_policy": scene_policy_json(&r.scene_policy),
    })
}

/// `scene_step_policy`: the scene file's own policy with its Δt in seconds,
/// so a client can PATCH `{scheme, dt}` back to it.
fn scene_policy_json((p, dt): &(StepPolicy, f64)) -> Value {
    let mut v = step_policy_json(p);
    v["dt"] = json!(dt);
    v
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SceneBody {
    name: Option<Value>,
    scene: Option<Value>,
}

pub(super) async fn post_scene(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<SceneBody>,
) -> Result<Json<Value>, ApiError> {
    let inner = &app.0;
    let scenes = inner.scenes.clone();
    // Inline scenes' OBJ paths resolve in the scenes folder (none: the working directory).
    let scene_dir = scenes.dir().map(std::path::Path::to_path_buf).unwrap_or_default();
    let limits = inner.limits;
    // One build at a time; the permit goes into the build and is given back
    // when it ends (even after a timeout), so builds cannot pile up.
    let permit = inner.building.clone().try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "another scene is being built; try again when it is done",
        )
    })?;
    let build = match (body.name, body.scene) {
        (Some(name), None) => {
            let Value::String(name) = name else {
                return Err(ApiError::invalid("name", "must be a string"));
            };
            check_name("name", &name)?;
            let stem = name.strip_suffix(".json").unwrap_or(&name).to_string();
            if scenes.file(&stem).is_none() && scene::builtin::get(&stem).is_none() {
                return Err(ApiError::field(
                    StatusCode::NOT_FOUND,
                    "name",
                    format!(
                        "name: no scene '{stem}' (available: {})",
                        scenes.names().join(", ")
                    ),
                ));
            }
            tokio::task::spawn_blocking(move || {
                let _permit = permit;
                scenes
                    .load(&stem)
                    .map_err(|e| match e {
                        LookupError::Invalid(e) => ApiError::from(e),
                        other => ApiError::from(scene::SceneError {
                            file: stem.clone(),
                            field: "name".into(),
                            reason: other.to_string(),
                        }),
                    })
                    .and_then(|s| built(s, limits.scene_max_verts))
            })
        }
        (None, Some(scene)) => {
            check_inline_paths(&scene)?;
            check_inline_size(&scene, limits.scene_max_verts)?;
            tokio::task::spawn_blocking(move || {
                let _permit = permit;
                scene::from_value(scene, "inline scene", &scene_dir)
                    .map_err(ApiError::from)
                    .and_then(|s| built(s, limits.scene_max_verts))
            })
        }
        _ => {
            return Err(ApiError::invalid(
                "(root)",
                "give exactly one of {\"name\": \"...\"} or {\"scene\": {...}}",
            ));
        }
    };
    let limit = std::time::Duration::from_secs_f64(limits.scene_build_s);
    let new = match tokio::time::timeout(limit, build).await {
        Err(_) => {
            return Err(ApiError::invalid(
                "scene",
                format!(
                    "took longer than {} s to build (the network limit); load it from the command line instead",
                    limits.scene_build_s
                ),
            ));
        }
        Ok(joined) => joined.map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("building the scene failed: {e}"),
            )
        })??,
    };
    let loaded = inner.runner.request(|r| Command::Load(Box::new(new), r)).await?;
    let mut summary = scene_json(&loaded.scene);
    if let Some(p) = loaded.recording_stopped {
        summary["recording_stopped"] = json!(file_name(&p));
    }
    Ok(Json(summary))
}

/// A validated scene becomes a session unless its mesh is over the
/// network's vertex cap (checked before the costly part: springs, ω_max).
fn built(s: scene::Scene, max_verts: usize) -> Result<NewScene, ApiError> {
    let n = s.mesh.n_verts();
    if n > max_verts {
        return Err(too_many_verts("mesh", n as u64, max_verts));
    }
    let session = Session::new(s);
    // κ beyond the damping part of the step limit is refused at load, as a
    // PATCH of it is, before the running scene is replaced.
    session
        .world
        .check_damping_limit()
        .map_err(|e| ApiError::invalid(format!("material.{}", e.field), e.reason))?;
    Ok(NewScene::new(session))
}

fn too_many_verts(field: &str, n: u64, max: usize) -> ApiError {
    ApiError::invalid(
        field,
        format!("{n} vertices is over the limit of {max} for scenes loaded over the network"),
    )
}

/// Refuses an inline mesh whose size fields alone exceed the vertex cap,
/// before anything is built (grid, disk, cross, chain; other kinds are
/// counted once built).
fn check_inline_size(scene: &Value, max_verts: usize) -> Result<(), ApiError> {
    let Some(mesh) = scene.get("mesh") else {
        return Ok(());
    };
    let num = |key: &str| mesh.get(key).and_then(Value::as_u64);
    let est = match mesh.get("kind").and_then(Value::as_str) {
        Some("grid") => mesh.get("cells").and_then(Value::as_array).and_then(|c| {
            let nx = c.first()?.as_u64()?;
            let ny = c.get(1)?.as_u64()?;
            Some(nx.saturating_add(1).saturating_mul(ny.saturating_add(1)))
        }),
        Some("disk") => num("rings").map(|r| {
            r.saturating_mul(r.saturating_add(1))
                .saturating_mul(3)
                .saturating_add(1)
        }),
        Some("cross") => num("cells").map(|c| c.saturating_add(1).saturating_mul(c.saturating_add(1))),
        Some("chain") => num("segments").map(|s| s.saturating_add(1)),
        _ => None,
    };
    match est {
        Some(n) if n > max_verts as u64 => Err(too_many_verts("mesh", n, max_verts)),
        _ => Ok(()),
    }
}

/// An inline scene may name an OBJ file: only plain relative paths inside
/// the scenes folder, like scene names.
fn check_inline_paths(scene: &Value) -> Result<(), ApiError> {
    if let Some(Value::String(p)) = scene.get("mesh").and_then(|m| m.get("path")) {
        let path = Path::new(p);
        let ok = !p.is_empty() && path.components().all(|c| matches!(c, Component::Normal(_)));
        if !ok {
            return Err(ApiError::field(
                StatusCode::BAD_REQUEST,
                "mesh.path",
                format!(
                    "mesh.path: must be a relative path inside the scenes folder, without '..' (got {p:?})"
                ),
            ));
        }
    }
    Ok(())
}

pub(super) async fn get_params(State(app): State<AppState>) -> Result<Json<Value>, ApiError> {
    let reply = app.0.runner.request(Command::Params).await?;
    Ok(Json(params_json(&reply)))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ParamsBody {
    k: Option<f64>,
    m: Option<f64>,
    kappa: Option<f64>,
    dt: Option<f64>,
    scheme: Option<String>,
}

pub(super) async fn patch_params(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<ParamsBody>,
) -> Result<Json<Value>, ApiError> {
    let scheme = match &body.scheme {
        None => None,
        Some(s) => Some(Scheme::from_name(s).ok_or_else(|| {
            ApiError::invalid(
                "scheme",
                format!("unknown scheme '{s}' (expected {})", Scheme::names()),
            )
        })?),
    };
    let up = ParamsUpdate {
        k: body.k,
        m: body.m,
        kappa: body.kappa,
        dt: body.dt,
        scheme,
    };
    let reply = app.0.runner.request(|r| Command::SetParams(up, r)).await??;
    Ok(Json(params_json(&reply)))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ControlBody {
    action: String,
    steps: Option<u64>,
    pacing: Option<String>,
}

pub(super) async fn control(
    State(app): State<AppState>,
    ApiJson(body): ApiJson<ControlBody>,
) -> Result<Json<Value>, ApiError> {
    let pacing = match &body.pacing {
        None => None,
        Some(p) => Some(Pacing::from_name(p).ok_or_else(|| {
            ApiError::invalid(
                "pacing",
                format!("unknown pacing '{p}' (expected realtime, fast)"),
            )
        })?),
    };
    if body.action != "play" && pacing.is_some() {
        return Err(ApiError::invalid("pacing", "only goes with the action 'play'"));
    }
    if body.action != "step" && body.steps.is_some() {
        return Err(ApiError::invalid("steps", "only goes with the action 'step'"));
    }
    let runner = &app.0.runner;
    match body.action.as_str() {
        "play" => runner.request(|r| Command::Play(pacing, r)).await??,
        "pause" => runner.request(Command::Pause).await?,
        "reset" => runner.request(Command::Reset).await?,
        "step" => {
            let n = body.steps.unwrap_or(1);
            if !(1..=MAX_MANUAL_STEPS).contains(&n) {
                return Err(ApiError::invalid(
                    "steps",
                    format!("must be between 1 and {MAX_MANUAL_STEPS} (got {n})"),
                ));
            }
            runner.request(|r| Command::Step(n, r)).await??;
        }
        other => {
            return Err(ApiError::invalid(
                "action",
                format!("unknown action '{other}' (expected play, pause, reset, step)"),
            ));
        }
    }
    Ok(Json(stats_json(&app.0, &runner.stats())))
}

pub(super) async fn stats(State(app): State<AppState>) -> Json<Value> {
    Json(stats_json(&app.0, &app.0.runner.stats()))
}
