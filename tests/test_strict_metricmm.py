"""MetricMM pinned on hand-computed cases where the plausible wrong versions disagree.

Every expected number below is worked out in the comment beside it; each case is chosen so
that the alternatives a reviewer would plant (squared instead of plain distance, a sum for
a mean, the diagonal included, the wrong reference point) give a different number.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from mmbench.models.base import Batch
from mmbench.models.encoders import Encoders
from mmbench.models.metricmm import (
    DEFAULTS,
    MetricMM,
    idw_weights,
    loss_inv,
    loss_minus,
    loss_plus,
    loss_T,
)


def t(x) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float32)


# -- the loss terms ------------------------------------------------------------------------
def test_loss_T_is_the_batch_mean_of_squared_norms():
    pred = t([[0.0, 0.0], [0.0, 0.0]])
    target = t([[3.0, 4.0], [1.0, 0.0]])
    # per sample |d|^2 = 25 and 1 -> mean 13 (sum 26, element mean 6.5, unsquared mean 3)
    assert float(loss_T(pred, target)) == pytest.approx(13.0)
    assert float(loss_T(pred, target, "squared")) == pytest.approx(13.0)
    # the authors' unsquared norm: (5 + 1) / 2
    assert float(loss_T(pred, target, "l2")) == pytest.approx(3.0, rel=1e-6)
    assert float(loss_T(target, pred)) == pytest.approx(13.0)


def test_loss_T_l2_stays_finite_with_a_gradient_at_zero_error():
    z = torch.zeros(3, 2, requires_grad=True)
    loss = loss_T(z, torch.zeros(3, 2), "l2")
    assert float(loss.detach()) == pytest.approx(1e-6, rel=1e-3)  # sqrt(0 + 1e-12)
    loss.backward()
    assert torch.isfinite(z.grad).all()


def test_err_reduces_the_last_axis_of_any_shape():
    from mmbench.models.metricmm import _err

    d = t([[[3.0, 4.0], [1.0, 0.0], [0.0, 2.0]]])  # (1, 3, 2): one error per (row, column)
    np.testing.assert_allclose(_err(d, "squared").numpy(), [[25.0, 1.0, 4.0]])
    np.testing.assert_allclose(_err(d, "l2").numpy(), [[5.0, 1.0, 2.0]], rtol=1e-6)


def test_loss_plus_is_the_mean_squared_deviation_of_the_distance_from_one():
    z = t([[0.0, 0.0], [1.0, 1.0]])
    z_next = t([[3.0, 4.0], [1.0, 1.5]])
    # distances 5 and 0.5: ((5-1)^2 + (0.5-1)^2) / 2 = (16 + 0.25) / 2 = 8.125
    # (squared distances would give ((25-1)^2 + (0.25-1)^2) / 2 = 288.28; a sum 16.25)
    assert float(loss_plus(z, z_next)) == pytest.approx(8.125, rel=1e-6)
    assert float(loss_plus(z_next, z)) == pytest.approx(8.125, rel=1e-6)


def test_loss_plus_has_a_finite_gradient_when_states_coincide():
    z = torch.zeros(2, 3, requires_grad=True)
    loss = loss_plus(z, torch.zeros(2, 3))
    assert float(loss.detach()) == pytest.approx(1.0, rel=1e-5)  # (sqrt(1e-12) - 1)^2
    loss.backward()
    assert torch.isfinite(z.grad).all()


def test_loss_minus_is_minus_the_mean_log_distance_over_off_diagonal_pairs():
    z = t([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]) + t([1.0, 3.0])  # off the origin: z_i + z_j
    # would give other distances than z_i - z_j
    # pair distances 1, 2, sqrt(5); each appears twice among the 6 off-diagonal entries:
    # -(log 1 + log 2 + 0.5 log 5) / 3
    expected = -(math.log(1.0) + math.log(2.0) + 0.5 * math.log(5.0)) / 3
    assert float(loss_minus(z)) == pytest.approx(expected, rel=1e-5)
    # the alternatives are far off: log of squared distances doubles it, a sum triples it,
    # the diagonal adds log(1e-6) terms
    assert expected == pytest.approx(-0.49928, abs=1e-5)


def test_loss_minus_two_samples_and_the_degenerate_batch():
    # two samples at distance 3: -log 3 (a "b <= 2" guard would return 0)
    two = t([[1.0, 1.0], [1.0, 4.0]])
    assert float(loss_minus(two)) == pytest.approx(-math.log(3.0), rel=1e-5)
    one = t([[5.0, 7.0]]).requires_grad_(True)
    out = loss_minus(one)
    assert float(out.detach()) == 0.0 and out.shape == ()
    out.backward()  # still part of the graph: the update can add it unconditionally
    assert torch.equal(one.grad, torch.zeros(1, 2))


def test_loss_minus_coincident_samples_stay_finite():
    z = torch.zeros(3, 2, dtype=torch.float64, requires_grad=True)
    out = loss_minus(z)
    # log(sqrt(0 + 1e-12) + 1e-12) = log(1e-6 + 1e-12), resolved in float64
    assert float(out.detach()) == pytest.approx(-math.log(1e-6 + 1e-12), rel=1e-10)
    out.backward()
    assert torch.isfinite(z.grad).all()


def test_loss_inv_is_the_mean_over_modality_pairs_of_the_batch_mean_error():
    z = {"a": t([[0.0, 0.0], [0.0, 0.0]]),
         "b": t([[1.0, 0.0], [0.0, 0.0]]),
         "c": t([[0.0, 2.0], [3.0, 0.0]])}
    # squared errors per pair, rows 1 and 2: ab 1, 0; ac 4, 9; bc 5, 9
    # batch means 0.5, 6.5, 7 -> mean over the 3 pairs 14 / 3
    # (batch sums: 28 / 3; with the self-pairs: 14 / 6; first modality only: 3.5)
    assert float(loss_inv(z)) == pytest.approx(14 / 3, rel=1e-6)
    # unsquared: ab 1, 0; ac 2, 3; bc sqrt 5, 3 -> (0.5 + 2.5 + (sqrt5 + 3) / 2) / 3
    expected_l2 = (0.5 + 2.5 + (math.sqrt(5) + 3) / 2) / 3
    assert float(loss_inv(z, "l2")) == pytest.approx(expected_l2, rel=1e-5)


def test_loss_inv_with_one_modality_is_zero_and_differentiable():
    z = t([[1.0, 2.0]]).requires_grad_(True)
    out = loss_inv({"only": z})
    assert float(out.detach()) == 0.0 and out.shape == ()
    out.backward()
    assert torch.equal(z.grad, torch.zeros(1, 2))


# -- inverse-distance weighting ------------------------------------------------------------
def test_idw_uses_inverse_distance_not_squared():
    z_hat = t([[0.0, 0.0]])
    zs = t([[[1.0, 0.0], [0.0, 2.0], [0.0, -4.0]]])
    # distances 1, 2, 4 -> 1/d = 1, 1/2, 1/4 -> 4/7, 2/7, 1/7 (squared: 16/21, 4/21, 1/21)
    w = idw_weights(zs, z_hat, delta=0.0)
    np.testing.assert_allclose(w.numpy(), [[4 / 7, 2 / 7, 1 / 7]], rtol=1e-6)
    # the default delta barely moves them
    np.testing.assert_allclose(idw_weights(zs, z_hat).numpy(), [[4 / 7, 2 / 7, 1 / 7]],
                               rtol=1e-4)


def test_idw_batch_rows_are_independent_and_normalised_per_row():
    z_hat = t([[0.0, 0.0], [10.0, 0.0]])
    zs = t([[[1.0, 0.0], [0.0, 3.0]],
            [[10.0, 2.0], [12.0, 0.0]]])
    # row 1: d 1, 3 -> 3/4, 1/4; row 2: d 2, 2 -> 1/2, 1/2
    w = idw_weights(zs, z_hat, delta=0.0)
    np.testing.assert_allclose(w.numpy(), [[0.75, 0.25], [0.5, 0.5]], rtol=1e-6)


def test_idw_delta_keeps_a_modality_on_the_prediction_finite():
    z_hat = t([[0.0, 0.0]])
    zs = t([[[0.0, 0.0], [1.0, 0.0]]])
    delta = DEFAULTS["delta"]
    assert delta == 1e-5
    # 1/delta against 1/(1 + delta)
    a, b = 1 / delta, 1 / (1 + delta)
    np.testing.assert_allclose(idw_weights(zs, z_hat).numpy(), [[a / (a + b), b / (a + b)]],
                               rtol=1e-6)
    d2 = 1e-3
    a, b = 1 / d2, 1 / (1 + d2)
    np.testing.assert_allclose(idw_weights(zs, z_hat, d2).numpy(), [[a / (a + b), b / (a + b)]],
                               rtol=1e-6)


# -- act: the fusion at evaluation time, step by step --------------------------------------
class Shift(nn.Module):
    """A hand-set transition T(z, a) = z + (1, 0) + a (3, 0) on 2-d latents."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z, a = x[:, :2], x[:, 2:]
        return z + t([1.0, 0.0]) + a * t([3.0, 0.0])


