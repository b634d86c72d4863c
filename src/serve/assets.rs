//! The web client built into the binary (by `build.rs`: the `.html`, `.js`
//! and `.css` files of `web/` and its subfolders, and the three.js modules
//! they import), served
//! when no `--web DIR` is given, so an installed `drape serve` needs no
//! source tree and no network.

use axum::http::{StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};

mod files {
    include!(concat!(env!("OUT_DIR"), "/web_assets.rs"));
}

pub use files::THREE_EMBEDDED;

/// The embedded file at a URL path (`/` is `/index.html`).
pub fn get(path: &str) -> Option<&'static [u8]> {
    let path = if path == "/" { "/index.html" } else { path };
    files::WEB_ASSETS
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, bytes)| *bytes)
}

/// The URL paths of every embedded file.
pub fn paths() -> impl Iterator<Item = &'static str> {
    files::WEB_ASSETS.iter().map(|(p, _)| *p)
}

/// The `Content-Type` of a file by its extension.
pub fn content_type(path: &str) -> &'static str {
    match path.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js" | "mjs") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("json") => "application/json",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        _ => "application/octet-stream",
    }
}

/// The fallback handler of the router: an embedded file, or 404.
pub async fn serve(uri: Uri) -> Response {
    let path = uri.path();
    match get(path) {
        Some(bytes) => {
            let shown = if path == "/" { "/index.html" } else { path };
            ([(header::CONTENT_TYPE, content_type(shown))], bytes).into_response()
        }
        None => (StatusCode::NOT_FOUND, "not found").into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_client_page_and_its_modules_are_embedded() {
        let page = std::str::from_utf8(get("/").unwrap()).unwrap();
        assert!(page.contains("importmap"));
        assert!(get("/app.js").is_some() && get("/style.css").is_some());
        // The ES modules app.js imports, from web/js/.
        for m in ["wire", "api", "view", "panel"] {
            assert!(get(&format!("/js/{m}.js")).is_some(), "/js/{m}.js not embedded");
        }
        assert_eq!(content_type("/app.js"), "text/javascript; charset=utf-8");
        assert_eq!(content_type("/index.html"), "text/html; charset=utf-8");
        assert!(get("/Cargo.toml").is_none() && get("/../Cargo.toml").is_none());
        // Every URL is a path below the client's folder, whatever the
        // folder's symlinks (a symlinked node_modules once gave
        // `//work/…` URLs that no import map names).
        for p in paths() {
            assert!(p.starts_with('/') && !p.starts_with("//"), "{p}");
            assert!(!p.contains("/../") && !p.contains('\\'), "{p}");
            if p.contains("node_modules") {
                assert!(p.starts_with("/node_modules/three/"), "{p}");
            }
        }
        if THREE_EMBEDDED {
            assert!(get("/node_modules/three/build/three.module.js").is_some());
            assert!(get("/node_modules/three/build/three.core.js").is_some());
            assert!(get("/node_modules/three/examples/jsm/controls/OrbitControls.js").is_some());
        } else {
            assert!(page.contains("three.js was not embedded"));
        }
    }
}
