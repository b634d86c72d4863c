//! The sweep file (`sweeps/*.json`): its serde schema and its validation
//! into a [`Sweep`], with errors that name the sweep file and the field.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;

/// A sweep error: which sweep file, which field or variant, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct SweepError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: String,
    #[serde(default)]
    description: Option<String>,
    scene: Value,
    axes: Vec<AxisFile>,
    #[serde(default)]
    product: Option<String>,
    #[serde(default)]
    run: serde_json::Map<String, Value>,
    #[serde(default)]
    keep: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisFile {
    pointer: String,
    #[serde(default)]
    values: Option<Vec<Value>>,
    #[serde(default)]
    range: Option<RangeFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeFile {
    start: f64,
    stop: f64,
    num: usize,
    #[serde(default)]
    scale: Option<String>,
}

/// How the axes combine into variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Product {
    /// Every combination (the first axis varies slowest).
    Grid,
    /// Equal-length axes side by side: variant i takes value i of each.
    Zip,
}

/// One axis: where in the scene, and the values it takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// An RFC 6901 JSON pointer into the scene.
    pub pointer: String,
    pub values: Vec<Value>,
}

/// What a variant keeps besides its `--json` report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Keep {
    /// The probe CSV (cloth scenes) or the parachute series CSV (fluid scenes).
    pub series: bool,
    pub obj: bool,
    pub rrd: bool,
}

/// The `drape run` options every variant runs with.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunOptions {
    pub duration: Option<f64>,
    pub steps: Option<u64>,
    pub scheme: Option<String>,
    pub dt: Option<f64>,
    /// Worker threads of each `drape run` (default 1: variants run side by
    /// side, and a fixed thread count keeps the results bit-reproducible).
    pub threads: usize,
}

impl RunOptions {
    /// The `drape run` flags, in a fixed order.
    pub fn args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(d) = self.duration {
            a.extend(["--duration".to_string(), format!("{d}")]);
        }
        if let Some(s) = self.steps {
            a.extend(["--steps".to_string(), s.to_string()]);
        }
        if let Some(s) = &self.scheme {
            a.extend(["--scheme".to_string(), s.clone()]);
        }
        if let Some(dt) = self.dt {
            a.extend(["--dt".to_string(), format!("{dt}")]);
        }
        a.extend(["--threads".to_string(), self.threads.to_string()]);
        a
    }
}

/// A validated sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub name: String,
    pub description: Option<String>,
    /// The sweep file as given (for error messages).
    pub file: String,
    /// The base scene, as JSON, with an OBJ mesh path made absolute.
    pub scene: Value,
    /// The folder relative paths of the base scene resolve against.
    pub scene_base: PathBuf,
    pub axes: Vec<Axis>,
    pub product: Product,
    pub run: RunOptions,
    pub keep: Keep,
}

fn err(file: &str, field: impl Into<String>, reason: impl Into<String>) -> SweepError {
    SweepError {
        file: file.to_string(),
        field: field.into(),
        reason: reason.into(),
    }
}

/// Reads and validates a sweep file (the variants are checked by
/// [`super::expand`]).
pub fn load(path: &Path) -> Result<Sweep, SweepError> {
    let file = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| err(&file, "(file)", format!("cannot read: {e}")))?;
    let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    parse_str(&text, &file, &base)
}

/// Parses and validates sweep text; `base` is the folder a relative
/// `scene` path resolves against.
pub fn parse_str(text: &str, file: &str, base: &Path) -> Result<Sweep, SweepError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let raw: SweepFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let field = if path == "." || path.is_empty() {
            "(root)".to_string()
        } else {
            path
        };
        err(file, field, e.into_inner().to_string())
    })?;
    validate(raw, file, base)
}

