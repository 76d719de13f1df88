"""The pendulum of the paper's ablation: seen by a camera, heard by three microphones.

Dynamics, reward and start distribution are Gymnasium's Pendulum-v1 with process noise
xi ~ N(0, sigma^2) added to the angular acceleration (sigma = 0: the deterministic task).
The sound source is the pendulum tip at (cos theta, sin theta); each microphone hears a
Doppler-shifted frequency 440 (c + v_obs) / (c - v_src), c = 20, normalised by 450, and
an inverse-square amplitude 1 / d^2 (as in the authors' code).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from gymnasium import spaces

from mmbench.tasks.base import MultiModalEnv

MICS = np.array([[2.2, -2.2], [2.2, 2.2], [-2.2, 0.0]], dtype=np.float64)
SPEED_OF_SOUND = 20.0
BASE_FREQ = 440.0
FREQ_NORM = 450.0


def angle_normalize(x: float) -> float:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def sound(theta: float, theta_dot: float, mics: np.ndarray = MICS) -> np.ndarray:
    """Six numbers: the normalised received frequency and the amplitude at each mic."""
    src = np.array([np.cos(theta), np.sin(theta)])
    vel = theta_dot * np.array([-np.sin(theta), np.cos(theta)])
    to_mic = mics - src
    dist = np.linalg.norm(to_mic, axis=1)
    v_src = (to_mic @ vel) / dist  # source speed towards each (static) microphone
    freq = BASE_FREQ * SPEED_OF_SOUND / (SPEED_OF_SOUND - v_src) / FREQ_NORM
    amp = 1.0 / dist**2
    return np.concatenate([freq, amp]).astype(np.float32)


def _sound_bounds() -> tuple[np.ndarray, np.ndarray]:
    # |v_src| <= |theta_dot| * 1 <= 8, mic distances in [|m| - 1, |m| + 1]
    d = np.linalg.norm(MICS, axis=1)
    f_lo = BASE_FREQ * SPEED_OF_SOUND / (SPEED_OF_SOUND + 8.0) / FREQ_NORM
    f_hi = BASE_FREQ * SPEED_OF_SOUND / (SPEED_OF_SOUND - 8.0) / FREQ_NORM
    low = np.concatenate([np.full(3, f_lo), 1.0 / (d + 1) ** 2]).astype(np.float32)
    high = np.concatenate([np.full(3, f_hi), 1.0 / (d - 1) ** 2]).astype(np.float32)
    return np.floor(low * 100) / 100, np.ceil(high * 100) / 100


class PendulumAV(MultiModalEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    modality_kinds = {"image": "rgb", "sound": "vector"}
    state_dim = 3
    has_background = True  # the drawing knows its foreground: the mask costs nothing

    g, m, length, dt = 10.0, 1.0, 1.0, 0.05
    max_speed, max_torque = 8.0, 2.0

    def __init__(self, image_size: int = 84, sigma: float = 0.0, max_steps: int = 200,
                 render_mode: str | None = None):
        self.image_size = int(image_size)
        self.sigma = float(sigma)
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        self.task_params = {"image_size": self.image_size, "sigma": self.sigma,
                            "max_steps": self.max_steps}
        s = self.image_size
        lo, hi = _sound_bounds()
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (3, s, s), np.uint8),
            "sound": spaces.Box(lo, hi, (6,), np.float32),
        })
        self.action_space = spaces.Box(-self.max_torque, self.max_torque, (1,), np.float32)
        self._th = 0.0
        self._thdot = 0.0
        self._t = 0

    # -- Gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._th = float(self.np_random.uniform(-np.pi, np.pi))
        self._thdot = float(self.np_random.uniform(-1.0, 1.0))
        self._t = 0
        return self._obs(), self._info()

    def step(self, action):
        u = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0],
                          -self.max_torque, self.max_torque))
        th, thdot = self._th, self._thdot
        cost = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
        acc = 3 * self.g / (2 * self.length) * np.sin(th) + 3.0 / (self.m * self.length**2) * u
        if self.sigma > 0:
            acc += float(self.np_random.normal(0.0, self.sigma))
        thdot = float(np.clip(thdot + acc * self.dt, -self.max_speed, self.max_speed))
        self._th = th + thdot * self.dt
        self._thdot = thdot
        self._t += 1
        truncated = self._t >= self.max_steps
        return self._obs(), -float(cost), False, truncated, self._info()

    def render(self):
        return self._draw()[0].transpose(1, 2, 0)

    # -- observation -----------------------------------------------------------------
    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        """The image (3, s, s) and its background mask (s, s): True off the drawn shape."""
        s = self.image_size
        img = np.full((s, s, 3), 255, np.uint8)
        fg = np.zeros((s, s), np.uint8)
        c = (s - 1) / 2.0
        r = 0.4 * s
        tip = (c + r * np.sin(self._th), c - r * np.cos(self._th))
        shift = 4  # sub-pixel precision for cv2
        p0 = (int(round(c * 16)), int(round(c * 16)))
        p1 = (int(round(tip[0] * 16)), int(round(tip[1] * 16)))
        width = max(2, s // 12)
        for canvas, color in ((img, (204, 77, 77)), (fg, 1)):
            cv2.line(canvas, p0, p1, color, width, cv2.LINE_AA if canvas is img else cv2.LINE_8,
                     shift)
            cv2.circle(canvas, p0, int(width * 0.8 * 16), (0, 0, 0) if canvas is img else 1, -1,
                       cv2.LINE_AA if canvas is img else cv2.LINE_8, shift)
        # the aliased (LINE_8) shape: its anti-aliased fringe counts as background, so
        # ``texture`` leaves no light halo around the rod
        background = fg == 0
        return np.ascontiguousarray(img.transpose(2, 0, 1)), background

    def _obs(self) -> dict[str, np.ndarray]:
        img, self._background = self._draw()
        snd = sound(self._th, self._thdot)
        lo, hi = self.observation_space["sound"].low, self.observation_space["sound"].high
        return {"image": img, "sound": np.clip(snd, lo, hi)}

    def _info(self) -> dict[str, Any]:
        state = np.array([np.cos(self._th), np.sin(self._th), self._thdot], np.float32)
        return {"state": state, "background": {"image": self._background}}
