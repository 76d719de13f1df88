"""Corruption while training (the paper's Hopper study: baselines trained on noisy
observations): the evaluation schedule and families, applied to what the agent sees while
collecting.

``train.corruption`` in a config (``mmbench.config.TrainCorruptionConfig``): ``family``
("" = off), ``level``, ``mods``, ``persist`` (the same semantics as evaluation) and
``replay`` (``"clean"``: the replay stores the clean frames, the default; ``"corrupted"``:
it stores what the agent saw). Family parameters come from the run's ``corruption``
table, as at evaluation.

Every draw comes from the run's own seed: the stream of an episode is a function of
(run seed, the episode's start seed, step), and the start seed is drawn from the run's
episode generator, which a resumed run restores, so a resumed run meets the same
corruptions as one never interrupted. Validation episodes (the best checkpoint) stay clean.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mmbench.config import Config
from mmbench.corruptions.bank import make_bank
from mmbench.corruptions.params import params_for
from mmbench.corruptions.registry import CORRUPTIONS
from mmbench.protocol import TRAIN_TAG
from mmbench.tasks import task_suite
from mmbench.wrappers import CorruptionWrapper


def run_stream_seed(seed: int) -> int:
    return int(np.random.SeedSequence([TRAIN_TAG, int(seed)]).generate_state(1)[0])


class TrainingCorruption(CorruptionWrapper):
    """A ``CorruptionWrapper`` whose episode key is the episode's start seed (so the
    trainer's loop needs no episode counter) and which, for a replay that keeps clean
    frames, hands the clean observation (the wrapper's ``info["clean"]``) on in
    ``info["clean_obs"]``."""

    def __init__(self, *args: Any, keep_clean: bool = True, **kw: Any):
        super().__init__(*args, **kw)
        self.keep_clean = keep_clean

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        opts = dict(options or {})
        if seed is not None:
            opts.setdefault("episode", int(seed))
        return super().reset(seed=seed, options=opts)

    def _corrupt(self, obs: dict[str, np.ndarray], info: dict[str, Any]):
        obs, info = super()._corrupt(obs, info)
        if self.keep_clean:
            info["clean_obs"] = info["clean"]  # _corrupt already copied info
        return obs, info


def needs_background(cfg: Config) -> bool:
    """Whether the collecting env must render the background mask (``texture``)."""
    fam = cfg.train.corruption.family
    return bool(fam) and CORRUPTIONS.get(fam).needs_background


def wrap_for_training(env: gym.Env, cfg: Config, make_clean) -> gym.Env:
    """``env`` wrapped by the run's training corruption, or ``env`` itself when off.
    ``make_clean()`` builds a fresh clean task (a bank family's warm-up)."""
    tc = cfg.train.corruption
    if not tc.family:
        return env
    params = params_for(task_suite(cfg.task.name), tc.family, dict(cfg.corruption))
    seed = run_stream_seed(cfg.seed)
    fam = CORRUPTIONS.get(tc.family)
    bank = make_bank(make_clean, seed, params) if fam.needs_bank else None
    return TrainingCorruption(env, tc.family, tc.level, tc.mods, tc.persist, params,
                              seed=seed, bank=bank, keep_clean=tc.replay == "clean")


def replay_obs(obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, np.ndarray]:
    """What the replay stores for a step: the clean frames where the training corruption
    kept them (``replay = "clean"``), else what the agent saw."""
    return info.get("clean_obs") or obs
