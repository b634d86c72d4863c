//! Embeds the shipped scenes (`scenes/*.json`) and the web client (`.html`,
//! `.js`, `.css` in `web/` and its subfolders, and the three.js files the client imports from
//! `web/node_modules/three`) into the binary, so that an installed `drape`
//! needs neither the source tree nor the network.
//!
//! It writes two files into `OUT_DIR`, each a Rust slice of `include_*!`
//! entries: `builtin_scenes.rs` (`SCENE_FILES: &[(&str, &str)]`, file stem and
//! text, sorted by name) and `web_assets.rs` (`WEB_ASSETS: &[(&str, &[u8])]`,
//! URL path and bytes, plus `THREE_EMBEDDED: bool`). When `web/node_modules`
//! has no three.js (no `npm ci` yet) the build still succeeds: the embedded
//! `index.html` then carries a banner that says so, and cargo prints a warning.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What the client page says when three.js could not be embedded.
const NO_THREE_BANNER: &str = "<div id=\"no-three\" style=\"position:fixed;top:0;left:0;right:0;z-index:1000;\
padding:12px;background:#a33;color:#fff;font:16px sans-serif\">three.js was not embedded in this drape \
build: run <code>npm ci</code> in <code>web/</code> and rebuild (or serve a client folder with \
<code>--web DIR</code>).</div>";

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    // A directory here makes cargo rescan everything under it.
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=scenes");
    println!("cargo:rerun-if-changed=web");

    let scenes = files_with_ext(&root.join("scenes"), &["json"]);
    let mut code = String::from("/// Built-in scenes: (file stem, JSON text), sorted by name.\n");
    code.push_str("pub static SCENE_FILES: &[(&str, &str)] = &[\n");
    for path in &scenes {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        writeln!(
            code,
            "    ({stem:?}, include_str!({:?})),",
            path.display().to_string()
        )
        .unwrap();
    }
    code.push_str("];\n");
    write_if_changed(&out.join("builtin_scenes.rs"), &code);

    write_if_changed(&out.join("web_assets.rs"), &web_assets(&root.join("web"), &out));
}

/// The client's own files by glob, and the three.js modules they reach.
fn web_assets(web: &Path, out: &Path) -> String {
    let client = client_files(web);
    let three = web.join("node_modules/three");
    let three_files = if three.join("build/three.module.js").is_file() {
        three_closure(&client, &three)
    } else {
        println!(
            "cargo:warning=three.js not found in web/node_modules: the embedded web client will say so \
             (run `npm ci` in web/ and rebuild)"
        );
        BTreeSet::new()
    };
    let embedded = !three_files.is_empty();
    let mut code = String::from("/// The web client: (URL path, bytes).\n");
    code.push_str("pub static WEB_ASSETS: &[(&str, &[u8])] = &[\n");
    for path in &client {
        let rel = path
            .strip_prefix(web)
            .unwrap_or(path)
            .display()
            .to_string()
            .replace('\\', "/");
        let mut source = path.clone();
        if rel == "index.html" && !embedded {
            // The page itself says what is missing.
            let html = std::fs::read_to_string(path).unwrap_or_default();
            let html = match html.find("<body>") {
                Some(i) => format!("{}{NO_THREE_BANNER}{}", &html[..i + 6], &html[i + 6..]),
                None => format!("{NO_THREE_BANNER}{html}"),
            };
            source = out.join("index.no-three.html");
            write_if_changed(&source, &html);
        }
        writeln!(
            code,
            "    (\"/{rel}\", include_bytes!({:?})),",
            source.display().to_string()
        )
        .unwrap();
    }
    for path in &three_files {
        let url = three_url(&three, path);
        writeln!(
            code,
            "    ({url:?}, include_bytes!({:?})),",
            path.display().to_string()
        )
        .unwrap();
    }
    code.push_str("];\n");
    writeln!(
        code,
        "/// Whether three.js is in [`WEB_ASSETS`] (else `npm ci` had not run)."
    )
    .unwrap();
    writeln!(code, "pub const THREE_EMBEDDED: bool = {embedded};").unwrap();
    code
}

