//! Parameter studies (`drape sweep expand|run|collect`): a sweep file names
//! a base scene, axes (a JSON pointer into the scene and the values it
//! takes) and the `drape run` options; `expand` writes one validated scene
//! per variant and a manifest, `run` runs the manifest N processes at a time
//! and never re-runs finished work, `collect` tabulates chosen report fields
//! against the axes. `scripts/sweep_ray.py` runs the same manifest on a Ray
//! cluster and writes the same result files.
//!
//! Layout of the output folder `DIR`:
//! - `manifest.json`: `{"sweep", "drape_version", "variants": [{"id",
//!   "values": {POINTER: VALUE}, "hash", "scene", "args", "threads"}]}`;
//! - `scenes/ID.json`: the variant's scene;
//! - `results/ID.json`: the variant's `drape run --json` object;
//!   `results/ID.error.json` when it failed (`{"id", "exit", "error"}`);
//!   `results/ID.{series.csv,obj,rrd}` as `keep` asks;
//! - `table.csv`, `table.md`, and `plot.png` from `collect`.
//!
//! A variant's id is its index and a hash of what it runs (scene, run
//! options, drape version): a result under that id is the result of exactly
//! that variant, so a resumed sweep skips it, and an edited sweep re-runs
//! only the variants whose hash changed.

mod file;
mod run;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use file::{Axis, Keep, Product, RunOptions, Sweep, SweepError, load, parse_str};
pub use run::{RunCounts, collect, run};

/// One variant of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub id: String,
    /// The value of every axis, keyed by its pointer.
    pub values: serde_json::Map<String, Value>,
    /// FNV-1a 64 of the canonical scene JSON, the run arguments and the
    /// drape version, in hex.
    pub hash: String,
    /// The scene file, relative to the output folder.
    pub scene: String,
    /// The `drape` arguments that run the variant, paths relative to the
    /// output folder (every runner, local or Ray, runs exactly these with
    /// the output folder as its working directory).
    pub args: Vec<String>,
    /// Worker threads the run uses (the resources a cluster task declares).
    pub threads: usize,
    /// Whether the scene has a fluid (a parachute: heavy, one per worker).
    pub fluid: bool,
}

/// `DIR/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub sweep: String,
    pub drape_version: String,
    pub variants: Vec<Variant>,
}

impl Manifest {
    pub fn read(dir: &Path) -> Result<Self, SweepError> {
        let path = dir.join("manifest.json");
        let file = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|e| SweepError {
            file: file.clone(),
            field: "(file)".into(),
            reason: format!("cannot read: {e} (run `drape sweep expand` first)"),
        })?;
        serde_json::from_str(&text).map_err(|e| SweepError {
            file,
            field: "(root)".into(),
            reason: e.to_string(),
        })
    }
}

/// The axis values of every variant, in order (grid: the first axis varies
/// slowest; zip: side by side).
pub fn combinations(sweep: &Sweep) -> Vec<Vec<Value>> {
    match sweep.product {
        Product::Zip => (0..sweep.axes[0].values.len())
            .map(|i| sweep.axes.iter().map(|a| a.values[i].clone()).collect())
            .collect(),
        Product::Grid => {
            let mut out: Vec<Vec<Value>> = vec![Vec::new()];
            for a in &sweep.axes {
                out = out
                    .into_iter()
                    .flat_map(|prefix| {
                        a.values.iter().map(move |v| {
                            let mut p = prefix.clone();
                            p.push(v.clone());
                            p
                        })
                    })
                    .collect();
            }
            out
        }
    }
}

