"""bench/evaluate.py compares like with like: its frozen before-loop returns what
``run_episodes`` returns, its raw and wrapper loops count the steps they take, and its
forward-only row runs the evaluator's forward. No timing is asserted here (see bench/)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from mmbench.agent import build_agent, run_episodes
from mmbench.config import resolve
from mmbench.corruptions import params_for
from mmbench.corruptions.schedule import CorruptionWrapper
from mmbench.tasks import make_env

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_evaluate", ROOT / "bench" / "evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _cfg(model: str = "metricmm") -> dict:
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 12}},
                    "model": {"name": model}, "train": {"device": "cpu"}})


def _envs(cfg: dict, level: float, n: int) -> list:
    params = params_for("pendulum", "gaussian", {})
    return [CorruptionWrapper(make_env(cfg["task"], False), "gaussian", level, 1, 1, params,
                              seed=0) for _ in range(n)]


@pytest.mark.parametrize("model", ["metricmm", "concat"])
def test_the_frozen_baseline_loop_returns_what_run_episodes_returns(bench, model):
    cfg = _cfg(model)
    envs = _envs(cfg, 0.5, 2)
    torch.manual_seed(0)
    agent = build_agent(cfg, envs[0], torch.device("cpu"), train=False)
    now = run_episodes(agent, envs, 3, 0)
    before = bench.baseline_run_episodes(agent, envs, 3, 0)
    assert now == before  # returns, lengths, episode indices and corruption counts
    assert sum(sum(r["corrupted"].values()) for r in now) > 0
    assert agent.training  # train mode restored after both
    for e in envs:
        e.close()


def test_raw_and_wrapper_loops_count_every_step(bench):
    cfg = _cfg()
    raw = make_env(cfg["task"], False)
    assert bench.raw_steps(raw, 3) == 36
    assert bench.raw_steps(raw, 3) == 36  # re-usable: each episode reset from its seed
    (wrapped,) = _envs(cfg, 0.5, 1)
    assert bench.wrapper_steps(wrapped, 2) == 24
    assert wrapped.episode == 1  # told its episode index, as run_episodes does
    raw.close()
    wrapped.close()


def test_forward_only_counts_a_batch_of_steps_per_forward(bench):
    cfg = _cfg()
    env = make_env(cfg["task"], False)
    agent = build_agent(cfg, env, torch.device("cpu"), train=False)
    obs, _ = env.reset(seed=0)
    batch = {k: np.stack([v] * 4) for k, v in obs.items()}
    assert bench.forward_steps(agent, batch, 5) == 20
    assert agent.training
    env.close()


def test_the_bench_configs_resolve_for_each_task_it_names(bench):
    for task in ("pendulum-av", "mujoco/Hopper-v5", "fetch/Slide-v4"):
        cfg = bench.config(task, 32, "metricmm")
        assert cfg["task"]["params"]["image_size"] == 32
        assert cfg["train"]["threads"] == 1
