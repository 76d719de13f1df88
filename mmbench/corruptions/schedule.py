"""The per-step corruption schedule, as a wrapper over a frame-stacked task.

Paired streams: every draw (whether a step is corrupted, which modalities, the noise) comes
from a generator seeded by (evaluation seed, episode index, step) alone, so every model
meets the same corruptions on the same episodes. The frame history below this wrapper
stays clean; corruption hits all stacked frames of the current step only.

Semantics of ``level`` and ``persist`` (K): at every step t >= 1 with no event running, an
event starts with probability ``level`` on ``mods`` modalities drawn without replacement;
it lasts K consecutive steps (the starting one included) on those same modalities, with
fresh noise each step, and no other event starts meanwhile. With K = 1 the fraction of
corrupted steps is ``level``; with K > 1 it is level K / (1 - level + level K).

Targeted corruption (``modality``, the paper's modality ablation): the events hit that one
modality only, instead of ``mods`` modalities drawn uniformly among those the family
applies to (the default, ``modality=None``, written ``any`` in the results).

The canary: ``info["clean"]`` carries the step's observation before corruption, so
whoever receives the observation (``run_episodes``) can count the steps whose observation
actually differed from the clean one (``differed_keys``) beside those scheduled, and
``canary_flag`` tells a family that silently did nothing from one whose semantics allow an
unchanged observation now and then.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mmbench.corruptions.base import Context, modality_bounds
from mmbench.corruptions.params import complete
from mmbench.corruptions.registry import CORRUPTIONS
from mmbench.tasks.base import contract

STREAM_TAG = 0xC0DE  # separates the corruption stream from other seeded streams


ANY = "any"  # the results' ``modality`` value of the default, uniformly drawn modalities

#: the fraction of scheduled steps whose observation must differ from the clean one, below
#: which a cell is flagged: a family may legitimately leave an observation as it was (failure
#: on an already-zero frame, salt-and-pepper hitting no element of a short vector or only
#: elements already at their extreme, patches on a black region, puzzle tiles that look
#: alike, a texture on a frame with no background), so the floor is what its semantics allow
#: with a wide margin; a family not named here (a plugin's) gets ``CANARY_FLOOR_DEFAULT``
CANARY_FLOOR: dict[str, float] = {"gaussian": 0.5, "salt_pepper": 0.25, "patches": 0.25,
                                  "puzzle": 0.25, "texture": 0.25, "failure": 0.1,
                                  "hallucination": 0.5}
CANARY_FLOOR_DEFAULT = 0.5


def stream_rng(seed: int, episode: int, step: int) -> np.random.Generator:
    return np.random.default_rng([STREAM_TAG, int(seed), int(episode), int(step)])


def target_candidates(kinds: dict[str, str], family_name: str, modality: str | None,
                      mods: int) -> list[str]:
    """The modalities an event may hit: every one the family applies to, or only
    ``modality``. Refuses, with one line naming the valid choices, a modality the task
    lacks, one the family does not apply to, or ``mods`` other than 1 with a target."""
    cands = CORRUPTIONS.get(family_name).candidates(kinds)
    if modality is None or modality == ANY:
        return cands
    if modality not in kinds:
        raise ValueError(f"--modality '{modality}': the task has no such modality; valid "
                         f"choices: {', '.join([ANY, *kinds])}")
    if modality not in cands:
        raise ValueError(f"--modality '{modality}': '{family_name}' does not apply to "
                         f"{kinds[modality]} modalities; valid choices for it: "
                         f"{', '.join([ANY, *cands])}")
    if mods != 1:
        raise ValueError(f"--modality '{modality}' corrupts that one modality: --mods must "
                         f"be 1, got {mods}")
    return [modality]


def differed_keys(obs: dict[str, np.ndarray], info: dict[str, Any]) -> list[str]:
    """The modalities of ``obs`` that differ from ``info["clean"]`` (none without it). An
    uncorrupted modality is the clean array itself, so only corrupted ones are compared."""
    clean = info.get("clean")
    if clean is None or clean is obs:
        return []
    return [k for k, v in obs.items()
            if v is not clean.get(k) and not np.array_equal(v, clean.get(k))]


def canary_flag(family: str, scheduled: dict[str, int], differed: dict[str, int]) -> bool:
    """Did corruption scheduled on a modality fail to reach the observation (far fewer
    differing steps than ``CANARY_FLOOR`` allows, none at all), or did a modality differ on
    more steps than were scheduled (corruption leaking onto clean steps)?"""
    floor = CANARY_FLOOR.get(family, CANARY_FLOOR_DEFAULT)
    for key in set(scheduled) | set(differed):
        n, d = int(scheduled.get(key, 0)), int(differed.get(key, 0))
        if d > n or (n > 0 and (d == 0 or d < floor * n)):
            return True
    return False


class CorruptionSchedule:
    """Decides, per step, which modalities are corrupted. Pure given (seed, episode)."""

    def __init__(self, candidates: list[str], level: float, mods: int, persist: int = 1):
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"level {level} outside [0, 1]")
        if int(persist) != persist or persist < 1:
            raise ValueError(f"persist must be an integer >= 1, got {persist}")
        if int(mods) != mods or mods < 0:
            raise ValueError(f"mods must be an integer >= 0, got {mods}")
        mods, persist = int(mods), int(persist)
        if mods > len(candidates):
            raise ValueError(f"--mods {mods} but only {len(candidates)} modalities can be "
                             f"corrupted: {', '.join(candidates)}")
        self.candidates, self.level, self.mods, self.persist = candidates, level, mods, persist
        self._active: list[str] = []
        self._left = 0

    def reset(self) -> None:
        self._active, self._left = [], 0

    def draws(self, t: int) -> bool:
        """Does step ``t`` need its random stream? Not at a reset, nor when nothing can be
        corrupted (level 0, the clean column): building the stream costs as much as a
        pendulum step, and skipping it changes no draw (each step has its own stream)."""
        return t > 0 and (self._left > 0 or (self.mods > 0 and self.level > 0.0))

    def step(self, rng: np.random.Generator | None, t: int) -> list[str]:
        """Modalities corrupted at step ``t`` (t = 0 is the reset observation: never);
        ``rng`` may be None where ``draws(t)`` is False."""
        if t == 0:
            return []
        if self._left > 0:
            self._left -= 1
            return self._active
        if self.mods > 0 and self.level > 0.0 and rng.random() < self.level:
            idx = rng.choice(len(self.candidates), size=self.mods, replace=False)
            self._active = [self.candidates[i] for i in sorted(idx)]
            self._left = self.persist - 1
            return self._active
        self._active = []
        return []


class CorruptionWrapper(gym.Wrapper):
    """Apply ``family`` with probability ``level`` per step to ``mods`` modalities.

    ``reset(options={"episode": i})`` names the episode of the paired stream; without it
    episodes are counted from 0. ``info["corrupted"]`` lists the keys corrupted this step,
    ``info["clean"]`` is the step's observation before corruption (the canary's and the
    recorder's reference; the very dict returned when nothing was corrupted) and
    ``self.counts`` the per-episode count of corrupted steps per modality.

    ``params`` should be ``params_for(task_suite(name), family, overrides)``; missing keys
    are filled from the MuJoCo table, unknown ones refused. ``bank`` (required for
    ``hallucination``) gets ``begin_episode(i)`` at reset and ``observe(i, obs)`` with the
    CLEAN observation of every step, before that step is corrupted. ``modality`` (a key of
    the task) restricts every event to that modality (``mods`` must then be 1).
    """

    def __init__(self, env: gym.Env, family: str, level: float, mods: int = 1,
                 persist: int = 1, params: dict[str, Any] | None = None, seed: int = 0,
                 bank: Any = None, modality: str | None = None):
        super().__init__(env)
        self.family = CORRUPTIONS.get(family)
        self.params = complete(family, params)  # missing keys: the MuJoCo table's
        self.seed = int(seed)
        if self.family.needs_bank and bank is None:
            raise ValueError(f"corruption '{family}' needs a bank: CorruptionWrapper(..., "
                             "bank=HallucinationBank().warmup(make_task(name), episodes, seed))")
        self.bank = bank
        kinds = contract(env).modalities
        self.kinds = kinds
        self.modality = modality if modality not in (None, ANY) else None
        candidates = target_candidates(kinds, family, self.modality, mods)
        if not candidates:
            raise ValueError(f"corruption '{family}' applies to none of this task's modalities "
                             f"({', '.join(f'{k}:{v}' for k, v in kinds.items())})")
        self.schedule = CorruptionSchedule(candidates, level, mods, persist)
        # the task's valid range (points: the crop box), else the space's; uniform bounds
        # collapse to scalars: same clipping, far cheaper per step
        self._bounds = {k: modality_bounds(env, k) for k in candidates}
        self.episode = -1
        self.t = 0
        self.counts: dict[str, int] = {k: 0 for k in kinds}

    def set_level(self, level: float) -> None:
        """Reuse the wrapper (and the costly env below it) for another level."""
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"level {level} outside [0, 1]")
        self.schedule.level = float(level)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode = int((options or {}).get("episode", self.episode + 1))
        self.t = 0
        self.schedule.reset()
        self.counts = {k: 0 for k in self.kinds}
        if self.bank is not None and hasattr(self.bank, "begin_episode"):
            self.bank.begin_episode(self.episode)
        return self._corrupt(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        obs, info = self._corrupt(obs, info)
        return obs, reward, terminated, truncated, info

    def _corrupt(self, obs: dict[str, np.ndarray], info: dict[str, Any]):
        clean = obs
        if self.bank is not None and hasattr(self.bank, "observe"):
            self.bank.observe(self.episode, obs)
        rng = (stream_rng(self.seed, self.episode, self.t) if self.schedule.draws(self.t)
               else None)
        keys = self.schedule.step(rng, self.t)
        if keys:
            obs = self.apply(obs, info, keys, rng)
            for key in keys:
                self.counts[key] += 1
        info = dict(info)
        info["corrupted"] = list(keys)
        info["clean"] = clean
        return obs, info

    def apply(self, obs: dict[str, np.ndarray], info: dict[str, Any], keys: list[str],
              rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A copy of ``obs`` with the family applied to ``keys`` in turn (one ``rng``, drawn
        from in that order), each within its modality's bounds: the one family call of the
        random schedule and of the adversaries (``mmbench.adversary``). Counts nothing."""
        obs = dict(obs)
        for key in keys:
            obs[key] = self.family(obs[key], self.params, rng, self.context(key, info))
        return obs

    def context(self, key: str, info: dict[str, Any]) -> Context:
        """What the family is told of modality ``key`` at this step: its kind, its valid
        range, its background mask, the bank."""
        low, high = self._bounds[key]
        return Context(kind=self.kinds[key], low=low, high=high,
                       background=info.get("background", {}).get(key), bank=self.bank,
                       key=key, extra={"episode": self.episode})
