#!/usr/bin/env bash
# Installs what drape's server, browser tests and Rerun read-back need, when
# missing: Debian chromium + fonts (browser tests, plot labels), web/
# node_modules (three.js, playwright-core), and a Python venv with the
# official rerun-sdk 0.36.3 (the `rerun` CLI that reads recordings back), and
# Ray in that venv (the sweep test runs `scripts/sweep_ray.py` on a local
# Ray instance).
# Usage: scripts/setup.sh [web|browser|rerun|ray|all]   (default: all)
set -euo pipefail
cd "$(dirname "$0")/.."
what="${1:-all}"

need_apt=()
if [[ "$what" == all || "$what" == browser ]]; then
  command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
fi
if [[ "$what" == all ]]; then
  [[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]] || need_apt+=(fonts-dejavu-core)
fi
if ((${#need_apt[@]})); then
  echo "setup: apt-get install ${need_apt[*]}"
  SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if [[ "$what" == all || "$what" == web || "$what" == browser ]]; then
  if [[ ! -d web/node_modules/three || web/package-lock.json -nt web/node_modules/.package-lock.json ]]; then
    echo "setup: npm ci in web/"
    (cd web && npm ci --no-audit --no-fund --loglevel=error)
  fi
fi

if [[ "$what" == all || "$what" == rerun ]]; then
  if ! .venv/bin/rerun --version 2>/dev/null | grep -q '0\.36\.3'; then
    echo "setup: python venv .venv with rerun-sdk==0.36.3"
    python3 -m venv .venv
    .venv/bin/pip install -q --disable-pip-version-check rerun-sdk==0.36.3
  fi
fi

if [[ "$what" == all || "$what" == ray ]]; then
  [[ -x .venv/bin/python ]] || python3 -m venv .venv
  if ! .venv/bin/python -c 'import ray' 2>/dev/null; then
    echo "setup: ray==2.60.1 into .venv"
    .venv/bin/pip install -q --disable-pip-version-check "ray==2.60.1"
  fi
fi
