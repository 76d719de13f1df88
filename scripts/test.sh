#!/usr/bin/env bash
# The test suite (creates the environment first when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --dev
.venv/bin/ruff check mmbench tests bench
# `scripts/test.sh --quick`: the unit tests only (no training run, no subprocess), for the
# edit-test loop; CI runs everything
QUICK=(tests/test_stats.py tests/test_strict_config.py tests/test_schedule.py
       tests/test_strict_schedule.py tests/test_corruptions.py tests/test_store.py
       tests/test_strict_store.py tests/test_replay.py tests/test_strict_replay.py
       tests/test_strict_audit.py tests/test_memory.py tests/test_pendulum.py
       tests/test_strict_metricmm.py tests/test_console.py)
if [ "${1:-}" = "--quick" ]; then
  shift
  set -- "${QUICK[@]}" "$@"
fi
# the test files spread over one worker per core (pytest-xdist; a file's tests stay together,
# so what a module trains once is trained once), in the order tests/conftest.py gives
# (the slowest modules first, not xdist's most-tests-first); MMBENCH_TEST_WORKERS=0:
# one process
workers=${MMBENCH_TEST_WORKERS:-auto}
par=()
[ "$workers" != 0 ] && par=(-n "$workers" --dist loadfile --no-loadscope-reorder)
exec .venv/bin/python -m pytest -p no:cacheprovider "${par[@]}" "$@"