/// The URL of a three.js file: `/node_modules/three/` and its path below
/// the three.js folder. The files were found by their canonical paths, so
/// the path is taken below the canonical three.js folder: when
/// `web/node_modules` (or `three` in it) is a symlink, canonical paths lie
/// outside `web/`, but the URL must still be the one the page's import map
/// names. A file outside that folder cannot be served under it: the build
/// stops, naming the file.
fn three_url(three: &Path, file: &Path) -> String {
    let three_canon = three.canonicalize().unwrap_or_else(|_| three.to_path_buf());
    match file.strip_prefix(&three_canon) {
        Ok(rel) => format!("/node_modules/three/{}", rel.display()).replace('\\', "/"),
        Err(_) => panic!(
            "build.rs: three.js file {} is not inside {} (canonical {}): cannot give it a URL under /node_modules/three/",
            file.display(),
            three.display(),
            three_canon.display()
        ),
    }
}

/// The three.js files the client imports (`three` → `build/three.module.js`,
/// `three/addons/X` → `examples/jsm/X`, as the page's import map says), and
/// every file those import in turn by relative path.
fn three_closure(client: &[PathBuf], three: &Path) -> BTreeSet<PathBuf> {
    let mut todo: Vec<PathBuf> = vec![three.join("build/three.module.js")];
    for path in client.iter().filter(|p| p.extension().is_some_and(|e| e == "js")) {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        for spec in import_specifiers(&text) {
            if let Some(rest) = spec.strip_prefix("three/addons/") {
                todo.push(three.join("examples/jsm").join(rest));
            }
        }
    }
    let three_canon = three.canonicalize().unwrap_or_else(|_| three.to_path_buf());
    let mut done = BTreeSet::new();
    while let Some(path) = todo.pop() {
        let Ok(path) = path.canonicalize() else {
            println!("cargo:warning=three.js file not found: {}", path.display());
            continue;
        };
        if !path.starts_with(&three_canon) || !done.insert(path.clone()) {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        for spec in import_specifiers(&text) {
            if spec == "three" {
                todo.push(three.join("build/three.module.js"));
            } else if let Some(rest) = spec.strip_prefix("three/addons/") {
                todo.push(three.join("examples/jsm").join(rest));
            } else if spec.starts_with("./") || spec.starts_with("../") {
                todo.push(dir.join(spec));
            }
        }
    }
    done
}

/// The module specifiers of `import … from 'X'`, `import 'X'` and
/// `export … from 'X'` in JavaScript source (a scan, not a parser: good
/// enough for three.js's own files and ours).
fn import_specifiers(text: &str) -> Vec<String> {
    let mut specs = Vec::new();
    for line in text.lines() {
        let line = line.trim_start();
        if !(line.starts_with("import") || line.starts_with("export") || line.starts_with('}')) {
            continue;
        }
        let Some(at) = line.find(" from ").map(|i| i + 6).or_else(|| {
            line.strip_prefix("import ")
                .filter(|r| r.starts_with('\'') || r.starts_with('"'))
                .map(|_| 7)
        }) else {
            continue;
        };
        let rest = line[at..].trim_start();
        let Some(quote) = rest.chars().next().filter(|c| *c == '\'' || *c == '"') else {
            continue;
        };
        if let Some(end) = rest[1..].find(quote) {
            specs.push(rest[1..1 + end].to_string());
        }
    }
    specs
}

/// The client's own files: `.html`, `.js` and `.css` in `web/` and in its
/// subfolders (the ES modules under `web/js/`), never `node_modules`; sorted.
fn client_files(web: &Path) -> Vec<PathBuf> {
    let mut files = files_with_ext(web, &["html", "js", "css"]);
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(web)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    while let Some(d) = dirs.pop() {
        if d.file_name()
            .is_some_and(|n| n == "node_modules" || n.to_string_lossy().starts_with('.'))
        {
            continue;
        }
        files.extend(files_with_ext(&d, &["html", "js", "css"]));
        if let Ok(rd) = std::fs::read_dir(&d) {
            dirs.extend(rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()));
        }
    }
    files.sort();
    files
}

/// The files of `dir` (not below) whose extension is one of `exts`, sorted.
fn files_with_ext(dir: &Path, exts: &[&str]) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.extension()
                            .and_then(|e| e.to_str())
                            .is_some_and(|e| exts.contains(&e))
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Writes only when the text differs, so an unchanged file keeps its mtime;
/// through a new file renamed over the old one, so a half-written file is
/// never seen and a target folder copied with hard links keeps its own.
fn write_if_changed(path: &Path, text: &str) {
    if std::fs::read_to_string(path).is_ok_and(|old| old == text) {
        return;
    }
    let tmp = path.with_extension("rs.tmp");
    std::fs::write(&tmp, text).unwrap_or_else(|e| panic!("{}: {e}", tmp.display()));
    std::fs::rename(&tmp, path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}
