import numpy as np
from gymnasium import spaces

from mmbench.replay import FrameReplay


def _space(k=3):
    return spaces.Dict({"v": spaces.Box(-1e6, 1e6, (k, 1), np.float32)})


def _obs(x, hist):
    return {"v": np.array(hist[-3:], np.float32).reshape(3, 1)}


def test_stacks_rebuilt_from_single_frames_with_episode_starts():
    rb = FrameReplay(100, _space(), 1, 1, np.random.default_rng(0))
    expected = {}
    step = 0
    for _ep in range(3):
        hist = [float(step)] * 3
        rb.start_episode(_obs(step, hist), np.array([step], np.float32))
        for _ in range(5):
            prev = np.array(hist[-3:])
            step += 1
            hist.append(float(step))
            rb.add(np.array([0.0]), 1.0, False, _obs(step, hist), np.array([step], np.float32))
            expected[float(prev[-1])] = (prev, np.array(hist[-3:]))
        step += 1
    b = rb.sample(64)
    for o, n, s, ns in zip(b["obs"]["v"][:, :, 0], b["next_obs"]["v"][:, :, 0], b["state"][:, 0],
                           b["next_state"][:, 0], strict=True):
        exp_o, exp_n = expected[float(o[-1])]
        np.testing.assert_array_equal(o, exp_o)
        np.testing.assert_array_equal(n, exp_n)
        assert ns == s + 1


def test_wraparound_never_returns_overwritten_history():
    rb = FrameReplay(16, _space(), 1, 1, np.random.default_rng(1))
    step = 0
    for _ in range(10):
        hist = [float(step)] * 3
        rb.start_episode(_obs(step, hist), np.array([step], np.float32))
        for _ in range(6):
            step += 1
            hist.append(float(step))
            rb.add(np.array([0.0]), 0.0, False, _obs(step, hist), np.array([step], np.float32))
        step += 1
    b = rb.sample(200)
    o = b["obs"]["v"][:, :, 0]
    # a stack is non-decreasing and spans at most 2 steps back
    assert np.all(np.diff(o, axis=1) >= 0) and np.all(o[:, -1] - o[:, 0] <= 2)
    assert np.all(b["next_state"][:, 0] == b["state"][:, 0] + 1)


def test_uint8_images_stored_once():
    sp = spaces.Dict({"img": spaces.Box(0, 255, (3, 3, 8, 8), np.uint8)})
    rb = FrameReplay(1000, sp, 1, 1, np.random.default_rng(0))
    assert rb.frames["img"].shape == (1000, 3, 8, 8) and rb.frames["img"].dtype == np.uint8
