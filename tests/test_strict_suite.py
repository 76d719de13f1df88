"""The suite runner's process-pool path (``jobs > 1``) runs, in worker processes, and
trains what the serial path trains."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor

import torch

import mmbench.suite as S
import mmbench.suite.backends as B
import mmbench.train as T
from mmbench.store import read_results

SUITE = """
[suite]
name = "pool"
tasks = ["pendulum-av"]
models = ["metricmm", "concat"]
seeds = [0]
jobs = 2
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
corruptions = ["failure"]
mods = [1]
levels = [0.0, 0.5]
episodes = 2
"""


class CountingPool(ProcessPoolExecutor):
    """The real pool, counting what is sent to it."""

    submitted: list[str] = []

    def submit(self, fn, /, *args, **kwargs):
        CountingPool.submitted.append(args[0]["kind"])  # the unit's spec: train or eval
        return super().submit(fn, *args, **kwargs)


def test_two_workers_train_and_evaluate_every_run_and_cell(tmp_path, monkeypatch):
    path = tmp_path / "pool.toml"
    path.write_text(SUITE.format(root=tmp_path))
    CountingPool.submitted = []
    monkeypatch.setattr(B, "ProcessPoolExecutor", CountingPool)
    report = S.run_suite(path)
    assert CountingPool.submitted == ["train"] * 2 + ["eval"] * 2
    assert "MetricMM" in report.read_text() and "ConCat" in report.read_text()
    df = read_results(tmp_path / "results")
    assert len(df) == 2 * 2 * 2  # runs x levels x episodes
    assert set(df["model"]) == {"metricmm", "concat"}
    assert (df.loc[df["level"] == 0.5, "corrupted_rate"] > 0).all()

    # the workers (one torch thread each, set by the backend, not written into the config)
    # trained exactly what this one-thread process trains from the same config
    suite = S.load_suite(path)
    cfg = next(c for c in suite.runs if c.model.name == "concat")
    for run in (p.parent for p in (tmp_path / "runs").glob("*/config.json")):
        assert json.loads((run / "config.json").read_text())["config"] == next(
            c for c in suite.runs if T.run_id(c) == run.name).raw
    here = T.train(cfg, tmp_path / "here", progress=False)
    a = torch.load(here / "checkpoint_final.pt", weights_only=False)["agent"]
    b = torch.load(tmp_path / "runs" / T.run_id(cfg) / "checkpoint_final.pt",
                   weights_only=False)["agent"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
