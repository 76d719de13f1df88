import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mmbench.tasks import TASKS, make_task
from mmbench.tasks.pendulum import MICS, PendulumAV, sound
from mmbench.wrappers import FrameStack


def test_check_env_raw_and_stacked():
    check_env(PendulumAV(image_size=32), skip_render_check=True)
    check_env(make_task("pendulum-av", {"image_size": 32}).unwrapped, skip_render_check=True)


def test_import_mmbench_alone_registers_the_gymnasium_ids():
    import subprocess
    import sys

    code = ("import gymnasium as gym, mmbench; "
            "e = gym.make('mmbench/pendulum-av', image_size=24); "
            "print(e.reset(seed=0)[0]['image'].shape, 'mmbench/mujoco-Hopper-v5' in gym.registry)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "(3, 24, 24) True"


def test_registered_with_gymnasium():
    import gymnasium as gym

    env = gym.make("mmbench/pendulum-av", image_size=24)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (3, 24, 24)
    assert "pendulum-av" in TASKS


def test_same_seed_same_observations_and_different_seed_differs():
    def roll(seed):
        env = make_task("pendulum-av", {"image_size": 32})
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for t in range(5):
            obs, *_ = env.step(np.array([0.5 * (-1) ** t], np.float32))
            out.append(obs)
        return out

    a, b, c = roll(3), roll(3), roll(4)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x["image"], y["image"]) and np.array_equal(x["sound"], y["sound"])
    assert not np.array_equal(a[0]["sound"], c[0]["sound"])


def test_sound_hand_computed_at_rest():
    # pendulum tip at theta = 0 -> source (1, 0); at rest: no Doppler shift
    s = sound(0.0, 0.0)
    d = np.linalg.norm(MICS - np.array([1.0, 0.0]), axis=1)
    np.testing.assert_allclose(s[:3], 440.0 / 450.0, rtol=1e-6)
    np.testing.assert_allclose(s[3:], 1 / d**2, rtol=1e-6)
    # mic 3 at (-2.2, 0): distance 3.2 -> amplitude 1 / 10.24
    assert s[5] == pytest.approx(1 / 10.24, rel=1e-6)


def test_sound_doppler_sign():
    # theta = 0, theta_dot = 2: the tip moves along +y at 2 m/s, towards mic 2 at (2.2, 2.2)
    s = sound(0.0, 2.0)
    to_mic2 = np.array([1.2, 2.2])
    v = 2.0 * to_mic2[1] / np.linalg.norm(to_mic2)
    assert s[1] == pytest.approx(440 * 20 / (20 - v) / 450, rel=1e-6)
    assert s[1] > 440 / 450 > s[0]  # approaching mic 2, receding from mic 1 (2.2, -2.2)


def test_dynamics_match_gymnasium_pendulum():
    import gymnasium as gym

    ref = gym.make("Pendulum-v1").unwrapped
    env = PendulumAV(image_size=24)
    env.reset(seed=0)
    ref.reset(seed=0)
    ref.state = np.array([env._th, env._thdot])
    for u in (2.0, -1.0, 0.3, 0.0, -2.0):
        _, r, *_ = env.step(np.array([u], np.float32))
        _, r_ref, *_ = ref.step(np.array([u], np.float32))
        assert r == pytest.approx(r_ref, rel=1e-5)
        assert env._thdot == pytest.approx(ref.state[1], rel=1e-5)
        assert math.cos(env._th) == pytest.approx(math.cos(ref.state[0]), rel=1e-5, abs=1e-6)


def _max_drift(dtype) -> tuple[float, float]:
    """20 episodes of 200 random ``dtype`` actions beside Pendulum-v1, both reset with the
    same seed: the largest |angle| and |reward| differences."""
    import gymnasium as gym

    env, ref = PendulumAV(image_size=16), gym.make("Pendulum-v1").unwrapped
    dth = dr = 0.0
    for ep in range(20):
        env.reset(seed=ep)
        ref.reset(seed=ep)
        rng = np.random.default_rng(ep)
        for _ in range(200):
            a = rng.uniform(-2, 2, 1).astype(dtype)
            _, r, *_ = env.step(a)
            _, r_ref, *_ = ref.step(a)
            dth, dr = max(dth, abs(env._th - ref.state[0])), max(dr, abs(r - r_ref))
    return dth, dr


def test_sigma_0_is_pendulum_v1_exactly_in_float64_arithmetic():
    """sigma = 0 steps as Pendulum-v1 bit for bit on float64 actions. On float32 actions
    NumPy 2 makes Gymnasium compute ``3/(m l^2) u`` and ``0.001 u^2`` in float32, while
    mmbench keeps the float64 arithmetic for every dtype (docs/fidelity.md): then the two
    drift by float32 rounding, measured here as small but not zero."""
    assert _max_drift(np.float64) == (0.0, 0.0)
    dth, dr = _max_drift(np.float32)
    assert 0.0 < dth < 1e-2 and 0.0 < dr < 1e-1, (dth, dr)


def test_stochastic_variant_differs_but_is_seeded():
    def final(sigma, seed):
        env = PendulumAV(image_size=24, sigma=sigma)
        env.reset(seed=seed)
        for _ in range(20):
            env.step(np.zeros(1, np.float32))
        return env._th

    assert final(0.0, 1) == final(0.0, 1)
    assert final(2.0, 1) == final(2.0, 1)
    assert final(2.0, 1) != final(0.0, 1)


def test_episode_length_and_state_in_info():
    env = make_task("pendulum-av", {"image_size": 24, "max_steps": 7})
    _, info = env.reset(seed=0)
    assert info["state"].shape == (3,)
    n, trunc = 0, False
    while not trunc:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        n += 1
        assert not term
    assert n == 7


def test_background_mask_is_the_white_background():
    env = PendulumAV(image_size=48)
    obs, info = env.reset(seed=0)
    bg = info["background"]["image"]
    img = obs["image"]
    white = np.all(img == 255, axis=0)
    assert white[bg].mean() > 0.97  # all but the anti-aliased fringe of the rod
    assert not white[~bg].any()  # the drawn shape is never plain white
    assert 0.6 < bg.mean() < 0.99


def test_frame_stack_repeats_first_frame_and_shifts():
    env = FrameStack(PendulumAV(image_size=24), 3)
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (3, 3, 24, 24) and obs["sound"].shape == (3, 6)
    assert np.array_equal(obs["sound"][0], obs["sound"][2])
    assert info["background"]["image"].shape == (3, 24, 24)
    first = obs["sound"][2].copy()
    obs2, *_ = env.step(np.array([2.0], np.float32))
    assert np.array_equal(obs2["sound"][1], first)
    assert not np.array_equal(obs2["sound"][2], first)
    assert env.observation_space.contains(obs2)
