"""FrameReplay checked transition by transition: every field of every sampled transition,
which transitions can be sampled, the exact draw from the generator, and resume state."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from gymnasium import spaces

from mmbench.replay import FrameReplay

KV, KI = 3, 2  # stack depths of the two modalities: the deeper one bounds the window


def space() -> spaces.Dict:
    return spaces.Dict({"v": spaces.Box(-1e6, 1e6, (KV, 1), np.float32),
                        "img": spaces.Box(0, 255, (KI, 2, 2), np.uint8)})


class Feeder:
    """Drives a FrameReplay with episodes whose every value encodes its absolute step s:
    frame value s, state (s, -s), action 10 s + 1, reward 100 s + 2, terminated at the
    last step of odd episodes (truncated otherwise)."""

    def __init__(self, rb: FrameReplay):
        self.rb = rb
        self.s = 0
        self.ep_start: dict[int, int] = {}  # absolute step -> its episode's first step
        self.done: dict[int, float] = {}
        self.episodes = 0
        self._hist: dict[str, list[int]] = {}

    def _obs(self):
        for key, k in (("v", KV), ("img", KI)):
            h = self._hist[key]
            h.append(self.s)
            del h[:-k]
        return {"v": np.array([[v] for v in self._pad("v", KV)], np.float32),
                "img": np.stack([np.full((2, 2), v % 256, np.uint8)
                                 for v in self._pad("img", KI)])}

    def _pad(self, key, k):
        h = self._hist[key]
        return [h[0]] * (k - len(h)) + h

    def state(self):
        return np.array([self.s, -self.s], np.float32)

    def episode(self, transitions: int):
        self._hist = {"v": [], "img": []}
        start = self.s
        self.rb.start_episode(self._obs(), self.state())
        self.ep_start[self.s] = start
        terminated = self.episodes % 2 == 1
        for i in range(transitions):
            a = np.array([10 * self.s + 1], np.float32)
            r = 100.0 * self.s + 2
            last = i == transitions - 1
            self.done[self.s] = float(terminated and last)
            self.s += 1
            self.rb.add(a, r, terminated and last, self._obs(), self.state())
            self.ep_start[self.s] = start
        self.s += 1  # the next episode's first observation takes the next slot
        self.episodes += 1


def expected_stack(start: int, a: int, k: int) -> list[int]:
    return [max(a - i, start) for i in range(k - 1, -1, -1)]


def check(batch, feeder: Feeder) -> np.ndarray:
    """Every field of every sampled transition matches what was fed; returns the steps."""
    steps = batch["state"][:, 0].astype(np.int64)
    for j, s in enumerate(steps):
        start = feeder.ep_start[int(s)]
        np.testing.assert_array_equal(batch["obs"]["v"][j, :, 0], expected_stack(start, s, KV))
        np.testing.assert_array_equal(batch["next_obs"]["v"][j, :, 0],
                                      expected_stack(start, s + 1, KV))
        np.testing.assert_array_equal(batch["obs"]["img"][j, :, 0, 0],
                                      [v % 256 for v in expected_stack(start, s, KI)])
        np.testing.assert_array_equal(batch["next_obs"]["img"][j, :, 0, 0],
                                      [v % 256 for v in expected_stack(start, s + 1, KI)])
        np.testing.assert_array_equal(batch["state"][j], [s, -s])
        np.testing.assert_array_equal(batch["next_state"][j], [s + 1, -(s + 1)])
        assert batch["action"][j, 0] == 10 * s + 1
        assert batch["reward"][j] == 100 * s + 2
        assert batch["done"][j] == feeder.done[int(s)]
    for key in ("action", "reward", "done", "state", "next_state"):
        assert batch[key].dtype == np.float32, key
    assert batch["obs"]["img"].dtype == np.uint8 and batch["obs"]["v"].dtype == np.float32
    return steps


def test_every_field_of_every_sampled_transition_before_wraparound():
    rb = FrameReplay(100, space(), 1, 2, np.random.default_rng(0))
    f = Feeder(rb)
    for n in (4, 6, 1, 5):
        f.episode(n)
    b = rb.sample(300)
    assert len(b["reward"]) == 300
    steps = check(b, f)
    # every transition can be drawn, the first and the newest included; no final step
    valid = {s for s in f.done}
    assert set(steps.tolist()) == valid
    assert b["done"].sum() > 0 and (b["done"] == 0).sum() > 0


def test_after_wraparound_only_transitions_with_their_history_in_the_buffer():
    cap = 15
    rb = FrameReplay(cap, space(), 1, 2, np.random.default_rng(1))
    f = Feeder(rb)
    for _ in range(5):
        f.episode(4)  # 5 slots each: episodes start at 0, 5, 10, 15, 20; t = 25
    assert rb.t == 25
    steps = check(rb.sample(500), f)
    # lo = t - cap + max K = 13; the newest slot (24) has no next step; 14 and 19 are final
    # observations; the episode starting at t - cap = 10 is still whole in the buffer
    assert set(steps.tolist()) == {13, 15, 16, 17, 18, 20, 21, 22, 23}


def test_episodes_that_started_before_the_window_are_not_sampled():
    cap = 12
    rb = FrameReplay(cap, space(), 1, 2, np.random.default_rng(2))
    f = Feeder(rb)
    f.episode(10)  # steps 0..10
    f.episode(3)  # steps 11..14; t = 15, window starts at 3
    steps = check(rb.sample(400), f)
    assert set(steps.tolist()) == {11, 12, 13}


def test_len_counts_complete_transitions():
    rb = FrameReplay(10, space(), 1, 2, np.random.default_rng(0))
    assert len(rb) == 0 and rb.t == 0
    f = Feeder(rb)
    f.episode(3)
    assert len(rb) == 3 and rb.t == 4
    f.episode(2)
    assert len(rb) == 5 and rb.t == 7
    f.episode(4)  # 12 slots written into 10: two of the first episode overwritten
    assert rb.t == 12 and len(rb) == 7


def test_sampling_an_empty_or_one_step_buffer_is_refused():
    rb = FrameReplay(10, space(), 1, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="^replay buffer has no complete transition yet$"):
        rb.sample(4)
    f = Feeder(rb)
    f._hist = {"v": [], "img": []}
    rb.start_episode(f._obs(), f.state())
    with pytest.raises(ValueError, match="no complete transition"):
        rb.sample(4)


def test_one_transition_is_enough_to_sample():
    rb = FrameReplay(10, space(), 1, 2, np.random.default_rng(0))
    f = Feeder(rb)
    f.episode(1)
    steps = check(rb.sample(5), f)
    assert steps.tolist() == [0] * 5


def test_the_batch_is_the_first_valid_draws_of_the_generator():
    """The draw is pinned: batches are part of what makes a seeded run bit-identical."""
    rb = FrameReplay(15, space(), 1, 2, np.random.default_rng(7))
    f = Feeder(rb)
    for _ in range(5):
        f.episode(4)
    ref = copy.deepcopy(rb.rng)
    lo, hi = 25 - 15 + KV, 24
    valid = {13, 15, 16, 17, 18, 20, 21, 22, 23}
    for size in (6, 6, 9):
        got = rb.sample(size)["state"][:, 0].astype(int).tolist()
        want: list[int] = []
        while len(want) < size:
            want += [int(a) for a in ref.integers(lo, hi, size=2 * size) if int(a) in valid]
        assert got == want[:size]
    assert rb.rng.bit_generator.state == ref.bit_generator.state


def test_state_dict_round_trip_restores_contents_and_continues_identically():
    for cap, episodes in ((40, (4, 6, 1)), (15, (4, 4, 4, 4, 4))):  # partial and wrapped
        rb = FrameReplay(cap, space(), 1, 2, np.random.default_rng(3))
        f = Feeder(rb)
        for n in episodes:
            f.episode(n)
        d = rb.state_dict()
        n = min(rb.t, cap)
        assert d["t"] == rb.t and d["ep"] == rb._ep
        assert all(len(v) == n for v in d["frames"].values())
        assert all(len(d[k]) == n for k in ("action", "reward", "done", "state", "ep_start",
                                            "valid"))
        other = FrameReplay(cap, space(), 1, 2, np.random.default_rng(3))
        other.load_state_dict(copy.deepcopy(d))
        for key in ("action", "reward", "done", "state", "ep_start", "valid"):
            np.testing.assert_array_equal(getattr(other, key), getattr(rb, key), err_msg=key)
        for key in rb.frames:
            np.testing.assert_array_equal(other.frames[key], rb.frames[key])
        assert (other.t, other._ep, len(other)) == (rb.t, rb._ep, len(rb))
        # both continue the same: the same next episode, the same batches
        g = copy.copy(f)
        g.rb = other
        f.episode(3)
        g.episode(3)
        np.testing.assert_array_equal(other.ep_start, rb.ep_start)
        a, b = rb.sample(32), other.sample(32)
        for key in ("action", "reward", "done", "state", "next_state"):
            np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a["obs"]["v"], b["obs"]["v"])


def test_load_into_a_buffer_that_held_other_data():
    src = FrameReplay(20, space(), 1, 2, np.random.default_rng(4))
    f = Feeder(src)
    f.episode(5)
    dst = FrameReplay(20, space(), 1, 2, np.random.default_rng(4))
    junk = Feeder(dst)
    junk.s = 500
    junk.episode(3)
    dst.load_state_dict(src.state_dict())
    assert dst.t == src.t and dst._ep == src._ep
    steps = check(dst.sample(50), f)
    assert set(steps.tolist()) == set(range(5))


def test_no_extra_round_of_draws_once_the_batch_is_full():
    """When a round of draws fills the batch exactly, the sampler stops there: the
    generator is left where the pinned draw leaves it."""
    size = 4
    valid = set(range(0, 19, 2))  # ten 1-transition episodes: even steps are transitions

    def rounds(seed):
        rng, got, n = np.random.default_rng(seed), 0, 0
        while got < size:
            got += sum(int(a) in valid for a in rng.integers(0, 19, size=2 * size))
            n += 1
        return got, n

    seed = next(s for s in range(1000) if rounds(s)[0] == size)
    rb = FrameReplay(40, space(), 1, 2, np.random.default_rng(seed))
    f = Feeder(rb)
    for _ in range(10):
        f.episode(1)
    ref = np.random.default_rng(seed)
    for _ in range(rounds(seed)[1]):
        ref.integers(0, 19, size=2 * size)
    check(rb.sample(size), f)
    assert rb.rng.bit_generator.state == ref.bit_generator.state
