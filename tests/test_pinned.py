"""A tiny run's exact results, pinned: a refactor that changes any number fails here.

The digests cover every tensor of both checkpoints, the numeric columns of the training
log and every return of an evaluation cell (gaussian, two levels, two episodes). They
were recorded on this project's CPU machine before the trainer and SAC were reshaped and
must not move unless a change is meant to alter results (then say so in the changelog
and record the new digests with ``python tests/test_pinned.py``).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from mmbench.config import resolve
from mmbench.evaluate import evaluate_run
from mmbench.train import train

PINNED = {  # (model, critic input): digests
    ("metricmm", "state"): {"checkpoint_final": "008975c4a01f52db",
                            "checkpoint_best": "e03371ff9bb222a0",
                            "log": "42b519f0a2c7ea87", "cell": "241743185097142d"},
    ("amdf", "state"): {"checkpoint_final": "e621151b2816f970",
                        "checkpoint_best": "d27a247443ef6be4",
                        "log": "bbabc50a3c3bc9a7", "cell": "2d5e75f60bfd59cf"},
    ("concat", "latent"): {"checkpoint_final": "855b9e93bff1fad3",
                           "checkpoint_best": "8864cff9ef124976",
                           "log": "ca886acbb57de8c8", "cell": "f1f847e3f213f140"},
}


def _cfg(model: str, critic: str) -> dict:
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 50}},
                    "model": {"name": model},
                    "sac": {"batch_size": 16, "critic_input": critic},
                    "train": {"steps": 250, "learning_starts": 60, "eval_every": 100,
                              "eval_episodes": 2, "device": "cpu"}})


def _digest_state(sd: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(sd):
        v = sd[k]
        h.update(k.encode())
        if isinstance(v, torch.Tensor):
            h.update(v.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
        else:
            h.update(repr(v).encode())
    return h.hexdigest()[:16]


def _digest_frame(df: pd.DataFrame, cols: list[str]) -> str:
    h = hashlib.sha256()
    for c in cols:
        h.update(c.encode())
        h.update(np.ascontiguousarray(df[c].to_numpy(np.float64)).tobytes())
    return h.hexdigest()[:16]


def digests(model: str, critic: str, root: Path) -> dict[str, str]:
    run = train(_cfg(model, critic), root / "runs", progress=False)
    out = {name: _digest_state(torch.load(run / f"{name}.pt", weights_only=False)["agent"])
           for name in ("checkpoint_final", "checkpoint_best")}
    log = pd.read_csv(run / "log.csv")
    out["log"] = _digest_frame(log, ["step", "episode", "episode_return", "episode_length",
                                     "eval_return", "critic_loss", "actor_loss", "alpha"])
    cell = evaluate_run(run, "gaussian", 1, [0.0, 0.5], 2, results=root / "results")
    cell = cell.sort_values(["level", "episode"])
    out["cell"] = _digest_frame(cell, ["level", "episode", "return", "length",
                                       "corrupted_rate"])
    return out


def test_config_hashes_of_existing_run_folders_do_not_move():
    """Run folders are keyed by this hash: a new config key must not change it at its
    default, or every existing run would be refused as "another config"."""
    from mmbench.config import config_hash
    assert config_hash(resolve({})) == "c1576f997756"
    assert config_hash(resolve({"model": {"name": "concat"}, "train": {"steps": 5}})) == \
        "50cfa3faf12f"


def test_tiny_runs_give_the_pinned_numbers(tmp_path):
    for (model, critic), want in PINNED.items():
        got = digests(model, critic, tmp_path / f"{model}-{critic}")
        assert got == want, f"{model} (critic {critic}): results changed: {got}"


if __name__ == "__main__":  # record: python tests/test_pinned.py
    import tempfile

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        for m, c in PINNED:
            print(m, c, digests(m, c, Path(d) / f"{m}-{c}"), file=sys.stdout)
