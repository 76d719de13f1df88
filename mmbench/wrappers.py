"""Wrappers that compose over any task: they touch only the modality keys they name."""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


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
        out = dict(obs)
        for key in self.keys:
            out[key] = np.stack(self._frames[key])
        return out

    def _stack_info(self, info: dict[str, Any]) -> dict[str, Any]:
        if self._masks:
            info = dict(info)
            info["background"] = {key: np.stack(m) for key, m in self._masks.items()}
        return info
