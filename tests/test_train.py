"""Run folders: resume after an interruption, refuse another config, reproduce from a seed."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

import mmbench.train as T
from mmbench.config import config_hash, typed
from mmbench.resolve import override, resolve


def _cfg(**train):
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 50}},
                    "model": {"name": "concat"}, "sac": {"batch_size": 16},
                    "train": {"steps": 300, "learning_starts": 60, "eval_every": 100,
                              "eval_episodes": 1, "device": "cpu", **train}})


def _equal(a, b) -> bool:
    """Deep equality of snapshots: tensors and arrays bit for bit, NaN equal to NaN."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def _final_state(monkeypatch, cfg, out, crash_after_snapshots: int = 0):
    """Train, optionally crash right after the n-th snapshot, rerun; return the trainer's
    snapshot taken just before it finished."""
    seen = {}
    real_finish, real_end = T.Trainer.finish, T.Trainer.end_of_episodes
    crashes = {"left": crash_after_snapshots}

    def finish(self):
        seen["state"] = self.snapshot()
        real_finish(self)

    def end_of_episode(self, validate):
        row = real_end(self, validate)
        if self.resume_path.exists() and crashes["left"] > 0:
            crashes["left"] -= 1
            if crashes["left"] == 0:
                raise KeyboardInterrupt
        return row

    monkeypatch.setattr(T.Trainer, "finish", finish)
    monkeypatch.setattr(T.Trainer, "end_of_episodes", end_of_episode)
    if crash_after_snapshots:
        with pytest.raises(KeyboardInterrupt):
            T.train(cfg, out, progress=False)
        run = out / T.run_id(cfg)
        assert (run / "resume.pt").exists() and not (run / "checkpoint_final.pt").exists()
        assert T.run_status(run, cfg) == "resume"
        snap = torch.load(run / "resume.pt", weights_only=False)
        assert tuple(snap) == T.Trainer.keys_to_save and 0 < snap["step"] < cfg.train.steps
    T.train(cfg, out, progress=False)
    return seen["state"]


@pytest.mark.parametrize("model,envs", [("concat", 1), ("amdf", 1), ("concat", 2)])
def test_interrupted_run_ends_exactly_as_an_uninterrupted_one(tmp_path, monkeypatch, model,
                                                              envs):
    # amdf: a recurrent model, its state carried in collection. 25-step episodes and a
    # snapshot every 50 steps: the crash comes at the second episode end after the first
    # snapshot (step 75 with one env, 100 with two), after updates (from step 60); the
    # rerun resumes from step 50 and goes past the crash to the end (100 steps, 150)
    cfg = override(_cfg(envs=envs, steps=50 + 50 * envs, eval_every=50),
                   {"model": {"name": model}, "task": {"params": {"max_steps": 25}}})
    whole = _final_state(monkeypatch, cfg, tmp_path / "whole")
    cut = _final_state(monkeypatch, cfg, tmp_path / "cut", crash_after_snapshots=2)
    assert set(whole) == set(T.Trainer.keys_to_save)
    for key in T.Trainer.keys_to_save:  # weights, optimisers, replay, generators, log
        assert _equal(whole[key], cut[key]), f"{key} differs after resuming"
    for name in ("final", "best"):
        a = torch.load(tmp_path / "whole" / T.run_id(cfg) / f"checkpoint_{name}.pt",
                       weights_only=False)
        b = torch.load(tmp_path / "cut" / T.run_id(cfg) / f"checkpoint_{name}.pt",
                       weights_only=False)
        assert _equal(a, b), name
    la = pd.read_csv(tmp_path / "whole" / T.run_id(cfg) / "log.csv")
    lb = pd.read_csv(tmp_path / "cut" / T.run_id(cfg) / "log.csv")
    pd.testing.assert_frame_equal(la, lb)
    assert la["episode"].tolist() == list(range(len(la)))
    assert la["step"].iloc[-1] == cfg.train.steps
    assert not (tmp_path / "cut" / T.run_id(cfg) / "resume.pt").exists()
    assert not list((tmp_path / "cut" / T.run_id(cfg)).glob("*.tmp"))


