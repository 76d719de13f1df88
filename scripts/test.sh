#!/usr/bin/env bash
# The test suite (creates the environment first when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
.venv/bin/ruff check mmbench tests bench
# the test files spread over one worker per core (pytest-xdist; a file's tests stay together,
# so what a module trains once is trained once); MMBENCH_TEST_WORKERS=0: one process
workers=${MMBENCH_TEST_WORKERS:-auto}
par=()
[ "$workers" != 0 ] && par=(-n "$workers" --dist loadfile)
exec .venv/bin/python -m pytest -p no:cacheprovider "${par[@]}" "$@"
