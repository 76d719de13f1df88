"""Tests for bugs planted by hand that the suite once let through (issue 40): each fails
with its bug and passes without it (``scripts/mutate.sh planted`` plants them one at a
time; ``docs/mutation.md`` lists each with the test that kills it)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as st

from mmbench import probe as P
from mmbench.suite import load_suite, plan_suite
from tests.helpers import tiny_suite


def test_spearman_ranks_a_monotone_nonlinear_latent():
    """A latent that moves monotonically but not linearly in time (z = t³): the pairs'
    distances are a monotone, not linear, function of position, so Spearman's rho (the
    Pearson correlation of the ranks, computed here from ``rankdata``) and Pearson's on the
    raw values differ by more than 0.01, and the probe gives Spearman's."""
    t = np.linspace(0.0, 2.0, 60)
    trajs = [np.stack([t ** 3, 0.5 * t], axis=1), np.stack([np.exp(t), t ** 2], axis=1)]
    fid = P.temporal_fidelity(trajs, horizon=12)
    gaps, dists = [], []
    for z in trajs:
        i, j = P.pair_index(len(z), 12)
        gaps.append(j - i)
        dists.append(np.linalg.norm(z[j] - z[i], axis=-1))
    g, d = np.concatenate(gaps), np.concatenate(dists)
    ranked = np.corrcoef(st.rankdata(g), st.rankdata(np.round(d / d.max(), 9)))[0, 1]
    pearson = np.corrcoef(g, d)[0, 1]
    assert abs(ranked - pearson) > 0.01
    assert fid["spearman"] == pytest.approx(ranked, abs=1e-9)
    assert fid["pairs"] == len(d)


def test_a_changed_corruption_parameter_makes_the_cell_stale(tmp_path):
    """A gaussian cell on disk, made under the suite's first ``sigma``: done while the suite
    is unchanged, stale once ``[corruption.gaussian] sigma`` changes (its key changes too),
    so ``mmbench run`` redoes it instead of silently reusing it."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from mmbench import __version__
    from mmbench.config import config_hash

    def gaussian(extra: str):
        plan = plan_suite(load_suite(tiny_suite(tmp_path, '["gaussian"]', extra=extra)))
        return next(u for u in plan.cells if u.corruption == "gaussian")

    old = gaussian("")
    rows = [(lv, e) for lv in old.levels for e in range(old.episodes)]
    old.path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table({
        "config_hash": [config_hash(old.run.cfg)] * len(rows),
        "version": [__version__] * len(rows), "level": [lv for lv, _ in rows],
        "episode": [e for _, e in rows],
        "corruption_params": [json.dumps(old.params)] * len(rows)}), old.path)
    assert old.state() == "done"
    new = gaussian("[corruption.gaussian]\nsigma = 31.0\n")
    assert new.path == old.path and new.params["sigma"] == 31.0 != old.params["sigma"]
    assert new.key != old.key and new.state() == "stale"


def test_runs_of_different_training_seeds_meet_the_same_episodes(tmp_path, monkeypatch):
    """Two runs trained with seeds 0 and 1 (every Evaluator fixture elsewhere trains seed
    0): evaluated alike, a level at a time or levels side by side, their episodes start
    from the same reset seeds and meet the same corruption events, so a paired difference
    between the seeds' models cancels what they share."""
    import mmbench.agent as A
    from mmbench.evaluate import Cell, Evaluator
    from mmbench.resolve import resolve
    from mmbench.train import train

    tiny = {"task": {"params": {"image_size": 24, "max_steps": 30}}, "sac": {"batch_size": 16},
            "train": {"steps": 60, "learning_starts": 40, "eval_every": 60,
                      "eval_episodes": 1, "device": "cpu", "threads": 1, "buffer_size": 500}}
    seen: dict[int, list[int]] = {}
    real = A.episode_seed
    rows = {}
    runs = {seed: train(resolve(tiny, {"model": {"name": "concat"}, "seed": seed}),
                        tmp_path / "runs", progress=False) for seed in (0, 1)}
    # batch 2: a level at a time; batch 6: both levels of the cell side by side
    for batch in (2, 6):
        for seed, run in runs.items():
            seen[seed] = []
            monkeypatch.setattr(A, "episode_seed", lambda e, i, s=seed: seen[s].append(
                real(e, i)) or real(e, i))
            rows[seed] = Evaluator(run, batch=batch, results=tmp_path / f"r{seed}-{batch}"
                                   ).evaluate(Cell("gaussian", 1, (0.0, 0.6), 3)
                                              ).sort_values(["level", "episode"])
        assert seen[0] and seen[0] == seen[1], batch
        assert rows[0]["seed"].tolist() != rows[1]["seed"].tolist()
        for col in ("episode", "level", "corrupted_steps", "eval_seed", "length"):
            assert rows[0][col].tolist() == rows[1][col].tolist(), (batch, col)
    assert (rows[0]["corrupted_rate"] > 0).any()