def test_best_checkpoint_holds_the_weights_of_the_best_validation(tmp_path, monkeypatch):
    cfg = _cfg(eval_every=50)
    seen = []
    real = T.Trainer.validate

    def validate(self):
        ret = real(self)
        seen.append((self.step, ret, {k: v.clone() for k, v in self.agent.state_dict().items()}))
        return ret

    monkeypatch.setattr(T.Trainer, "validate", validate)
    run = T.train(cfg, tmp_path, progress=False)
    returns = [r for _, r, _ in seen]
    assert len(seen) >= 5 and len(set(returns)) > 1
    i = int(np.argmax(returns))  # the first of equal maxima: a later tie does not replace it
    best = torch.load(run / "checkpoint_best.pt", weights_only=False)
    assert best["clean_return"] == returns[i] == max(returns)
    assert best["step"] == seen[i][0]
    assert _equal(best["agent"], seen[i][2])
    final = torch.load(run / "checkpoint_final.pt", weights_only=False)
    assert final["step"] == 300 and _equal(final["agent"], seen[-1][2])
    log = pd.read_csv(run / "log.csv")
    assert log["eval_return"].dropna().tolist() == pytest.approx(returns)


def test_finished_run_is_skipped_and_other_config_refused(tmp_path):
    run = T.train(_cfg(steps=100), tmp_path, progress=False)
    mtime = (run / "checkpoint_final.pt").stat().st_mtime
    assert T.train(_cfg(steps=100), tmp_path, progress=False) == run
    assert (run / "checkpoint_final.pt").stat().st_mtime == mtime
    with pytest.raises(ValueError, match="another config .*: train.steps 100 there, 200 here"):
        T.train(_cfg(steps=200), tmp_path, progress=False)
    meta = json.loads((run / "config.json").read_text())
    assert meta["config_hash"] == config_hash(_cfg(steps=100))
    # thread count is how fast, not what: same hash
    assert config_hash(_cfg(steps=100, threads=1)) == config_hash(_cfg(steps=100))


def test_a_refusal_names_what_differs_as_for_a_run_made_before_the_levers(tmp_path):
    """A default run folder made before fused Adam and next_no_grad became the defaults
    (its config.json records them off) is refused with those two keys named."""
    old = resolve({"train": {"adam": "foreach", "next_no_grad": False}})
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": old.raw, "config_hash":
                                                  config_hash(old)}))
    assert T.run_status(run, old) == "resume"
    with pytest.raises(ValueError) as e:
        T.run_status(run, resolve({}))
    assert str(e.value) == (
        f"run folder {run} holds a run with another config (hash {config_hash(old)} != "
        f"{config_hash(resolve({}))}: train.adam 'foreach' there, 'fused' here; "
        f"train.next_no_grad False there, True here); use another --out")
    # a run older still, made before the keys existed, is named by the values it ran with
    older = old.raw
    del older["train"]["adam"], older["train"]["next_no_grad"]
    (run / "config.json").write_text(json.dumps({"config": older,
                                                  "config_hash": config_hash(typed(older))}))
    assert config_hash(typed(older)) == config_hash(old)
    with pytest.raises(ValueError, match="train.adam 'foreach' there, 'fused' here"):
        T.run_status(run, resolve({}))


def test_same_seed_same_weights(tmp_path):
    a = T.train(_cfg(steps=120), tmp_path / "a", progress=False)
    b = T.train(_cfg(steps=120), tmp_path / "b", progress=False)
    wa = torch.load(a / "checkpoint_final.pt", weights_only=False)["agent"]
    wb = torch.load(b / "checkpoint_final.pt", weights_only=False)["agent"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    la, lb = pd.read_csv(a / "log.csv"), pd.read_csv(b / "log.csv")
    pd.testing.assert_frame_equal(la, lb)


def test_env_copies_side_by_side_make_the_same_updates_per_transition(tmp_path, monkeypatch):
    from mmbench.sac import SAC

    counts = {}
    real = SAC.update

    for n in (1, 2):
        calls = []

        def update(self, batch, calls=calls):
            calls.append(batch.action.shape[0])
            return real(self, batch)

        monkeypatch.setattr(SAC, "update", update)
        run = T.train(_cfg(envs=n, steps=200), tmp_path / f"n{n}", progress=False)
        counts[n] = calls
        log = pd.read_csv(run / "log.csv")
        assert log["step"].iloc[-1] == 200 and len(log) == 4  # 50-step episodes
        assert log["step"].tolist() == ([50, 100, 150, 200] if n == 1 else [100, 100, 200, 200])
        snap_replays = [len(r) for r in T.Trainer(_cfg(envs=n), tmp_path / "x").replays]
        assert len(snap_replays) == n
    assert len(counts[1]) == len(counts[2]) == 200 - 60 + 1
    assert set(counts[1]) == set(counts[2]) == {16}  # the batch size, drawn from both streams
