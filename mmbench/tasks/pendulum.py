"""The pendulum of the paper's ablation: seen by a camera, heard by three microphones.

Dynamics, reward and start distribution are Gymnasium's Pendulum-v1 with process noise
xi ~ N(0, sigma^2) added to the angular acceleration (sigma = 0: the deterministic task).
The sound source is the pendulum tip at (cos theta, sin theta); each microphone hears a
Doppler-shifted frequency 440 (c + v_obs) / (c - v_src), c = 20, normalised by 450, and
an inverse-square amplitude 1 / d^2 (as in the authors' code).
"""

from __future__ import annotations

import math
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
    if mics is MICS:
        return np.array(_sound_values(theta, theta_dot), np.float32)
    src = np.array([np.cos(theta), np.sin(theta)])
    vel = theta_dot * np.array([-np.sin(theta), np.cos(theta)])
    to_mic = mics - src
    dist = np.linalg.norm(to_mic, axis=1)
    v_src = (to_mic @ vel) / dist  # source speed towards each (static) microphone
    freq = BASE_FREQ * SPEED_OF_SOUND / (SPEED_OF_SOUND - v_src) / FREQ_NORM
    amp = 1.0 / dist**2
    return np.concatenate([freq, amp]).astype(np.float32)


_MIC_XY = [(float(x), float(y)) for x, y in MICS]
_FREQ_NUM = BASE_FREQ * SPEED_OF_SOUND


def _sin(x: float) -> float:
    # numpy's, not ``math.sin``: numpy may take its own SIMD kernel instead of libm's on
    # another CPU, and only the same call gives the same double everywhere
    return float(np.sin(x))


def _cos(x: float) -> float:
    return float(np.cos(x))


