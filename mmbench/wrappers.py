"""Wrappers that compose over any task: they touch only the modality keys they name.

``FrameStack`` stacks each key's last frames; ``CorruptionWrapper`` applies a corruption
family on a per-step schedule over a frame-stacked task, so one step of an observation
(the task, its stack, its corruption) is read in this file and the task's.

Paired streams: every corruption draw (whether a step is corrupted, which modalities, the
noise) comes from a generator seeded by (evaluation seed, episode index, step) alone, so
every model meets the same corruptions on the same episodes. The frame history below this wrapper
stays clean; corruption hits all stacked frames of the current step only.

Semantics of ``level`` and ``persist`` (K): at every step t >= 1 with no event running, an
event starts with probability ``level`` on ``mods`` modalities drawn without replacement;
it lasts K consecutive steps (the starting one included) on those same modalities, with
fresh noise each step, and no other event starts meanwhile. With K = 1 the fraction of
corrupted steps is ``level``; with K > 1 it is level K / (1 - level + level K).

Targeted corruption (``modality``, the paper's modality ablation): the events hit that one
modality only, instead of ``mods`` modalities drawn uniformly among those the family
applies to (the default, ``modality=None``, written ``any`` in the results).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mmbench.corruptions.families import Context, modality_bounds
from mmbench.corruptions.params import complete
from mmbench.corruptions.registry import ANY, CORRUPTIONS, target_candidates
from mmbench.tasks.base import contract

STREAM_TAG = 0xC0DE  # separates the corruption stream from other seeded streams


def _stack_space(space: spaces.Box, k: int) -> spaces.Box:
    low = np.repeat(space.low[None], k, axis=0)
    high = np.repeat(space.high[None], k, axis=0)
    return spaces.Box(low, high, dtype=space.dtype)


class FrameStack(gym.ObservationWrapper):
    """Stack the last ``k`` frames of each named key on a new leading axis.

    At reset the first frame is repeated. Per-frame info masks (``info["background"]``)
    are stacked the same way so a corruption sees one mask per stacked frame.
    """

    def __init__(self, env: gym.Env, k: int = 3, keys: list[str] | None = None):
        super().__init__(env)
        self.k = int(k)
        base = env.observation_space
        assert isinstance(base, spaces.Dict)
        self.keys = list(keys) if keys is not None else list(base.spaces)
        self.observation_space = spaces.Dict({
            key: _stack_space(sp, self.k) if key in self.keys else sp
            for key, sp in base.spaces.items()
        })
        self._frames: dict[str, deque] = {}
        self._masks: dict[str, deque] = {}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._frames = {key: deque([obs[key]] * self.k, maxlen=self.k) for key in self.keys}
        bg = info.get("background", {})
        self._masks = {key: deque([bg[key]] * self.k, maxlen=self.k)
                       for key in self.keys if key in bg}
        return self._stacked(obs), self._stack_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        for key in self.keys:
            self._frames[key].append(obs[key])
        for key, mask in info.get("background", {}).items():
            if key in self._masks:
                self._masks[key].append(mask)
        return self._stacked(obs), reward, terminated, truncated, self._stack_info(info)

    def observation(self, observation):  # pragma: no cover - reset/step overridden
        return self._stacked(observation)

    def _stacked(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        # np.array over the deque of same-shape frames is np.stack's result without its
        # per-frame expand_dims: the same array, a fifth of a pendulum step cheaper
        out = dict(obs)
        for key in self.keys:
            out[key] = np.array(self._frames[key])
        return out

    def _stack_info(self, info: dict[str, Any]) -> dict[str, Any]:
        if self._masks:
            info = dict(info)
            info["background"] = {key: np.array(m) for key, m in self._masks.items()}
        return info


def stream_rng(seed: int, episode: int, step: int) -> np.random.Generator:
    """The generator of one (seed, episode, step): ``default_rng([STREAM_TAG, seed,
    episode, step])``. Words below 2**32 are each one word of the seed sequence's entropy
    either way, and handing them over as a uint32 array skips the per-int coercion that is
    a third of this call, which every corruptible step makes."""
    words = (STREAM_TAG, int(seed), int(episode), int(step))
    if all(0 <= w <= 0xFFFFFFFF for w in words):
        seq = np.random.SeedSequence(np.array(words, np.uint32))
        return np.random.Generator(np.random.PCG64(seq))
    return np.random.default_rng(list(words))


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
