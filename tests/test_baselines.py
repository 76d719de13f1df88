"""The baselines (LinearComb, CURL, GMC, alpha-MDF, CoRAL) and the MetricMM ablations:
the property each method's loss relies on, a build / act check of every registered model,
and a short end-to-end training and corrupted evaluation run per model."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mmbench.agent import build_agent
from mmbench.config import Config, typed
from mmbench.evaluate import Cell, Evaluator
from mmbench.models import MODELS, Batch, build_model, model_config
from mmbench.models.amdf import AttentionGain, gain_weights
from mmbench.models.curl import random_shift
from mmbench.models.losses import bilinear_logits, dot_logits, info_nce, nt_xent
from mmbench.resolve import resolve
from mmbench.tasks import make_task
from mmbench.train import train

IMAGE = 32


@pytest.fixture(scope="module")
def env():
    e = make_task("pendulum-av", {"image_size": IMAGE})
    yield e
    e.close()


def build(name: str, env, **model_over) -> torch.nn.Module:
    cfg = resolve({"model": {"name": name, **({name: model_over} if model_over else {})}})
    kinds = env.get_wrapper_attr("modality_kinds")
    return build_model(cfg, env.observation_space, kinds, int(env.action_space.shape[0]),
                       int(env.unwrapped.state_dim))


def real_batch(env, n: int = 16, seed: int = 0) -> Batch:
    """Consecutive transitions of a random policy (distinct states, true next states)."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    rows = []
    while len(rows) < n:
        a = rng.uniform(-2, 2, 1).astype(np.float32)
        nxt, r, term, trunc, ninfo = env.step(a)
        rows.append((obs, a, r, info["state"], nxt, ninfo["state"]))
        obs, info = (env.reset(seed=seed + len(rows))) if (term or trunc) else (nxt, ninfo)
    keys = list(rows[0][0])

    def st(i, k=None):
        return torch.from_numpy(np.stack([r[i][k] if k else r[i] for r in rows]))

    return Batch(obs={k: st(0, k) for k in keys}, next_obs={k: st(4, k) for k in keys},
                 action=st(1), reward=st(2).float(), done=torch.zeros(n),
                 state=st(3).float(), next_state=st(5).float())


# -- shared contrastive losses ---------------------------------------------------------------
def test_info_nce_lower_when_positives_match():
    torch.manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(16, 32), dim=-1)
    k = q + 0.05 * torch.randn(16, 32)
    w = torch.eye(32)
    matched = info_nce(bilinear_logits(q, k, w, 0.2))
    shuffled = info_nce(bilinear_logits(q, k[torch.randperm(16)], w, 0.2))
    assert float(matched) < 0.5 * math.log(16) < float(shuffled)
    assert float(info_nce(dot_logits(q, k, 0.1))) < float(info_nce(dot_logits(q, k.flip(0), 0.1)))


def test_info_nce_is_chance_for_uninformative_scores():
    assert float(info_nce(torch.zeros(8, 8))) == pytest.approx(math.log(8), rel=1e-6)


def test_nt_xent_counts_2b_minus_1_candidates():
    a = torch.nn.functional.normalize(torch.randn(6, 4), dim=-1)
    # all similarities equal: each of the 2B samples picks its partner among 2B - 1
    assert float(nt_xent(torch.zeros(6, 4), torch.zeros(6, 4), 0.3)) == pytest.approx(
        math.log(11), rel=1e-6)
    assert float(nt_xent(a, a, 0.3)) < float(nt_xent(a, a.roll(1, 0), 0.3))


# -- LinearComb ---------------------------------------------------------------------------------
def test_linearcomb_weights_are_learned(env):
    m = build("linearcomb", env)
    b = real_batch(env, 8)
    assert torch.allclose(m.weights, torch.full((2,), 0.5))  # starts at the mean
    rep = m.representation(b)
    rep.features.pow(2).sum().backward()
    assert m.weights.grad is not None and float(m.weights.grad.abs().min()) > 0
    z = m.encoders(b.obs)
    with torch.no_grad():
        m.weights.copy_(torch.tensor([1.0, 0.0]))
    assert torch.allclose(m.fuse(z), z["image"])


