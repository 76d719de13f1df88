"""Corruption while training (the paper's Hopper study: baselines trained on noisy
observations): the evaluation schedule and families, applied to what the agent sees while
collecting.

``train.corruption`` in a config: ``family`` ("" = off), ``level``, ``mods``, ``persist``
(the same semantics as evaluation) and ``replay`` (``"clean"``: the replay stores the
clean frames, the default; ``"corrupted"``: it stores what the agent saw). Family
parameters come from the run's ``corruption`` table, as at evaluation.

Every draw comes from the run's own seed: the stream of an episode is a function of
(run seed, the episode's start seed, step), and the start seed is drawn from the run's
episode generator, which a resumed run restores, so a resumed run meets the same
corruptions as one never interrupted. Validation episodes (the best checkpoint) stay clean.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mmbench.corruptions.schedule import CorruptionWrapper
from mmbench.protocol import TRAIN_TAG

DEFAULTS: dict[str, Any] = {"family": "", "level": 0.0, "mods": 1, "persist": 1,
                            "replay": "clean"}
REPLAY = ("clean", "corrupted")


def settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The run's ``train.corruption`` with defaults filled, each value checked against the
    family and the task's modalities (one line naming the key and the valid choices)."""
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.tasks import TASKS
    key = "train.corruption"
    tc = {**DEFAULTS, **(cfg["train"].get("corruption") or {})}
    unknown = sorted(set(tc) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"unknown config key '{key}.{unknown[0]}'; valid keys: "
                         f"{', '.join(DEFAULTS)}")
    from mmbench.config import PERSIST_MAX, check_value
    for k in ("family", "replay"):  # a list here would reach a dict lookup (unhashable)
        check_value(f"{key}.{k}", tc[k], str)
    check_value(f"{key}.mods", tc["mods"], int, {"ge": 1, "le": 64})
    check_value(f"{key}.persist", tc["persist"], int, {"ge": 1, "le": PERSIST_MAX})
    check_value(f"{key}.level", tc["level"], float, {"ge": 0, "le": 1})
    if tc["replay"] not in REPLAY:
        raise ValueError(f"{key}.replay: {tc['replay']!r}; valid choices: {', '.join(REPLAY)}")
    if tc["family"]:
        if tc["family"] not in CORRUPTIONS:
            raise ValueError(f"{key}.family: unknown corruption '{tc['family']}'; valid "
                             f"choices: {', '.join(CORRUPTIONS.names())}")
        fam = CORRUPTIONS.get(tc["family"])
        kinds = dict(getattr(TASKS.get(cfg["task"]["name"]), "modality_kinds", {}) or {})
        cands = [m for m, kind in kinds.items() if fam.applies_to(kind)]
        if kinds and tc["mods"] > len(cands):
            raise ValueError(f"{key}.mods: {tc['mods']}: '{tc['family']}' can corrupt "
                             f"{len(cands)} modalit{'y' if len(cands) == 1 else 'ies'} of "
                             f"{cfg['task']['name']} ({', '.join(cands) or 'none'})")
    return tc


def run_stream_seed(seed: int) -> int:
    return int(np.random.SeedSequence([TRAIN_TAG, int(seed)]).generate_state(1)[0])


class TrainingCorruption(CorruptionWrapper):
    """A ``CorruptionWrapper`` whose episode key is the episode's start seed (so the
    trainer's loop needs no episode counter) and which, for a replay that keeps clean
    frames, hands the clean observation on in ``info["clean_obs"]``."""

    def __init__(self, *args: Any, keep_clean: bool = True, **kw: Any):
        super().__init__(*args, **kw)
        self.keep_clean = keep_clean
        self._clean: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        opts = dict(options or {})
        if seed is not None:
            opts.setdefault("episode", int(seed))
        self._clean = None
        obs, info = super().reset(seed=seed, options=opts)
        return obs, self._with_clean(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._with_clean(info)

    def _with_clean(self, info: dict[str, Any]) -> dict[str, Any]:
        if self.keep_clean:
            info["clean_obs"] = self._clean  # _corrupt already copied info
        return info

    def _corrupt(self, obs: dict[str, np.ndarray], info: dict[str, Any]):
        self._clean = obs
        return super()._corrupt(obs, info)


def needs_background(cfg: dict[str, Any]) -> bool:
    """Whether the collecting env must render the background mask (``texture``)."""
    from mmbench.corruptions import CORRUPTIONS
    fam = settings(cfg)["family"]
    return bool(fam) and CORRUPTIONS.get(fam).needs_background


def wrap_for_training(env: gym.Env, cfg: dict[str, Any], make_clean) -> gym.Env:
    """``env`` wrapped by the run's training corruption, or ``env`` itself when off.
    ``make_clean()`` builds a fresh clean task (the hallucination bank's warm-up)."""
    tc = settings(cfg)
    if not tc["family"]:
        return env
    from mmbench.corruptions import make_bank, params_for
    from mmbench.tasks import task_suite
    params = params_for(task_suite(cfg["task"]["name"]), tc["family"],
                        cfg.get("corruption", {}))
    seed = run_stream_seed(int(cfg["seed"]))
    bank = make_bank(make_clean, seed, params) if tc["family"] == "hallucination" else None
    return TrainingCorruption(env, tc["family"], float(tc["level"]), int(tc["mods"]),
                              int(tc["persist"]), params, seed=seed, bank=bank,
                              keep_clean=tc["replay"] == "clean")


def replay_obs(obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, np.ndarray]:
    """What the replay stores for a step: the clean frames where the training corruption
    kept them (``replay = "clean"``), else what the agent saw."""
    return info.get("clean_obs") or obs