def _sound_values(theta: float, theta_dot: float, cos_th: float | None = None,
                  sin_th: float | None = None) -> list[float]:
    """``sound`` at the default microphones as six doubles, before the float32 cast.

    A dozen tiny numpy calls cost more than the arithmetic: this is the same IEEE
    operations in the same order on Python floats (``norm`` of a row is
    ``sqrt(x*x + y*y)``, ``d**2`` is numpy's ``d*d``), except the sine and cosine, numpy's
    (``_sin``), and the projection onto the velocity, which stays numpy's ``(3, 2) @ (2,)``
    matmul: BLAS fuses its multiply-adds (on AVX2 it is ``fma(dx, vx, dy * vy)``), so only
    the same call rounds the same way.
    """
    c = _cos(theta) if cos_th is None else cos_th
    s = _sin(theta) if sin_th is None else sin_th
    vx, vy = theta_dot * -s, theta_dot * c
    to_mic = [(mx - c, my - s) for mx, my in _MIC_XY]
    proj = (np.array(to_mic) @ np.array([vx, vy])).tolist()
    freq, amp = [], []
    for (dx, dy), p in zip(to_mic, proj, strict=True):
        d = math.sqrt(dx * dx + dy * dy)
        freq.append(_FREQ_NUM / (SPEED_OF_SOUND - p / d) / FREQ_NORM)
        amp.append(1.0 / (d * d))
    return freq + amp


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
    has_background = True  # the drawing knows its foreground: the mask is a by-product
    masks = True  # ``set_background``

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
        box = self.observation_space["sound"]
        self._sound_bounds = (box.low.tolist(), box.high.tolist())
        self._th = 0.0
        self._thdot = 0.0
        self._t = 0

    def set_background(self, on: bool) -> None:
        """The mask itself is free, but a frame stack stacks it every step for nobody when
        no corruption reads it: off, ``info`` has no ``background``, as MuJoCo's."""
        self.masks = bool(on)

    # -- Gymnasium API -------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._th = float(self.np_random.uniform(-np.pi, np.pi))
        self._thdot = float(self.np_random.uniform(-1.0, 1.0))
        self._t = 0
        return self._observe()

    def step(self, action):
        # Gymnasium's Pendulum-v1 in float64 on Python floats (a comparison clips as
        # ``np.clip`` does, NaN passing through), at a fraction of the cost: bit for bit
        # Pendulum-v1 given float64 actions. Given float32 actions NumPy 2 makes Gymnasium
        # compute ``3/(m l^2) u`` and ``0.001 u^2`` in float32; here they stay float64, a
        # drift of up to 3.5e-5 rad and 2.7e-4 in reward over 20 random episodes
        # (docs/fidelity.md, tests/test_pendulum.py)
        if isinstance(action, np.ndarray) and action.dtype.kind == "f" and action.size:
            u = float(action.item(0))
        else:
            u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        u = _clip(u, -self.max_torque, self.max_torque)
        th, thdot = self._th, self._thdot
        cost = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
        acc = 3 * self.g / (2 * self.length) * _sin(th) + 3.0 / (self.m * self.length**2) * u
        if self.sigma > 0:
            acc += float(self.np_random.normal(0.0, self.sigma))
        thdot = _clip(thdot + acc * self.dt, -self.max_speed, self.max_speed)
        self._th = th + thdot * self.dt
        self._thdot = thdot
        self._t += 1
        truncated = self._t >= self.max_steps
        obs, info = self._observe()
        return obs, -float(cost), False, truncated, info

    def render(self):
        return self._draw()[0].transpose(1, 2, 0)

    # -- observation -----------------------------------------------------------------
    def _draw(self, cos_th: float | None = None, sin_th: float | None = None,
              mask: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The image (3, s, s) and its background mask (s, s): True off the drawn shape
        (None for ``mask=False``).

        The drawing is a function of the image size and the tip's fixed-point pixel alone,
        and a swinging tip visits a few thousand of those: each is drawn once per process
        (``_FRAMES``) and copied out after, so a caller may write to what it gets."""
        s = self.image_size
        c = (s - 1) / 2.0
        r = 0.4 * s
        cos_th = _cos(self._th) if cos_th is None else cos_th
        sin_th = _sin(self._th) if sin_th is None else sin_th
        tip = (c + r * sin_th, c - r * cos_th)
        p1 = (int(round(tip[0] * 16)), int(round(tip[1] * 16)))
        key = (s, *p1)
        hit = _FRAMES.get(key)
        if hit is None:
            hit = _draw_frame(s, p1)
            _remember(key, hit)
        return hit[0].copy(), (hit[1].copy() if mask else None)

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The observation and info of the current state, its sine and cosine taken once."""
        c, s = _cos(self._th), _sin(self._th)
        img, self._background = self._draw(c, s, self.masks)
        vals = _sound_values(self._th, self._thdot, c, s)
        # clipping the doubles before the cast is clipping after it: rounding to float32
        # is monotonic and the bounds are float32 values
        snd = np.array([_clip(v, lo, hi) for v, lo, hi in zip(vals, *self._sound_bounds,
                                                              strict=True)], np.float32)
        info = {"state": np.array([c, s, self._thdot], np.float32)}
        if self.masks:
            info["background"] = {"image": self._background}
        return {"image": img, "sound": snd}, info


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _draw_frame(s: int, p1: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((s, s, 3), 255, np.uint8)
    fg = np.zeros((s, s), np.uint8)
    c = (s - 1) / 2.0
    shift = 4  # sub-pixel precision for cv2
    p0 = (int(round(c * 16)), int(round(c * 16)))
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


#: drawn frames by (image size, tip in 1/16 pixel), shared by every pendulum of the
#: process; filled up to ``FRAMES_BUDGET`` bytes (a 32-pixel circle takes about 7 MB, an
#: 84-pixel one about 120 MB), after which the rest are drawn each time
_FRAMES: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}
FRAMES_BUDGET = 64 << 20
_frames_bytes = 0


def _remember(key: tuple[int, int, int], frame: tuple[np.ndarray, np.ndarray]) -> None:
    global _frames_bytes
    size = frame[0].nbytes + frame[1].nbytes
    if _frames_bytes + size <= FRAMES_BUDGET:
        _FRAMES[key] = frame
        _frames_bytes += size
