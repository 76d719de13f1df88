"""bench/evaluate.py compares like with like: its raw and wrapper loops count the steps
they take, and its forward-only row runs the evaluator's forward. No timing is asserted
here (see bench/)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mmbench.agent import build_agent
from mmbench.corruptions import params_for
from mmbench.resolve import resolve
from mmbench.results import without_timing
from mmbench.tasks import make_env
from mmbench.wrappers import CorruptionWrapper

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_evaluate", ROOT / "bench" / "evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve their annotations through it
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def _cfg(model: str = "metricmm") -> dict:
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 12}},
                    "model": {"name": model}, "train": {"device": "cpu"}})


def _envs(cfg: dict, level: float, n: int) -> list:
    params = params_for("pendulum", "gaussian", {})
    return [CorruptionWrapper(make_env(cfg.task, False), "gaussian", level, 1, 1, params,
                              seed=0) for _ in range(n)]


def test_raw_and_wrapper_loops_count_every_step(bench):
    cfg = _cfg()
    raw = make_env(cfg.task, False)
    assert bench.raw_steps(raw, 3) == 36
    assert bench.raw_steps(raw, 3) == 36  # re-usable: each episode reset from its seed
    (wrapped,) = _envs(cfg, 0.5, 1)
    assert bench.raw_steps(wrapped, 2) == 24
    assert wrapped.episode == 1  # told its episode index, as run_episodes does
    raw.close()
    wrapped.close()


def test_forward_only_counts_a_batch_of_steps_per_forward(bench):
    cfg = _cfg()
    env = make_env(cfg.task, False)
    agent = build_agent(cfg, env, torch.device("cpu"), train=False)
    obs, _ = env.reset(seed=0)
    batch = {k: np.stack([v] * 4) for k, v in obs.items()}
    assert bench.forward_steps(agent, batch, 5) == 20
    assert agent.training
    env.close()


def test_the_bench_configs_resolve_for_each_task_it_names(bench):
    for task in ("pendulum-av", "mujoco/Hopper-v5", "fetch/Slide-v4"):
        cfg = bench.config(task, 32, "metricmm")
        assert cfg.task.params["image_size"] == 32
        assert cfg.train.threads == 1


# -- EnvPool: envs kept open across cells give the cells built fresh -------------------------
TINY = {"task": {"params": {"image_size": 24, "max_steps": 30}}, "sac": {"batch_size": 16},
        "train": {"steps": 90, "learning_starts": 40, "eval_every": 60, "eval_episodes": 1,
                  "device": "cpu", "threads": 1, "buffer_size": 500}}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from mmbench.train import train
    return train(resolve(TINY, {"model": {"name": "metricmm"}}),
                 tmp_path_factory.mktemp("runs"), progress=False)


CELLS = [("gaussian", (0.0, 0.5)), ("patches", (0.75,)), ("gaussian", (0.25,))]


def _overlapped_is_a_level_at_a_time(run, tmp_path):
    """Overlapped: each level a lockstep of its own, the locksteps taking turns between the
    forward on a worker thread and the env steps, give a level at a time bit for bit (3
    levels: halves of two and one)."""
    from mmbench.evaluate import Cell, EnvPool, Evaluator
    cell = Cell("gaussian", 1, (0.0, 0.5, 0.9), 3)
    counted: list[int] = []
    with EnvPool() as pool:
        ev = Evaluator(run, "final", batch=9, results=tmp_path / "o", pool=pool,
                       overlap=True, on_episode=lambda: counted.append(1))
        assert ev.levels_together(cell) == 3
        overlapped = ev.evaluate(cell)
    one_at_a_time = Evaluator(run, "final", batch=3, results=tmp_path / "l").evaluate(cell)
    pd.testing.assert_frame_equal(without_timing(overlapped), without_timing(one_at_a_time))
    assert len(counted) == 9
    # a level of more episodes than a batch: two batches at a time give batch after batch
    # (5 episodes in batches of 2: a pair, then a pair of one)
    cell = Cell("gaussian", 1, (0.0, 0.5), 5)
    ev = Evaluator(run, "final", batch=2, results=tmp_path / "po", overlap=True)
    assert ev.levels_together(cell) == 1 and ev.batches_in_pairs(cell)
    paired = ev.evaluate(cell)
    alone = Evaluator(run, "final", batch=2, results=tmp_path / "pl").evaluate(cell)
    pd.testing.assert_frame_equal(without_timing(paired), without_timing(alone))


def test_a_pooled_sequence_of_cells_equals_the_cells_built_fresh(tiny_run, tmp_path):
    from mmbench.evaluate import Cell, EnvPool, Evaluator
    fresh = [Evaluator(tiny_run, batch=2, results=tmp_path / "fresh").evaluate(
        Cell(c, 1, lv, 3)) for c, lv in CELLS]
    with EnvPool() as pool:
        ev = Evaluator(tiny_run, batch=2, results=tmp_path / "pooled", pool=pool)
        pooled = [ev.evaluate(Cell(c, 1, lv, 3)) for c, lv in CELLS]
        held = list(pool._envs)
        assert len(held) == 2  # built once, for the first cell
        again = Evaluator(tiny_run, batch=2, results=tmp_path / "again", pool=pool).evaluate(
            Cell("gaussian", 1, (0.5,), 3))
        assert pool._envs == held
    assert pool._envs == []
    for a, b in zip(fresh, pooled, strict=True):
        pd.testing.assert_frame_equal(without_timing(a), without_timing(b))
    _overlapped_is_a_level_at_a_time(tiny_run, tmp_path)
    pd.testing.assert_frame_equal(
        without_timing(again.reset_index(drop=True)),
        without_timing(fresh[0][fresh[0]["level"] == 0.5].reset_index(drop=True)))


def test_the_pool_holds_one_task_at_a_time_and_grows_on_demand():
    from mmbench.config import TaskConfig
    from mmbench.evaluate import EnvPool
    a = TaskConfig(name="pendulum-av", params={"image_size": 24}, frame_stack=3)
    b = TaskConfig(name="pendulum-av", params={"image_size": 20}, frame_stack=3)
    with EnvPool() as pool:
        two = pool.take(a, False, 2)
        assert pool.take(a, False, 1) == two[:1]
        three = pool.take(a, False, 3)
        assert three[:2] == two
        other = pool.take(b, False, 1)  # another task: the held envs are closed
        assert other[0] not in three
        assert other[0].observation_space["image"].shape[-1] == 20
        assert pool.take(b, True, 1)[0] is not other[0]  # the mask setting is part of it


def test_an_error_mid_cell_drops_the_pooled_envs(tiny_run, tmp_path, monkeypatch):
    import mmbench.evaluate as E

    def boom(*a, **kw):
        raise RuntimeError("boom")

    with E.EnvPool() as pool:
        monkeypatch.setattr(E, "run_episodes", boom)
        with pytest.raises(RuntimeError, match="boom"):
            E.Evaluator(tiny_run, results=tmp_path, pool=pool).evaluate(
                E.Cell("gaussian", 1, (0.0,), 2))
        assert pool._envs == []


def test_pooled_mujoco_envs_give_the_cells_built_fresh(tmp_path):
    """What the pool is for: MuJoCo envs (a GL context each) reused across cells, texture
    (the segmentation render) between mask-free families, and Hopper's early ends."""
    from mmbench.evaluate import Cell, EnvPool, Evaluator
    from mmbench.train import train
    cfg = resolve({"task": {"name": "mujoco/Hopper-v5",
                            "params": {"image_size": 24, "quality": "fast", "max_steps": 25}},
                   "model": {"name": "concat"}, "sac": {"batch_size": 8},
                   "train": {"steps": 60, "learning_starts": 30, "eval_every": 60,
                             "eval_episodes": 1, "device": "cpu", "threads": 1}})
    run = train(cfg, tmp_path / "runs", progress=False)
    cells = [Cell("gaussian", 1, (0.5,), 3), Cell("failure", 1, (0.5,), 3),
             Cell("texture", 1, (1.0,), 3), Cell("gaussian", 1, (0.0, 0.5), 3)]
    fresh = [Evaluator(run, "final", batch=2, results=tmp_path / "f").evaluate(c)
             for c in cells]
    with EnvPool() as pool:
        ev = Evaluator(run, "final", batch=2, results=tmp_path / "p", pool=pool)
        pooled = [ev.evaluate(c) for c in cells]
    for a, b in zip(fresh, pooled, strict=True):
        pd.testing.assert_frame_equal(without_timing(a), without_timing(b))
    _overlapped_is_a_level_at_a_time(run, tmp_path)
