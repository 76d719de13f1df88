"""Run folders: resume after an interruption, refuse another config, reproduce from a seed."""

import json

import pandas as pd
import pytest
import torch

import mmbench.train as T
from mmbench.config import config_hash, resolve


def _cfg(**train):
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 50}},
                    "model": {"name": "concat"}, "sac": {"batch_size": 16},
                    "train": {"steps": 300, "learning_starts": 60, "eval_every": 100,
                              "eval_episodes": 1, "device": "cpu", **train}})


def test_interrupted_run_resumes_where_it_stopped(tmp_path, monkeypatch):
    real = T._save_resume
    calls = {"n": 0}

    def crash_after_first(*args, **kw):
        real(*args, **kw)
        calls["n"] += 1
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "_save_resume", crash_after_first)
    with pytest.raises(KeyboardInterrupt):
        T.train(_cfg(), tmp_path, progress=False)
    run = tmp_path / T.run_id(_cfg())
    assert (run / "resume.pt").exists() and not (run / "checkpoint_final.pt").exists()
    assert T.run_status(run, _cfg()) == "resume"
    monkeypatch.setattr(T, "_save_resume", real)
    T.train(_cfg(), tmp_path, progress=False)
    log = pd.read_csv(run / "log.csv")
    assert log["step"].is_monotonic_increasing and log["step"].iloc[-1] == 300
    assert log["episode"].tolist() == list(range(len(log)))
    assert not (run / "resume.pt").exists() and T.run_status(run, _cfg()) == "finished"


def test_finished_run_is_skipped_and_other_config_refused(tmp_path):
    run = T.train(_cfg(steps=100), tmp_path, progress=False)
    mtime = (run / "checkpoint_final.pt").stat().st_mtime
    assert T.train(_cfg(steps=100), tmp_path, progress=False) == run
    assert (run / "checkpoint_final.pt").stat().st_mtime == mtime
    with pytest.raises(ValueError, match="another config"):
        T.train(_cfg(steps=200), tmp_path, progress=False)
    meta = json.loads((run / "config.json").read_text())
    assert meta["config_hash"] == config_hash(_cfg(steps=100))
    # thread count is how fast, not what: same hash
    assert config_hash(_cfg(steps=100, threads=1)) == config_hash(_cfg(steps=100))


def test_same_seed_same_weights(tmp_path):
    a = T.train(_cfg(steps=120), tmp_path / "a", progress=False)
    b = T.train(_cfg(steps=120), tmp_path / "b", progress=False)
    wa = torch.load(a / "checkpoint_final.pt", weights_only=False)["agent"]
    wb = torch.load(b / "checkpoint_final.pt", weights_only=False)["agent"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    la, lb = pd.read_csv(a / "log.csv"), pd.read_csv(b / "log.csv")
    pd.testing.assert_frame_equal(la, lb)
