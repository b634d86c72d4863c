//! Running a manifest locally (`drape sweep run`, N `drape run` processes at
//! a time) and collecting the results into a table and a plot.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde_json::Value;

use super::{Manifest, Sweep, SweepError, Variant, describe, write_atomic};

/// What a `drape sweep run` did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunCounts {
    pub ran: usize,
    pub skipped: usize,
    /// `(id, axis values, error)` of every variant that failed.
    pub failed: Vec<(String, String, String)>,
}

fn io_err(p: &Path, e: impl std::fmt::Display) -> SweepError {
    SweepError {
        file: p.display().to_string(),
        field: "(file)".into(),
        reason: e.to_string(),
    }
}

/// The result file of a variant.
pub fn result_path(dir: &Path, v: &Variant) -> PathBuf {
    dir.join("results").join(format!("{}.json", v.id))
}

/// Runs one variant with `drape`; writes its result (or its error) file.
fn run_one(drape: &Path, dir: &Path, v: &Variant) -> Result<(), String> {
    let out = Command::new(drape)
        .current_dir(dir)
        .args(&v.args)
        .output()
        .map_err(|e| format!("cannot start {}: {e}", drape.display()))?;
    let err_path = dir.join("results").join(format!("{}.error.json", v.id));
    let fail = |exit: Option<i32>, msg: String| -> Result<(), String> {
        let body = serde_json::json!({"id": v.id, "values": v.values, "exit": exit, "error": msg});
        let _ = write_atomic(
            &err_path,
            serde_json::to_string_pretty(&body).unwrap_or_default().as_bytes(),
        );
        Err(msg)
    };
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let line = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("(no message)");
        return fail(out.status.code(), line.trim().to_string());
    }
    // The report is kept as the run printed it (the Ray runner does the
    // same), after checking that it is one JSON object.
    match serde_json::from_slice::<Value>(&out.stdout) {
        Ok(Value::Object(_)) => {}
        Ok(_) => {
            return fail(
                out.status.code(),
                "the run printed JSON that is not an object".into(),
            );
        }
        Err(e) => return fail(out.status.code(), format!("the run printed no JSON report: {e}")),
    }
    write_atomic(&result_path(dir, v), &out.stdout).map_err(|e| e.to_string())?;
    let _ = std::fs::remove_file(&err_path);
    Ok(())
}

/// `drape sweep run`: expands the sweep (so the manifest always matches the
/// sweep file), then runs every variant without a result, `jobs` at a time.
/// `progress(done, total)` is called after each variant.
pub fn run(
    sweep: &Sweep,
    dir: &Path,
    drape: &Path,
    jobs: usize,
    progress: &(dyn Fn(usize, usize, &str) + Sync),
) -> Result<RunCounts, SweepError> {
    let manifest: Manifest = super::expand(sweep, dir)?;
    let results = dir.join("results");
    std::fs::create_dir_all(&results).map_err(|e| io_err(&results, e))?;
    let todo: Vec<&Variant> = manifest
        .variants
        .iter()
        .filter(|v| !result_path(dir, v).is_file())
        .collect();
    let skipped = manifest.variants.len() - todo.len();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, todo.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(v) = todo.get(i) else { break };
                    if let Err(e) = run_one(drape, dir, v) {
                        failed.lock().unwrap_or_else(|p| p.into_inner()).push((
                            v.id.clone(),
                            describe(&v.values),
                            e,
                        ));
                    }
                    let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                    progress(n, todo.len(), &v.id);
                }
            });
        }
    });
    let mut failed = failed.into_inner().unwrap_or_else(|p| p.into_inner());
    failed.sort();
    Ok(RunCounts {
        ran: todo.len() - failed.len(),
        skipped,
        failed,
    })
}

/// The value at a dotted path (`youngs_modulus.ratio_to_k`, `stages.0`).
pub fn field(report: &Value, path: &str) -> Option<Value> {
    let mut cur = report;
    for part in path.split('.') {
        cur = match cur {
            Value::Object(m) => m.get(part)?,
            Value::Array(a) => a.get(part.parse::<usize>().ok()?)?,
            _ => return None,
        };
    }
    Some(cur.clone())
}

fn cell(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => String::new(),
        other => other.to_string(),
    }
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A collected table: one row per variant.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
    /// Variants without a result (not run yet, or failed).
    pub missing: Vec<String>,
}

