//! Helpers shared by the integration-test modules.

use std::path::PathBuf;

/// The source tree (scenes, web client, scripts).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}
