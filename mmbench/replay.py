"""A replay buffer that stores each frame once (uint8 images stay uint8) and rebuilds the
frame stacks from indices, so 100k transitions of image observations fit in memory.

Slot ``a % capacity`` holds absolute step ``a``: the newest frame of each modality, the
true state, and (once the next step arrives) the action, reward and termination flag.
A stack for step ``a`` is frames ``a-K+1 .. a`` clamped to the episode's first step,
which is exactly what the frame-stack wrapper repeats at reset.

Point clouds (float frames of two or more axes, e.g. ``(N, 6)`` xyz + rgb) are stored as
float16, half the bytes of float32: at most 2^-10 m (~1 mm) rounding below 2 m from the
origin, ~1/2000 on colours in [0, 1], and padding rows (all zeros) stay exactly zero;
sampled batches are float32 again.
Images stay uint8 and vectors (one axis) float32. ``bytes_per_transition`` says what one
transition costs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces


def storage_dtype(space: spaces.Box) -> np.dtype:
    """float16 for stacked float frames of 2+ axes (point clouds), else the space's dtype."""
    dt = np.dtype(space.dtype)
    if np.issubdtype(dt, np.floating) and len(space.shape) >= 3:  # (K, N, F)
        return np.dtype(np.float16)
    return dt


class FrameReplay:
    def __init__(self, capacity: int, obs_space: spaces.Dict, action_dim: int, state_dim: int,
                 rng: np.random.Generator):
        self.capacity = int(capacity)
        self.rng = rng
        self.keys = list(obs_space.spaces)
        self.k = {key: sp.shape[0] for key, sp in obs_space.spaces.items()}
        self.frames = {key: np.zeros((capacity, *sp.shape[1:]), storage_dtype(sp))
                       for key, sp in obs_space.spaces.items()}
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.state = np.zeros((capacity, state_dim), np.float32)
        self.ep_start = np.zeros(capacity, np.int64)
        self.valid = np.zeros(capacity, bool)
        self.t = 0  # absolute number of slots written
        self._ep = 0

    @property
    def bytes_per_transition(self) -> int:
        """Bytes of one slot: one frame per modality, action, reward, flags, state."""
        per = sum(v[0].nbytes for v in self.frames.values())
        per += sum(getattr(self, f)[0].nbytes for f in
                   ("action", "reward", "done", "state", "ep_start", "valid"))
        return int(per)

    def __len__(self) -> int:
        return int(self.valid.sum())

    def _write(self, obs: dict[str, np.ndarray], state: np.ndarray) -> None:
        i = self.t % self.capacity
        for key in self.keys:
            self.frames[key][i] = obs[key][-1]
        self.state[i] = state
        self.ep_start[i] = self._ep
        self.valid[i] = False
        self.t += 1

    def start_episode(self, obs: dict[str, np.ndarray], state: np.ndarray) -> None:
        self._ep = self.t
        self._write(obs, state)

    def add(self, action: np.ndarray, reward: float, terminated: bool,
            next_obs: dict[str, np.ndarray], next_state: np.ndarray) -> None:
        """Record the transition from the last written step to ``next_obs``."""
        i = (self.t - 1) % self.capacity
        self.action[i] = action
        self.reward[i] = reward
        self.done[i] = float(terminated)
        self._write(next_obs, next_state)
        self.valid[i] = True

    def _stack(self, key: str, a: np.ndarray, start: np.ndarray) -> np.ndarray:
        k = self.k[key]
        offs = np.arange(-(k - 1), 1)
        idx = np.maximum(a[:, None] + offs[None, :], start[:, None]) % self.capacity
        out = self.frames[key][idx]
        # float16 storage only: batches go out as float32 (bf16 autocast refuses half inputs)
        return out.astype(np.float32) if out.dtype == np.float16 else out

    def sample(self, batch_size: int) -> dict[str, Any]:
        lo = max(0, self.t - self.capacity + max(self.k.values()))
        hi = self.t - 1  # the newest slot has no next step yet
        if hi <= lo:
            raise ValueError("replay buffer has no complete transition yet")
        out = np.empty(0, np.int64)
        while out.size < batch_size:
            a = self.rng.integers(lo, hi, size=2 * batch_size)
            slot = a % self.capacity
            ok = self.valid[slot] & (self.ep_start[slot] >= self.t - self.capacity)
            out = np.concatenate([out, a[ok]])
        a = out[:batch_size]
        slot = a % self.capacity
        nslot = (a + 1) % self.capacity
        start = self.ep_start[slot]
        return {
            "obs": {key: self._stack(key, a, start) for key in self.keys},
            "next_obs": {key: self._stack(key, a + 1, start) for key in self.keys},
            "action": self.action[slot], "reward": self.reward[slot], "done": self.done[slot],
            "state": self.state[slot], "next_state": self.state[nslot],
        }

    # -- resume -----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        n = min(self.t, self.capacity)
        return {"t": self.t, "ep": self._ep, "frames": {k: v[:n] for k, v in self.frames.items()},
                **{f: getattr(self, f)[:n] for f in
                   ("action", "reward", "done", "state", "ep_start", "valid")}}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.t, self._ep = int(d["t"]), int(d["ep"])
        n = min(self.t, self.capacity)
        for k, v in d["frames"].items():
            self.frames[k][:n] = v
        for f in ("action", "reward", "done", "state", "ep_start", "valid"):
            getattr(self, f)[:n] = d[f]