fn validate(raw: SweepFile, file: &str, base: &Path) -> Result<Sweep, SweepError> {
    if raw.name.trim().is_empty()
        || !raw
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(err(file, "name", "must be non-empty letters, digits, '_' or '-'"));
    }
    let (scene, scene_base) = base_scene(&raw.scene, file, base)?;
    if raw.axes.is_empty() {
        return Err(err(file, "axes", "at least one axis is needed"));
    }
    let mut axes = Vec::with_capacity(raw.axes.len());
    for (i, a) in raw.axes.iter().enumerate() {
        axes.push(axis(a, file, &format!("axes[{i}]"))?);
    }
    for i in 0..axes.len() {
        for j in 0..i {
            if axes[i].pointer == axes[j].pointer {
                return Err(err(
                    file,
                    format!("axes[{i}].pointer"),
                    format!("'{}' is already axes[{j}]", axes[i].pointer),
                ));
            }
        }
    }
    let product = match raw.product.as_deref() {
        None | Some("grid") => Product::Grid,
        Some("zip") => Product::Zip,
        Some(other) => {
            return Err(err(
                file,
                "product",
                format!("unknown product '{other}' (expected grid or zip)"),
            ));
        }
    };
    if product == Product::Zip {
        let n = axes[0].values.len();
        if let Some((i, a)) = axes.iter().enumerate().find(|(_, a)| a.values.len() != n) {
            return Err(err(
                file,
                format!("axes[{i}]"),
                format!(
                    "zip needs axes of equal length ({} values, axes[0] has {n})",
                    a.values.len()
                ),
            ));
        }
    }
    Ok(Sweep {
        name: raw.name,
        description: raw.description,
        file: file.to_string(),
        scene,
        scene_base,
        axes,
        product,
        run: run_options(&raw.run, file)?,
        keep: keep(&raw.keep, file)?,
    })
}

