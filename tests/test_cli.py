"""The CLI end to end on a tiny run, and its errors: one line, exit code 2, nothing written."""

import json

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from mmbench.cli import app

runner = CliRunner()
TINY = ["--set", "task.params.image_size=24", "--set", "train.learning_starts=100",
        "--set", "sac.batch_size=16", "--set", "train.eval_every=200",
        "--set", "train.eval_episodes=1", "--set", "task.params.max_steps=50",
        "--set", "train.device=cpu", "--no-progress"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    res = runner.invoke(app, ["train", "--task", "pendulum-av", "--model", "metricmm",
                              "--steps", "200", "--out", str(out), *TINY])
    assert res.exit_code == 0, res.output
    return out / "pendulum-av__metricmm__seed0"


def _files(path):
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.exists() else []


def test_run_folder_is_self_describing(run_dir):
    meta = json.loads((run_dir / "config.json").read_text())
    assert meta["version"] and meta["config_hash"] and meta["config"]["train"]["steps"] == 200
    assert meta["config"]["task"]["params"]["image_size"] == 24
    # the CPU kind its numbers come from (exact per kind, not across kinds)
    assert meta["cpus"] == [{"model": meta["cpus"][0]["model"],
                             "isa": torch.backends.cpu.get_cpu_capability()}]
    assert meta["cpus"][0]["model"]
    for f in ("checkpoint_final.pt", "checkpoint_best.pt", "log.csv"):
        assert (run_dir / f).exists()
    assert list((run_dir / "tb").iterdir())
    assert not (run_dir / "resume.pt").exists()


def test_evaluate_then_report(run_dir, tmp_path):
    res = runner.invoke(app, ["evaluate", str(run_dir), "--corruption", "failure", "--mods", "1",
                              "--levels", "0,0.5,1", "--episodes", "2", "--checkpoint", "final",
                              "--results", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    df = pd.read_parquet(next((tmp_path / "res").glob("*.parquet")))
    assert len(df) == 6 and set(df["level"]) == {0.0, 0.5, 1.0}
    assert (df.loc[df.level == 0.0, "corrupted_rate"] == 0).all()
    assert (df.loc[df.level == 1.0, "corrupted_rate"] == 1).all()  # all steps but the first
    for col in ("task", "model", "seed", "checkpoint", "corruption", "mods", "persist", "level",
                "episode", "return", "length", "run_id", "config_hash"):
        assert col in df.columns
    rep = runner.invoke(app, ["report", "--results", str(tmp_path / "res"), "--format", "latex"])
    assert rep.exit_code == 0 and "\\begin{tabular}" in rep.output and "MetricMM" in rep.output


def _assert_error(args, needle, tmp_path):
    before = _files(tmp_path)
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.output
    assert _files(tmp_path) == before


def test_unknown_task(tmp_path):
    _assert_error(["train", "--task", "nope", "--out", str(tmp_path)],
                  "unknown task 'nope'; valid choices: ", tmp_path)


def test_unknown_model(tmp_path):
    _assert_error(["train", "--model", "nope", "--out", str(tmp_path)],
                  "unknown model 'nope'; valid choices:", tmp_path)


def test_unknown_corruption(run_dir, tmp_path):
    _assert_error(["evaluate", str(run_dir), "--corruption", "nope", "--results",
                   str(tmp_path)], "unknown corruption 'nope'; valid choices: ", tmp_path)


def test_level_outside_unit_interval(run_dir, tmp_path):
    _assert_error(["evaluate", str(run_dir), "--levels", "0,1.5", "--results", str(tmp_path)],
                  "level 1.5 outside [0, 1]", tmp_path)


def test_mods_larger_than_modalities(run_dir, tmp_path):
    _assert_error(["evaluate", str(run_dir), "--mods", "3", "--results", str(tmp_path)],
                  "--mods 3", tmp_path)


def test_missing_run_folder(tmp_path):
    _assert_error(["evaluate", str(tmp_path / "missing"), "--results", str(tmp_path)],
                  "not found", tmp_path)


def test_bad_report_format(tmp_path):
    _assert_error(["report", "--format", "pdf", "--results", str(tmp_path)],
                  "format 'pdf'; valid choices: markdown, latex, html", tmp_path)


def test_bad_set_key(tmp_path):
    _assert_error(["train", "--set", "train.stepz=3", "--out", str(tmp_path)],
                  "unknown config key 'train.stepz'", tmp_path)


def test_list_shows_every_registry():
    res = runner.invoke(app, ["list"])
    assert res.exit_code == 0
    for name in ("pendulum-av", "gaussian", "failure", "metricmm", "concat"):
        assert name in res.output


def test_all_families_with_two_mods_corrupts_both(run_dir, tmp_path):
    res = runner.invoke(app, ["evaluate", str(run_dir), "--corruption", "all", "--mods", "2",
                              "--levels", "1", "--episodes", "1", "--checkpoint", "final",
                              "--results", str(tmp_path)])
    assert res.exit_code == 0, res.output
    df = pd.concat(pd.read_parquet(p) for p in tmp_path.glob("*.parquet"))
    # image-only families (patches, puzzle, texture) cannot corrupt two of image + sound
    assert set(df["corruption"]) == {"gaussian", "salt_pepper", "failure", "hallucination"}
    for counts in df["corrupted_steps"]:
        c = json.loads(counts)
        assert c["image"] == c["sound"] > 0
