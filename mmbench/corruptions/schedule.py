"""The per-step corruption schedule, as a wrapper over a frame-stacked task.

Paired streams: every draw (whether a step is corrupted, which modalities, the noise) comes
from a generator seeded by (evaluation seed, episode index, step) alone, so every model
meets the same corruptions on the same episodes. The frame history below this wrapper
stays clean; corruption hits all stacked frames of the current step only.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mmbench.corruptions import CORRUPTIONS
from mmbench.corruptions.base import Context

STREAM_TAG = 0xC0DE  # separates the corruption stream from other seeded streams


def stream_rng(seed: int, episode: int, step: int) -> np.random.Generator:
    return np.random.default_rng([STREAM_TAG, int(seed), int(episode), int(step)])


class CorruptionSchedule:
    """Decides, per step, which modalities are corrupted. Pure given (seed, episode)."""

    def __init__(self, candidates: list[str], level: float, mods: int, persist: int = 1):
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"level {level} outside [0, 1]")
        if mods > len(candidates):
            raise ValueError(f"--mods {mods} but only {len(candidates)} modalities can be "
                             f"corrupted: {', '.join(candidates)}")
        self.candidates, self.level, self.mods, self.persist = candidates, level, mods, persist
        self._active: list[str] = []
        self._left = 0

    def reset(self) -> None:
        self._active, self._left = [], 0

    def step(self, rng: np.random.Generator, t: int) -> list[str]:
        """Modalities corrupted at step ``t`` (t = 0 is the reset observation: never)."""
        if t == 0:
            return []
        if self._left > 0:
            self._left -= 1
            return self._active
        if self.mods > 0 and rng.random() < self.level:
            idx = rng.choice(len(self.candidates), size=self.mods, replace=False)
            self._active = [self.candidates[i] for i in sorted(idx)]
            self._left = self.persist - 1
            return self._active
        self._active = []
        return []


class CorruptionWrapper(gym.Wrapper):
    """Apply ``family`` with probability ``level`` per step to ``mods`` modalities.

    ``reset(options={"episode": i})`` names the episode of the paired stream; without it
    episodes are counted from 0. ``info["corrupted"]`` lists the keys corrupted this step
    and ``self.counts`` the per-episode count of corrupted steps per modality.
    """

    def __init__(self, env: gym.Env, family: str, level: float, mods: int = 1,
                 persist: int = 1, params: dict[str, Any] | None = None, seed: int = 0,
                 bank: Any = None):
        super().__init__(env)
        self.family = CORRUPTIONS.get(family)
        self.params = dict(params or {})
        self.seed = int(seed)
        self.bank = bank
        kinds: dict[str, str] = env.get_wrapper_attr("modality_kinds")
        self.kinds = kinds
        candidates = [k for k, kind in kinds.items() if self.family.applies_to(kind)]
        if not candidates:
            raise ValueError(f"corruption '{family}' applies to none of this task's modalities "
                             f"({', '.join(f'{k}:{v}' for k, v in kinds.items())})")
        self.schedule = CorruptionSchedule(candidates, level, mods, persist)
        self.episode = -1
        self.t = 0
        self.counts: dict[str, int] = {k: 0 for k in kinds}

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
        if self.bank is not None and hasattr(self.bank, "observe"):
            self.bank.observe(self.episode, obs)
        rng = stream_rng(self.seed, self.episode, self.t)
        keys = self.schedule.step(rng, self.t)
        if keys:
            obs = dict(obs)
            background = info.get("background", {})
            for key in keys:
                space = self.env.observation_space[key]
                ctx = Context(kind=self.kinds[key], low=space.low, high=space.high,
                              background=background.get(key), bank=self.bank, key=key)
                obs[key] = self.family(obs[key], self.params, rng, ctx)
                self.counts[key] += 1
        info = dict(info)
        info["corrupted"] = list(keys)
        return obs, info
