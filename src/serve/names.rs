//! Names from clients and names the server picks: scene and recording
//! names are checked to be plain file names (no traversal); recordings are
//! named `<scene>-<UTC time>.rrd` by the server.

use std::path::Path;
#[cfg(feature = "rerun")]
use std::path::PathBuf;

use axum::http::StatusCode;

use crate::serve::errors::ApiError;

/// Checks a scene or recording name from a client: a plain file name, no
/// separators, no `..`, not absolute. 400 otherwise.
pub(super) fn check_name(field: &str, name: &str) -> Result<(), ApiError> {
    let bad = |why: &str| {
        ApiError::field(
            StatusCode::BAD_REQUEST,
            field,
            format!("{field}: {why} (got {name:?})"),
        )
    };
    if name.is_empty() {
        return Err(bad("must not be empty"));
    }
    if name.contains('/') || name.contains('\\') {
        return Err(bad("must be a plain name, without '/' or '\\'"));
    }
    if name.contains("..") {
        return Err(bad("must not contain '..'"));
    }
    if Path::new(name).is_absolute() {
        return Err(bad("must not be an absolute path"));
    }
    if name.len() > 128 {
        return Err(bad("must be at most 128 characters"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        return Err(bad("may hold only letters, digits, '-', '_' and '.'"));
    }
    Ok(())
}

/// File names in `dir` ending in `.ext`, sorted (empty if `dir` is missing).
pub(super) fn files_with_ext(dir: &Path, ext: &str) -> Vec<(String, u64)> {
    let mut out: Vec<(String, u64)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let p = Path::new(&name);
            (p.extension()? == ext).then(|| (name.clone(), e.metadata().map(|m| m.len()).unwrap_or(0)))
        })
        .collect();
    out.sort();
    out
}

pub(super) fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// `<scene>-<UTC time>.rrd` in `dir`, with a counter if that exists already.
#[cfg(feature = "rerun")]
pub(super) fn recording_path(dir: &Path, scene: &str) -> PathBuf {
    let stem: String = scene
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    let stem = if stem.is_empty() {
        "scene".to_string()
    } else {
        stem
    };
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let base = format!("{stem}-{}", utc_stamp(now));
    let mut path = dir.join(format!("{base}.rrd"));
    let mut i = 2;
    while path.exists() {
        path = dir.join(format!("{base}-{i}.rrd"));
        i += 1;
    }
    path
}

/// `YYYYMMDDTHHMMSSZ` for Unix seconds (proleptic Gregorian, UTC).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let sod = unix_s % 86_400;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}
