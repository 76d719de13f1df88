"""The canary: every evaluation step compares the observation the policy received with the
clean one, so a corruption that silently does nothing is caught.

Every registered family on every modality kind it applies to (one synthetic task holding
all four kinds) must change what the policy receives on every scheduled step; planted
families that do nothing, act on too few steps, or corrupt the clean frame in place must be
flagged, in the rows, by ``mmbench evaluate``'s warning and in the report; results written
before the canary still load, as unknown."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium import spaces
from typer.testing import CliRunner

from mmbench import report, store
from mmbench.agent import run_episodes
from mmbench.cli import app
from mmbench.corruptions import CORRUPTIONS, Family
from mmbench.corruptions.bank import make_bank
from mmbench.corruptions.canary import canary_flag
from mmbench.corruptions.families import ALL_KINDS
from mmbench.corruptions.params import PARAMS
from mmbench.evaluate import Cell, Evaluator, canary_warnings
from mmbench.registry import Entry
from mmbench.tasks.base import KINDS, MultiModalEnv
from mmbench.wrappers import CorruptionWrapper, FrameStack
from tests.helpers import shared_tiny_run

runner = CliRunner()
BUILTIN = [e.name for e in CORRUPTIONS.builtin()]
S = 16  # image side


class AllKinds(MultiModalEnv):
    """One modality of every kind, all of them changing from step to step, with a
    background mask for ``texture``; 6-step episodes."""

    modality_kinds = {"rgb": "rgb", "depth": "depth", "vec": "vector", "pts": "points"}
    state_dim = 1
    has_background = True

    def __init__(self):
        self.task_params = {"max_steps": 6}
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (3, S, S), np.uint8),
            "depth": spaces.Box(0, 255, (1, S, S), np.uint8),
            "vec": spaces.Box(-1.0, 1.0, (4,), np.float32),
            "pts": spaces.Box(0.0, 1.0, (8, 6), np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _obs(self):
        r = self.np_random
        obs = {"rgb": r.integers(40, 200, (3, S, S), dtype=np.uint8),
               "depth": r.integers(40, 200, (1, S, S), dtype=np.uint8),
               "vec": r.uniform(-0.5, 0.5, 4).astype(np.float32),
               "pts": r.uniform(0.2, 0.8, (8, 6)).astype(np.float32)}
        mask = np.zeros((S, S), bool)
        mask[:, : S // 2] = True
        return obs, {"state": np.zeros(1, np.float32), "background": {"rgb": mask}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs()

    def step(self, action):
        self.t += 1
        obs, info = self._obs()
        return obs, 0.0, False, self.t >= 6, info


class Agent:
    """A constant policy: what the canary counts does not depend on the actions."""

    device = torch.device("cpu")

    class model:  # noqa: N801 - stands in for the fusion model's two calls
        @staticmethod
        def initial_state():
            return None

        @staticmethod
        def step(obs, prev_action, state, evaluate):
            return torch.zeros(next(iter(obs.values())).shape[0], 1), state

    class actor:  # noqa: N801
        @staticmethod
        def deterministic(feats):
            return feats

    def eval(self):
        pass

    def train(self):
        pass


def all_kinds() -> gym.Env:
    return FrameStack(AllKinds(), 3)


def wrapped(family: str, key: str | None, level: float = 1.0) -> CorruptionWrapper:
    params = {"warmup_episodes": 2, "warmup_max_steps": 6} if family == "hallucination" else {}
    bank = (make_bank(all_kinds, 0, {**PARAMS["mujoco"][family], **params})
            if CORRUPTIONS.get(family).needs_bank else None)
    return CorruptionWrapper(all_kinds(), family, level, 1, 1, params, seed=0, bank=bank,
                             modality=key)


def roll(env: CorruptionWrapper, episodes: int = 2) -> tuple[dict, dict]:
    scheduled: dict[str, int] = {}
    differed: dict[str, int] = {}
    for r in run_episodes(Agent(), [env], episodes, eval_seed=0):
        for k, v in r["corrupted"].items():
            scheduled[k] = scheduled.get(k, 0) + v
        for k, v in r["differed"].items():
            differed[k] = differed.get(k, 0) + v
    return scheduled, differed


PAIRS = [(f, k) for f in BUILTIN for k, kind in AllKinds.modality_kinds.items()
         if CORRUPTIONS.get(f).applies_to(kind)]


def test_the_pairs_cover_every_family_and_every_kind():
    assert {f for f, _ in PAIRS} == set(BUILTIN)
    assert {AllKinds.modality_kinds[k] for _, k in PAIRS} == set(KINDS)


@pytest.mark.parametrize(("family", "key"), PAIRS)
def test_the_canary_sees_every_family_on_every_kind(family, key):
    scheduled, differed = roll(wrapped(family, key))
    assert scheduled[key] == 12  # level 1: every step but the two resets
    assert differed == scheduled  # each one reached the policy, and nothing else did
    assert not canary_flag(family, scheduled, differed)


def test_nothing_differs_where_nothing_is_scheduled():
    scheduled, differed = roll(wrapped("gaussian", None, level=0.0))
    assert set(scheduled.values()) == {0} and differed == scheduled
    assert not canary_flag("gaussian", scheduled, differed)


# -- planted families: registered here only, gone after each test --------------------------

def _noop(x, params, rng, ctx):
    return x.copy()


def _in_place(x, params, rng, ctx):
    x[...] = 0  # corrupts the clean frame itself: the policy gets what the clean one now is
    return x


class _OneInFour:
    def __init__(self):
        self.calls = 0

    def __call__(self, x, params, rng, ctx):
        self.calls += 1
        return np.zeros_like(x) if self.calls % 4 == 0 else x.copy()


@pytest.fixture
def plant(monkeypatch):
    """Register a family as ``test-<name>`` for one test (and its empty parameters)."""
    def add(name: str, fn) -> str:
        full = f"test-{name}"
        fam = Family(full, ALL_KINDS, fn)
        monkeypatch.setitem(CORRUPTIONS._entries, full, Entry(full, fam, "planted"))
        for table in PARAMS.values():
            monkeypatch.setitem(table, full, {})
        return full
    return add


@pytest.mark.parametrize(("name", "fn"), [("noop", _noop), ("in-place", _in_place),
                                          ("one-in-four", _OneInFour())])
def test_a_planted_family_that_does_not_reach_the_policy_is_caught(plant, name, fn):
    family = plant(name, fn)
    scheduled, differed = roll(wrapped(family, "rgb"), episodes=4)
    assert scheduled["rgb"] == 24
    assert differed["rgb"] == (6 if name == "one-in-four" else 0)
    assert canary_flag(family, scheduled, differed)


def test_a_step_differing_unscheduled_is_flagged_and_the_floor_allows_semantics():
    assert canary_flag("gaussian", {"a": 3}, {"a": 4})  # more than scheduled: a leak
    assert canary_flag("gaussian", {"a": 10}, {"a": 4})  # below gaussian's floor
    assert not canary_flag("failure", {"a": 10}, {"a": 4})  # zeros on zero frames happen
    assert canary_flag("failure", {"a": 10}, {"a": 0})  # but not on every one
    assert not canary_flag("gaussian", {"a": 0, "b": 0}, {})  # nothing scheduled: no verdict


# -- through the Evaluator, the CLI and the report -------------------------------------------



@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return shared_tiny_run(tmp_path_factory)  # train_tiny_run's, trained once a session


def evaluate(run_dir: Path, results: Path, family: str):
    return runner.invoke(app, ["evaluate", str(run_dir), "--corruption", family,
                               "--levels", "0,0.5", "--episodes", "2",
                               "--results", str(results)])


def test_the_rows_the_warning_and_the_report_say_a_noop_did_not_reach_the_policy(
        plant, run_dir, tmp_path):
    family = plant("noop", _noop)
    res = evaluate(run_dir, tmp_path, family)
    assert res.exit_code == 0, res.output
    warnings = [line for line in res.stderr.splitlines() if line.startswith("warning: canary")]
    assert len(warnings) == 1 and "level 0.5" in warnings[0] and family in warnings[0]
    df = store.read_results(tmp_path)
    assert df.loc[df.level == 0.5, "canary_flag"].tolist() == [True, True]
    assert df.loc[df.level == 0.0, "canary_flag"].tolist() == [False, False]
    hit = df[df.level == 0.5]
    assert sum(sum(json.loads(c).values()) for c in hit["corrupted_steps"]) > 10
    assert all(set(json.loads(d).values()) == {0} for d in hit["differed_steps"])
    assert len(canary_warnings(df)) == 1
    md = report.render(df, "markdown", made_on=False)
    assert "†" in md and "canary: corruption was scheduled" in md
    row = next(line for line in md.splitlines() if line.startswith("| ConCat"))
    assert row.count("†") == 1  # the corrupted level only, not the clean one
    html = report.render(df, "html", made_on=False)
    assert 'class="canary"' in html and "canary: corruption was scheduled" in html


def test_a_real_family_raises_no_warning_and_counts_what_it_scheduled(run_dir, tmp_path):
    res = evaluate(run_dir, tmp_path, "gaussian")
    assert res.exit_code == 0, res.output
    assert "warning" not in res.stderr
    df = store.read_results(tmp_path)
    assert not df["canary_flag"].any()
    for c, d in zip(df["corrupted_steps"], df["differed_steps"], strict=True):
        assert json.loads(c) == json.loads(d)
    assert "†" not in report.render(df, "markdown", made_on=False)


def test_results_written_before_the_canary_load_as_unknown(run_dir, tmp_path):
    ev = Evaluator(run_dir, results=tmp_path / "new")
    df = ev.evaluate(Cell("failure", 1, (0.0, 0.5), 2))
    old = tmp_path / "old"
    old.mkdir()
    path = old / "cell.parquet"
    df.drop(columns=["differed_steps", "canary_flag", "modality"]).to_parquet(path)
    back = store.read_results(old)
    assert back["canary_flag"].isna().all() and set(back["differed_steps"]) == {"null"}
    assert back["modality"].eq("any").all()
    assert canary_warnings(back) == []
    # a report of old and new rows together: the old cells unknown, nothing marked
    both = pd.concat([pd.read_parquet(path).assign(run_id="old"), df], ignore_index=True)
    md = report.render(both, "markdown", made_on=False)
    assert "ConCat" in md and "†" not in md
    store.write_cell(tmp_path / "rewritten", "cell.parquet", pd.read_parquet(path))
    assert store.read_results(tmp_path / "rewritten")["canary_flag"].isna().all()
