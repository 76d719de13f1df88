"""mmbench as a package beside other tools: the wheel installs into a clean venv from the
lock, with nothing of the repository beside it (no scripts/, no checkout's suites/), and
trains, evaluates and runs a shipped suite by name; the ranges of pyproject.toml hold the
locked versions."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
UV = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")


def _lock() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    return pins


def test_every_dependency_is_a_range_that_holds_its_locked_version():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = _lock()
    for dep in map(Requirement, deps):
        name = re.sub(r"[-_.]+", "-", dep.name).lower()
        assert len(dep.specifier) >= 1 and all(s.operator != "==" for s in dep.specifier), dep
        assert name in pins, f"{name} is not in constraints.txt"
        assert dep.specifier.contains(pins[name].split("+")[0], prereleases=True), (dep, pins)


def _find_links() -> list[str]:
    out = subprocess.run([sys.executable, "-m", "pip", "config", "get", "global.find-links"],
                         capture_output=True, text=True).stdout.split()
    return [a for d in out or os.environ.get("PIP_FIND_LINKS", "").split() if Path(d).exists()
            for a in ("--find-links", d)]


def test_the_wheel_installs_into_a_clean_venv_and_runs_without_the_repository(tmp_path):
    assert UV is not None, "uv (the dev extra) is missing: run scripts/setup.sh"
    subprocess.run([UV, "build", "--wheel", "-q", "--out-dir", str(tmp_path / "dist"),
                    str(ROOT)], check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("mmbench-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([UV, "venv", "-q", str(venv), "--python", sys.executable], check=True)
    py = venv / "bin" / "python"
    install = [UV, "pip", "install", "-q", "--python", str(py), *_find_links(),
               "-c", str(ROOT / "constraints.txt"), str(wheel)]
    # from uv's cache and the local wheels where they hold everything, linked not copied
    # (3 s instead of copying torch; no index asked)
    if subprocess.run([*install, "--offline", "--link-mode", "symlink"],
                      capture_output=True).returncode != 0:
        subprocess.run(install, check=True)
    work = tmp_path / "elsewhere"  # no checkout beside it: only what the wheel holds
    work.mkdir()
    mm = venv / "bin" / "mmbench"
    # the fresh venv holds no bytecode: let the first command write what it compiles for
    # the next ones (where PYTHONDONTWRITEBYTECODE is set each recompiled torch: 4 s)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}

    def run(*args: str) -> str:
        res = subprocess.run([str(mm), *args], cwd=work, capture_output=True, text=True,
                             timeout=600, env=env)
        assert res.returncode == 0, res.stderr[-2000:]
        return res.stdout

    assert "pendulum-av" in run("list")
    run("train", "--steps", "30", "--no-progress", "--set", "task.params.image_size=18",
        "--set", "task.params.max_steps=10", "--set", "train.learning_starts=10",
        "--set", "train.eval_every=30", "--set", "train.eval_episodes=1",
        "--set", "sac.batch_size=8", "--model", "concat", "--out", "runs")
    run_dir = work / "runs" / "pendulum-av__concat__seed0"
    assert (run_dir / "checkpoint_final.pt").exists()
    # ... and evaluated from there
    assert "gaussian (mods 1): 0:" in run("evaluate", str(run_dir), "--levels", "0,1",
                                          "--episodes", "1", "--results", "results")
    assert list((work / "results").glob("*.parquet"))
    # the shipped suites travel as package data: run by name, no checkout beside it
    assert "estimated CPU-hours" in run("run", "quickstart", "--dry-run")
    import torch
    assert f"torch {torch.__version__}" in run("--version")
    res = subprocess.run([str(py), "-m", "mmbench", "--version"], cwd=work,
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0 and res.stdout.startswith("mmbench "), res.stderr
    # the cost table travels with the package: the dry run of a suite estimates its hours
    (work / "s.toml").write_text('[suite]\ntasks = ["pendulum-av"]\nmodels = ["concat"]\n')
    assert "estimated CPU-hours" in run("run", "s.toml", "--dry-run")