class Flat(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.reshape(x.shape[0], -1).float()


def hand_model(**cfg) -> MetricMM:
    """MetricMM over two 2-d vector modalities whose encoders are the identity."""
    box = spaces.Box(-100.0, 100.0, (1, 2), np.float32)
    m = MetricMM(spaces.Dict({"img": box, "snd": box}), {"img": "vector", "snd": "vector"},
                 action_dim=1, state_dim=1, cfg={"latent_dim": 2, **cfg})
    m.encoders = Encoders({"img": Flat(), "snd": Flat()})
    m.transition = Shift()
    return m


def obs(img, snd):
    return {"img": t([[img]]), "snd": t([[snd]])}


def test_act_at_t0_weights_against_T_of_the_mean_with_a_null_action():
    m = hand_model()
    o = obs([0.0, 0.0], [4.0, 0.0])
    # zbar = (2, 0); T(zbar, 0) = (3, 0); distances 3 and 1 -> weights 1/4, 3/4
    # fused = 1/4 (0, 0) + 3/4 (4, 0) = (3, 0)
    # (squared: 1/10, 9/10 -> (3.6, 0); the plain mean (2, 0); T(zbar, a=1) = (6, 0) -> (2.4, 0))
    fused, state = m.act(o, None, None, evaluate=True)
    np.testing.assert_allclose(fused.numpy(), [[3.0, 0.0]], rtol=1e-4)
    assert torch.equal(state, fused)
    # a previous action handed in at the first step is ignored: the null action is used
    fused1, _ = m.act(o, torch.ones(1, 1), None, evaluate=True)
    np.testing.assert_allclose(fused1.numpy(), [[3.0, 0.0]], rtol=1e-4)


def test_act_after_t0_weights_against_T_of_the_previous_estimate_and_action():
    m = hand_model()
    prev = t([[3.0, 0.0]])
    o = obs([5.0, 0.0], [10.0, 0.0])
    # T(prev, a=1) = (3 + 1 + 3, 0) = (7, 0); distances 2, 3 -> 1/2, 1/3 -> 0.6, 0.4
    # fused = 0.6 (5, 0) + 0.4 (10, 0) = (7, 0)
    # (against T(prev, 0) = (4, 0): 40/7; T(current mean, a) = (11.5, 0): 9.06;
    #  prev itself (3, 0): 55/9; squared distances: 85/13)
    fused, state = m.act(o, t([[1.0]]), prev, evaluate=True)
    np.testing.assert_allclose(fused.numpy(), [[7.0, 0.0]], rtol=1e-4)
    assert torch.equal(state, fused)


def test_act_chains_its_state_through_an_episode():
    m = hand_model()
    f0, s = m.act(obs([0.0, 0.0], [4.0, 0.0]), None, None, evaluate=True)  # (3, 0)
    f1, s = m.act(obs([5.0, 0.0], [10.0, 0.0]), t([[1.0]]), s, evaluate=True)  # (7, 0)
    # T((7, 0), a=-1) = (7 + 1 - 3, 0) = (5, 0); zs (5, 3) and (5, -1): d 3, 1 -> (5, 0)
    f2, s = m.act(obs([5.0, 3.0], [5.0, -1.0]), t([[-1.0]]), s, evaluate=True)
    np.testing.assert_allclose(f2.numpy(), [[5.0, 0.0]], rtol=1e-4, atol=1e-4)
    assert torch.equal(s, f2)


def test_act_batch_rows_keep_their_own_reference():
    m = hand_model()
    o = {"img": t([[[0.0, 0.0]], [[5.0, 0.0]]]), "snd": t([[[4.0, 0.0]], [[10.0, 0.0]]])}
    prev = t([[-1.0, 0.0], [3.0, 0.0]])
    a = t([[0.0], [1.0]])
    # row 1: T((-1, 0), 0) = (0, 0): d 0, 4 -> almost all weight on img -> ~(0, 0)
    # row 2: as above -> (7, 0)
    fused, _ = m.act(o, a, prev, evaluate=True)
    np.testing.assert_allclose(fused.numpy(), [[0.0, 0.0], [7.0, 0.0]], atol=1e-3)


def test_act_while_training_is_the_plain_mean_without_state():
    m = hand_model()
    fused, state = m.act(obs([0.0, 0.0], [4.0, 2.0]), t([[1.0]]), t([[9.0, 9.0]]),
                         evaluate=False)
    np.testing.assert_allclose(fused.numpy(), [[2.0, 1.0]])
    assert state is None
    np.testing.assert_allclose(m.fuse({"a": t([[0.0, 3.0]]), "b": t([[2.0, 1.0]]),
                                       "c": t([[4.0, 2.0]])}).numpy(), [[2.0, 2.0]])


def test_act_uses_the_configured_delta():
    m = hand_model(delta=0.5)
    o = obs([3.0, 0.0], [7.0, 0.0])
    # zbar (5, 0), T = (6, 0): d 3, 1 -> 1/3.5, 1/1.5 -> weights 0.3, 0.7 -> (5.8, 0)
    fused, _ = m.act(o, None, None, evaluate=True)
    np.testing.assert_allclose(fused.numpy(), [[5.8, 0.0]], rtol=1e-5)


# -- the representation loss and its weights -----------------------------------------------
def test_loss_combines_the_four_terms_with_their_own_weights():
    m = hand_model(w_T=1.0, w_plus=10.0, w_minus=100.0, w_inv=1000.0)
    z = {"img": t([[0.0, 0.0], [2.0, 0.0]]), "snd": t([[0.0, 2.0], [2.0, 0.0]])}
    z_next = {"img": t([[1.0, 0.0], [2.0, 3.0]]), "snd": t([[1.0, 0.0], [2.0, 1.0]])}
    act = t([[0.0], [1.0]])
    batch = Batch(obs={}, next_obs={}, action=act, reward=torch.zeros(2), done=torch.zeros(2),
                  state=torch.zeros(2, 1), next_state=torch.zeros(2, 1))
    total, logs = m.loss(z, z_next, batch)
    # fused zb = (0, 1), (2, 0); zb_next = (1, 0), (2, 2)
    # L_T: T(zb, a) = (1, 1), (6, 0) vs zb_next: |d|^2 = 1, 16+4 = 20 -> 10.5
    # L+: |zb_next - zb| = sqrt 2, 2 -> ((sqrt2 - 1)^2 + 1) / 2
    # L-: one pair, distance sqrt 5 -> -0.5 log 5
    # L_inv: |img - snd|^2 = 4, 0 -> 2
    l_t = 10.5
    l_plus = ((math.sqrt(2) - 1) ** 2 + 1) / 2
    l_minus = -0.5 * math.log(5)
    l_inv = 2.0
    assert float(logs["L_T"]) == pytest.approx(l_t, rel=1e-5)
    assert float(logs["L_plus"]) == pytest.approx(l_plus, rel=1e-5)
    assert float(logs["L_minus"]) == pytest.approx(l_minus, rel=1e-5)
    assert float(logs["L_inv"]) == pytest.approx(l_inv, rel=1e-5)
    expected = l_t + 10 * l_plus + 100 * l_minus + 1000 * l_inv
    assert float(total) == pytest.approx(expected, rel=1e-5)
    assert all(not v.requires_grad for v in logs.values())


def test_loss_norm_option_reaches_L_T_and_L_inv():
    m = hand_model(norm="l2")
    z = {"img": t([[0.0, 0.0], [0.0, 0.0]]), "snd": t([[3.0, 4.0], [0.0, 0.0]])}
    z_next = {"img": t([[3.0, 2.0], [0.0, 0.0]]), "snd": t([[3.0, 2.0], [0.0, 0.0]])}
    batch = Batch(obs={}, next_obs={}, action=torch.zeros(2, 1), reward=torch.zeros(2),
                  done=torch.zeros(2), state=torch.zeros(2, 1), next_state=torch.zeros(2, 1))
    _, logs = m.loss(z, z_next, batch)
    # zb = (1.5, 2), (0, 0); T(zb, 0) = (2.5, 2), (1, 0); zb_next = (3, 2), (0, 0)
    # L_T (l2): (0.5 + 1) / 2 = 0.75 (squared: (0.25 + 1) / 2 = 0.625)
    assert float(logs["L_T"]) == pytest.approx(0.75, rel=1e-5)
    # L_inv (l2): (5 + 0) / 2 = 2.5 (squared: 12.5)
    assert float(logs["L_inv"]) == pytest.approx(2.5, rel=1e-5)


def test_transition_model_has_the_configured_size_and_dims():
    box = spaces.Box(-1.0, 1.0, (1, 2), np.float32)
    m = MetricMM(spaces.Dict({"a": box}), {"a": "vector"}, action_dim=3, state_dim=5,
                 cfg={"latent_dim": 4, "transition_hidden": 7, "transition_layers": 2})
    linears = [x for x in m.transition if isinstance(x, nn.Linear)]
    assert [(x.in_features, x.out_features) for x in linears] == [(4 + 3, 7), (7, 7), (7, 4)]
    assert (m.state_dim, m.action_dim, m.latent_dim, m.feature_dim) == (5, 3, 4, 4)
    assert m.predict(torch.zeros(2, 4), torch.zeros(2, 3)).shape == (2, 4)


def test_paper_defaults_all_weights_one_squared_norm():
    assert DEFAULTS["w_T"] == DEFAULTS["w_plus"] == DEFAULTS["w_minus"] == DEFAULTS["w_inv"] == 1
    assert DEFAULTS["norm"] == "squared"
    m = hand_model()
    assert m.p == DEFAULTS
    assert hand_model(w_inv=0.0).p["w_inv"] == 0.0
