#!/usr/bin/env bash
# Creates .venv with everything mmbench needs, once; re-runs only when pyproject.toml changes.
# Installs Mesa's headless OpenGL (EGL, OSMesa) from Debian when the machine lacks it.
set -euo pipefail
cd "$(dirname "$0")/.."

need_gl=0
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || need_gl=1
ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0' || need_gl=1
if [ "$need_gl" = 1 ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup: installing Mesa headless OpenGL (libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri libosmesa6)"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
    libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri libosmesa6 >/dev/null 2>&1 \
    || echo "setup: warning: could not install Mesa GL packages; MuJoCo rendering may fail"
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
stamp=.venv/.mmbench-setup
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
echo "setup: creating .venv (torch 2.13.0 CPU build, mmbench, its test tools and Ray)"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build
.venv/bin/python -m pip install -q "torch==2.13.0"
# the [ray] extra too: the suite tests run the Ray backend against a local instance;
# [bench] (Stable-Baselines3, 0.2 MB): the device check's dry run times it beside mmbench;
# and [docs] (MkDocs + Material): tests/test_docs.py builds the documentation site
.venv/bin/python -m pip install -q -e ".[dev,ray,bench,docs]"
echo "$want" > "$stamp"
