"""The contract checks every task, corruption family and fusion model must pass, plugins
included: importable, so the test suite (``tests/test_contracts.py``), a plugin's own tests
and ``mmbench check-plugin NAME`` run the same ones.

A check is a function that raises ``AssertionError`` (or any error) when the contract is
broken and ``Skip`` when it does not apply (a family that applies to none of a task's
modalities). ``check`` runs every check of a name and returns one ``Outcome`` each.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

#: the smallest sensible value of each common task parameter, so every task is cheap here
SMALL = {"image_size": 24, "quality": "fast", "max_steps": 12, "points": 32}
#: the task every model is checked on (the smallest, two kinds of modality)
MODEL_TASK = "pendulum-av"


class Skip(Exception):  # noqa: N818 - read as "skip", like pytest's
    """The check does not apply; the message says why."""


@dataclass(frozen=True)
class Outcome:
    kind: str  # task | corruption | model
    subject: str  # the name, and for a family the task it ran on
    check: str
    status: str  # pass | fail | skip
    detail: str = ""


def small_params(name: str) -> dict[str, Any]:
    from mmbench.tasks import task_parameters
    return {k: v for k, v in SMALL.items() if k in task_parameters(name)}


def small_env(name: str) -> gym.Env:
    """Task ``name`` at its smallest sensible size, frame-stacked as a run sees it."""
    from mmbench.tasks import make_task
    return make_task(name, small_params(name), 3)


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


# -- tasks ---------------------------------------------------------------------------------

def contract_matches_spaces(env: gym.Env) -> None:
    """The declared modalities, kinds, state and masks are what the env gives."""
    from mmbench.tasks import contract
    from mmbench.tasks.base import KINDS
    spec = contract(env)
    assert set(spec.modalities) == set(env.observation_space.spaces), "modality keys"
    assert set(spec.modalities.values()) <= set(KINDS), f"kinds outside {KINDS}"
    assert spec.state_dim > 0, "state_dim must be > 0"
    obs, info = env.reset(seed=0)
    assert info["state"].shape == (spec.state_dim,), "info['state'] shape"
    assert env.observation_space.contains(obs), "reset observation outside its space"
    for key, sp in env.observation_space.spaces.items():
        inner = env.unwrapped.observation_space[key]
        assert sp.shape == (3, *inner.shape) and sp.dtype == inner.dtype, key
    if spec.background:
        masks = info["background"]
        assert masks and all(m.dtype == bool and m.shape[0] == 3 for m in masks.values())
        assert set(masks) <= set(spec.keys_of({"rgb"})), "masks of non-RGB modalities"


def passes_check_env(env: gym.Env) -> None:
    """Gymnasium's own env checker (render left out: tasks render through their own code)."""
    from gymnasium.utils.env_checker import check_env
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker prefers unwrapped envs
        check_env(env, skip_render_check=True)


def same_seed_same_observations(env: gym.Env) -> None:
    """The same seed gives the same observations, another seed others."""
    a, b = rollout(env, 3), rollout(env, 3)
    assert len(a) == len(b), "episode lengths differ for one seed"
    for x, y in zip(a, b, strict=True):
        assert all(np.array_equal(x[k], y[k]) for k in x), "one seed, two observations"
    c = rollout(env, 4)
    assert any(not np.array_equal(a[-1][k], c[-1][k]) for k in a[-1]), \
        "another seed, the same observations"


TASK_CHECKS: list[Callable[[gym.Env], None]] = [
    contract_matches_spaces, passes_check_env, same_seed_same_observations]


# -- corruption families -------------------------------------------------------------------

