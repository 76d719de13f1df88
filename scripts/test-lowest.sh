#!/usr/bin/env bash
# The oldest versions pyproject.toml allows (uv's lowest-direct resolution; torch stays at
# its tested CPU build), in a throw-away venv, and the unit tests that do not pin numbers
# to one set of versions (the pinned digests are exact per library version and machine).
# Not part of CI (it installs a second environment); run it after changing a lower bound.
#   scripts/test-lowest.sh [PYTEST ARGS]   (the venv: $MMBENCH_LOWEST_VENV, default /tmp/mmbench-lowest)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh  # uv, and pip's settings of this machine
V=${MMBENCH_LOWEST_VENV:-/tmp/mmbench-lowest}
rm -rf "$V"
.venv/bin/uv venv -q "$V" --python "$(.venv/bin/python -c 'import sys; print(sys.executable)')"
fl=$(.venv/bin/python -m pip config get global.find-links 2>/dev/null || true)
fl=${fl:-${PIP_FIND_LINKS:-}}
args=()
for d in $fl; do [ -e "$d" ] && args+=(--find-links "$d"); done
.venv/bin/uv pip install -q --python "$V/bin/python" "${args[@]}" --resolution lowest-direct \
  --override <(echo "torch==2.13.0+cpu") -e ".[dev]"
echo "lowest versions installed:"
.venv/bin/uv pip freeze --python "$V/bin/python" | grep -iE "^(torch|numpy|gymnasium|gymnasium-robotics|mujoco|imageio|typer|rich|pandas|pyarrow|opencv-python-headless|matplotlib|scipy|tensorboard|filelock)=="
exec "$V/bin/python" -m pytest -q -p no:cacheprovider tests/test_stats.py \
  tests/test_strict_config.py tests/test_values.py tests/test_schedule.py \
  tests/test_strict_schedule.py tests/test_corruptions.py tests/test_store.py \
  tests/test_strict_store.py tests/test_report.py tests/test_pendulum.py tests/test_replay.py \
  tests/test_contracts.py "$@"
