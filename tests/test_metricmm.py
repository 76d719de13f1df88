import numpy as np
import pytest
import torch

from mmbench.models import build_model
from mmbench.models.metricmm import idw_weights, loss_inv, loss_minus, loss_plus, loss_T
from mmbench.resolve import resolve
from mmbench.tasks import make_task


def test_loss_inv_zero_for_identical_latents_positive_otherwise():
    z = torch.randn(8, 4)
    assert float(loss_inv({"a": z, "b": z.clone()})) == pytest.approx(0.0, abs=1e-7)
    assert float(loss_inv({"a": z, "b": z + 1.0})) == pytest.approx(4.0)  # sum of squares
    assert float(loss_inv({"a": z, "b": z + 1.0}, norm="l2")) == pytest.approx(2.0, rel=1e-4)


def test_loss_plus_zero_at_unit_steps():
    z = torch.zeros(5, 3)
    step = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.6, 0.8, 0], [0, 0.6, 0.8]])
    assert float(loss_plus(z, z + step)) == pytest.approx(0.0, abs=1e-6)
    assert float(loss_plus(z, z + 3 * step)) == pytest.approx(4.0, rel=1e-4)


def test_loss_minus_excludes_diagonal_and_rewards_spread():
    z = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    # only the off-diagonal pair (distance 1) counts: -log 1 = 0
    assert float(loss_minus(z)) == pytest.approx(0.0, abs=1e-5)
    assert float(loss_minus(3 * z)) < float(loss_minus(z))


def test_loss_T_squared():
    a, b = torch.zeros(4, 2), torch.ones(4, 2)
    assert float(loss_T(a, b)) == pytest.approx(2.0)


def test_idw_weights_favour_nearest_and_downweight_far_modality():
    z_hat = torch.zeros(1, 3)
    zs = torch.tensor([[[0.1, 0.0, 0.0], [5.0, 5.0, 5.0]]])  # modality 2 corrupted: far away
    w = idw_weights(zs, z_hat)
    assert w.shape == (1, 2)
    assert float(w.sum()) == pytest.approx(1.0)
    assert float(w[0, 0]) > 0.98
    # exactly on the prediction: the weight is ~1 (delta keeps it finite)
    w2 = idw_weights(torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]]), z_hat)
    assert torch.isfinite(w2).all() and float(w2[0, 0]) > 0.999


def _model():
    env = make_task("pendulum-av", {"image_size": 24})
    cfg = resolve({"model": {"name": "metricmm"}})
    return env, build_model(cfg, env.observation_space, env.get_wrapper_attr("modality_kinds"),
                            1, 3)


def test_act_uses_idw_at_evaluation_and_mean_while_training():
    env, m = _model()
    obs, _ = env.reset(seed=0)
    o = {k: torch.from_numpy(v[None]) for k, v in obs.items()}
    z = m.encoders(o)
    mean = (z["image"] + z["sound"]) / 2
    f_train, s = m.act(o, None, None, evaluate=False)
    assert torch.allclose(f_train, mean, atol=1e-6) and s is None
    f_eval, s = m.act(o, None, None, evaluate=True)
    assert s is not None and torch.allclose(f_eval, s)
    # the estimate is a convex combination of the two modality latents
    zs = torch.stack([z["image"], z["sound"]], 1)
    z_hat = m.predict(mean, torch.zeros(1, 1))
    w = idw_weights(zs, z_hat)
    assert torch.allclose(f_eval, (w[..., None] * zs).sum(1), atol=1e-5)
    f2, s2 = m.act(o, torch.ones(1, 1), s, evaluate=True)
    assert f2.shape == (1, 64)


def test_representation_loss_finite_and_has_terms():
    env, m = _model()
    from mmbench.models.base import Batch

    obs, info = env.reset(seed=0)
    nxt, *_ = env.step(np.zeros(1, np.float32))
    o = {k: torch.from_numpy(np.stack([v, v])) for k, v in obs.items()}
    n = {k: torch.from_numpy(np.stack([v, v])) for k, v in nxt.items()}
    b = Batch(o, n, torch.zeros(2, 1), torch.zeros(2), torch.zeros(2), torch.zeros(2, 3),
              torch.zeros(2, 3))
    rep = m.representation(b)
    assert rep.features.shape == (2, 64) and torch.isfinite(rep.loss)
    assert set(rep.logs) == {"L_T", "L_plus", "L_minus", "L_inv"}
    rep.loss.backward()
    assert m.transition[0].weight.grad is not None
