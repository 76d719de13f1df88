"""The pendulum's Python-float arithmetic and drawing cache against the numpy code they
replaced (kept here verbatim as the reference): every observation, reward, state and mask
must be bit for bit the same, on random states and on whole seeded episodes."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from mmbench.tasks import pendulum
from mmbench.tasks.pendulum import MICS, PendulumAV, angle_normalize, sound


# -- the reference: the pendulum's numpy code as it was ----------------------------------
def ref_sound(theta: float, theta_dot: float, mics: np.ndarray = MICS) -> np.ndarray:
    src = np.array([np.cos(theta), np.sin(theta)])
    vel = theta_dot * np.array([-np.sin(theta), np.cos(theta)])
    to_mic = mics - src
    dist = np.linalg.norm(to_mic, axis=1)
    v_src = (to_mic @ vel) / dist
    freq = 440.0 * 20.0 / (20.0 - v_src) / 450.0
    amp = 1.0 / dist**2
    return np.concatenate([freq, amp]).astype(np.float32)


def ref_draw(s: int, th: float) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((s, s, 3), 255, np.uint8)
    fg = np.zeros((s, s), np.uint8)
    c = (s - 1) / 2.0
    r = 0.4 * s
    tip = (c + r * np.sin(th), c - r * np.cos(th))
    p0 = (int(round(c * 16)), int(round(c * 16)))
    p1 = (int(round(tip[0] * 16)), int(round(tip[1] * 16)))
    width = max(2, s // 12)
    for canvas, color in ((img, (204, 77, 77)), (fg, 1)):
        cv2.line(canvas, p0, p1, color, width, cv2.LINE_AA if canvas is img else cv2.LINE_8, 4)
        cv2.circle(canvas, p0, int(width * 0.8 * 16), (0, 0, 0) if canvas is img else 1, -1,
                   cv2.LINE_AA if canvas is img else cv2.LINE_8, 4)
    return np.ascontiguousarray(img.transpose(2, 0, 1)), fg == 0


class RefPendulum(PendulumAV):
    """The step, observation and info of the numpy implementation."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super(PendulumAV, self).reset(seed=seed)
        self._th = float(self.np_random.uniform(-np.pi, np.pi))
        self._thdot = float(self.np_random.uniform(-1.0, 1.0))
        self._t = 0
        return self._ref_obs(), self._ref_info()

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
        return self._ref_obs(), -float(cost), False, truncated, self._ref_info()

    def _ref_obs(self) -> dict[str, np.ndarray]:
        img, self._background = ref_draw(self.image_size, self._th)
        snd = ref_sound(self._th, self._thdot)
        lo, hi = self.observation_space["sound"].low, self.observation_space["sound"].high
        return {"image": img, "sound": np.clip(snd, lo, hi)}

    def _ref_info(self) -> dict[str, Any]:
        state = np.array([np.cos(self._th), np.sin(self._th), self._thdot], np.float32)
        return {"state": state, "background": {"image": self._background}}


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit: dtype, shape and bytes (so -0.0 and NaN payloads count)."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# -- random states -----------------------------------------------------------------------
def _states(n: int, seed: int = 0) -> tuple[list[float], list[float]]:
    rng = np.random.default_rng(seed)
    # an episode's angle is not wrapped: it wanders to |theta| ~ pi + 200 steps * 0.4
    th = np.concatenate([rng.uniform(-np.pi, np.pi, n // 2), rng.uniform(-90, 90, n // 2),
                         [0.0, -0.0, np.pi, -np.pi, np.pi / 2, 1e-300, 89.9]])
    td = np.concatenate([rng.uniform(-8, 8, n - n // 4), rng.uniform(-1, 1, n // 4),
                         [0.0, -0.0, 8.0, -8.0, 1e-12, -1e-12, 7.999999]])
    return th.tolist(), td.tolist()


def test_sound_is_the_numpy_sound_bit_for_bit():
    th, td = _states(20000)
    for a, b in zip(th, td, strict=True):
        assert same(sound(a, b), ref_sound(a, b)), (a, b)


def test_sound_with_other_mics_keeps_the_numpy_path():
    mics = np.array([[1.5, -3.0], [3.0, 0.5]])
    assert same(sound(0.7, -2.0, mics), ref_sound(0.7, -2.0, mics))


def test_python_round_is_numpys_round_at_half_pixels():
    # the tip's fixed-point pixel: numpy rounded np.float64, the pendulum rounds floats
    for v in np.arange(-2000.5, 2000.5, 0.25).tolist():
        assert round(np.float64(v)) == round(v)


@pytest.mark.parametrize("size", [24, 32, 84])
def test_drawing_is_the_cv2_drawing_pixel_for_pixel(size):
    env = PendulumAV(image_size=size)
    th, _ = _states(3000, seed=size)
    for a in th + th[:500]:  # the second pass comes from the cache
        env._th = a
        img, bg = env._draw()
        ref_img, ref_bg = ref_draw(size, a)
        assert same(img, ref_img) and same(bg, ref_bg), a


def test_cached_frames_are_handed_out_as_copies():
    env = PendulumAV(image_size=24)
    env.reset(seed=0)
    img, bg = env._draw()
    ref_img, ref_bg = img.copy(), bg.copy()
    img[:] = 7
    bg[:] = False
    again, bg2 = env._draw()
    assert same(again, ref_img) and same(bg2, ref_bg)
    assert again.flags.writeable and bg2.flags.writeable


def test_a_full_cache_draws_without_remembering(monkeypatch):
    monkeypatch.setattr(pendulum, "_FRAMES", {})
    monkeypatch.setattr(pendulum, "FRAMES_BUDGET", 0)
    env = PendulumAV(image_size=24)
    env.reset(seed=0)
    img, bg = env._draw()
    assert pendulum._FRAMES == {}
    assert same(img, ref_draw(24, env._th)[0]) and same(bg, ref_draw(24, env._th)[1])


# -- whole episodes ------------------------------------------------------------------------
def _actions(rng: np.random.Generator, kind: int):
    if kind == 0:
        return rng.uniform(-2, 2, 1).astype(np.float32)
    if kind == 1:  # out of range: clipped
        return rng.uniform(-5, 5, 1).astype(np.float32)
    if kind == 2:
        return rng.uniform(-3, 3, 1)  # float64
    return [float(rng.uniform(-3, 3))]  # not an array: numpy's path


@pytest.mark.parametrize("sigma", [0.0, 0.7])
def test_episodes_are_the_numpy_episodes_bit_for_bit(sigma):
    rng = np.random.default_rng(1)
    new, ref = PendulumAV(32, sigma, 60), RefPendulum(32, sigma, 60)
    for ep in range(12):
        seed = int(rng.integers(2**31))
        (o, i), (ro, ri) = new.reset(seed=seed), ref.reset(seed=seed)
        done = False
        while True:
            assert same(o["image"], ro["image"]) and same(o["sound"], ro["sound"])
            assert same(i["state"], ri["state"])
            assert same(i["background"]["image"], ri["background"]["image"])
            if done:
                break
            a = _actions(rng, ep % 4)
            o, r, term, trunc, i = new.step(a)
            ro, rr, rterm, rtrunc, ri = ref.step(a)
            assert math.copysign(1, r) == math.copysign(1, rr) and r == rr
            assert (term, trunc) == (rterm, rtrunc)
            assert (new._th, new._thdot) == (ref._th, ref._thdot)
            done = term or trunc


def test_the_observation_helpers_agree_with_the_step():
    env = PendulumAV(image_size=24)
    obs, info = env.reset(seed=3)
    again, again_info = env._observe()
    assert same(again["sound"], obs["sound"]) and same(again["image"], obs["image"])
    assert same(again_info["state"], info["state"])


def test_without_masks_the_observations_are_the_same_and_info_has_none():
    from mmbench.tasks import make_task

    on, off = make_task("pendulum-av", {"image_size": 24}), make_task("pendulum-av",
                                                                       {"image_size": 24})
    off.unwrapped.set_background(False)
    (o1, i1), (o2, i2) = on.reset(seed=5), off.reset(seed=5)
    for _ in range(4):
        assert all(same(o1[k], o2[k]) for k in o1) and same(i1["state"], i2["state"])
        assert i1["background"]["image"].shape == (3, 24, 24) and "background" not in i2
        o1, r1, *_, i1 = on.step(np.array([1.5], np.float32))
        o2, r2, *_, i2 = off.step(np.array([1.5], np.float32))
        assert r1 == r2
    assert "background" not in off.unwrapped._observe()[1]
    off.unwrapped.set_background(True)
    assert off.reset(seed=5)[1]["background"]["image"].shape == (3, 24, 24)
