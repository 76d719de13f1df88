"""Console conventions: ``--version``, ``--quiet`` / ``-v``, JSON listings, plain progress
lines (no escape codes, no redraws) where the output is not a terminal, ``NO_COLOR``, and
the exit codes the help documents."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import pytest
from rich.console import Console
from typer.testing import CliRunner

from mmbench import progress
from mmbench.cli import app
from tests.helpers import tiny_suite

runner = CliRunner()


@pytest.fixture(autouse=True)
def _loud_again():
    yield
    progress.configure()  # a test's --quiet must not reach the next one


def test_version_names_the_packages_results_depend_on():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0
    import gymnasium
    import mujoco
    import torch

    import mmbench
    for name, version in (("mmbench", mmbench.__version__), ("torch", torch.__version__),
                          ("gymnasium", gymnasium.__version__), ("mujoco", mujoco.__version__)):
        assert f"{name} {version}" in res.stdout


def test_help_documents_exit_codes_and_global_options():
    res = runner.invoke(app, ["--help"], terminal_width=200)
    assert res.exit_code == 0
    text = " ".join(res.stdout.split())
    assert "Exit codes: 0 ok; 1 a unit or run failed" in text and "2 bad input" in text
    for opt in ("--plugin", "--quiet", "--verbose", "--version", "NO_COLOR"):
        assert opt in text


def test_lines_not_redraws_off_a_terminal():
    buf = io.StringIO()
    console = Console(file=buf, width=100)
    assert not console.is_terminal
    with progress.progress_bar("speed", console=console) as bar:
        t = bar.add_task("train", total=3, speed=0.0)
        for _ in range(3):
            bar.update(t, advance=1, speed=12.0)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("train: 0/3 (0:00 elapsed, 0 steps/s)")
    assert lines[-1].startswith("train: 3/3") and "12 steps/s" in lines[-1]
    assert len(lines) == 2 and "\x1b" not in buf.getvalue() and "\r" not in buf.getvalue()


def test_throttled_lines_and_quiet():
    out: list[str] = []
    bar = progress.LineProgress((), out.append, every_s=3600)
    with bar:
        t = bar.add_task("episodes", total=100)
        for _ in range(50):
            bar.advance(t)
    assert [x.split(" (")[0] for x in out] == ["episodes: 0/100", "episodes: 50/100"]
    progress.configure(quiet=True)
    buf = io.StringIO()
    with progress.progress_bar(console=Console(file=buf)) as bar:
        bar.advance(bar.add_task("x", total=2), 2)
    assert buf.getvalue() == ""


def test_quiet_and_verbose_on_the_command_line(tmp_path):
    suite = tiny_suite(tmp_path)
    loud = runner.invoke(app, ["status", str(suite)])
    quiet = runner.invoke(app, ["status", str(suite), "-q"])
    assert loud.exit_code == quiet.exit_code == 0
    assert quiet.stdout == loud.stdout  # what was asked for is printed either way
    plugin = tmp_path / "p.py"
    plugin.write_text("")
    res = runner.invoke(app, ["-v", "--plugin", str(plugin), "list", "--json"])
    assert res.exit_code == 0 and f"debug: plugin '{plugin}' loaded" in res.stderr
    json.loads(res.stdout)  # the debug lines stay off stdout


def test_status_json(tmp_path):
    suite = tiny_suite(tmp_path)
    res = runner.invoke(app, ["status", str(suite), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["suite"] == "tiny" and data["train"]["total"] == 2
    assert data["train"]["left"] == 2 and data["train"]["done"] == 0
    assert {u["state"] for u in data["eval"]["units"]} == {"left"}
    assert data["eval"]["total"] == len(data["eval"]["units"]) > 0


def test_no_escape_codes_piped_and_no_colour_under_no_color():
    env = {**os.environ, "NO_COLOR": "1", "FORCE_COLOR": "1", "COLUMNS": "200"}
    env.pop("TERM", None)
    piped = subprocess.run([sys.executable, "-m", "mmbench.cli", "list"], capture_output=True,
                           text=True, env={k: v for k, v in env.items()
                                           if k not in ("NO_COLOR", "FORCE_COLOR")})
    assert piped.returncode == 0 and "\x1b" not in piped.stdout
    forced = subprocess.run([sys.executable, "-m", "mmbench.cli", "list"],
                            capture_output=True, text=True, env=env)
    assert forced.returncode == 0 and "\x1b[1m" in forced.stdout  # styled: a "terminal"
    assert "\x1b[3" not in forced.stdout and "\x1b[9" not in forced.stdout  # no colours


def test_corruptions_preview_without_set_uses_the_task_defaults(tmp_path):
    res = runner.invoke(app, ["corruptions", "preview", "--task", "pendulum-av", "--out",
                              str(tmp_path / "p.png"), "--set", "task.params.image_size=24"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["corruptions", "preview", "--out", str(tmp_path / "q.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "q.png").stat().st_size > 0
