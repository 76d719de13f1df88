"""Training with noise (``train.corruption``): the agent sees corrupted observations while
collecting, the replay keeps the clean frames unless asked, validation stays clean, the
stream is the run's own (same seed, same corruptions; a resumed run matches one never
interrupted), and a config without it hashes as before."""

import numpy as np
import pytest

import mmbench.train as T
from mmbench.config import config_hash, typed
from mmbench.corruptions.training import TrainingCorruption
from mmbench.resolve import resolve
from tests.test_train import _equal, _final_state


def _cfg(corruption=None, **train):
    tc = {"corruption": corruption} if corruption is not None else {}
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 30}},
                    "model": {"name": "concat"}, "sac": {"batch_size": 8},
                    "train": {"steps": 90, "learning_starts": 40, "eval_every": 60,
                              "eval_episodes": 1, "device": "cpu", **tc, **train}})


def _collect(cfg, tmp_path, n=25):
    """The first ``n`` warm-up steps of the first episode (uniform actions: the same
    trajectory whatever the agent sees): what it saw and the image frames the replay kept."""
    tr = T.Trainer(cfg, tmp_path)
    seen = []
    tr.begin_episodes()
    seen.append(tr.obs[0]["image"][-1].copy())
    for _ in range(n):
        tr.collect_step()
        seen.append(tr.obs[0]["image"][-1].copy())
    kept = tr.replays[0].frames["image"][: n + 1].copy()
    return tr, np.stack(seen), kept


GAUSS = {"family": "gaussian", "level": 1.0, "mods": 2}


def test_the_agent_sees_corruption_and_the_replay_keeps_clean_frames(tmp_path):
    _, clean_seen, clean_kept = _collect(_cfg(), tmp_path / "a")
    tr, seen, kept = _collect(_cfg(GAUSS), tmp_path / "b")
    assert isinstance(tr.envs[0], TrainingCorruption)
    assert not any(isinstance(e, TrainingCorruption) for e in tr.val_envs)  # clean
    assert np.array_equal(seen[0], clean_seen[0])  # the first observation: never
    assert all(not np.array_equal(a, b) for a, b in zip(seen[1:], clean_seen[1:], strict=True))
    assert np.array_equal(kept, clean_kept)  # the replay: the clean frames
    _, _, kept_noisy = _collect(_cfg({**GAUSS, "replay": "corrupted"}), tmp_path / "c")
    assert np.array_equal(kept_noisy[1:], seen[1:]) and not np.array_equal(kept_noisy, kept)


def test_the_stream_is_the_runs_own(tmp_path):
    _, a, _ = _collect(_cfg({**GAUSS, "level": 0.5, "mods": 1}), tmp_path / "a", 20)
    _, b, _ = _collect(_cfg({**GAUSS, "level": 0.5, "mods": 1}), tmp_path / "b", 20)
    assert np.array_equal(a, b)
    other = _cfg({**GAUSS, "level": 0.5, "mods": 1}).with_seed(1)
    _, c, _ = _collect(other, tmp_path / "c", 20)
    assert not np.array_equal(a, c)


def test_resume_with_training_noise_is_exact(monkeypatch, tmp_path):
    cfg = _cfg({"family": "failure", "level": 0.3, "persist": 3}, envs=2)  # two copies
    whole = _final_state(monkeypatch, cfg, tmp_path / "whole")
    resumed = _final_state(monkeypatch, cfg, tmp_path / "resumed", crash_after_snapshots=1)
    assert _equal(whole, resumed)


def test_off_by_default_and_hashed_only_when_on():
    base = _cfg()
    assert base.raw["train"]["corruption"] == {} and not base.train.corruption.family
    raw = {k: v for k, v in base.raw["train"].items() if k != "corruption"}
    assert config_hash(base) == config_hash(typed({**base.raw, "train": raw}))
    assert config_hash(_cfg(GAUSS)) != config_hash(base)


@pytest.mark.parametrize("bad, msg", [
    ({"family": "blur"}, "train.corruption.family: unknown corruption 'blur'; valid"),
    ({"family": "texture", "mods": 2}, "train.corruption.mods: 2: 'texture' can corrupt 1"),
    ({"family": "gaussian", "level": 1.5}, "train.corruption.level: 1.5 must be"),
    ({"family": "gaussian", "replay": "noisy"}, "is not one of clean, corrupted"),
    ({"famly": "gaussian"}, "unknown config key 'train.corruption.famly'"),
])
def test_bad_training_corruption_is_refused_at_resolve(bad, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(")):
        _cfg(bad)
