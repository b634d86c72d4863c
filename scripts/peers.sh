#!/usr/bin/env bash
# drape against Taichi (CPU, 2 threads) and NVIDIA Warp (CPU) on the
# 128 x 128 square drum, RK4, 1 000 steps, run alternately (docs/peers.md).
# Makes a venv with the two peers in .venv-peers/ (gitignored) when missing,
# builds drape in release, then runs scripts/peers.py with the given flags
# (--rounds N, default 5; --steps N, default 1000).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-peers
if ! "$VENV/bin/python" -c 'import taichi, warp' 2>/dev/null; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet taichi==1.7.4 warp-lang==1.20.1 numpy
fi
cargo build --release --bin drape --quiet
DRAPE="${CARGO_TARGET_DIR:-target}/release/drape"
exec "$VENV/bin/python" scripts/peers.py --drape "$DRAPE" "$@"
