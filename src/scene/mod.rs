//! Scene files (`scenes/*.json`, contract in DESIGN.md), parsed at the
//! boundary: the raw serde schema (`file`), validation block by block into a
//! typed `Scene` with SI units and resolved vertex sets (`validate`, errors
//! naming file, field and reason), and building the `World` + `Stepper` with
//! only the stages the scene uses (`build`).
//!
//! | module | what |
//! |---|---|
//! | `file` | every serde type of the scene format (`SceneFile`, `*File`) |
//! | `validate` | one validator per block (mesh, lines, material, pins, drive, initial, integrator, collision, fluid, output), sharing one context |
//! | `typed` | the validated `Scene` |
//! | `build` | `Scene` → `World`, `Stepper`, collider |
//! | `tolerance` | scheme `"auto"`: the cheapest scheme for a tolerance; `StepPolicy`, the step a run uses and why |
//!
//! JSON shapes live here and in `serve`; nothing in the numerical core
//! derives `Deserialize` or `Serialize`.

mod build;
pub mod builtin;
pub mod file;
mod tolerance;
mod typed;
mod validate;

use std::path::Path;

pub use build::{Built, apply_perturb, build};
pub use file::*;
pub use tolerance::{
    PAPER_OMEGA_DT, StepPolicy, ToleranceChoice, choice_for_tolerance, choose_for_tolerance,
};
pub use typed::{DtChoice, Perturb, Probe, Relax, Scene};
pub use validate::collision;

/// A scene error: which file, which field (a JSON path), and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct SceneError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

/// Reads and validates a scene file.
pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| SceneError {
        file: file.clone(),
        field: "(file)".into(),
        reason: format!("cannot read: {e}"),
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut scene = parse_str(&text, &file, &base)?;
    scene.source = Some(path.to_path_buf());
    Ok(scene)
}

/// Parses and validates scene JSON; `file` names it in errors and `base` is
/// the folder OBJ paths are relative to.
pub fn parse_str(text: &str, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let raw: SceneFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        SceneError {
            file: file.to_string(),
            field: if path == "." || path.is_empty() {
                "(root)".into()
            } else {
                path
            },
            reason: clean_serde_message(&inner.to_string()),
        }
    })?;
    validate::validate(raw, file, base)
}

/// Parses from a JSON value (inline scenes over REST).
pub fn from_value(value: serde_json::Value, file: &str, base: &Path) -> Result<Scene, SceneError> {
    let raw: SceneFile = serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        SceneError {
            file: file.to_string(),
            field: if path == "." { "(root)".into() } else { path },
            reason: clean_serde_message(&e.into_inner().to_string()),
        }
    })?;
    validate::validate(raw, file, base)
}

fn clean_serde_message(s: &str) -> String {
    // serde_json appends " at line L column C"; keep it, it helps in files.
    s.to_string()
}
