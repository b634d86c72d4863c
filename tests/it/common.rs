//! Helpers shared by the integration-test modules.

use std::path::PathBuf;
use std::process::Command;

/// The source tree (scenes, web client, scripts).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `drape` binary under test.
pub fn drape() -> Command {
    Command::new(env!("CARGO_BIN_EXE_drape"))
}

/// Runs `drape ARGS` (which must succeed) and parses its stdout as JSON.
pub fn drape_json(args: &[&str]) -> serde_json::Value {
    let out = drape().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "drape {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

/// xorshift64*: a small seeded generator for the property tests.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform in [−1, 1).
    pub fn signed(&mut self) -> f64 {
        self.range(-1.0, 1.0)
    }
}