# -- CURL -------------------------------------------------------------------------------------
def test_random_shift_is_a_per_sample_replicate_padded_crop():
    torch.manual_seed(0)
    x = torch.randint(0, 255, (6, 3, 3, 10, 10), dtype=torch.uint8)
    y = random_shift(x, 2)
    assert y.shape == x.shape and y.dtype == torch.uint8
    assert torch.equal(random_shift(x, 0), x)
    padded = torch.nn.functional.pad(x.flatten(1, 2).float(), (2, 2, 2, 2), mode="replicate")
    offsets = set()
    for i in range(6):  # every sample is one of the (2p+1)^2 crops, all frames shifted alike
        hits = [(dy, dx) for dy in range(5) for dx in range(5)
                if torch.equal(padded[i, :, dy:dy + 10, dx:dx + 10],
                               y[i].flatten(0, 1).float())]
        assert hits
        offsets.add(hits[0])
    assert len(offsets) > 1  # offsets drawn per sample


def test_curl_key_encoder_gets_no_gradient_and_follows_by_ema(env):
    torch.manual_seed(0)
    m = build("curl", env)
    b = real_batch(env, 8)
    assert m.feature_dim == 2 * m.latent_dim
    rep = m.representation(b)
    assert rep.features.shape == (8, m.feature_dim)
    assert float(rep.loss.detach()) > 0
    rep.loss.backward()
    assert all(p.grad is None and not p.requires_grad for p in m.key_encoders.parameters())
    assert all(m.W[k].grad is not None for k in m.keys)
    assert any(p.grad is not None for p in m.encoders.parameters())
    # move the query encoders, then one EMA step: k <- 0.99 k + 0.01 q
    before = [p.detach().clone() for p in m.key_encoders.parameters()]
    with torch.no_grad():
        for p in m.encoders.parameters():
            p.add_(1.0)
    m.after_update()
    for k0, k1, q in zip(before, m.key_encoders.parameters(), m.encoders.parameters(),
                         strict=True):
        assert torch.allclose(k1, 0.99 * k0 + 0.01 * q, atol=1e-6)


def test_curl_features_use_unaugmented_obs(env):
    m = build("curl", env).eval()
    b = real_batch(env, 4)
    torch.manual_seed(1)
    f1 = m.representation(b).features
    torch.manual_seed(2)
    f2 = m.representation(b).features
    assert torch.allclose(f1, f2)  # augmentation only feeds the contrastive loss
    assert torch.allclose(f1, m.features(b.obs), atol=1e-5)


# -- GMC ----------------------------------------------------------------------------------------
def test_gmc_pulls_joint_and_modality_embeddings_together(env):
    torch.manual_seed(0)
    m = build("gmc", env)
    b = real_batch(env, 16)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)

    def paired_similarity() -> float:
        with torch.no_grad():
            z = m.encoders(b.obs)
            joint = m.joint_embedding(z)
            return float(sum((e * joint).sum(-1).mean()
                             for e in m.modality_embeddings(z).values()) / len(m.keys))

    first = None
    sim0 = paired_similarity()
    for _ in range(15):
        loss, _ = m.gmc_loss(m.encoders(b.obs))
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(m.gmc_loss(m.encoders(b.obs))[0].detach()) < first
    assert paired_similarity() > sim0
    assert torch.allclose(m.features(b.obs).norm(dim=-1), torch.ones(16), atol=1e-5)


def test_gmc_acts_at_evaluation_on_what_it_learned_on(env):
    """The policy's input at test time comes from the training fusion (the joint embedding);
    the mean of the modality embeddings is an explicit option, off by default."""
    torch.manual_seed(0)
    m = build("gmc", env)
    b = real_batch(env, 8)
    with torch.no_grad():
        rep = m.representation(b)
        f_eval, _ = m.act(b.obs, None, None, evaluate=True)
        f_train, _ = m.act(b.obs, None, None, evaluate=False)
        z = m.encoders(b.obs)
        mean = torch.stack(list(m.modality_embeddings(z).values())).mean(0)
    assert torch.equal(f_eval, f_train) and torch.allclose(f_eval, rep.features, atol=1e-6)
    assert not torch.allclose(f_eval, mean, atol=1e-3)
    m.p["eval_fusion"] = "modality_mean"
    with torch.no_grad():
        assert torch.allclose(m.act(b.obs, None, None, evaluate=True)[0], mean, atol=1e-6)
    with pytest.raises(ValueError, match="eval_fusion"):
        build("gmc", env, eval_fusion="mean")


