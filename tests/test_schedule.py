"""The corruption schedule: rate, persistence, pairing across models, counts, the bank."""

from __future__ import annotations

import numpy as np
import pytest

from mmbench.corruptions import CORRUPTIONS, Family, params_for
from mmbench.corruptions.bank import EmptyBank, HallucinationBank, make_bank
from mmbench.tasks import make_task
from mmbench.wrappers import CorruptionSchedule, CorruptionWrapper, stream_rng

SIZE = 16  # tiny pendulum frames keep every test fast


def task(max_steps: int = 200):
    return make_task("pendulum-av", {"image_size": SIZE, "max_steps": max_steps})


def drive(sched: CorruptionSchedule, episodes: int, steps: int, seed: int = 0):
    """Per episode, the list of corrupted keys at t = 1..steps, as the wrapper draws them."""
    out = []
    for ep in range(episodes):
        sched.reset()
        assert sched.step(stream_rng(seed, ep, 0), 0) == []
        out.append([list(sched.step(stream_rng(seed, ep, t), t)) for t in range(1, steps + 1)])
    return out


def events(run: list[list[str]]) -> list[tuple[int, int, tuple[str, ...]]]:
    """(start, length, keys) of each maximal run of identical non-empty key lists."""
    found, t = [], 0
    while t < len(run):
        if run[t]:
            s = t
            while t + 1 < len(run) and run[t + 1] == run[s]:
                t += 1
            found.append((s, t - s + 1, tuple(run[s])))
        t += 1
    return found


# -- the schedule alone ----------------------------------------------------------------
@pytest.mark.parametrize("level", [0.1, 0.5, 0.9])
def test_corrupted_fraction_matches_level(level):
    runs = drive(CorruptionSchedule(["a", "b"], level, mods=1), episodes=20, steps=200)
    flat = [bool(k) for r in runs for k in r]
    n = len(flat)
    assert abs(np.mean(flat) - level) < 3 * np.sqrt(level * (1 - level) / n)
    keys = [k[0] for r in runs for k in r if k]
    assert abs(np.mean([k == "a" for k in keys]) - 0.5) < 3 * np.sqrt(0.25 / len(keys))


@pytest.mark.parametrize("persist", [3, 10])
def test_persistence_holds_k_steps_on_the_same_modalities(persist):
    level = 0.2
    runs = drive(CorruptionSchedule(["a", "b", "c"], level, mods=2, persist=persist),
                 episodes=30, steps=200)
    starts = idle = 0
    for r in runs:
        t = 0
        while t < len(r):
            if r[t]:
                keys = r[t]
                assert len(keys) == 2
                length = min(persist, len(r) - t)
                assert all(r[t + i] == keys for i in range(length)), "same keys for K steps"
                starts += 1
                idle += 1
                t += length
            else:
                idle += 1
                t += 1
    # an event starts with probability `level` at every step where none is running
    assert abs(starts / idle - level) < 3 * np.sqrt(level * (1 - level) / idle)
    frac = np.mean([bool(k) for r in runs for k in r])
    expected = level * persist / (1 - level + level * persist)
    assert abs(frac - expected) < 0.03


def test_schedule_validation():
    with pytest.raises(ValueError, match="only 1 modalities"):
        CorruptionSchedule(["image"], 0.5, mods=2)
    with pytest.raises(ValueError, match="level"):
        CorruptionSchedule(["a"], 1.5, mods=1)
    with pytest.raises(ValueError, match="persist"):
        CorruptionSchedule(["a"], 0.5, mods=1, persist=0)
    with pytest.raises(ValueError, match="mods"):
        CorruptionSchedule(["a"], 0.5, mods=-1)
    assert drive(CorruptionSchedule(["a"], 1.0, mods=0), 1, 20) == [[[]] * 20]


# -- the wrapper -----------------------------------------------------------------------
def test_mods_beyond_corruptible_modalities_is_an_error():
    with pytest.raises(ValueError, match="--mods 2 but only 1"):
        CorruptionWrapper(task(), "patches", 0.5, mods=2)  # only the image is an image
    with pytest.raises(ValueError, match="--mods 3 but only 2"):
        CorruptionWrapper(task(), "gaussian", 0.5, mods=3)
    CorruptionWrapper(task(), "gaussian", 0.5, mods=2)


def test_first_observation_is_never_corrupted():
    env = CorruptionWrapper(task(), "failure", 1.0, mods=2)
    clean = task()
    for ep in range(3):
        obs, info = env.reset(seed=ep)
        ref, _ = clean.reset(seed=ep)
        assert info["corrupted"] == []
        assert all(np.array_equal(obs[k], ref[k]) for k in ref)
        obs, *_, info = env.step(np.zeros(1, np.float32))
        assert info["corrupted"] == ["image", "sound"] and not obs["image"].any()


