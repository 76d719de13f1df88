"""A tiny run's exact results, pinned: a refactor that changes any number fails here.

The digests cover every tensor of both checkpoints, the numeric columns of the training
log and every return of an evaluation cell (gaussian, two levels, two episodes). They
must not move unless a change is meant to alter results (then say so in the changelog
and record the new digests with ``python tests/test_pinned.py``).

Float results are exact per machine, not across machines: oneDNN, MKL and ATen pick their
kernels by the CPU's instruction set (AVX2 and AVX-512 round differently), so the same
seed gives other numbers on an AMD EPYC with AVX2 than on an Intel Xeon with AVX-512.
Each digest set is therefore recorded with the machine's ``numerics_fingerprint`` (a
hash of a small convolution, matrix product and Adam step) and checked on the machines
that share it; a machine of a numerics not yet recorded skips, naming its fingerprint.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from mmbench.evaluate import Cell, Evaluator
from mmbench.resolve import resolve
from mmbench.train import train

#: the update's levers the digests were recorded with (the defaults before 2026-12-17),
#: set here so that a change of default leaves every machine's digests valid
PINNED_LEVERS = {"adam": "foreach", "next_no_grad": False}

#: the pinned runs: (model, critic input)
RUNS = [("metricmm", "state"), ("amdf", "state"), ("concat", "latent")]

#: numerics fingerprint -> (model, critic input) -> digests. The first set was recorded
#: (2026-12-13) on an Intel Xeon with AVX-512 and AMX before fingerprints existed, so it
#: is matched by its digests alone; the keyed sets fail the test when they move.
PINNED: dict[str, dict[tuple[str, str], dict[str, str]]] = {
    "unrecorded (Intel Xeon, AVX-512 + AMX, torch 2.13.0)": {
        ("metricmm", "state"): {"checkpoint_final": "008975c4a01f52db",
                                "checkpoint_best": "e03371ff9bb222a0",
                                "log": "42b519f0a2c7ea87", "cell": "241743185097142d"},
        ("amdf", "state"): {"checkpoint_final": "e621151b2816f970",
                            "checkpoint_best": "d27a247443ef6be4",
                            "log": "bbabc50a3c3bc9a7", "cell": "2d5e75f60bfd59cf"},
        ("concat", "latent"): {"checkpoint_final": "855b9e93bff1fad3",
                               "checkpoint_best": "8864cff9ef124976",
                               "log": "ca886acbb57de8c8", "cell": "f1f847e3f213f140"},
    },
    "5880bd654306d29c": {  # AMD EPYC, AVX2, torch 2.13.0 (2026-12-17)
        ("metricmm", "state"): {"checkpoint_final": "5a1fba187eb1a36c",
                                "checkpoint_best": "bd039cd648b9599a",
                                "log": "ce797051b840997e", "cell": "b046f7b02a0c4490"},
        ("amdf", "state"): {"checkpoint_final": "5ab3b82e962df7f6",
                            "checkpoint_best": "d4f827af9d848fd7",
                            "log": "3322b152acb0432a", "cell": "a16f449e6124558f"},
        ("concat", "latent"): {"checkpoint_final": "bc850a46d80b467c",
                               "checkpoint_best": "eebe10b8e45e423a",
                               "log": "ce8fc380e8976470", "cell": "e95b677543e4dcb0"},
    },
}


def numerics_fingerprint() -> str:
    """A hash of what a small convolution (channels-last, forward and backward), matrix
    product and Adam step give on fixed inputs, with torch's version and the CPU's
    instruction set: machines that agree here round the pinned runs alike."""
    g = torch.Generator().manual_seed(0)
    conv = torch.nn.Conv2d(9, 32, 4, 2)
    lin = torch.nn.Linear(65, 256)
    with torch.no_grad():
        for p in (*conv.parameters(), *lin.parameters()):
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    x = torch.randn(8, 9, 24, 24, generator=g).contiguous(memory_format=torch.channels_last)
    v = torch.randn(16, 65, generator=g)
    loss = conv(x).relu().square().mean() + torch.tanh(lin(v)).exp().mean()
    loss.backward()
    opt = torch.optim.Adam([*conv.parameters(), *lin.parameters()], lr=1e-3, foreach=True)
    opt.step()
    h = hashlib.sha256(f"{torch.__version__} {torch.backends.cpu.get_cpu_capability()}"
                       .encode())
    for t in (loss.detach(), *conv.parameters(), *lin.parameters()):
        h.update(t.detach().contiguous().reshape(-1).numpy().tobytes())
    return h.hexdigest()[:16]


def _cfg(model: str, critic: str) -> dict:
    return resolve({"task": {"params": {"image_size": 24, "max_steps": 50}},
                    "model": {"name": model},
                    "sac": {"batch_size": 16, "critic_input": critic},
                    "train": {"steps": 250, "learning_starts": 60, "eval_every": 100,
                              "eval_episodes": 2, "device": "cpu", **PINNED_LEVERS}})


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
    # batch 2: the cell's two levels one after the other, as the digests were recorded (the
    # default batch now plays them side by side, a wider forward that rounds otherwise;
    # tests/test_levels_together.py checks that path against this one)
    cell = Evaluator(run, batch=2, results=root / "results").evaluate(
        Cell("gaussian", 1, (0.0, 0.5), 2))
    cell = cell.sort_values(["level", "episode"])
    out["cell"] = _digest_frame(cell, ["level", "episode", "return", "length",
                                       "corrupted_rate"])
    return out


def test_config_hashes_of_existing_run_folders_do_not_move():
    """Run folders are keyed by this hash: a new config key must not change it at its
    default, or every existing run would be refused as "another config"."""
    from mmbench.config import config_hash
    old_defaults = {"train": dict(PINNED_LEVERS)}  # what a run before 2026-12-17 computed
    assert config_hash(resolve(old_defaults)) == "c1576f997756"
    assert config_hash(resolve({"model": {"name": "concat"},
                                "train": {"steps": 5, **PINNED_LEVERS}})) == "50cfa3faf12f"
    # the defaults since: fused Adam, next_obs without autograd (they compute otherwise, to
    # rounding, so they hash otherwise)
    assert config_hash(resolve({})) == "bc47d4ce8912"


def test_the_numerics_fingerprint_is_stable_and_sees_the_inputs(monkeypatch):
    """Two calls agree (it can key digests), and it moves when the computation does."""
    fp = numerics_fingerprint()
    assert fp == numerics_fingerprint() and len(fp) == 16
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "another ISA")
    assert numerics_fingerprint() != fp


def test_tiny_runs_give_the_pinned_numbers(tmp_path):
    fp = numerics_fingerprint()
    got = {run: digests(*run, tmp_path / "-".join(run)) for run in RUNS}
    if fp in PINNED:
        for (model, critic), want in PINNED[fp].items():
            assert got[model, critic] == want, (
                f"{model} (critic {critic}): results changed: {got[model, critic]}")
        return
    if any(got == pinned for pinned in PINNED.values()):
        return  # the machine of a set recorded before fingerprints: its numbers hold
    pytest.skip(f"no pinned numbers for this machine's numerics (fingerprint {fp}, "
                f"{torch.backends.cpu.get_cpu_capability()}); record them with "
                "`python tests/test_pinned.py`")


if __name__ == "__main__":  # record: python tests/test_pinned.py
    import tempfile

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        fp = numerics_fingerprint()
        print(f"    {fp!r}: {{  # {torch.backends.cpu.get_cpu_capability()}")
        for m, c in RUNS:
            print(f"        {(m, c)!r}: {digests(m, c, Path(d) / f'{m}-{c}')!r},")
        print("    },")
