"""The corruption schedule and wrapper at their edges: exact probabilities at the boundary,
the stream each step draws from, episode numbering, banks, messages and defaults."""

from __future__ import annotations

import numpy as np
import pytest

import tests.helpers  # noqa: F401  (registers test/match-target)
from mmbench.corruptions import Family
from mmbench.tasks import make_task
from mmbench.wrappers import CorruptionSchedule, CorruptionWrapper, stream_rng


def pendulum(max_steps: int = 30):
    return make_task("pendulum-av", {"image_size": 16, "max_steps": max_steps})


class FixedRng:
    """A stand-in generator whose uniform draw is a chosen number."""

    def __init__(self, u: float):
        self.u = u

    def random(self):
        return self.u

    def choice(self, n, size, replace):
        assert replace is False
        return np.arange(size)


def test_an_event_starts_iff_the_uniform_draw_is_below_the_level():
    s = CorruptionSchedule(["a", "b"], 0.5, mods=1)
    assert s.step(FixedRng(0.4999), 1) == ["a"]
    s.reset()
    assert s.step(FixedRng(0.5), 1) == []  # P(U < p) = p for U uniform on [0, 1)
    z = CorruptionSchedule(["a"], 0.0, mods=1)
    assert z.step(FixedRng(0.0), 1) == []  # level 0 never corrupts, even on a 0.0 draw


def test_level_bounds_are_inclusive():
    for level in (0.0, 1.0):
        assert CorruptionSchedule(["a"], level, mods=1).level == level
    for level in (-1e-9, 1.0 + 1e-9):
        with pytest.raises(ValueError, match=f"^level {level} outside \\[0, 1\\]$"):
            CorruptionSchedule(["a"], level, mods=1)


def test_a_fresh_schedule_behaves_as_a_reset_one():
    fresh = CorruptionSchedule(["a", "b"], 1.0, mods=1, persist=3)
    assert fresh.step(stream_rng(0, 0, 1), 1) != []  # level 1: the very first step hits


def test_modalities_of_one_event_are_distinct_and_sorted():
    s = CorruptionSchedule(["c", "a", "b"], 1.0, mods=3)
    for t in range(1, 200):
        s.reset()
        keys = s.step(stream_rng(1, 0, t), t)
        assert keys == ["c", "a", "b"]  # candidate order, each once
    two = CorruptionSchedule(["x", "y", "z"], 1.0, mods=2)
    seen = set()
    for t in range(1, 300):
        two.reset()
        keys = two.step(stream_rng(2, 0, t), t)
        assert len(set(keys)) == 2
        seen.add(tuple(keys))
    assert seen == {("x", "y"), ("x", "z"), ("y", "z")}


def test_schedule_messages_name_the_bad_value_and_the_choices():
    with pytest.raises(ValueError, match="^--mods 3 but only 2 modalities can be corrupted: "
                                         "image, sound$"):
        CorruptionSchedule(["image", "sound"], 0.5, mods=3)
    with pytest.raises(ValueError, match="^persist must be an integer >= 1, got 1.5$"):
        CorruptionSchedule(["a"], 0.5, mods=1, persist=1.5)
    with pytest.raises(ValueError, match="^mods must be an integer >= 0, got 0.5$"):
        CorruptionSchedule(["a"], 0.5, mods=0.5)
    s = CorruptionSchedule(["a"], 0.5, mods=1.0, persist=2.0)
    assert (s.mods, s.persist) == (1, 2) and isinstance(s.mods, int)


# -- the wrapper ---------------------------------------------------------------------------
def test_wrapper_defaults():
    env = CorruptionWrapper(pendulum(), "gaussian", 0.5)
    assert env.schedule.mods == 1 and env.schedule.persist == 1 and env.seed == 0
    assert env.counts == {"image": 0, "sound": 0} and env.bank is None
    assert env.schedule.candidates == ["image", "sound"]


def test_each_step_draws_from_the_stream_of_its_seed_episode_and_step():
    env = CorruptionWrapper(pendulum(40), "gaussian", 0.4, mods=1, persist=2, seed=11)
    ref = CorruptionSchedule(["image", "sound"], 0.4, mods=1, persist=2)
    for ep in (3, 0):
        _, info = env.reset(seed=ep, options={"episode": ep})
        assert env.t == 0 and info["corrupted"] == []
        ref.reset()
        got, want = [], []
        for t in range(1, 41):
            *_, info = env.step(np.zeros(1, np.float32))
            assert env.t == t
            got.append(info["corrupted"])
            want.append(list(ref.step(stream_rng(11, ep, t), t)))
        assert got == want and any(got)


def test_episodes_are_numbered_from_zero_without_options():
    env = CorruptionWrapper(pendulum(), "failure", 0.5, seed=4)
    for i in range(3):
        env.reset(seed=i)
        assert env.episode == i
    env.reset(seed=0, options={"episode": 10})
    assert env.episode == 10
    env.reset(seed=0)
    assert env.episode == 11
    env.reset(seed=0, options={"other": 1})
    assert env.episode == 12


def test_set_level_changes_the_rate_and_checks_its_argument():
    env = CorruptionWrapper(pendulum(30), "failure", 0.0, seed=0)
    env.set_level(1.0)
    assert env.schedule.level == 1.0 and isinstance(env.schedule.level, float)
    env.reset(seed=0, options={"episode": 0})
    *_, info = env.step(np.zeros(1, np.float32))
    assert info["corrupted"] != []
    env.set_level(0)
    env.reset(seed=0, options={"episode": 0})
    *_, info = env.step(np.zeros(1, np.float32))
    assert info["corrupted"] == [] and env.schedule.level == 0.0
    for bad in (-0.1, 1.1):
        with pytest.raises(ValueError, match=f"^level {bad} outside \\[0, 1\\]$"):
            env.set_level(bad)
    env.set_level(1)
    assert env.schedule.level == 1.0