def test_counts_match_what_was_corrupted():
    env = CorruptionWrapper(task(60), "gaussian", 0.3, mods=1, seed=2)
    for ep in range(3):
        _, info = env.reset(seed=ep)
        tally = {"image": 0, "sound": 0}
        done = False
        while not done:
            _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
            for k in info["corrupted"]:
                tally[k] += 1
            done = term or trunc
        assert env.counts == tally
        assert 0 < sum(tally.values()) < 60
    env.reset(seed=9)
    assert env.counts == {"image": 0, "sound": 0}


def test_persistent_events_draw_fresh_noise_each_step():
    env = CorruptionWrapper(task(), "gaussian", 0.3, mods=1, persist=3, seed=1)
    clean = task()
    env.reset(seed=0, options={"episode": 0})
    clean.reset(seed=0)
    noise, keys = [], []
    for _ in range(80):
        obs, *_, info = env.step(np.zeros(1, np.float32))
        ref, *_ = clean.step(np.zeros(1, np.float32))
        keys.append(info["corrupted"])
        noise.append(obs["sound"] - ref["sound"])
    found = events(keys)
    assert found and all(length % 3 == 0 or start + length == 80 for start, length, _ in found)
    start, _, key = next(e for e in found if e[2] == ("sound",))
    assert not np.array_equal(noise[start], noise[start + 1])
    assert not np.array_equal(noise[start + 1], noise[start + 2])


class Recorder:
    """Wraps the wrapper's family: logs (step, key, generator state) of every call."""

    def __init__(self, env: CorruptionWrapper):
        self.log: list[tuple[int, str, int]] = []
        real = env.family

        def fn(x, params, rng, ctx):
            self.log.append((env.t, ctx.key, rng.bit_generator.state["state"]["state"]))
            return real(x, params, rng, ctx)

        env.family = Family(real.name, real.kinds, fn)


def _evaluate(actions: str, family: str = "patches", episodes=(0, 1, 2), **kw):
    env = CorruptionWrapper(task(50), family, 0.4, mods=1, seed=7, **kw)
    rec = Recorder(env)
    rng = np.random.default_rng(123)
    corrupted, images = [], []
    for ep in episodes:
        env.reset(seed=100 + ep, options={"episode": ep})
        done = False
        while not done:
            a = {"zero": 0.0, "bang": 2.0 if env.t % 7 < 3 else -2.0,
                 "random": rng.uniform(-2, 2)}[actions]
            obs, _, term, trunc, info = env.step(np.array([a], np.float32))
            corrupted.append((ep, env.t, tuple(info["corrupted"])))
            images.append(obs["image"])
            done = term or trunc
    return corrupted, rec.log, images


def test_two_models_meet_identical_streams():
    a_keys, a_log, a_img = _evaluate("zero")
    b_keys, b_log, b_img = _evaluate("bang")
    c_keys, c_log, _ = _evaluate("random")
    assert not all(np.array_equal(p, q) for p, q in zip(a_img, b_img, strict=True))
    assert a_keys == b_keys == c_keys
    assert a_log == b_log == c_log and len(a_log) > 10
    # the stream is a function of (seed, episode, step): evaluation order does not matter
    r_keys, r_log, _ = _evaluate("random", episodes=(2, 0, 1))
    assert sorted(r_keys) == sorted(a_keys) and sorted(r_log) == sorted(a_log)


def test_patches_drawn_identically_for_two_models():
    a_keys, _, a_img = _evaluate("zero")
    _, _, b_img = _evaluate("bang")
    assert sum(bool(k) for *_, k in a_keys) > 10
    for p, q in zip(a_img, b_img, strict=True):
        # black pixels: the static pivot plus the patch, whatever the pendulum does
        assert np.array_equal((p == 0).all(axis=(0, 1)), (q == 0).all(axis=(0, 1)))


def test_wrapper_fills_missing_parameters_and_refuses_typos():
    env = CorruptionWrapper(task(), "patches", 0.5, params={"area": 0.5})
    assert env.params == {**params_for("mujoco", "patches"), "area": 0.5}
    with pytest.raises(ValueError, match="aera"):
        CorruptionWrapper(task(), "patches", 0.5, params={"aera": 0.5})


# -- the hallucination bank through the wrapper -----------------------------------------
class OrderBank(HallucinationBank):
    def __init__(self):
        super().__init__(capacity=4, source="earlier")
        self.calls: list[tuple[str, int]] = []
        self.seen: list[dict[str, np.ndarray]] = []

    def begin_episode(self, episode):
        self.calls.append(("begin", episode))
        super().begin_episode(episode)

    def observe(self, episode, obs):
        self.calls.append(("observe", episode))
        self.seen.append({k: v.copy() for k, v in obs.items()})
        super().observe(episode, obs)