# -- alpha-MDF -------------------------------------------------------------------------------
def test_amdf_gain_downweights_latent_far_from_prediction():
    torch.manual_seed(0)
    z_hat = torch.randn(4, 16)
    near = z_hat + 0.1 * torch.randn(4, 16)
    far = torch.randn(4, 16) * 5.0
    w = gain_weights(z_hat, torch.stack([z_hat, near, far], 1))  # identity projections
    assert torch.allclose(w.sum(-1), torch.ones(4))
    assert bool((w[:, 2] < w[:, 1]).all())
    # the full module with hand-set identity projections: same ordering, convex update
    gain = AttentionGain(16, 3)
    with torch.no_grad():
        gain.q.weight.copy_(4.0 * torch.eye(16))
        gain.k.weight.copy_(torch.eye(16))
    with torch.no_grad():
        z, w = gain(z_hat, torch.stack([near, far], 1))
    assert bool((w[:, 2] < w[:, 1]).all())
    assert float((z - near).norm(dim=-1).mean()) < float((z - far).norm(dim=-1).mean())


def test_amdf_state_supervision_falls_and_act_carries_the_filtered_state(env):
    torch.manual_seed(0)
    m = build("amdf", env)
    b = real_batch(env, 16)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(20):
        rep = m.representation(b)
        losses.append(float(rep.loss.detach()))
        opt.zero_grad()
        rep.loss.backward()
        opt.step()
    assert losses[-1] < 0.7 * losses[0]
    assert set(rep.logs) == {"L_update", "L_pred", "L_modality"}
    obs = {k: v[:2] for k, v in b.obs.items()}
    f0, s0 = m.act(obs, None, m.initial_state(), evaluate=True)
    f1, s1 = m.act(obs, torch.zeros(2, 1), s0, evaluate=True)
    assert torch.equal(f0, s0) and torch.equal(f1, s1)
    assert torch.allclose(f1, m.update(m.predict(s0, torch.zeros(2, 1)), m.encoders(obs)))


# -- CoRAL ------------------------------------------------------------------------------------
def test_coral_reconstruction_falls_on_a_tiny_batch(env):
    torch.manual_seed(0)
    m = build("coral", env)
    b = real_batch(env, 16)
    assert m.recon_keys == ["sound"] and m.contrastive_keys == ["image"]
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    recon, nce = [], []
    for _ in range(25):
        rep = m.representation(b)
        recon.append(float(rep.logs["L_recon"]))
        nce.append(float(rep.logs["L_nce"]))
        opt.zero_grad()
        rep.loss.backward()
        opt.step()
    assert recon[-1] < 0.5 * recon[0]
    assert nce[-1] < nce[0]


def test_coral_contrastive_prefers_the_true_next_latent(env):
    torch.manual_seed(0)
    m = build("coral", env)
    b = real_batch(env, 8)
    z = m.encoders(b.obs)
    z_next = m.encoders(b.next_obs)
    z_t = m.fuse(z)
    aligned = m.contrastive_loss(m.predict(z_t, b.action), z_next)
    # hand-set: make the projections read the same subspace and T return the next latent
    with torch.no_grad():
        m.pred_proj.weight.copy_(torch.eye(m.latent_dim))
        m.obs_proj["image"].weight.copy_(torch.eye(m.latent_dim))
        good = m.contrastive_loss(z_next["image"], z_next)
        bad = m.contrastive_loss(z_next["image"].roll(1, 0), z_next)
    assert torch.isfinite(aligned)
    assert float(good) < float(bad)


# -- the MetricMM ablations ------------------------------------------------------------------------
@pytest.mark.parametrize("name,zeroed", [("metricmm-noinv", ["w_inv"]),
                                         ("metricmm-nometric", ["w_plus", "w_minus"])])
def test_metricmm_ablations_zero_their_terms(env, name, zeroed):
    cfg = model_config(resolve({"model": {"name": name}}))
    for k in zeroed:
        assert cfg[k] == 0.0
    torch.manual_seed(0)
    full, abl = build("metricmm", env), build(name, env)
    abl.load_state_dict(full.state_dict())
    b = real_batch(env, 8)
    torch.manual_seed(1)
    rf = full.representation(b)
    ra = abl.representation(b)
    terms = {"w_inv": "L_inv", "w_plus": "L_plus", "w_minus": "L_minus"}
    dropped = sum(rf.logs[terms[k]] for k in zeroed)
    expected = float(rf.loss.detach()) - float(dropped)
    assert float(ra.loss.detach()) == pytest.approx(expected, rel=1e-4, abs=1e-5)


