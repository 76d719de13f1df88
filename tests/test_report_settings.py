"""A report that warns before it misleads (issue 42): runs trained differently in one
table are flagged in its caption and the header with the keys that differ, and the cost
table says how many env steps and updates its hours bought."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench.cli import app
from mmbench.evaluate import Cell, Evaluator
from mmbench.report import render
from tests.helpers import result_row, shared_tiny_run

runner = CliRunner()


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """A ConCat run of 60 steps and a MetricMM run of 80, evaluated into one results
    folder, their run folders side by side."""
    runs = tmp_path_factory.mktemp("mixed-runs")
    results = tmp_path_factory.mktemp("mixed") / "results"
    for model, steps in (("concat", 60), ("metricmm", 80)):
        run = shared_tiny_run(tmp_path_factory, model, steps)
        dest = runs / run.name
        run.rename(dest)
        Evaluator(dest, results=results, batch=2).evaluate(Cell("gaussian", 1, (0.0, 0.5), 1))
    return runs, results


def test_a_table_of_runs_trained_for_different_steps_is_flagged(mixed):
    runs, results = mixed
    res = runner.invoke(app, ["report", "--results", str(results), "--runs", str(runs)])
    assert res.exit_code == 0, res.output
    text = res.output
    assert "- **training settings**: WARNING: 1 table(s) put runs trained differently" in text
    assert "train.steps 60, 80" in text
    caption = next(x for x in text.splitlines() if x.startswith("**Table:"))
    assert "WARNING: its runs differ in training settings (train.steps 60, 80)" in caption
    assert "sac.batch_size" not in caption  # the same in both: not named
    head = next(x for x in text.splitlines() if x.startswith("| Task | Model | Seeds"))
    assert "| Env steps | Updates |" in head
    rows = {x.split(" | ")[1]: x for x in text.splitlines() if x.startswith("| pendulum-av")}
    assert "| 60 |" in rows["ConCat"] and "| 80 |" in rows["MetricMM"]
    page = runner.invoke(app, ["report", "--results", str(results), "--runs", str(runs),
                               "--format", "html"]).output
    assert "its runs differ in training settings (train.steps 60, 80)" in page


def test_a_bundles_runs_are_compared_too(mixed, tmp_path):
    runs, results = mixed
    out = tmp_path / "b.tar.gz"
    assert runner.invoke(app, ["bundle", str(results), "--out", str(out), "--runs",
                               str(runs)]).exit_code == 0
    text = runner.invoke(app, ["report", "--results", str(out)]).output
    assert "its runs differ in training settings (train.steps 60, 80)" in text


def test_runs_trained_alike_get_no_warning(tmp_path_factory, tmp_path):
    runs, results = tmp_path / "runs", tmp_path / "results"
    for model in ("concat", "metricmm"):  # both 60 steps, every other setting alike
        run = shared_tiny_run(tmp_path_factory, model)
        runs.mkdir(exist_ok=True)
        run.rename(runs / run.name)
        Evaluator(runs / run.name, results=results, batch=2).evaluate(
            Cell("gaussian", 1, (0.0,), 1))
    text = runner.invoke(app, ["report", "--results", str(results), "--runs",
                               str(runs)]).output
    assert "| Env steps |" in text and "WARNING" not in text
    assert "training settings" not in text


def test_task_parameters_from_the_rows_flag_a_table_without_run_folders():
    rows = [result_row(model=m, run_id=f"r-{m}", level=lv, episode=e,
                       task_params=json.dumps({"image_size": size}))
            for m, size in (("concat", 32), ("metricmm", 84)) for lv in (0.0, 0.5)
            for e in range(2)]
    text = render(pd.DataFrame(rows), "markdown")
    assert "(task.params.image_size 32, 84)" in text
