#!/usr/bin/env bash
# Runs every check drape has, on a fresh machine too: installs what is
# missing (scripts/setup.sh), then formatting, lints (with and without the
# default `rerun` feature), the Rust tests (the Rerun read-back is a Rust test
# that drives the official CLI), and the browser tests against a real server.
set -euo pipefail
cd "$(dirname "$0")/.."
export RERUN_BIN="$PWD/.venv/bin/rerun"

step() { printf '\n== %s ==\n' "$*"; }

step "setup"
scripts/setup.sh all

step "cargo fmt --check"
cargo fmt --all -- --check

step "layering: no import cycles, core free of I/O crates, size limits"
python3 scripts/check-layers.py

step "cargo clippy --all-targets -- -D warnings"
cargo clippy --all-targets -- -D warnings
cargo clippy --no-default-features --all-targets -- -D warnings

# The build without the default `rerun` feature is compiled and linted by
# the second clippy run above; its tests are those below minus the Rerun
# ones, so they run once, with the feature (a second test build cost CI
# ~10 minutes).
# target/debug/drape is then the default-feature binary the browser tests
# use: cargo builds it for the CLI integration tests with the same feature
# resolution (a separate `cargo build --bin drape` resolves dev-dependency
# features differently and rebuilds half the dependency tree).
step "cargo test (default features: rerun on)"
cargo test --lib --bins --tests

if [[ -f tests/browser/run.mjs ]]; then
  step "browser tests (headless chromium + playwright-core)"
  test -x target/debug/drape
  DRAPE_BIN="$PWD/target/debug/drape" node --test tests/browser/run.mjs
fi

step "all checks passed"
