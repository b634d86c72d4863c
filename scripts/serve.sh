#!/usr/bin/env bash
# The main job: serve the default scene (scenes/drum.json) at
# http://127.0.0.1:8080 with the three.js client. Extra arguments go to
# `drape serve` (e.g. a scene path, --addr, --rrd FILE).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh web
exec cargo run --release --bin drape -- serve "$@"
