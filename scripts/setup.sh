#!/usr/bin/env bash
# Creates .venv with what mmbench needs at the versions of constraints.txt (the lock), with
# uv (pip as the fallback: MMBENCH_PIP=1); re-runs only when pyproject.toml, the lock, this
# script or scripts/warm_bytecode.py change, or a run's venv is asked for --dev. `scripts/setup.sh`: mmbench alone, what `mmbench run` needs (the quickstart);
# `scripts/setup.sh --dev`: also the test, bench, Ray and docs extras (scripts/test.sh).
# `scripts/setup.sh --relock` refreshes the lock within the ranges.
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
case "${1:-}" in
  ""|--dev|--relock) ;;
  *) echo "setup.sh: unknown option '$1'; valid choices: --dev, --relock" >&2; exit 2 ;;
esac
profile=run
[ "${1:-}" = "--dev" ] && profile=dev
EXTRAS="dev,ray,bench,docs"
# [ray]: the suite tests run the Ray backend against a local instance; [bench]
# (Stable-Baselines3): the device check's dry run times it; [docs]: the site is built by a test

# pip's own settings of this machine (a local wheel folder, e.g. the CPU build of torch),
# handed to uv, which does not read pip's configuration
find_links() {
  local fl
  fl=$(.venv/bin/python -m pip config get global.find-links 2>/dev/null || true)
  fl=${fl:-${PIP_FIND_LINKS:-}}
  for d in $fl; do [ -e "$d" ] && printf -- '--find-links %s ' "$d"; done
  return 0
}

install() {  # uv when it installs (from PyPI, into the venv), else pip; both from the lock
  if [ "${MMBENCH_PIP:-0}" != 1 ] && .venv/bin/python -m pip install -q "uv>=0.5" >/dev/null 2>&1; then
    # bytecode, as pip writes it: without it every new Python process (each suite unit,
    # each test subprocess) compiles torch's sources again wherever bytecode is not written
    # back (PYTHONDONTWRITEBYTECODE, a read-only venv). --dev: all of site-packages
    # (--compile-bytecode; the tests import widely); a run: what it imports, nothing else
    # (scripts/warm_bytecode.py, about half the time)
    local compile=()
    [ "$profile" = dev ] && compile=(--compile-bytecode)
    # shellcheck disable=SC2046
    .venv/bin/uv pip install -q "${compile[@]}" --python .venv/bin/python $(find_links) "$@"
    [ "$profile" = dev ] || .venv/bin/python scripts/warm_bytecode.py \
      || echo "setup: warning: some bytecode not written; imports compile it as they go"
  else
    echo "setup: installing with pip (MMBENCH_PIP=1 or uv unavailable)"
    .venv/bin/python -m pip install -q "$@"
  fi
}

if [ "${1:-}" = "--relock" ]; then  # the newest versions pyproject.toml's ranges allow
  [ -x .venv/bin/uv ] || { echo "setup --relock needs uv in .venv (run scripts/setup.sh)" >&2; exit 1; }
  {
    sed -n '1,3p' constraints.txt
    # shellcheck disable=SC2046
    .venv/bin/uv pip compile -q pyproject.toml --python .venv/bin/python $(find_links) \
      --extra dev --extra ray --extra bench --extra docs --no-header --no-annotate \
      --no-emit-package mmbench
  } > constraints.txt.new && mv constraints.txt.new constraints.txt
  echo "setup: constraints.txt relocked; run scripts/setup.sh to install it"
  exit 0
fi

stamp=.venv/.mmbench-setup
want=$(cat pyproject.toml constraints.txt scripts/setup.sh scripts/warm_bytecode.py \
       | sha256sum | cut -c1-16)
# the stamp: the hash, then the profile installed; a dev venv serves a run too
if [ -f "$stamp" ] && { [ "$(cat "$stamp")" = "$want $profile" ] \
                        || [ "$(cat "$stamp")" = "$want dev" ]; }; then
  exit 0
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# the lock pins torch's CPU build: an unpinned torch would pull a multi-GB CUDA build
if [ "$profile" = dev ]; then
  echo "setup: .venv with the locked versions of constraints.txt: torch 2.13.0 CPU, mmbench, its test tools and Ray"
  install -c constraints.txt -e ".[$EXTRAS]"
else
  echo "setup: .venv with the locked versions of constraints.txt: torch 2.13.0 CPU and mmbench (scripts/setup.sh --dev: the test tools too)"
  install -c constraints.txt -e .
fi
echo "$want $profile" > "$stamp"
