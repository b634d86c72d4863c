#!/usr/bin/env bash
# Runs every shipped scene headless for a short, fixed simulated time with
# one thread and writes each `drape run --json` report, less the fields that
# measure wall time, to OUT/NAME.json. Two such folders from two builds are
# compared with `diff -r`: a change that is meant to keep behaviour (a
# refactor) must leave them identical.
#
#   scripts/run-all-json.sh [BIN] [OUT] [DURATION]
#   scripts/run-all-json.sh target/debug/drape /tmp/before 0.05
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/debug/drape}
out=${2:-target/run-all-json}
duration=${3:-0.05}
mkdir -p "$out"
for scene in scenes/*.json; do
  name=$(basename "$scene" .json)
  "$bin" run "$scene" --duration "$duration" --threads 1 --json \
    | python3 -c '
import json, sys
r = json.load(sys.stdin)
def drop(d):
    if isinstance(d, dict):
        return {k: drop(v) for k, v in d.items()
                if not (k.endswith("wall_s") or k.endswith("_per_s") or k in ("wall_time", "real_time_factor"))}
    if isinstance(d, list):
        return [drop(v) for v in d]
    return d
json.dump(drop(r), sys.stdout, indent=1, sort_keys=True)
print()
' > "$out/$name.json"
  echo "$name"
done
