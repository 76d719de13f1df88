"""Paired streams through the ``Evaluator``, and validation episodes kept apart from test ones.

Two different trained models (MetricMM and ConCat, tiny pendulum runs) are evaluated on one
evaluation seed. A recording corruption wrapper, patched into ``mmbench.evaluate``, logs
what each episode meets: its start seed and start state, which steps are corrupted on which
modalities, and the corruption each call would apply to a fixed probe frame (the patch box,
the gaussian noise). The two models act differently, so their trajectories differ; every
one of those logs must be equal, whatever the evaluation batch size.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import mmbench.evaluate as E
import mmbench.train as T
from mmbench.agent import episode_seed
from mmbench.corruptions import Family
from mmbench.resolve import resolve
from mmbench.results import without_timing
from mmbench.store import read_results
from mmbench.wrappers import CorruptionWrapper

TINY = {"task": {"params": {"image_size": 24, "max_steps": 50}}, "sac": {"batch_size": 16},
        "train": {"steps": 100, "learning_starts": 40, "eval_every": 50, "eval_episodes": 2,
                  "device": "cpu", "threads": 1, "buffer_size": 1000}}


def tiny_cfg(model: str, seed: int = 0) -> dict:
    return resolve(copy.deepcopy(TINY), {"model": {"name": model}, "seed": seed})


class ResetLog:
    """Patched over ``mmbench.train.make_env``: records the seed and options of every reset."""

    def __init__(self):
        self.calls: list[tuple[int | None, dict | None]] = []

    def __call__(self, *args, **kw):
        env = REAL_MAKE_ENV(*args, **kw)
        real_reset = env.reset

        def reset(*, seed=None, options=None):
            self.calls.append((seed, options))
            return real_reset(seed=seed, options=options)

        env.reset = reset
        return env


REAL_MAKE_ENV = T.make_env


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two tiny trained runs of different models, with the resets their training made."""
    out = tmp_path_factory.mktemp("runs")
    mp = pytest.MonkeyPatch()
    logs = {}
    try:
        for name in ("metricmm", "concat"):
            log = ResetLog()
            mp.setattr(T, "make_env", log)
            logs[name] = (T.train(tiny_cfg(name), out, progress=False), log.calls)
    finally:
        mp.undo()
    return logs


class Recording(CorruptionWrapper):
    """The evaluation's corruption wrapper, logging what each episode meets."""

    log: list[tuple] = []
    states: list[tuple] = []

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        real = self.family

        def probed(x, params, rng, ctx):
            probe = np.broadcast_to((np.asarray(ctx.low, np.float64) + ctx.high) / 2,
                                    x.shape).astype(x.dtype)
            # what this call does to a fixed frame: the box, the noise (the rng is copied,
            # so the real call below draws exactly what it would have drawn)
            effect = real(probe.copy(), params, copy.deepcopy(rng), ctx)
            Recording.log.append(("family", self.episode, self.t, ctx.key,
                                  (effect.astype(np.float64) - probe).tobytes()))
            return real(x, params, rng, ctx)

        self.family = Family(real.name, real.kinds, probed, real.needs_background)

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        Recording.log.append(("reset", self.episode, seed, info["state"].tobytes(),
                              tuple(info["corrupted"]), self.schedule.level))
        return obs, info

    def step(self, action):
        obs, reward, term, trunc, info = super().step(action)
        Recording.log.append(("step", self.episode, self.t, tuple(info["corrupted"])))
        Recording.states.append((self.episode, self.t, info["state"].tobytes()))
        return obs, reward, term, trunc, info


def evaluate_recorded(monkeypatch, run_dir: Path, results: Path, batch: int, **kw):
    Recording.log, Recording.states = [], []
    monkeypatch.setattr(E, "CorruptionWrapper", Recording)
    kw["levels"] = tuple(kw["levels"])
    df = E.Evaluator(run_dir, "best", eval_seed=3, batch=batch, results=results).evaluate(
        E.Cell(**kw))
    return df, sorted(Recording.log, key=repr), sorted(Recording.states)