# -- every registered model ---------------------------------------------------------------------
@pytest.mark.parametrize("name", MODELS.names())
def test_every_model_builds_represents_and_acts(env, name):
    torch.manual_seed(0)
    m = build(name, env)
    assert MODELS.get(name).paper
    b = real_batch(env, 6)
    rep = m.representation(b)
    for f in (rep.features, rep.next_features):
        assert f.shape == (6, m.feature_dim) and bool(torch.isfinite(f).all())
    assert rep.loss.dim() == 0 and bool(torch.isfinite(rep.loss))
    assert all(math.isfinite(float(v)) for v in rep.logs.values())
    m.after_update()
    for evaluate in (False, True):
        state, prev = m.initial_state(), None
        obs, _ = env.reset(seed=3)
        for _ in range(4):
            o = {k: torch.from_numpy(v[None]) for k, v in obs.items()}
            f, state = m.act(o, prev, state, evaluate=evaluate)
            assert f.shape == (1, m.feature_dim) and bool(torch.isfinite(f).all())
            prev = torch.zeros(1, 1)
            obs = env.step(np.zeros(1, np.float32))[0]
    if name in ("amdf", "coral"):
        assert state is not None  # a recurrent estimate is carried


# -- short end-to-end training and evaluation ---------------------------------------------------
TRAIN = {"steps": 200, "learning_starts": 40, "update_every": 2, "eval_every": 100_000,
         "eval_episodes": 1, "device": "cpu", "threads": 1, "buffer_size": 1000,
         "channels_last": False}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One short run per model, shared by the training and evaluation tests."""
    out = tmp_path_factory.mktemp("runs")
    cache: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in cache:
            cfg = resolve({"model": {"name": name}, "seed": 0,
                           "task": {"params": {"image_size": IMAGE, "max_steps": 40}},
                           "sac": {"batch_size": 32}, "train": copy.deepcopy(TRAIN)})
            cache[name] = train(cfg, out, progress=False)
        return cache[name]

    return get


def rep_loss_of(run_dir: Path | None, cfg: Config, env, batch: Batch) -> float:
    """The representation loss on ``batch`` of a run's final networks (None: at init)."""
    torch.manual_seed(cfg.seed)  # the trainer's initialisation
    agent = build_agent(cfg, env, torch.device("cpu"))
    if run_dir is not None:
        ckpt = torch.load(run_dir / "checkpoint_final.pt", weights_only=False)
        agent.load_state_dict(ckpt["agent"])
    torch.manual_seed(1)  # the same augmentations for both
    with torch.no_grad():
        return float(agent.model.representation(batch).loss)


@pytest.mark.parametrize("name", MODELS.names())
def test_short_training_run_losses_finite_and_decreasing(trained, name, env):
    run_dir = trained(name)
    log = pd.read_csv(run_dir / "log.csv")
    assert list(log["step"])[-1] == TRAIN["steps"]
    logged = log.dropna(subset=["rep_loss"])
    assert len(logged) >= 3
    losses = [c for c in logged.columns if c.endswith("_loss") or c.startswith("L_")
              or c.startswith("nce") or c.startswith("ntxent")]
    assert np.isfinite(logged[losses].to_numpy()).all()
    if name in ("concat", "linearcomb"):  # trained by the RL loss alone
        assert (logged["rep_loss"] == 0).all()
        return
    # the logged loss follows a shifting replay distribution (the pendulum speeds up), so
    # compare the initial and final networks on one fixed batch instead
    cfg = typed(json.loads((run_dir / "config.json").read_text())["config"])
    batch = real_batch(env, 32, seed=5)
    assert rep_loss_of(run_dir, cfg, env, batch) < rep_loss_of(None, cfg, env, batch)


@pytest.mark.parametrize("name", MODELS.names())
def test_short_run_evaluates_under_failure(trained, name, tmp_path):
    df = Evaluator(trained(name), checkpoint="final", results=tmp_path).evaluate(
        Cell("failure", mods=1, levels=(0.0, 0.5), episodes=2, persist=1))
    assert len(df) == 4 and np.isfinite(df["return"]).all()
    assert set(df["level"]) == {0.0, 0.5}
    assert (df.loc[df["level"] == 0.5, "corrupted_rate"] > 0).all()