def corruption_keeps_spaces_and_is_paired(env: gym.Env, task: str, family: str) -> None:
    """On ``task``: spaces, dtypes and ranges kept, one modality hit at ``mods = 1``, and the
    same stream twice from one seed (paired streams)."""
    from mmbench.corruptions import CORRUPTIONS, params_for
    from mmbench.corruptions.bank import HallucinationBank
    from mmbench.tasks import contract, task_suite
    spec = contract(env)
    fam = CORRUPTIONS.get(family)
    if not fam.candidates(spec.modalities):
        raise Skip(f"{family} applies to none of {task}'s modalities")
    if fam.needs_background and not spec.background:
        raise Skip(f"{task} gives no background masks")
    params = params_for(task_suite(task), family)
    bank = None
    if fam.needs_bank:
        bank = HallucinationBank(capacity=50, seed=0).warmup(env, episodes=2, seed=99)
    runs = [_corrupted_run(env, family, params, bank) for _ in range(2)]
    for x, y in zip(*runs, strict=True):
        assert all(np.array_equal(x[k], y[k]) for k in x), "one seed, two streams"


def _corrupted_run(env: gym.Env, family: str, params: dict[str, Any], bank: Any
                   ) -> list[dict[str, np.ndarray]]:
    from mmbench.wrappers import CorruptionWrapper
    w = CorruptionWrapper(env, family, 1.0, 1, 1, params, seed=5, bank=bank)
    assert w.observation_space == env.observation_space, "the wrapper changed the space"
    obs, _ = w.reset(seed=1, options={"episode": 0})
    seq = [obs]
    w.action_space.seed(1)
    for _ in range(3):
        obs, _, _, _, info = w.step(w.action_space.sample())
        assert len(info["corrupted"]) == 1, "mods = 1 corrupted another count"
        for key, sp in w.observation_space.spaces.items():
            x = obs[key]
            assert x.shape == sp.shape and x.dtype == sp.dtype, (family, key)
            # a failed sensor reads zeros (the paper), which may lie below the clean
            # range (the pendulum's sound); everything else stays in range
            dead = family == "failure" and key in info["corrupted"] and not x.any()
            assert dead or sp.contains(x), f"{family} left {key}'s range"
        seq.append(obs)
    return seq


FAMILY_CHECKS: list[Callable[[gym.Env, str, str], None]] = [
    corruption_keeps_spaces_and_is_paired]


# -- models --------------------------------------------------------------------------------

def _tiny_batch(env: gym.Env, n: int = 4) -> Any:
    import torch

    from mmbench.models import Batch
    from mmbench.tasks import contract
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


def _model_env() -> gym.Env:
    from mmbench.tasks import make_task
    return make_task(MODEL_TASK, {"image_size": 24, "max_steps": 12})


def _build(model: str, env: gym.Env) -> Any:
    import torch

    from mmbench.models import build_model
    from mmbench.resolve import resolve
    from mmbench.tasks import contract
    cfg = resolve({"model": {"name": model, "latent_dim": 8},
                   "train": {"channels_last": False}})
    torch.manual_seed(0)
    spec = contract(env)
    return build_model(cfg, env.observation_space, spec.modalities,
                       int(env.action_space.shape[0]), spec.state_dim)


def representation_and_act_shapes(model: str) -> None:
    """Features of ``feature_dim``, a finite scalar loss that reaches the encoders (or is
    exactly 0), ``act`` in training and evaluation, ``evaluate`` keyword-only."""
    import torch
    env = _model_env()
    m = _build(model, env)
    b = _tiny_batch(env)
    rep = m.representation(b)
    assert rep.features.shape == rep.next_features.shape == (4, m.feature_dim), "features"
    assert rep.loss.ndim == 0 and torch.isfinite(rep.loss), "loss not a finite scalar"
    if rep.loss.requires_grad:  # a representation loss reaches the encoders
        rep.loss.backward()
        assert any(p.grad is not None for p in m.encoders.parameters()), \
            "the representation loss reaches no encoder"
    else:
        assert float(rep.loss) == 0.0, "a loss without gradient must be 0"
    state = m.initial_state()
    for evaluate in (False, True):
        f, state = m.act({k: v[:2] for k, v in b.obs.items()}, None, m.initial_state(),
                         evaluate=evaluate)
        assert f.shape == (2, m.feature_dim) and torch.isfinite(f).all(), "act's features"
    try:
        m.act(b.obs, None, state, True)
    except TypeError:
        return
    raise AssertionError("act's evaluate must be keyword-only")


