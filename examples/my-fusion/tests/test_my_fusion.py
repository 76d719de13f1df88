"""The plugin's own tests: mmbench's contract checks (the ones its built-ins pass) and what
is particular to this model and this family."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from my_fusion.corruption import motion_blur
from my_fusion.model import GatedAttention

from mmbench import contracts
from mmbench.corruptions import Context


@pytest.mark.parametrize("check", contracts.MODEL_CHECKS, ids=lambda c: c.__name__)
def test_model_contract(check):
    contracts.run_check(check, "gated-attention")


@pytest.mark.parametrize("task", ["pendulum-av", "cartpole-seen"])
@pytest.mark.parametrize("check", contracts.FAMILY_CHECKS, ids=lambda c: c.__name__)
def test_family_contract(check, task):
    contracts.run_check(check, "motion_blur", task)


@pytest.mark.parametrize("check", contracts.TASK_CHECKS, ids=lambda c: c.__name__)
def test_task_contract(check):
    contracts.run_check(check, "cartpole-seen")


def test_every_family_on_the_task():
    """What `mmbench check-plugin cartpole-seen` runs: every family that applies to it."""
    out = contracts.check("cartpole-seen")
    assert not [o for o in out if o.status == "fail"], out


def test_gates_and_weights_are_per_sample():
    from gymnasium import spaces
    box = spaces.Box(-1, 1, (4,), np.float32)
    m = GatedAttention(spaces.Dict({"a": box, "b": box}), {"a": "vector", "b": "vector"}, 1,
                       1, {"latent_dim": 8, **GatedAttention.defaults})
    z = {"a": torch.randn(5, 8), "b": torch.randn(5, 8)}
    gated, a = m.weights(z)
    assert gated.shape == (5, 2, 8) and a.shape == (5, 2)
    assert torch.allclose(a.sum(-1), torch.ones(5))
    assert m.fuse(z).shape == (5, 8)


def test_motion_blur_keeps_a_flat_image_and_smears_a_dot():
    ctx = Context(kind="rgb", low=0, high=255)
    rng = np.random.default_rng(0)
    flat = np.full((3, 3, 16, 16), 77, np.uint8)
    assert np.array_equal(motion_blur(flat, {"length": 5}, rng, ctx), flat)
    dot = np.zeros((3, 3, 16, 16), np.uint8)
    dot[..., 8, 8] = 255
    out = motion_blur(dot, {"length": 5}, np.random.default_rng(1), ctx)
    assert out.shape == dot.shape and out.dtype == dot.dtype
    assert (out > 0).sum() == 5 * 9 and out.max() == 51  # a line of 5, in every frame
    same = motion_blur(dot, {"length": 5}, np.random.default_rng(1), ctx)
    assert np.array_equal(out, same)  # the direction comes from the step's generator
