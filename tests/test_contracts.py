"""One set of contract tests, run over every registered task, corruption family and model.

A new registration (a plugin included) gets these for free: spaces kept by every wrapper,
Gymnasium's ``check_env``, determinism from a seed, and the shape / dtype contracts the
trainer and the evaluator rely on.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import tests.helpers  # noqa: F401  (registers the test task, which must pass too)
from mmbench.corruptions import CORRUPTIONS, CorruptionWrapper, HallucinationBank, params_for
from mmbench.models import MODELS, Batch, build_model
from mmbench.resolve import resolve
from mmbench.tasks import TASKS, contract, make_task, task_parameters, task_suite
from mmbench.tasks.base import KINDS

#: the smallest sensible value of each common task parameter, so every task is cheap here
SMALL = {"image_size": 24, "quality": "fast", "max_steps": 12, "points": 32}


def small_params(name: str) -> dict:
    return {k: v for k, v in SMALL.items() if k in task_parameters(name)}


def rollout(env: gym.Env, seed: int, steps: int = 6) -> list[dict[str, np.ndarray]]:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        out.append(obs)
        if term or trunc:
            break
    return out


@pytest.fixture(scope="module", params=TASKS.names())
def task(request):
    env = make_task(request.param, small_params(request.param), 3)
    yield request.param, env
    env.close()


class TestTaskContract:
    def test_contract_matches_spaces(self, task):
        name, env = task
        spec = contract(env)
        assert set(spec.modalities) == set(env.observation_space.spaces)
        assert set(spec.modalities.values()) <= set(KINDS)
        assert spec.state_dim > 0
        obs, info = env.reset(seed=0)
        assert info["state"].shape == (spec.state_dim,)
        assert env.observation_space.contains(obs)
        for key, sp in env.observation_space.spaces.items():
            inner = env.unwrapped.observation_space[key]
            assert sp.shape == (3, *inner.shape) and sp.dtype == inner.dtype, key
        if spec.background:
            masks = info["background"]
            assert masks and all(m.dtype == bool and m.shape[0] == 3 for m in masks.values())
            assert set(masks) <= set(spec.keys_of({"rgb"}))

    def test_check_env(self, task):
        _, env = task
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the checker prefers unwrapped envs
            check_env(env, skip_render_check=True)

    def test_same_seed_same_observations(self, task):
        name, env = task
        a, b = rollout(env, 3), rollout(env, 3)
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert all(np.array_equal(x[k], y[k]) for k in x), name
        c = rollout(env, 4)
        assert any(not np.array_equal(a[-1][k], c[-1][k]) for k in a[-1])

    @pytest.mark.parametrize("family", CORRUPTIONS.names())
    def test_corruption_keeps_spaces_and_is_paired(self, task, family):
        name, env = task
        spec = contract(env)
        fam = CORRUPTIONS.get(family)
        if not fam.candidates(spec.modalities):
            pytest.skip(f"{family} applies to none of {name}'s modalities")
        if family == "texture" and not spec.background:
            pytest.skip(f"{name} gives no background masks")
        params = params_for(task_suite(name), family)
        bank = None
        if family == "hallucination":
            bank = HallucinationBank(capacity=50, seed=0).warmup(env, episodes=2, seed=99)
        runs = []
        for _ in range(2):
            w = CorruptionWrapper(env, family, 1.0, 1, 1, params, seed=5, bank=bank)
            assert w.observation_space == env.observation_space
            obs, _ = w.reset(seed=1, options={"episode": 0})
            seq = [obs]
            w.action_space.seed(1)
            for _ in range(3):
                obs, _, _, _, info = w.step(w.action_space.sample())
                assert len(info["corrupted"]) == 1
                for key, sp in w.observation_space.spaces.items():
                    x = obs[key]
                    assert x.shape == sp.shape and x.dtype == sp.dtype, (family, key)
                    # a failed sensor reads zeros (the paper), which may lie below the
                    # clean range (the pendulum's sound); everything else stays in range
                    dead = family == "failure" and key in info["corrupted"] and not x.any()
                    assert dead or sp.contains(x), (family, key)
                seq.append(obs)
            runs.append(seq)
        for x, y in zip(*runs, strict=True):
            assert all(np.array_equal(x[k], y[k]) for k in x)


def _tiny_batch(env: gym.Env, n: int = 4) -> Batch:
    frames = rollout(env, 0, n)
    while len(frames) < n + 1:
        frames += rollout(env, len(frames), n)
    spec = contract(env)
    obs = {k: torch.as_tensor(np.stack([f[k] for f in frames[:n]])) for k in frames[0]}
    nxt = {k: torch.as_tensor(np.stack([f[k] for f in frames[1:n + 1]])) for k in frames[0]}
    a = int(env.action_space.shape[0])
    g = torch.Generator().manual_seed(0)
    return Batch(obs, nxt, torch.rand(n, a, generator=g), torch.rand(n, generator=g),
                 torch.zeros(n), torch.rand(n, spec.state_dim, generator=g),
                 torch.rand(n, spec.state_dim, generator=g))


@pytest.mark.parametrize("model", MODELS.names())
class TestModelContract:
    def _build(self, model: str, env: gym.Env):
        cfg = resolve({"model": {"name": model, "latent_dim": 8},
                       "train": {"channels_last": False}})
        torch.manual_seed(0)
        spec = contract(env)
        return build_model(cfg, env.observation_space, spec.modalities,
                           int(env.action_space.shape[0]), spec.state_dim)

    def test_representation_and_act_shapes(self, model):
        env = make_task("pendulum-av", {"image_size": 24, "max_steps": 12})
        m = self._build(model, env)
        b = _tiny_batch(env)
        rep = m.representation(b)
        assert rep.features.shape == rep.next_features.shape == (4, m.feature_dim)
        assert rep.loss.ndim == 0 and torch.isfinite(rep.loss)
        if rep.loss.requires_grad:  # a representation loss reaches the encoders
            rep.loss.backward()
            assert any(p.grad is not None for p in m.encoders.parameters())
        else:
            assert float(rep.loss) == 0.0
        state = m.initial_state()
        for evaluate in (False, True):
            f, state = m.act({k: v[:2] for k, v in b.obs.items()}, None, m.initial_state(),
                             evaluate=evaluate)
            assert f.shape == (2, m.feature_dim) and torch.isfinite(f).all()
        with pytest.raises(TypeError):
            m.act(b.obs, None, state, True)  # evaluate is keyword-only

    def test_same_seed_same_network(self, model):
        env = make_task("pendulum-av", {"image_size": 24, "max_steps": 12})
        a, b = self._build(model, env), self._build(model, env)
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)

    def test_declared_defaults_are_what_it_reads(self, model):
        cls = MODELS.get(model)
        entry = MODELS.entry(model)
        assert set(entry.meta.get("defaults", {})) <= set(cls.defaults)
        with pytest.raises(ValueError, match="unknown parameter"):
            resolve({"model": {"name": model, model: {"no_such_key": 1}}})