def test_reset_options_reach_the_task():
    seen = []
    inner = pendulum()
    real = inner.reset

    def reset(**kw):
        seen.append(kw.get("options"))
        return real(**kw)

    inner.reset = reset
    env = CorruptionWrapper(inner, "gaussian", 0.5)
    env.reset(seed=1, options={"episode": 2, "x": 3})
    assert seen == [{"episode": 2, "x": 3}]


def test_tasks_without_background_masks_are_corrupted():
    env = CorruptionWrapper(make_task("test/match-target", frame_stack=1), "gaussian", 1.0,
                            mods=2)
    env.reset(seed=0)
    for _ in range(3):
        obs, *_, info = env.step(np.zeros(1, np.float32))
        assert info["corrupted"] == ["a", "b"]
    assert env.counts == {"a": 3, "b": 3}


def test_a_family_for_none_of_the_modalities_is_refused_with_the_kinds():
    with pytest.raises(ValueError, match=r"^corruption 'patches' applies to none of this task's "
                                         r"modalities \(a:vector, b:vector\)$"):
        CorruptionWrapper(make_task("test/match-target"), "patches", 0.5)


def test_hallucination_without_a_bank_says_how_to_make_one():
    with pytest.raises(ValueError) as err:
        CorruptionWrapper(pendulum(), "hallucination", 0.5)
    assert str(err.value) == (
        "corruption 'hallucination' needs a bank: CorruptionWrapper(..., "
        "bank=HallucinationBank().warmup(make_task(name), episodes, seed))")


class SampleOnlyBank:
    """A bank with only ``sample``: the wrapper must not call what it lacks."""

    def __init__(self, obs):
        self.obs = obs
        self.excluded: list[int | None] = []

    def sample(self, key, rng, exclude_episode=None):
        self.excluded.append(exclude_episode)
        return self.obs[key].copy()


def test_a_bank_without_episode_hooks_is_told_the_episode_to_exclude():
    env0 = pendulum()
    obs0, _ = env0.reset(seed=99)
    bank = SampleOnlyBank(obs0)
    env = CorruptionWrapper(pendulum(), "hallucination", 1.0, mods=1, bank=bank)
    env.reset(seed=0, options={"episode": 6})
    for _ in range(3):
        obs, *_, info = env.step(np.zeros(1, np.float32))
        key = info["corrupted"][0]
        np.testing.assert_array_equal(obs[key], obs0[key])
    assert bank.excluded == [6, 6, 6]


def test_the_family_sees_the_step_context():
    env = CorruptionWrapper(pendulum(), "failure", 1.0, mods=2, seed=5)
    ctxs = []
    real = env.family

    def fn(x, params, rng, ctx):
        ctxs.append(ctx)
        return real(x, params, rng, ctx)

    env.family = Family(real.name, real.kinds, fn)
    env.reset(seed=0, options={"episode": 2})
    env.step(np.zeros(1, np.float32))
    by_key = {c.key: c for c in ctxs}
    assert set(by_key) == {"image", "sound"}
    img, snd = by_key["image"], by_key["sound"]
    assert (img.kind, snd.kind) == ("rgb", "vector")
    assert (img.low, img.high) == (0, 255)
    assert img.background is not None and img.background.shape == (3, 16, 16)
    assert snd.background is None
    np.testing.assert_array_equal(np.broadcast_to(snd.low, (3, 6)),
                                  env.observation_space["sound"].low)
    assert img.extra == {"episode": 2} and img.bank is None


def test_target_candidates_any_or_one_named_modality_with_its_messages():
    from mmbench.corruptions.registry import ANY, target_candidates

    kinds = {"image": "rgb", "sound": "vector"}
    assert target_candidates(kinds, "gaussian", None, 2) == ["image", "sound"]
    assert target_candidates(kinds, "gaussian", ANY, 2) == ["image", "sound"]
    assert target_candidates(kinds, "gaussian", "sound", 1) == ["sound"]
    with pytest.raises(ValueError) as e:
        target_candidates(kinds, "gaussian", "depth", 1)
    assert str(e.value) == ("--modality 'depth': the task has no such modality; valid "
                            "choices: any, image, sound")
    with pytest.raises(ValueError) as e:
        target_candidates(kinds, "patches", "sound", 1)
    assert str(e.value) == ("--modality 'sound': 'patches' does not apply to vector "
                            "modalities; valid choices for it: any, image")
    with pytest.raises(ValueError) as e:
        target_candidates(kinds, "gaussian", "sound", 2)
    assert str(e.value) == ("--modality 'sound' corrupts that one modality: --mods must "
                            "be 1, got 2")


def test_a_named_modality_is_the_only_one_corrupted():
    env = CorruptionWrapper(pendulum(), "gaussian", 1.0, mods=1, modality="sound")
    env.reset(seed=0, options={"episode": 0})
    for _ in range(8):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert info["corrupted"] == ["sound"]
    assert env.counts == {"image": 0, "sound": 8}
    assert env.modality == "sound"


@pytest.mark.parametrize("mods,level", [(0, 1.0), (1, 0.0)])
def test_no_stream_is_built_where_no_event_can_happen(monkeypatch, mods, level):
    import mmbench.wrappers as S

    built = []
    real = S.stream_rng
    monkeypatch.setattr(S, "stream_rng", lambda *a: built.append(a) or real(*a))
    env = CorruptionWrapper(pendulum(), "gaussian", level, mods=mods)
    env.reset(seed=0, options={"episode": 0})
    for _ in range(5):
        env.step(env.action_space.sample())
    assert built == [] and sum(env.counts.values()) == 0