/// `"/material/k=500, /integrator/scheme=rk4"`: a variant named by its axis values.
pub fn describe(values: &serde_json::Map<String, Value>) -> String {
    values
        .iter()
        .map(|(k, v)| {
            format!(
                "{k}={}",
                v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string())
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Sets `pointer` (RFC 6901) in `doc` to `value`, creating missing object
/// members on the way; array elements must exist.
pub fn set_pointer(doc: &mut Value, pointer: &str, value: Value) -> Result<(), String> {
    let tokens: Vec<String> = pointer
        .strip_prefix('/')
        .ok_or_else(|| format!("'{pointer}' does not start with '/'"))?
        .split('/')
        .map(|t| t.replace("~1", "/").replace("~0", "~"))
        .collect();
    let mut cur = doc;
    for (i, t) in tokens.iter().enumerate() {
        let last = i + 1 == tokens.len();
        let here = tokens[..i].join("/");
        cur = match cur {
            Value::Object(map) => {
                if last {
                    map.insert(t.clone(), value);
                    return Ok(());
                }
                map.entry(t.clone())
                    .or_insert_with(|| Value::Object(Default::default()))
            }
            Value::Array(arr) => {
                let idx: usize = t
                    .parse()
                    .map_err(|_| format!("'/{here}' is an array: '{t}' is not an index"))?;
                let len = arr.len();
                let slot = arr
                    .get_mut(idx)
                    .ok_or_else(|| format!("'/{here}' has {len} elements: no index {idx}"))?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
            other => return Err(format!("'/{here}' is {}, not an object or array", kind(other))),
        };
    }
    Err(format!("'{pointer}' names no member"))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// JSON with object keys sorted at every level (stable for hashing,
/// whatever order the parser kept).
pub fn canonical(v: &Value) -> String {
    let mut s = String::new();
    write_canonical(v, &mut s);
    s
}

fn write_canonical(v: &Value, out: &mut String) {
    match v {
        Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String((*k).clone()).to_string());
                out.push(':');
                write_canonical(&m[k.as_str()], out);
            }
            out.push('}');
        }
        Value::Array(a) => {
            out.push('[');
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(x, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// FNV-1a, 64 bits.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Builds and validates every variant; refuses the whole sweep (naming the
/// sweep file, the variant's axis values and the field) if any is invalid.
pub fn variants(sweep: &Sweep) -> Result<Vec<(Variant, Value)>, SweepError> {
    let combos = combinations(sweep);
    let width = combos.len().to_string().len().max(3);
    let version = env!("CARGO_PKG_VERSION");
    let mut out = Vec::with_capacity(combos.len());
    for (i, combo) in combos.iter().enumerate() {
        let mut scene = sweep.scene.clone();
        let mut values = serde_json::Map::new();
        for (a, v) in sweep.axes.iter().zip(combo) {
            values.insert(a.pointer.clone(), v.clone());
        }
        let named = describe(&values);
        for (a, v) in sweep.axes.iter().zip(combo) {
            set_pointer(&mut scene, &a.pointer, v.clone()).map_err(|reason| SweepError {
                file: sweep.file.clone(),
                field: format!("variant {named}: {}", a.pointer),
                reason,
            })?;
        }
        let label = format!("variant {named}");
        let parsed =
            crate::scene::from_value(scene.clone(), &label, &sweep.scene_base).map_err(|e| SweepError {
                file: sweep.file.clone(),
                field: format!("{label}: {}", e.field),
                reason: e.reason,
            })?;
        let run_args = sweep.run.args();
        let fluid = parsed.fluid.is_some();
        let text = canonical(&scene);
        let keep = format!("{:?}", sweep.keep);
        let hash = fnv1a64(format!("{text}\n{}\n{keep}\n{version}", run_args.join(" ")).as_bytes());
        let id = format!("{i:0width$}-{:08x}", hash >> 32);
        let scene_file = format!("scenes/{id}.json");
        let args = command_args(&sweep.keep, &scene_file, &run_args, &id, fluid);
        out.push((
            Variant {
                scene: scene_file,
                id,
                values,
                hash: format!("{hash:016x}"),
                args,
                threads: sweep.run.threads,
                fluid,
            },
            scene,
        ));
    }
    Ok(out)
}

/// The `drape` command line of a variant, relative to the output folder.
fn command_args(keep: &Keep, scene: &str, run_args: &[String], id: &str, fluid: bool) -> Vec<String> {
    let mut a = vec!["run".to_string(), scene.to_string()];
    a.extend(run_args.iter().cloned());
    a.push("--json".into());
    let out = |ext: &str| format!("results/{id}.{ext}");
    if keep.series {
        // Parachutes have the series CSV; cloth scenes their probes' CSV.
        a.extend([
            if fluid { "--series-csv" } else { "--probe-csv" }.to_string(),
            out("series.csv"),
        ]);
    }
    if keep.obj {
        a.extend(["--obj".into(), out("obj")]);
    }
    if keep.rrd {
        a.extend(["--rrd".into(), out("rrd")]);
    }
    a
}

/// `drape sweep expand`: writes `DIR/manifest.json` and `DIR/scenes/ID.json`.
pub fn expand(sweep: &Sweep, dir: &Path) -> Result<Manifest, SweepError> {
    let vs = variants(sweep)?;
    let io = |p: &Path, e: std::io::Error| SweepError {
        file: p.display().to_string(),
        field: "(file)".into(),
        reason: format!("cannot write: {e}"),
    };
    let scenes = dir.join("scenes");
    std::fs::create_dir_all(&scenes).map_err(|e| io(&scenes, e))?;
    for (v, scene) in &vs {
        let p = dir.join(&v.scene);
        let text = serde_json::to_string_pretty(scene).expect("a JSON value serialises");
        write_atomic(&p, text.as_bytes()).map_err(|e| io(&p, e))?;
    }
    let manifest = Manifest {
        sweep: sweep.name.clone(),
        drape_version: env!("CARGO_PKG_VERSION").to_string(),
        variants: vs.into_iter().map(|(v, _)| v).collect(),
    };
    let p = dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).expect("the manifest serialises");
    write_atomic(&p, text.as_bytes()).map_err(|e| io(&p, e))?;
    Ok(manifest)
}

/// Writes through a temporary file and a rename, so an interrupted sweep
/// never leaves a half-written result that a resume would take as done.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp: PathBuf = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn pointers_set_nested_members_and_array_elements() {
        let mut d = json!({"material": {"k": 1}, "pin": {"vertices": [1, 2]}});
        set_pointer(&mut d, "/material/k", json!(5)).unwrap();
        set_pointer(&mut d, "/material/kappa", json!(0.1)).unwrap();
        set_pointer(&mut d, "/drive/gravity", json!([0, 0, -9.81])).unwrap();
        set_pointer(&mut d, "/pin/vertices/1", json!(7)).unwrap();
        set_pointer(&mut d, "/a~1b/c~0d", json!(true)).unwrap();
        assert_eq!(d["material"], json!({"k": 5, "kappa": 0.1}));
        assert_eq!(d["drive"]["gravity"], json!([0, 0, -9.81]));
        assert_eq!(d["pin"]["vertices"], json!([1, 7]));
        assert_eq!(d["a/b"]["c~d"], json!(true));
        assert!(
            set_pointer(&mut d, "/pin/vertices/9", json!(0))
                .unwrap_err()
                .contains("no index 9")
        );
        assert!(
            set_pointer(&mut d, "/material/k/x", json!(0))
                .unwrap_err()
                .contains("a number")
        );
        assert!(set_pointer(&mut d, "material", json!(0)).is_err());
    }

    #[test]
    fn canonical_json_does_not_depend_on_key_order() {
        let a: Value =
            serde_json::from_str(r#"{"b": 1, "a": {"y": [1, {"q": 2, "p": 3}], "x": "s"}}"#).unwrap();
        let b: Value =
            serde_json::from_str(r#"{"a": {"x": "s", "y": [1, {"p": 3, "q": 2}]}, "b": 1}"#).unwrap();
        assert_eq!(canonical(&a), canonical(&b));
        assert_eq!(canonical(&a), r#"{"a":{"x":"s","y":[1,{"p":3,"q":2}]},"b":1}"#);
        assert_ne!(fnv1a64(canonical(&a).as_bytes()), fnv1a64(b"{}"));
        // Published FNV-1a 64 test vector.
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    fn sweep(text: &str) -> Result<Sweep, SweepError> {
        parse_str(text, "t.json", Path::new("."))
    }

    const SCENE: &str = r#"{"name": "s", "mesh": {"kind": "grid", "size": [1, 1], "cells": [2, 2]},
        "material": {"k": 100, "m": 0.1}, "pin": {"boundary": true}}"#;

    #[test]
    fn grid_and_zip_products_order_the_variants() {
        let g = sweep(&format!(
            r#"{{"name": "g", "scene": {SCENE}, "axes": [{{"pointer": "/material/k", "values": [1, 2]}},
               {{"pointer": "/material/m", "values": [0.1, 0.2, 0.3]}}]}}"#
        ))
        .unwrap();
        let c = combinations(&g);
        assert_eq!(c.len(), 6);
        assert_eq!(c[0], vec![json!(1), json!(0.1)]);
        assert_eq!(c[1], vec![json!(1), json!(0.2)]);
        assert_eq!(c[5], vec![json!(2), json!(0.3)]);
        let z = sweep(&format!(
            r#"{{"name": "z", "scene": {SCENE}, "product": "zip", "axes": [{{"pointer": "/material/k", "values": [1, 2]}},
               {{"pointer": "/material/m", "range": {{"start": 0.1, "stop": 0.2, "num": 2}}}}]}}"#
        ))
        .unwrap();
        assert_eq!(
            combinations(&z),
            vec![vec![json!(1), json!(0.1)], vec![json!(2), json!(0.2)]]
        );
    }

    #[test]
    fn bad_sweeps_name_the_field() {
        let cases = [
            (r#""axes": []"#, "axes"),
            (
                r#""axes": [{"pointer": "material/k", "values": [1]}]"#,
                "axes[0].pointer",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": []}]"#,
                "axes[0].values",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "range": {"start": 1, "stop": 2, "num": 1}}]"#,
                "axes[0].range.num",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": [1]}], "product": "cube""#,
                "product",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": [1]}], "run": {"durration": 1}"#,
                "run.durration",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": [1]}], "run": {"scheme": "rk5"}"#,
                "run.scheme",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": [1]}], "keep": ["png"]"#,
                "keep[0]",
            ),
            (
                r#""axes": [{"pointer": "/material/k", "values": [1, 2]}, {"pointer": "/material/m", "values": [1]}], "product": "zip""#,
                "axes[1]",
            ),
        ];
        for (axes, field) in cases {
            let e = sweep(&format!(r#"{{"name": "b", "scene": {SCENE}, {axes}}}"#)).unwrap_err();
            assert_eq!(e.field, field, "{axes}: {e}");
        }
    }

    #[test]
    fn an_invalid_variant_refuses_the_sweep_naming_its_values_and_field() {
        let s = sweep(&format!(
            r#"{{"name": "v", "scene": {SCENE}, "axes": [{{"pointer": "/material/k", "values": [100, -5]}}]}}"#
        ))
        .unwrap();
        let e = variants(&s).unwrap_err();
        assert_eq!(e.file, "t.json");
        assert!(e.field.starts_with("variant /material/k=-5: material.k"), "{e}");
        let ok = sweep(&format!(
            r#"{{"name": "v", "scene": {SCENE}, "axes": [{{"pointer": "/material/k", "values": [100, 200]}}]}}"#
        ))
        .unwrap();
        let vs = variants(&ok).unwrap();
        assert_eq!(vs.len(), 2);
        assert_ne!(vs[0].0.hash, vs[1].0.hash);
        assert_eq!(vs[1].1["material"]["k"], json!(200));
        // The same sweep expands to the same ids.
        assert_eq!(variants(&ok).unwrap()[1].0.id, vs[1].0.id);
    }
}