@pytest.mark.parametrize("corruption,mods,persist", [("patches", 1, 2), ("gaussian", 1, 1)])
def test_two_models_meet_the_same_streams_through_the_evaluator(runs, monkeypatch, tmp_path,
                                                                corruption, mods, persist):
    (run_a, _), (run_b, _) = runs["metricmm"], runs["concat"]
    kw = {"corruption": corruption, "mods": mods, "persist": persist, "levels": [0.0, 0.5],
          "episodes": 3}
    df_a, log_a, states_a = evaluate_recorded(monkeypatch, run_a, tmp_path, batch=2, **kw)
    df_b, log_b, states_b = evaluate_recorded(monkeypatch, run_b, tmp_path, batch=3, **kw)

    # the models act differently: their trajectories part after the shared start
    assert states_a != states_b
    # ... and still meet the same start seeds and states, the same corrupted steps on the
    # same modalities, and the same boxes / noise at every corrupted step
    assert log_a == log_b
    resets = [e for e in log_a if e[0] == "reset"]
    assert sorted((e[1], e[2], e[5]) for e in resets) == sorted(
        (i, episode_seed(3, i), level) for i in range(3) for level in (0.0, 0.5))
    calls = [e for e in log_a if e[0] == "family"]
    steps = [e for e in log_a if e[0] == "step" and e[3]]
    assert len(steps) > 10 and len(calls) == sum(len(e[3]) for e in steps)
    if corruption == "gaussian":  # both modalities get drawn
        assert {e[3] for e in calls} == {"image", "sound"}
    # the result rows say the same
    cols = ["level", "episode", "length", "corrupted_steps", "corrupted_rate"]
    pd.testing.assert_frame_equal(df_a[cols], df_b[cols])
    assert (df_a["return"].to_numpy() != df_b["return"].to_numpy()).any()
    assert set(read_results(tmp_path)["model"]) == {"metricmm", "concat"}


def test_same_model_same_cell_is_reproducible(runs, monkeypatch, tmp_path):
    run_a, _ = runs["metricmm"]
    kw = {"corruption": "patches", "mods": 1, "persist": 1, "levels": [0.5], "episodes": 2}
    df1, log1, states1 = evaluate_recorded(monkeypatch, run_a, tmp_path / "1", batch=2, **kw)
    df2, log2, states2 = evaluate_recorded(monkeypatch, run_a, tmp_path / "2", batch=2, **kw)
    assert log1 == log2 and states1 == states2
    pd.testing.assert_frame_equal(without_timing(df1), without_timing(df2))
    # another batch size: the same streams (the trajectories may differ in the last bits,
    # as a batched forward pass rounds differently)
    _, log3, _ = evaluate_recorded(monkeypatch, run_a, tmp_path / "3", batch=1, **kw)
    assert log3 == log1


# -- validation seeds never coincide with evaluation seeds ----------------------------------
def validation_resets(calls):
    """The resets that training's validation made (run_episodes names the episode)."""
    return [(seed, opts["episode"]) for seed, opts in calls if opts and "episode" in opts]


def test_training_validates_on_its_own_seeds(runs, monkeypatch, tmp_path):
    run_a, calls = runs["metricmm"]
    val = validation_resets(calls)
    # 100 steps, eval_every 50, episodes of 50 steps: two validations of 2 episodes
    assert sorted(val) == sorted([(episode_seed(T.VALIDATION_SEED_OFFSET + 0, i), i)
                                  for i in range(2)] * 2)
    log = pd.read_csv(run_a / "log.csv")
    assert log["eval_return"].notna().sum() == 2
    # the training episodes themselves are not started from validation or test seeds
    train_seeds = {s for s, opts in calls if not opts}
    assert train_seeds and not train_seeds & {s for s, _ in val}
    # evaluation of that run, on the default evaluation seed, uses other seeds
    E.Evaluator(run_a, "final", eval_seed=0, results=tmp_path).evaluate(
        E.Cell("failure", 1, (0.0,), episodes=4))
    df = read_results(tmp_path)
    assert len(df) == 4 and json.loads(df["corrupted_steps"][0]) == {"image": 0, "sound": 0}
    eval_seeds = {episode_seed(0, i) for i in range(4)}
    assert not eval_seeds & {s for s, _ in val}


def test_validation_and_evaluation_seed_sets_are_disjoint_over_a_realistic_range():
    """20 training seeds x 50 validation episodes against 20 evaluation seeds x 100 test
    episodes: the start seeds (and so the start states) never coincide."""
    val = {episode_seed(T.VALIDATION_SEED_OFFSET + s, i) for s in range(20) for i in range(50)}
    test = {episode_seed(e, i) for e in range(20) for i in range(100)}
    assert len(val) == 1000 and len(test) == 2000
    assert not val & test
    # the offset keeps the two families of generator seeds apart, not merely the values
    assert T.VALIDATION_SEED_OFFSET > 1_000_000
