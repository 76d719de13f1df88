#!/usr/bin/env bash
# The test suite (creates the environment first when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
.venv/bin/ruff check mmbench tests bench
exec .venv/bin/python -m pytest -p no:cacheprovider "$@"
