#!/usr/bin/env bash
# The main job on the embedded defaults: MetricMM vs ConCat on pendulum-av, 2 seeds.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/mmbench run suites/quickstart.toml "$@"
