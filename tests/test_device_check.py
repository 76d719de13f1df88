"""The prepared GPU check cannot rot while no device is lent: its dry run passes on a CPU,
and the wheels it carries cover what the lent machine's image lacks."""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _names(path: Path) -> set[str]:
    text = "\n".join(x for x in path.read_text().splitlines() if not x.startswith("#"))
    return {_norm(re.split(r"[=<>!~ ]", w)[0]) for w in text.split() if w}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requires(dist: str) -> list[str]:
    """The non-extra requirements of an installed distribution (names only)."""
    try:
        reqs = metadata.requires(dist) or []
    except metadata.PackageNotFoundError:
        return []
    out = []
    for r in reqs:
        if "extra ==" in r.replace('"', "'").replace("extra=='", "extra == '"):
            continue
        out.append(_norm(re.split(r"[\s;=<>!~\[(]", r, maxsplit=1)[0]))
    return out


def test_carried_wheels_cover_what_the_device_image_lacks():
    image = _names(ROOT / "scripts" / "device-image.txt")
    wheels = _names(ROOT / "scripts" / "device-wheels.txt")
    assert {"torch", "pandas", "pyarrow", "scipy", "typer"} <= image
    missing, seen = set(), set()
    todo = ["mmbench", "stable-baselines3"]  # the benches time SB3 beside mmbench
    while todo:
        d = todo.pop()
        for r in _requires(d):
            if r in seen:
                continue
            seen.add(r)
            if r in image:
                continue
            if r not in wheels:
                missing.add(r)
            todo.append(r)
    assert not missing, f"not on the device image and not carried: {sorted(missing)}"
    assert {"gymnasium", "mujoco", "gymnasium-robotics", "stable-baselines3"} <= wheels


def test_the_device_check_dry_runs_on_a_cpu(tmp_path):
    costs = ROOT / "mmbench" / "suite" / "costs.json"
    before = hashlib.sha256(costs.read_bytes()).hexdigest()
    env = dict(os.environ, OUT=str(tmp_path),
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    env.pop("MMBENCH_COSTS", None)
    p = subprocess.run(["bash", "scripts/device-check.sh", "cpu", "quick"], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=900)
    log = (tmp_path / "device-check.txt").read_text()
    rcs = re.findall(r"^## rc (\d+)$", log, flags=re.M)
    steps = re.findall(r"^## (?!rc )(.*)$", log, flags=re.M)  # each step's first line
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert len(rcs) == len(steps) == 11, log[-3000:]
    failed = [s for s, rc in zip(steps, rcs, strict=True) if rc != "0"]
    assert not failed, f"steps failed: {failed}\n{log[-3000:]}"
    assert "loop_failed\": 0" in log and "pendulum-av: trained in" in log
    assert "scaled_dot_product_attention kernel" in log and "peak memory" in log
    assert "estimated CPU-hours" in log
    assert (tmp_path / "costs.json").exists()  # the device's costs: a copy, never the tree's
    assert hashlib.sha256(costs.read_bytes()).hexdigest() == before
