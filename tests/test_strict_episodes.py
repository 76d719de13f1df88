"""The episode runner (``run_episodes``) against a scripted agent and scripted envs: which
episode each env plays from which seed, what the model is handed at each step, returns,
lengths, counts, callbacks and the train/eval mode around it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from mmbench.agent import EVAL_TAG, episode_seed, run_episodes


class ScriptedEnv(gym.Env):
    """Episode i lasts 2 + i % 3 steps (terminated when i is even, truncated when odd); the
    observation is 1000 i + t, the reward 10 a + t."""

    observation_space = spaces.Dict({"x": spaces.Box(-1e9, 1e9, (1, 1), np.float32)})
    action_space = spaces.Box(-1e9, 1e9, (1,), np.float32)

    def __init__(self):
        self.resets: list[tuple[int | None, dict | None]] = []
        self.actions: list[tuple[int, int, float]] = []
        self.done = True

    def _obs(self):
        return {"x": np.array([[1000.0 * self.i + self.t]], np.float32)}

    def reset(self, *, seed=None, options=None):
        self.resets.append((seed, options))
        self.i, self.t, self.done = options["episode"], 0, False
        self.counts = {"x": self.i}  # not a corruption wrapper: not reported
        return self._obs(), {}

    def step(self, action):
        assert not self.done, "stepped after its episode ended"
        a = float(np.asarray(action).reshape(-1)[0])
        self.actions.append((self.i, self.t, a))
        self.t += 1
        r = 10.0 * a + self.t
        end = self.t >= 2 + self.i % 3
        self.done = end
        return self._obs(), r, end and self.i % 2 == 0, end and self.i % 2 == 1, {}


class Model:
    def __init__(self):
        self.calls: list[dict] = []
        self.initial = 0

    def initial_state(self):
        self.initial += 1
        return ("start", self.initial)

    def step(self, obs, prev_action, state, evaluate):
        if "x" not in obs:  # a real task: a constant policy
            return torch.zeros(next(iter(obs.values())).shape[0], 1), state
        self.calls.append({"x": obs["x"].numpy().copy(), "dtype": obs["x"].dtype,
                           "prev": None if prev_action is None else prev_action.clone(),
                           "state": state, "evaluate": evaluate,
                           "grad": torch.is_grad_enabled()})
        feats = obs["x"][:, -1, :]  # (B, 1)
        return feats, ("step", len(self.calls))


class Actor:
    def __init__(self):
        self.grad: list[bool] = []

    def deterministic(self, feats):
        self.grad.append(torch.is_grad_enabled())
        return feats * 0.5 + 1.0  # action = x / 2 + 1


class Agent:
    def __init__(self):
        self.device = torch.device("cpu")
        self.model = Model()
        self.actor = Actor()
        self.modes: list[str] = []

    def eval(self):
        self.modes.append("eval")

    def train(self):
        self.modes.append("train")


def length(i: int) -> int:
    return 2 + i % 3


def expected_return(i: int) -> float:
    # at step t (0-based) the observation is 1000 i + t, the action 500 i + t / 2 + 1 and
    # the reward 10 a + (t + 1)
    return float(sum(10 * (500 * i + t / 2 + 1) + t + 1 for t in range(length(i))))


def test_returns_lengths_counts_and_order_of_episodes():
    agent, envs = Agent(), [ScriptedEnv(), ScriptedEnv()]
    out = run_episodes(agent, envs, 5, eval_seed=3)
    assert [r["episode"] for r in out] == [0, 1, 2, 3, 4]
    for r in out:
        i = r["episode"]
        assert r["length"] == length(i) and isinstance(r["length"], int)
        assert r["return"] == pytest.approx(expected_return(i)) and isinstance(r["return"],
                                                                             float)
        assert r["corrupted"] == {}
    # the actions the envs received are the policy's on the observations they gave
    for e in envs:
        for i, t, a in e.actions:
            assert a == pytest.approx(500 * i + t / 2 + 1)


def test_each_episode_starts_from_its_seed_and_is_told_its_index():
    agent, envs = Agent(), [ScriptedEnv(), ScriptedEnv()]
    run_episodes(agent, envs, 5, eval_seed=7)
    # side by side: env 0 plays 0, 2, 4 and env 1 plays 1, 3 (the envs are reused)
    assert envs[0].resets == [(episode_seed(7, i), {"episode": i}) for i in (0, 2, 4)]
    assert envs[1].resets == [(episode_seed(7, i), {"episode": i}) for i in (1, 3)]


def test_first_episode_offsets_the_indices_and_the_seeds():
    agent, envs = Agent(), [ScriptedEnv(), ScriptedEnv(), ScriptedEnv()]
    out = run_episodes(agent, envs, 4, eval_seed=1, first_episode=5)
    assert [r["episode"] for r in out] == [5, 6, 7, 8]
    assert [s for e in envs for s, _ in e.resets] == [episode_seed(1, i) for i in (5, 8, 6, 7)]
    assert envs[2].resets == [(episode_seed(1, 7), {"episode": 7})]


def test_episode_seed_is_a_pure_function_of_eval_seed_and_episode():
    s = episode_seed(0, 0)
    assert s == int(np.random.SeedSequence([EVAL_TAG, 0, 0]).generate_state(1)[0])
    assert isinstance(s, int) and 0 <= s < 2**32
    seeds = {episode_seed(e, i) for e in range(5) for i in range(50)}
    assert len(seeds) == 250


def test_what_the_model_is_handed_step_by_step():
    agent, envs = Agent(), [ScriptedEnv(), ScriptedEnv()]
    run_episodes(agent, envs, 3, eval_seed=0)
    calls = agent.model.calls
    # batch 1: episodes 0 (2 steps) and 1 (3 steps) side by side -> 3 forward passes;
    # batch 2: episode 2 (4 steps) alone -> 4 forward passes
    assert len(calls) == 7
    assert [c["x"].shape for c in calls] == [(2, 1, 1)] * 3 + [(1, 1, 1)] * 4
    assert [c["x"][:, 0, 0].tolist() for c in calls[:3]] == [[0, 1000], [1, 1001],
                                                             [2, 1002]]
    # episode 0 is over after 2 steps: its last observation is still in the batch
    assert [c["x"][0, 0, 0] for c in calls[3:]] == [2000, 2001, 2002, 2003]
    assert all(c["dtype"] == torch.float32 for c in calls)
    # a batch starts without a previous action and from the model's initial state ...
    assert calls[0]["prev"] is None and calls[3]["prev"] is None
    assert calls[0]["state"] == ("start", 1) and calls[3]["state"] == ("start", 2)
    assert agent.model.initial == 2
    # ... then gets the previous step's actions (all envs) and the state the model returned
    for j in (1, 2):
        torch.testing.assert_close(calls[j]["prev"], torch.tensor(calls[j - 1]["x"][:, -1])
                                   * 0.5 + 1.0)
        assert calls[j]["state"] == ("step", j)
    assert calls[4]["state"] == ("step", 4)
    assert all(c["evaluate"] is True for c in calls)
    assert not any(c["grad"] for c in calls) and not any(agent.actor.grad)


def test_done_envs_are_not_stepped_again():
    agent, envs = Agent(), [ScriptedEnv(), ScriptedEnv(), ScriptedEnv()]
    run_episodes(agent, envs, 3, eval_seed=0)  # lengths 2, 3, 4 in one batch
    assert [len(e.actions) for e in envs] == [2, 3, 4]


def test_terminated_and_truncated_both_end_an_episode():
    agent, envs = Agent(), [ScriptedEnv()]
    out = run_episodes(agent, envs, 2, eval_seed=0)  # episode 0 terminates, 1 truncates
    assert [r["length"] for r in out] == [2, 3]


def test_counts_are_the_corruption_wrappers_copied_per_episode():
    from mmbench.tasks import make_task
    from mmbench.wrappers import CorruptionWrapper

    envs = [CorruptionWrapper(make_task("pendulum-av", {"image_size": 16, "max_steps": 20}),
                              "failure", 0.5, mods=1, seed=1) for _ in range(2)]
    seen = []
    real = CorruptionWrapper.step

    class Tally:
        def __init__(self, env):
            self.env = env

        def step(self, action):
            out = real(self.env, action)
            seen.append((self.env.episode, tuple(out[-1]["corrupted"])))
            return out

    for e in envs:
        e.step = Tally(e).step
    out = run_episodes(Agent(), envs, 3, eval_seed=0)
    for r in out:
        want = {"image": 0, "sound": 0}
        for ep, keys in seen:
            if ep == r["episode"]:
                for k in keys:
                    want[k] += 1
        assert r["corrupted"] == want and sum(want.values()) > 0
    envs[0].counts["image"] = 99  # the rows hold copies
    assert all(r["corrupted"]["image"] < 99 for r in out)


def test_on_episode_is_called_once_per_episode():
    ticks = []
    out = run_episodes(Agent(), [ScriptedEnv(), ScriptedEnv()], 5, eval_seed=0,
                       on_episode=lambda: ticks.append(1))
    assert len(ticks) == len(out) == 5


def test_eval_mode_around_the_rollout_and_train_mode_after_even_on_error():
    agent = Agent()
    run_episodes(agent, [ScriptedEnv()], 1, eval_seed=0)
    assert agent.modes == ["eval", "train"]

    class Broken(ScriptedEnv):
        def step(self, action):
            raise RuntimeError("env died")

    agent = Agent()
    with pytest.raises(RuntimeError, match="env died"):
        run_episodes(agent, [Broken()], 1, eval_seed=0)
    assert agent.modes == ["eval", "train"]


def test_more_envs_than_episodes_uses_only_what_it_needs():
    agent, envs = Agent(), [ScriptedEnv() for _ in range(4)]
    out = run_episodes(agent, envs, 2, eval_seed=0)
    assert [r["episode"] for r in out] == [0, 1]
    assert [len(e.resets) for e in envs] == [1, 1, 0, 0]
    assert run_episodes(Agent(), envs, 0, eval_seed=0) == []


def test_the_real_agent_runs_on_a_real_task(tmp_path):
    """The runner with a real SAC and pendulum: finite returns, full-length episodes."""
    from mmbench.agent import build_agent
    from mmbench.resolve import resolve
    from mmbench.tasks import make_env

    cfg = resolve({"task": {"params": {"image_size": 24, "max_steps": 12}},
                   "model": {"name": "metricmm"}, "train": {"device": "cpu"}})
    envs = [make_env(cfg.task), make_env(cfg.task)]
    agent = build_agent(cfg, envs[0], torch.device("cpu"), train=False)
    a = run_episodes(agent, envs, 3, eval_seed=2)
    b = run_episodes(agent, envs, 3, eval_seed=2)
    assert a == b and [r["length"] for r in a] == [12, 12, 12]
    assert all(np.isfinite(r["return"]) for r in a) and agent.training
