#!/usr/bin/env bash
# Idempotent set-up: system packages the tests need, .venv with CPU torch first, then the project.
# Re-running is cheap: each step is skipped when already done for the current pyproject.toml.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.ventura-setup

# 1. System packages: Chromium for browser tests, Mesa EGL for MuJoCo's offscreen rendering,
#    the sqlite3 shell for `workspace recover` (SQLite's own .recover).
apt_packages=(chromium libegl1 libegl-mesa0 libgl1 libgles2 libopengl0 sqlite3)
missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: warning: missing system packages (${missing[*]}); install them with apt-get" >&2
  fi
fi

# 2. Python environment. torch==2.13.0 first: it is the local CPU wheel; anything looser would
#    pull a multi-GB CUDA build.
want="$(sha256sum pyproject.toml | cut -c1-16)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/ventura-viz" ]; then
  exit 0
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
"$VENV/bin/python" -m pip install -q "torch==2.13.0"
"$VENV/bin/python" -m pip install -q -e ".[all,test]"
"$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true
echo "$want" > "$STAMP"
echo "setup: done ($VENV)"