/// `drape sweep collect`: `DIR/table.csv` (the axis values, then the
/// fields) and `DIR/table.md`; with `plot = Some((field, pointer))` also
/// `DIR/plot.png` of the field against that axis (one line per value of the
/// other axes).
pub fn collect(
    sweep: &Sweep,
    dir: &Path,
    fields: &[String],
    plot: Option<(&str, &str)>,
) -> Result<Table, SweepError> {
    let manifest = Manifest::read(dir)?;
    let pointers: Vec<String> = sweep.axes.iter().map(|a| a.pointer.clone()).collect();
    let mut header = pointers.clone();
    header.extend(fields.iter().cloned());
    let mut rows = Vec::new();
    let mut missing = Vec::new();
    let mut reports = Vec::new();
    for v in &manifest.variants {
        let p = result_path(dir, v);
        let report: Option<Value> = std::fs::read_to_string(&p)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if report.is_none() {
            missing.push(v.id.clone());
        }
        let mut row: Vec<String> = pointers
            .iter()
            .map(|k| v.values.get(k).map(cell).unwrap_or_default())
            .collect();
        for f in fields {
            row.push(
                report
                    .as_ref()
                    .and_then(|r| field(r, f))
                    .map(|x| cell(&x))
                    .unwrap_or_default(),
            );
        }
        rows.push(row);
        reports.push((v, report));
    }
    let csv: String = std::iter::once(&header)
        .chain(rows.iter())
        .map(|r| r.iter().map(|c| csv_cell(c)).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    let p = dir.join("table.csv");
    write_atomic(&p, csv.as_bytes()).map_err(|e| io_err(&p, e))?;
    // The Markdown table is for reading: numbers to 4 significant digits
    // (the CSV keeps every digit).
    let mut md = format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len()));
    for r in &rows {
        let shown: Vec<String> = r.iter().map(|c| readable(c)).collect();
        md.push_str(&format!("| {} |\n", shown.join(" | ")));
    }
    let p = dir.join("table.md");
    write_atomic(&p, md.as_bytes()).map_err(|e| io_err(&p, e))?;
    if let Some((f, axis)) = plot {
        plot_field(sweep, dir, &reports, f, axis)?;
    }
    Ok(Table {
        header,
        rows,
        missing,
    })
}

fn plot_field(
    sweep: &Sweep,
    dir: &Path,
    reports: &[(&Variant, Option<Value>)],
    f: &str,
    axis: &str,
) -> Result<(), SweepError> {
    use crate::io::plot::{Series, plot_lines};
    if !sweep.axes.iter().any(|a| a.pointer == axis) {
        return Err(SweepError {
            file: sweep.file.clone(),
            field: "--x".into(),
            reason: format!("'{axis}' is not an axis of the sweep"),
        });
    }
    // One line per combination of the other axes' values.
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (v, r) in reports {
        let (Some(x), Some(y)) = (
            v.values.get(axis).and_then(Value::as_f64),
            r.as_ref().and_then(|r| field(r, f)).and_then(|y| y.as_f64()),
        ) else {
            continue;
        };
        let mut others = v.values.clone();
        others.remove(axis);
        let name = if others.is_empty() {
            f.to_string()
        } else {
            describe(&others)
        };
        match lines.iter_mut().find(|(n, _)| *n == name) {
            Some((_, pts)) => pts.push((x, y)),
            None => lines.push((name, vec![(x, y)])),
        }
    }
    const COLOURS: [(u8, u8, u8); 6] = [
        (31, 119, 180),
        (214, 39, 40),
        (44, 160, 44),
        (255, 127, 14),
        (148, 103, 189),
        (140, 86, 75),
    ];
    let series: Vec<Series> = lines
        .into_iter()
        .enumerate()
        .map(|(i, (name, mut points))| {
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series {
                name,
                rgb: COLOURS[i % COLOURS.len()],
                points,
            }
        })
        .collect();
    if series.is_empty() {
        return Err(SweepError {
            file: sweep.file.clone(),
            field: "--plot".into(),
            reason: format!("'{f}' has no numeric value in any result"),
        });
    }
    let p = dir.join("plot.png");
    plot_lines(
        &p,
        (720, 440),
        &format!("{}: {f}", sweep.name),
        axis,
        f,
        &series,
        &[],
    )
    .map_err(|e| io_err(&p, e))
}

/// A table cell as shown in `table.md`: a non-integer number to 4
/// significant digits (scientific outside 1e-3 … 1e5), anything else as is.
fn readable(cell: &str) -> String {
    let Ok(v) = cell.parse::<f64>() else {
        return cell.to_string();
    };
    if !v.is_finite() || v == v.trunc() && v.abs() < 1e15 && !cell.contains(['e', 'E']) {
        return cell.to_string();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.3e}")
    }
}

#[cfg(test)]
mod tests {
    use super::readable;

    #[test]
    fn markdown_cells_show_four_significant_digits() {
        assert_eq!(readable("0.5534619541228487"), "0.5535");
        assert_eq!(readable("231.7400685778487"), "231.7");
        assert_eq!(readable("17.54662604403925"), "17.55");
        assert_eq!(readable("0.00024"), "2.400e-4");
        assert_eq!(readable("1.2e-9"), "1.200e-9");
        assert_eq!(readable("300"), "300");
        assert_eq!(readable("1.0"), "1.0");
        assert_eq!(readable("rk4"), "rk4");
        assert_eq!(readable("true"), "true");
        assert_eq!(readable(""), "");
    }
}
