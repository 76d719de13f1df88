"""Fetch end to end at toy scale: the SetTransformer, every model and family on the three
modalities, float16 point replay, targeted corruption, a tiny MetricMM run then a mods-2
evaluation, and the CLI's refusals.

Point encoders are costly on a CPU (bench/update.py: 256 points x batch 256 ~3 s a step), so
everything here uses 16 points, 24x24 images and batches of 4."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from mmbench.agent import batch_to_torch, build_agent
from mmbench.cli import app
from mmbench.corruptions import CORRUPTIONS, Context, params_for
from mmbench.evaluate import Cell, Evaluator
from mmbench.models import MODELS
from mmbench.models.encoders import ENCODERS, SetTransformerEncoder, make_encoder
from mmbench.replay import FrameReplay
from mmbench.resolve import resolve
from mmbench.store import read_results
from mmbench.tasks import make_env, make_task
from mmbench.tasks.pointcloud import valid_rows
from mmbench.train import run_id, train
from mmbench.wrappers import CorruptionWrapper

runner = CliRunner()
PARAMS = {"image_size": 24, "quality": "fast", "points": 16, "max_steps": 12}


def _cfg(model: str = "metricmm", **train_over):
    return resolve({"task": {"name": "fetch/Slide-v4", "params": dict(PARAMS)},
                    "model": {"name": model}, "sac": {"batch_size": 4},
                    "train": {"steps": 36, "learning_starts": 24, "eval_every": 36,
                              "eval_episodes": 1, "device": "cpu", **train_over}})


# -- the SetTransformer --------------------------------------------------------------------
def _clouds(b=3, k=3, n=20, valid=14, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, k, n, 6, generator=g) + 0.1
    x[:, :, valid:] = 0  # padding rows
    return x


def test_set_transformer_is_registered_for_points():
    assert ENCODERS["points"] is SetTransformerEncoder
    enc = make_encoder("points", (3, 20, 6), 64)
    assert enc(_clouds()).shape == (3, 64)


def test_set_transformer_is_permutation_invariant():
    torch.manual_seed(0)
    enc = SetTransformerEncoder((3, 20, 6), 32)
    x = _clouds()
    y = enc(x)
    perm = torch.randperm(20)
    torch.testing.assert_close(enc(x[:, :, perm]), y, atol=1e-5, rtol=1e-5)
    # and per frame: shuffling one frame's points only
    x2 = x.clone()
    x2[:, 1] = x[:, 1, torch.randperm(20)]
    torch.testing.assert_close(enc(x2), y, atol=1e-5, rtol=1e-5)


def test_set_transformer_ignores_padding():
    torch.manual_seed(0)
    enc = SetTransformerEncoder((3, 20, 6), 32)
    x = _clouds(valid=14)
    y = enc(x)
    shorter = SetTransformerEncoder((3, 14, 6), 32)
    shorter.load_state_dict(enc.state_dict())  # the weights do not depend on N
    torch.testing.assert_close(shorter(x[:, :, :14].contiguous()), y, atol=1e-5, rtol=1e-5)
    longer = torch.cat([x, torch.zeros(3, 3, 30, 6)], dim=2)  # more padding
    torch.testing.assert_close(enc(longer), y, atol=1e-5, rtol=1e-5)
    empty = torch.zeros(2, 3, 20, 6)  # e.g. the failure corruption: no point at all
    assert torch.isfinite(enc(empty)).all()
    y.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in enc.parameters() if p.grad is not None)


def _fill(env, rb: FrameReplay, steps: int) -> dict:
    """``steps`` random transitions of one episode into ``rb``; the last observation."""
    obs, info = env.reset(seed=0)
    rb.start_episode(obs, info["state"])
    for _ in range(steps):
        a = env.action_space.sample()
        obs, r, term, trunc, info = env.step(a)
        rb.add(a, r, term, obs, info["state"])
    return obs


# -- replay -----------------------------------------------------------------------------------
def test_replay_stores_points_in_float16_and_bounded():
    env = make_task("fetch/Slide-v4", PARAMS)
    rb = FrameReplay(64, env.observation_space, 4, env.unwrapped.state_dim,
                     np.random.default_rng(0))
    assert rb.frames["points"].dtype == np.float16 and rb.frames["rgb"].dtype == np.uint8
    obs = _fill(env, rb, 10)
    b = rb.sample(4)
    assert b["obs"]["points"].shape == (4, 3, 16, 6) and b["obs"]["points"].dtype == np.float32
    stored = rb.frames["points"][10].astype(np.float32)
    np.testing.assert_allclose(stored, obs["points"][-1], atol=2e-3)  # 1 mm at 2 m
    assert np.array_equal(valid_rows(stored), valid_rows(obs["points"][-1]))
    # one frame per modality: 24x24 rgb + depth + 16 float16 points + action/state/flags
    assert rb.bytes_per_transition == 3 * 576 + 576 + 16 * 6 * 2 + 4 * 4 + 4 + 4 + 28 * 4 + 8 + 1
    env.close()


# -- every model, every family, the three modalities ---------------------------------------
@pytest.fixture(scope="module")
def filled():
    cfg = _cfg()
    env = make_env(cfg.task)
    rb = FrameReplay(40, env.observation_space, 4, env.unwrapped.state_dim,
                     np.random.default_rng(0))
    _fill(env, rb, 12)
    yield env, rb
    env.close()


@pytest.mark.parametrize("model", MODELS.names())
def test_every_model_updates_on_fetch(model, filled):
    env, rb = filled
    cfg = _cfg(model)
    agent = build_agent(cfg, env, torch.device("cpu"))
    assert isinstance(agent.model.encoders["points"], SetTransformerEncoder)
    logs = agent.update(batch_to_torch(rb.sample(4), agent.device))
    assert all(torch.isfinite(v).all() for v in logs.values())


def test_every_family_on_the_three_modalities(filled):
    """Each family on each modality it applies to (Fetch parameters), skipped elsewhere."""
    env, _ = filled
    obs, info = env.reset(seed=1)
    kinds = env.get_wrapper_attr("modality_kinds")
    from mmbench.corruptions.bank import HallucinationBank
    bank = HallucinationBank(capacity=32).warmup(make_task("fetch/Slide-v4", PARAMS), 2, 0, 5)
    applied = {}
    for entry in CORRUPTIONS:
        p = params_for("fetch", entry.name)
        for key, kind in kinds.items():
            if not entry.obj.applies_to(kind):
                continue
            sp = env.observation_space[key]
            ctx = Context(kind=kind, low=sp.low, high=sp.high, key=key, bank=bank,
                          background=info["background"].get(key), extra={"episode": 0})
            y = entry.obj(obs[key], p, np.random.default_rng(0), ctx)
            assert y.shape == obs[key].shape and y.dtype == obs[key].dtype
            applied.setdefault(entry.name, []).append(key)
    assert applied["texture"] == ["rgb"] and applied["patches"] == ["rgb", "depth"]
    assert applied["gaussian"] == ["rgb", "depth", "points"]
    assert params_for("fetch", "salt_pepper")["ratio"] == 0.8
    assert params_for("fetch", "patches")["area"] == 0.5
    assert params_for("fetch", "gaussian")["sigma_points"] == 0.03


def test_point_noise_keeps_padding():
    x = np.zeros((3, 10, 6), np.float32)
    x[:, :6, :3] = [1.2, 0.7, 0.45]
    x[:, :6, 3:] = 0.5
    low = np.array([0, 0, 0, 0, 0, 0], np.float32)
    high = np.array([1.6, 1.1, 0.9, 1, 1, 1], np.float32)
    for fam in ("gaussian", "salt_pepper"):
        y = CORRUPTIONS.get(fam)(x, params_for("fetch", fam), np.random.default_rng(0),
                                 Context(kind="points", low=low, high=high))
        assert not y[:, 6:].any(), fam  # padding stays padding
        assert not np.array_equal(y[:, :6], x[:, :6])


def test_targeted_corruption_hits_only_that_modality():
    env = CorruptionWrapper(make_task("fetch/Slide-v4", PARAMS), "failure", 1.0, 1,
                            params=params_for("fetch", "failure"), modality="depth")
    env.reset(seed=0)
    for _ in range(4):
        obs, *_ = env.step(env.action_space.sample())
        assert not obs["depth"].any() and obs["rgb"].any() and obs["points"].any()
    assert env.counts == {"rgb": 0, "depth": 4, "points": 0}
    with pytest.raises(ValueError, match="valid choices: any, rgb, depth, points"):
        CorruptionWrapper(env.env, "failure", 1.0, 1, modality="sound")
    with pytest.raises(ValueError, match="does not apply"):
        CorruptionWrapper(env.env, "texture", 1.0, 1, modality="points")
    env.close()


# -- a tiny MetricMM run, a mods-2 evaluation, the CLI ----------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return train(_cfg(), out, progress=False)


def test_tiny_metricmm_run_then_mods2_evaluation(run_dir, tmp_path):
    assert run_dir.name == run_id(_cfg())
    meta = json.loads((run_dir / "config.json").read_text())
    assert meta["modalities"] == {"rgb": "rgb", "depth": "depth", "points": "points"}
    df = Evaluator(run_dir, "final", results=tmp_path / "res").evaluate(
        Cell("gaussian", mods=2, levels=(0.0, 1.0), episodes=2))
    assert len(df) == 4 and (df["modality"] == "any").all()
    hit = df[df.level == 1.0]["corrupted_steps"].map(json.loads)
    assert all(sum(c.values()) == 2 * 12 for c in hit)  # two modalities every step but the first
    rows = read_results(tmp_path / "res")
    assert json.loads(rows["task_params"].iloc[0])["points"] == 16
    assert json.loads(rows["task_params"].iloc[0])["crop"]


def test_cli_modality_targets_and_writes_the_column(run_dir, tmp_path):
    res = runner.invoke(app, ["evaluate", str(run_dir), "--corruption", "failure",
                              "--modality", "points", "--levels", "1", "--episodes", "1",
                              "--checkpoint", "final", "--results", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    df = pd.read_parquet(next((tmp_path / "r").glob("*onpoints*.parquet")))
    assert (df["modality"] == "points").all()
    counts = json.loads(df["corrupted_steps"].iloc[0])
    assert counts["points"] == 12 and counts["rgb"] == counts["depth"] == 0


def _refused(args, tmp_path, *needles):
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    for n in needles:
        assert n in lines[0], lines[0]
    assert not (tmp_path / "none").exists()


def test_cli_modality_refuses_a_name_the_task_lacks(run_dir, tmp_path):
    _refused(["evaluate", str(run_dir), "--corruption", "failure", "--modality", "sound",
              "--results", str(tmp_path / "none")], tmp_path,
             "sound", "any, rgb, depth, points")


def test_cli_texture_at_mods_2_is_refused_with_the_reason(run_dir, tmp_path):
    _refused(["evaluate", str(run_dir), "--corruption", "texture", "--mods", "2",
              "--results", str(tmp_path / "none")], tmp_path, "applies only to rgb")


# -- the suites ---------------------------------------------------------------------------------
def test_fetch_suite_has_the_paper_cells():
    from pathlib import Path

    from mmbench.suite import load_suite, plan_suite

    s = load_suite(Path("suites/fetch.toml"))
    assert len(s.runs) == 2 * 7 * 5
    assert {r.task.params["points"] for r in s.runs} == {1024}
    plan = plan_suite(s)
    first = plan.train[0]
    cells = {(u.corruption, u.mods, u.persist, u.modality) for u in plan.cells
             if u.run is first}
    fams = ["gaussian", "salt_pepper", "patches", "puzzle", "hallucination", "failure"]
    for f in fams:
        assert (f, 1, 1, "any") in cells and (f, 2, 1, "any") in cells
    assert ("texture", 1, 1, "any") in cells and ("texture", 2, 1, "any") not in cells
    assert {("failure", 1, 3, "any"), ("failure", 1, 10, "any")} <= cells
    assert {("failure", 1, 1, m) for m in ("rgb", "depth", "points")} <= cells
    assert len(cells) == 6 * 2 + 1 + 2 + 3
    smoke = load_suite(Path("suites/fetch-smoke.toml"))
    assert smoke.runs[0].task.params == {"image_size": 32, "quality": "fast",
                                               "points": 64}
    assert smoke.grids[0].mods == [1, 2]