def test_bank_sees_begin_then_clean_observations():
    bank = OrderBank()
    env = CorruptionWrapper(task(), "failure", 1.0, mods=2, bank=bank)
    clean = task()
    env.reset(seed=3, options={"episode": 5})
    ref, _ = clean.reset(seed=3)
    obs, *_ = env.step(np.ones(1, np.float32))
    ref, *_ = clean.step(np.ones(1, np.float32))
    assert bank.calls == [("begin", 5), ("observe", 5), ("observe", 5)]
    assert not obs["image"].any()
    assert np.array_equal(bank.seen[-1]["image"], ref["image"]), "the bank gets clean obs"


def test_hallucination_from_the_warmup_set():
    bank = HallucinationBank(capacity=100).warmup(task(), episodes=3, seed=1, max_steps=20)
    stored = {bank._obs["image"][i].tobytes() for i in range(bank.size("image"))}
    env = CorruptionWrapper(task(30), "hallucination", 1.0, mods=1, bank=bank, seed=3)
    env.reset(seed=0, options={"episode": 0})
    hits = 0
    for _ in range(30):
        obs, *_, info = env.step(np.zeros(1, np.float32))
        if "image" in info["corrupted"]:
            assert obs["image"].tobytes() in stored
            hits += 1
    assert hits > 5
    with pytest.raises(ValueError, match="needs a bank"):
        CorruptionWrapper(task(), "hallucination", 1.0)


def test_hallucination_from_earlier_episodes():
    empty = CorruptionWrapper(task(20), "hallucination", 1.0, bank=HallucinationBank(
        capacity=100, source="earlier"))
    empty.reset(seed=0)
    with pytest.raises(EmptyBank):  # the first episode has nothing earlier to draw from
        empty.step(np.zeros(1, np.float32))

    bank = HallucinationBank(capacity=500, source="earlier")
    env = CorruptionWrapper(task(20), "hallucination", 1.0, mods=2, bank=bank)
    env.schedule.level = 0.0  # episode 0 runs clean and fills the bank
    obs, _ = env.reset(seed=0, options={"episode": 0})
    earlier = {obs["image"].tobytes()}
    for _ in range(20):
        earlier.add(env.step(np.zeros(1, np.float32))[0]["image"].tobytes())
    env.schedule.level = 1.0
    env.reset(seed=1, options={"episode": 1})
    for _ in range(10):
        obs, *_, info = env.step(np.ones(1, np.float32))
        assert info["corrupted"] == ["image", "sound"]
        assert obs["image"].tobytes() in earlier, "drawn from episode 0, never episode 1"


def test_every_family_runs_through_the_wrapper():
    bank = HallucinationBank(capacity=50).warmup(task(), episodes=1, seed=0, max_steps=10)
    for entry in CORRUPTIONS:
        env = CorruptionWrapper(task(10), entry.name, 1.0, mods=1, bank=bank,
                                params=params_for("pendulum", entry.name))
        obs, _ = env.reset(seed=0)
        for _ in range(10):
            obs, *_, info = env.step(np.zeros(1, np.float32))
            assert len(info["corrupted"]) == 1
            assert env.observation_space.contains(obs) or entry.name == "failure"


def test_make_bank_is_the_same_for_every_model():
    params = params_for("pendulum", "hallucination",
                        {"hallucination": {"warmup_episodes": 2, "warmup_max_steps": 10}})
    a = make_bank(task, 3, params)
    b = make_bank(task, 3, params)
    assert a.size("image") == b.size("image") == 22
    assert np.array_equal(a._obs["image"][:22], b._obs["image"][:22])
    assert not np.array_equal(a._obs["image"][:22], make_bank(task, 4, params)._obs["image"][:22])
    assert HallucinationBank.for_task("pendulum-av", params, 3, {"image_size": SIZE}).size(
        "image") == 22


@pytest.mark.parametrize("level,persist,built", [(0.0, 1, 0), (1.0, 1, 10), (1.0, 3, 10)])
def test_a_step_builds_its_stream_only_where_it_can_draw(monkeypatch, level, persist, built):
    import mmbench.wrappers as S

    calls = []
    real = S.stream_rng
    monkeypatch.setattr(S, "stream_rng", lambda *a: calls.append(a) or real(*a))
    env = CorruptionWrapper(task(), "gaussian", level, mods=1, persist=persist)
    env.reset(seed=0, options={"episode": 0})
    assert calls == []  # the reset observation is never corrupted
    for _ in range(10):
        env.step(env.action_space.sample())
    assert len(calls) == built  # persisting steps draw fresh noise: they need theirs too
    assert sum(env.counts.values()) == (0 if level == 0 else 10)
