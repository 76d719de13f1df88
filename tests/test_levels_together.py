"""A cell's levels played side by side (one lockstep, a group of envs per level) give the
rows of the same levels played one after another: the same start states, corruption
events, step counts and canary counts, and returns equal up to the batched forward's
rounding. Where the batch holds them, the Evaluator does so by default."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mmbench.agent import run_episodes, run_groups
from mmbench.evaluate import Cell, EnvPool, Evaluator
from tests.helpers import shared_tiny_run
from tests.test_strict_episodes import Agent, ScriptedEnv, expected_return, length


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory, "metricmm")


def test_each_group_plays_episodes_0_to_n_as_run_episodes_does_alone():
    groups = [[ScriptedEnv() for _ in range(3)], [ScriptedEnv() for _ in range(3)]]
    seen: list[int] = []
    out = run_groups(Agent(), groups, eval_seed=3, on_episode=lambda: seen.append(1))
    alone = run_episodes(Agent(), [ScriptedEnv() for _ in range(3)], 3, eval_seed=3)
    assert len(seen) == 6  # once per episode
    for results in out:
        assert results == alone
        for r in results:
            assert r["length"] == length(r["episode"])
            assert r["return"] == pytest.approx(expected_return(r["episode"]))
    for g in groups:  # env j of every group played episode j from episode j's seed
        assert [e.resets for e in g] == [e.resets for e in groups[0]]
        assert [e.resets[0][1] for e in g] == [{"episode": j} for j in range(3)]


@pytest.mark.parametrize("batch, episodes, levels, record, expected", [
    (100, 10, 7, 0, 7),   # the pendulum's default: 70 envs, one lockstep
    (10, 5, 4, 0, 2),     # a MuJoCo smoke cell: two levels at a time
    (10, 10, 2, 0, 1),    # one level fills the batch
    (10, 50, 7, 0, 1),    # more episodes than the batch: level after level
    (100, 10, 7, 1, 1),   # filming: a film follows one level's batch
])
def test_the_levels_a_batch_holds_whole_go_together(run_dir, batch, episodes, levels, record,
                                                     expected):
    ev = Evaluator(run_dir, batch=batch, record=record)
    cell = Cell("gaussian", 1, tuple(np.linspace(0, 0.9, levels)), episodes)
    assert ev.levels_together(cell) == expected
    assert ev.levels_together(Cell("gaussian", 1, (0.0,), 1, adversary="random",
                                   budget=1)) == 1


def _rows(df):
    cols = ["level", "episode", "length", "corrupted_steps", "differed_steps", "return"]
    return df.sort_values(["level", "episode"])[cols].reset_index(drop=True)


@pytest.mark.parametrize("family", ["gaussian", "failure", "patches"])
def test_levels_side_by_side_give_the_rows_of_levels_one_after_another(run_dir, tmp_path,
                                                                       family):
    cell = Cell(family, 1, (0.0, 0.25, 0.5, 0.99), 3)
    with EnvPool() as pool:
        together = Evaluator(run_dir, results=tmp_path / "a", pool=pool)
        assert together.levels_together(cell) == 4  # the pendulum's batch holds all 12
        a = _rows(together.evaluate(cell))
        assert len(pool._envs) == 12
    b = _rows(Evaluator(run_dir, batch=3, results=tmp_path / "b").evaluate(cell))
    cols = ["level", "episode", "length", "corrupted_steps", "differed_steps"]
    assert a[cols].equals(b[cols])  # the same starts, corruption events and step counts
    assert sum(sum(json.loads(c).values()) for c in a["corrupted_steps"]) > 0
    # a wider batched forward may round otherwise on another CPU kind (bit-identical on the
    # project's AMD machine: bench/evaluate.py's rows and the quickstart's report)
    np.testing.assert_allclose(a["return"], b["return"], rtol=1e-6)
