"""CartPole (Gymnasium's classic-control dynamics) seen by a small camera and a pose sensor,
with a continuous push: the smallest task that shows what an mmbench task declares.

The camera draws the cart and the pole; the pose sensor reads the cart's position and the
pole's angle (velocities only from the frame stack, as for the camera). The true state is
the four CartPole numbers, in ``info["state"]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from mmbench.tasks.base import MultiModalEnv


class CartPoleSeen(MultiModalEnv):
    """CartPole seen by an RGB camera and a pose sensor, pushed by a continuous force."""

    metadata = {"render_modes": []}
    modality_kinds = {"image": "rgb", "pose": "vector"}
    state_dim = 4
    #: the corruption-parameter table it uses (mmbench/corruptions/params.py): not the
    #: pendulum's, whose gaussian noise on vectors is shaped for its 6-number sound
    corruption_suite = "mujoco"

    def __init__(self, image_size: int = 32, max_steps: int = 200):
        self.image_size, self.max_steps = int(image_size), int(max_steps)
        self.task_params = {"image_size": self.image_size, "max_steps": self.max_steps}
        s = self.image_size
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (3, s, s), np.uint8),
            "pose": spaces.Box(-2.0, 2.0, (2,), np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._cp = CartPoleEnv()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._cp.reset(seed=int(self.np_random.integers(2**31)))
        self._t = 0
        return self._obs(), {"state": self._cp.state.astype(np.float32)}

    def step(self, action):
        a = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        self._cp.force_mag = 10.0 * abs(a)  # CartPole pushes left or right: a's sign
        _, reward, terminated, _, _ = self._cp.step(int(a > 0))
        self._t += 1
        info = {"state": self._cp.state.astype(np.float32)}
        return self._obs(), float(reward), terminated, self._t >= self.max_steps, info

    def _obs(self) -> dict[str, np.ndarray]:
        x, _, theta, _ = (float(v) for v in self._cp.state)
        s = self.image_size
        img = np.full((3, s, s), 255, np.uint8)
        col = int(np.clip((x + 2.4) / 4.8 * (s - 1), 0, s - 1))
        img[:, s - 3:, max(0, col - 2):col + 3] = (40,)  # the cart, a dark block
        for r in np.linspace(0.0, 0.6 * s, 2 * s):  # the pole, a red line from the cart
            px, py = int(col + r * np.sin(theta)), int(s - 4 - r * np.cos(theta))
            if 0 <= px < s and 0 <= py < s:
                img[:, py, px] = (204, 77, 77)
        pose = np.clip([x / 2.4, theta / 0.21], -2.0, 2.0).astype(np.float32)
        return {"image": img, "pose": pose}
