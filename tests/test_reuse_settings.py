"""Reusing settings (issue 42): ``train --config`` takes a run's ``config.json`` and a suite
file, so "train my model like the reference's runs" is one flag; ``evaluate --set`` takes
the run-time settings that do not change results and refuses the rest saying why; the
shipped suites run by name without a checkout."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mmbench.cli import _train_config, app
from tests.helpers import shared_tiny_run

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
SUITES = ROOT / "suites"


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory, "concat")


def _one_error(res) -> str:
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def test_train_config_of_a_run_trains_the_same_run_again(ref, tmp_path):
    res = runner.invoke(app, ["train", "--config", str(ref / "config.json"), "--out",
                              str(tmp_path), "--no-progress"])
    assert res.exit_code == 0, res.output
    old = json.loads((ref / "config.json").read_text())
    new = json.loads((tmp_path / ref.name / "config.json").read_text())
    assert new["config_hash"] == old["config_hash"] and new["config"] == old["config"]


def test_train_config_of_a_run_trains_another_model_like_it(ref):
    old = json.loads((ref / "config.json").read_text())["config"]
    cfg = _train_config(None, "metricmm", 3, None, [], ref / "config.json")
    assert cfg.model.name == "metricmm" and cfg.seed == 3
    for section in ("train", "sac"):
        assert cfg.raw[section] == old[section]
    assert cfg.raw["task"] == old["task"]


def test_train_config_of_a_suite_takes_its_run_tables():
    cfg = _train_config(None, "concat", None, None, [], SUITES / "quickstart.toml")
    assert (cfg.task.name, cfg.model.name, cfg.seed) == ("pendulum-av", "concat", 0)
    assert cfg.train.steps == 8000 and cfg.train.learning_starts == 1000
    assert cfg.train.eval_every == 1000 and cfg.train.eval_episodes == 5
    assert cfg.sac.batch_size == 64 and dict(cfg.task.params)["image_size"] == 32
    # the options and --set still go over the suite's tables
    cfg = _train_config(None, None, None, 400, ["sac.batch_size=16"],
                        SUITES / "quickstart.toml")
    assert cfg.train.steps == 400 and cfg.sac.batch_size == 16 and cfg.model.name == "metricmm"


def test_train_config_of_a_suite_of_variants_takes_the_named_one():
    suite = SUITES / "noisy-training-smoke.toml"
    cfg = _train_config(None, "concat", None, None, ["variant=trainnoise0.5"], suite)
    assert cfg.variant == "trainnoise0.5" and cfg.train.corruption.family == "gaussian"
    assert cfg.train.steps == 3000  # the included mujoco-smoke.toml's
    res = runner.invoke(app, ["train", "--config", str(suite), "--out", "never"])
    line = _one_error(res)
    assert "pick one with --set variant=<name>" in line and "trainnoise0.5" in line
    assert not Path("never").exists()


def test_train_config_refuses_a_json_that_is_not_a_run_config(tmp_path):
    bad = tmp_path / "c.json"
    bad.write_text('{"steps": 3}')
    line = _one_error(runner.invoke(app, ["train", "--config", str(bad), "--out",
                                          str(tmp_path / "runs")]))
    assert "not a run's config.json" in line and not (tmp_path / "runs").exists()


def test_evaluate_set_takes_run_time_settings_and_refuses_training_ones(ref, tmp_path):
    import torch
    threads = torch.get_num_threads()
    try:
        res = runner.invoke(app, ["evaluate", str(ref), "--levels", "0", "--episodes", "1",
                                  "--results", str(tmp_path / "r"), "--set",
                                  "train.threads=1", "--set", "train.device=cpu"])
        assert res.exit_code == 0, res.output
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
    line = _one_error(runner.invoke(app, ["evaluate", str(ref), "--results",
                                          str(tmp_path / "x"), "--set", "sac.batch_size=8"]))
    assert "sac.batch_size" in line and "train.threads, train.device" in line
    line = _one_error(runner.invoke(app, ["evaluate", str(ref), "--results",
                                          str(tmp_path / "x"), "--set", "train.steps=8"]))
    assert "train.steps=8: a training setting is the run's own" in line
    assert "changes what was trained" in line and not (tmp_path / "x").exists()
    line = _one_error(runner.invoke(app, ["evaluate", str(ref), "--results",
                                          str(tmp_path / "x"), "--set", "train.threads=-1"]))
    assert "train.threads" in line


def test_a_shipped_suite_runs_by_name(tmp_path, monkeypatch):
    from mmbench.suite.loader import find_suite, shipped_suites
    assert {p.name for p in shipped_suites().values()} == {p.name for p in
                                                           SUITES.glob("*.toml")}
    monkeypatch.chdir(tmp_path)  # no suites/ here: the name is looked up in the package
    assert find_suite("quickstart") == shipped_suites()["quickstart"]
    res = runner.invoke(app, ["run", "quickstart", "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "estimated CPU-hours" in res.output
    line = _one_error(runner.invoke(app, ["run", "no-such-suite"]))
    assert "'no-such-suite': no such file, nor a shipped suite" in line and "quickstart" in line