/// The base scene: a path relative to the sweep file, or an inline object.
fn base_scene(v: &Value, file: &str, base: &Path) -> Result<(Value, PathBuf), SweepError> {
    let (mut scene, scene_base) = match v {
        Value::String(p) => {
            let path = base.join(p);
            let text = std::fs::read_to_string(&path)
                .map_err(|e| err(file, "scene", format!("cannot read {}: {e}", path.display())))?;
            let value: Value = serde_json::from_str(&text)
                .map_err(|e| err(file, "scene", format!("{}: not JSON: {e}", path.display())))?;
            (value, path.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
        Value::Object(_) => (v.clone(), base.to_path_buf()),
        _ => {
            return Err(err(
                file,
                "scene",
                "must be a path to a scene file or an inline scene object",
            ));
        }
    };
    if !scene.is_object() {
        return Err(err(file, "scene", "the scene must be a JSON object"));
    }
    // Variant files live in the output folder: an OBJ mesh path relative to
    // the base scene must still find its file from there.
    if let Some(mesh) = scene.get_mut("mesh")
        && mesh.get("kind").and_then(Value::as_str) == Some("obj")
        && let Some(Value::String(p)) = mesh.get_mut("path")
        && Path::new(p.as_str()).is_relative()
    {
        let abs = scene_base.join(p.as_str());
        *p = std::fs::canonicalize(&abs).unwrap_or(abs).display().to_string();
    }
    Ok((scene, scene_base))
}

fn axis(a: &AxisFile, file: &str, field: &str) -> Result<Axis, SweepError> {
    if !(a.pointer.starts_with('/') && a.pointer.len() > 1) {
        return Err(err(
            file,
            format!("{field}.pointer"),
            "must be a JSON pointer such as \"/material/k\"",
        ));
    }
    let values = match (&a.values, &a.range) {
        (Some(v), None) => {
            if v.is_empty() {
                return Err(err(file, format!("{field}.values"), "must not be empty"));
            }
            v.clone()
        }
        (None, Some(r)) => range_values(r, file, &format!("{field}.range"))?,
        (Some(_), Some(_)) => return Err(err(file, field, "give either values or range, not both")),
        (None, None) => return Err(err(file, field, "needs values or range")),
    };
    Ok(Axis {
        pointer: a.pointer.clone(),
        values,
    })
}

fn range_values(r: &RangeFile, file: &str, field: &str) -> Result<Vec<Value>, SweepError> {
    if !(r.start.is_finite() && r.stop.is_finite()) {
        return Err(err(file, field, "start and stop must be finite"));
    }
    if r.num < 2 || r.num > 10_000 {
        return Err(err(file, format!("{field}.num"), "must be between 2 and 10000"));
    }
    let log = match r.scale.as_deref() {
        None | Some("linear") => false,
        Some("log") => true,
        Some(o) => {
            return Err(err(
                file,
                format!("{field}.scale"),
                format!("unknown scale '{o}' (expected linear or log)"),
            ));
        }
    };
    if log && !(r.start > 0.0 && r.stop > 0.0) {
        return Err(err(file, field, "a log range needs start > 0 and stop > 0"));
    }
    let n = (r.num - 1) as f64;
    Ok((0..r.num)
        .map(|i| {
            let s = i as f64 / n;
            let v = if log {
                (r.start.ln() + s * (r.stop.ln() - r.start.ln())).exp()
            } else {
                r.start + s * (r.stop - r.start)
            };
            // Ends exactly as written.
            let v = if i == 0 {
                r.start
            } else if i == r.num - 1 {
                r.stop
            } else {
                v
            };
            Value::from(v)
        })
        .collect())
}

fn run_options(run: &serde_json::Map<String, Value>, file: &str) -> Result<RunOptions, SweepError> {
    let mut o = RunOptions {
        threads: 1,
        ..RunOptions::default()
    };
    let positive = |k: &str, v: &Value| -> Result<f64, SweepError> {
        match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            _ => Err(err(file, format!("run.{k}"), "must be a finite number > 0")),
        }
    };
    for (k, v) in run {
        match k.as_str() {
            "duration" => o.duration = Some(positive(k, v)?),
            "dt" => o.dt = Some(positive(k, v)?),
            "steps" => {
                o.steps = Some(
                    v.as_u64()
                        .filter(|&s| s > 0)
                        .ok_or_else(|| err(file, "run.steps", "must be a whole number > 0"))?,
                )
            }
            "scheme" => {
                let s = v
                    .as_str()
                    .ok_or_else(|| err(file, "run.scheme", "must be a scheme name"))?;
                if crate::sim::integrate::Scheme::from_name(s).is_none() {
                    return Err(err(
                        file,
                        "run.scheme",
                        format!(
                            "unknown scheme '{s}' (expected {})",
                            crate::sim::integrate::Scheme::names()
                        ),
                    ));
                }
                o.scheme = Some(s.to_string());
            }
            "threads" => {
                o.threads = v
                    .as_u64()
                    .filter(|&t| (1..=1024).contains(&t))
                    .ok_or_else(|| err(file, "run.threads", "must be a whole number from 1 to 1024"))?
                    as usize
            }
            other => {
                return Err(err(
                    file,
                    format!("run.{other}"),
                    "unknown run option (expected duration, steps, scheme, dt, threads)",
                ));
            }
        }
    }
    if o.duration.is_some() && o.steps.is_some() {
        return Err(err(file, "run", "give duration or steps, not both"));
    }
    Ok(o)
}

fn keep(list: &[String], file: &str) -> Result<Keep, SweepError> {
    let mut k = Keep::default();
    for (i, s) in list.iter().enumerate() {
        match s.as_str() {
            "json" => {}
            "series" => k.series = true,
            "obj" => k.obj = true,
            "rrd" => k.rrd = true,
            other => {
                return Err(err(
                    file,
                    format!("keep[{i}]"),
                    format!("unknown output '{other}' (expected json, series, obj, rrd)"),
                ));
            }
        }
    }
    Ok(k)
}
