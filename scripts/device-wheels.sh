#!/usr/bin/env bash
# Here, before a GPU session's device call: downloads into .whl/ (git-ignored) the wheels
# that mmbench needs beyond the lent machine's own image (Python 3.12, PyTorch, pandas,
# tensorboard, opencv, typer... are there: scripts/device-image.txt; gymnasium, MuJoCo,
# Gymnasium-Robotics and Stable-Baselines3 are not: scripts/device-wheels.txt). About 51 MB
# (Gymnasium-Robotics alone 26 MB; a call carries 64 MiB in all); then `run`
# scripts/device-check.sh with carry [".whl"].
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .whl
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
for p in $(grep -v '^#' scripts/device-wheels.txt); do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform manylinux_2_5_x86_64 --platform manylinux1_x86_64 --platform any \
    -d .whl "$p" 2>&1 | grep -v "is ignored" || true
done
ls .whl