def same_seed_same_network(model: str) -> None:
    """Two builds from one seed hold the same parameters."""
    import torch
    env = _model_env()
    a, b = _build(model, env), _build(model, env)
    sa, sb = a.state_dict(), b.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa), "one seed, two networks"


def declared_defaults_are_what_it_reads(model: str) -> None:
    """An entry's defaults are keys the model declares; an unknown key is refused."""
    from mmbench.models import MODELS
    from mmbench.resolve import resolve
    cls, entry = MODELS.get(model), MODELS.entry(model)
    assert set(entry.meta.get("defaults", {})) <= set(cls.defaults), "undeclared defaults"
    try:
        resolve({"model": {"name": model, model: {"no_such_key": 1}}})
    except ValueError as e:
        assert "unknown parameter" in str(e), str(e)
        return
    raise AssertionError(f"model.{model}.no_such_key was accepted")


MODEL_CHECKS: list[Callable[[str], None]] = [
    representation_and_act_shapes, same_seed_same_network,
    declared_defaults_are_what_it_reads]


# -- running -------------------------------------------------------------------------------

def run_check(check: Callable[..., None], name: str, task: str | None = None) -> None:
    """One check of a model (``check(name)``), a task (``check(env)``) or a family on
    ``task`` (``check(env, task, name)``); under pytest a ``Skip`` is a skipped test."""
    try:
        if check in MODEL_CHECKS:
            check(name)
            return
        env = small_env(task or name)
        try:
            check(env) if check in TASK_CHECKS else check(env, task, name)
        finally:
            env.close()
    except Skip as e:
        if "pytest" in sys.modules:
            import pytest
            pytest.skip(str(e))
        raise


def _outcome(kind: str, subject: str, fn: Callable[[], None], name: str) -> Outcome:
    try:
        fn()
    except Skip as e:
        return Outcome(kind, subject, name, "skip", str(e))
    except Exception as e:  # noqa: BLE001 - a broken contract, whatever the plugin raised
        detail = f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}"
        return Outcome(kind, subject, name, "fail", detail.rstrip(": "))
    return Outcome(kind, subject, name, "pass")


def check(name: str, tasks: list[str] | None = None) -> list[Outcome]:
    """Every contract check of every registered entry called ``name``: a task's checks and
    every family on it, a family on ``tasks`` (default: the pendulum and every plugin
    task), a model's checks on the pendulum."""
    from mmbench import plugins
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.tasks import TASKS
    out: list[Outcome] = []
    for kind, _ in plugins.find(name):
        if kind == "model":
            out += [_outcome(kind, name, lambda c=c: c(name), c.__name__)
                    for c in MODEL_CHECKS]
        elif kind == "task":
            out += _on_task(name, [(kind, name, c) for c in TASK_CHECKS]
                            + [("corruption", f, c) for f in CORRUPTIONS.names()
                               for c in FAMILY_CHECKS])
        else:
            on = tasks or [MODEL_TASK] + [e.name for e in TASKS if e.source]
            for task in dict.fromkeys(on):
                out += _on_task(task, [(kind, name, c) for c in FAMILY_CHECKS])
    return out


def _on_task(task: str, checks: list[tuple[str, str, Callable[..., None]]]) -> list[Outcome]:
    """``checks`` on one env of ``task``, built once."""
    env = small_env(task)
    try:
        return [_outcome(kind, name if kind == "task" else f"{name} on {task}",
                         (lambda c=c: c(env)) if kind == "task"
                         else (lambda c=c, n=name: c(env, task, n)), c.__name__)
                for kind, name, c in checks]
    finally:
        env.close()


__all__ = ["FAMILY_CHECKS", "MODEL_CHECKS", "SMALL", "TASK_CHECKS", "Outcome", "Skip", "check",
           "rollout", "run_check", "small_env", "small_params"]
