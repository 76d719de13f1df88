"""The update's throughput levers compute the same update (to float rounding) and leave
checkpoints and config hashes alone; no timing is asserted here (see bench/)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mmbench.agent import batch_to_torch, build_agent
from mmbench.config import ConfigError, config_hash
from mmbench.replay import FrameReplay
from mmbench.resolve import override, resolve
from mmbench.tasks import contract, make_env


def _cfg(**train):
    return resolve({"task": {"name": "pendulum-av", "params": {"image_size": 20}},
                    "model": {"name": "concat", "latent_dim": 16},
                    "sac": {"batch_size": 8, "critic_input": "latent", "hidden": 32,
                            "layers": 1},
                    "train": {"device": "cpu", **train}})


def _replay(env, n=40):
    spec = contract(env)
    rb = FrameReplay(n + 5, env.observation_space, env.action_space.shape[0], spec.state_dim,
                     np.random.default_rng(0))
    rng = np.random.default_rng(1)
    obs, info = env.reset(seed=0)
    rb.start_episode(obs, info["state"])
    for _ in range(n):
        a = rng.uniform(-2, 2, 1).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        rb.add(a, r, term, obs, info["state"])
    return rb


def _trained(cfg, env, batches):
    torch.manual_seed(0)
    agent = build_agent(cfg, env, torch.device("cpu"))
    logs = [agent.update(b) for b in batches]
    return agent, logs


def test_fused_adam_gives_the_foreach_update_to_rounding():
    env = make_env(_cfg().task)
    rb = _replay(env)
    batches = [batch_to_torch(rb.sample(8), torch.device("cpu")) for _ in range(3)]
    ref, ref_logs = _trained(_cfg(adam="foreach"), env, batches)
    fused, logs = _trained(_cfg(adam="fused"), env, batches)
    env.close()
    assert all(g["fused"] for o in fused.optimizers().values() for g in o.param_groups)
    for (k, p), (k2, q) in zip(ref.state_dict().items(), fused.state_dict().items(),
                               strict=True):
        assert k == k2
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5, msg=k)
    for a, b in zip(ref_logs, logs, strict=True):
        torch.testing.assert_close(b["critic_loss"], a["critic_loss"], rtol=1e-4, atol=1e-5)
    # and not identical to the bit: which is why runs made with foreach hash otherwise
    assert any(not torch.equal(p, q) for p, q in
               zip(ref.state_dict().values(), fused.state_dict().values(), strict=True))


def test_compile_keeps_the_checkpoint_keys():
    env = make_env(_cfg().task)
    plain = build_agent(_cfg(), env, torch.device("cpu"))
    compiled = build_agent(_cfg(compile=True), env, torch.device("cpu"))
    env.close()
    assert list(compiled.state_dict()) == list(plain.state_dict())
    assert compiled.actor._compiled_call_impl is not None
    assert plain.actor._compiled_call_impl is None


def test_levers_hash_only_away_from_their_defaults():
    old = {"adam": "foreach", "next_no_grad": False}  # what every run before them computed
    assert config_hash(_cfg(**old, compile=False, envs=1)) == config_hash(_cfg(**old))
    assert config_hash(_cfg(**old)) != config_hash(_cfg())  # the defaults since 2026-12-17
    assert config_hash(_cfg(adam="fused", next_no_grad=True)) == config_hash(_cfg())
    assert config_hash(_cfg(compile=True)) != config_hash(_cfg())
    with pytest.raises(ConfigError, match="fused"):
        _cfg(adam="sgd")


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                    reason="the bench extra (stable-baselines3) is not installed")
def test_sb3_bench_extractor_is_mmbench_concat():
    """bench/sb3.py compares like with like: its SB3 features extractor, given ConCat's
    weights, gives ConCat's features."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    try:
        import sb3  # noqa: PLC0415
    finally:
        sys.path.pop(0)
    cfg = _cfg(channels_last=False)
    env = make_env(cfg.task)
    agent = build_agent(cfg, env, torch.device("cpu"), train=False)
    ext = sb3.PaperExtractor(env.observation_space, contract(env).modalities, 16)
    ext.load_state_dict(agent.model.state_dict())
    obs = batch_to_torch(_replay(env, 12).sample(4), torch.device("cpu")).obs
    env.close()
    with torch.no_grad():
        torch.testing.assert_close(ext(obs), agent.model.features(obs))


def test_next_no_grad_gives_the_one_pass_update_to_rounding():
    env = make_env(_cfg().task)
    rb = _replay(env)
    batches = [batch_to_torch(rb.sample(8), torch.device("cpu")) for _ in range(3)]
    ref, ref_logs = _trained(_cfg(next_no_grad=False), env, batches)
    two, logs = _trained(_cfg(next_no_grad=True), env, batches)
    assert two.model.next_no_grad and not ref.model.next_no_grad
    for k, p in ref.state_dict().items():
        torch.testing.assert_close(two.state_dict()[k], p, rtol=1e-4, atol=1e-5, msg=k)
    for a, b in zip(ref_logs, logs, strict=True):
        torch.testing.assert_close(b["critic_loss"], a["critic_loss"], rtol=1e-4, atol=1e-5)
    # a model whose loss learns from the t+1 latents keeps its one pass with autograd
    metricmm = override(_cfg(next_no_grad=True), {"model": {"name": "metricmm",
                                                            "latent_dim": 16}})
    assert not build_agent(metricmm, env, torch.device("cpu")).model.next_no_grad
    env.close()
