"""The suite runner's process-pool path (``jobs > 1``) runs, in worker processes, and gives
the same cells as the serial path."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pandas as pd

import mmbench.suite as S
from mmbench.store import read_results

SUITE = """
[suite]
name = "pool"
tasks = ["pendulum-av"]
models = ["metricmm", "concat"]
seeds = [0]
jobs = {jobs}
out = "{root}/runs"
results = "{root}/results"
report = "{root}/report.md"
[task.params]
image_size = 24
max_steps = 25
[train]
steps = 50
learning_starts = 30
eval_every = 50
eval_episodes = 1
device = "cpu"
[sac]
batch_size = 8
[evaluate]
corruptions = ["failure", "gaussian"]
mods = [1]
levels = [0.0, 0.5]
episodes = 2
"""


class CountingPool(ProcessPoolExecutor):
    """The real pool, counting what is sent to it."""

    submitted: list[str] = []

    def submit(self, fn, /, *args, **kwargs):
        CountingPool.submitted.append(fn.__name__)
        return super().submit(fn, *args, **kwargs)


def test_two_workers_train_and_evaluate_the_same_as_one(tmp_path, monkeypatch):
    (tmp_path / "pool").mkdir()
    (tmp_path / "serial").mkdir()
    pool = tmp_path / "pool.toml"
    pool.write_text(SUITE.format(jobs=2, root=tmp_path / "pool"))
    serial = tmp_path / "serial.toml"
    serial.write_text(SUITE.format(jobs=1, root=tmp_path / "serial"))

    CountingPool.submitted = []
    monkeypatch.setattr(S, "ProcessPoolExecutor", CountingPool)
    report = S.run_suite(pool)
    assert CountingPool.submitted == ["_train_job"] * 2 + ["_eval_job"] * 4
    assert "MetricMM" in report.read_text() and "ConCat" in report.read_text()

    S.run_suite(serial)  # the serial path: no pool
    assert len(CountingPool.submitted) == 6

    a = read_results(tmp_path / "pool" / "results").drop(columns=["version"])
    b = read_results(tmp_path / "serial" / "results").drop(columns=["version"])
    assert len(a) == 2 * 2 * 2 * 2  # runs x corruptions x levels x episodes
    key = ["run_id", "corruption", "level", "episode"]
    pd.testing.assert_frame_equal(a.sort_values(key).reset_index(drop=True),
                                  b.sort_values(key).reset_index(drop=True))
    # the workers ran with one torch thread each, which the run folders record
    import json
    for run in (tmp_path / "pool" / "runs").iterdir():
        assert json.loads((run / "config.json").read_text())["config"]["train"]["threads"] == 1

    # a rerun finds everything done and sends nothing to the pool
    CountingPool.submitted = []
    S.run_suite(pool)
    assert CountingPool.submitted == []
