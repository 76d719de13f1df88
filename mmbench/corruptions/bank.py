"""Clean observations of other episodes, for the ``hallucination`` corruption.

The paper replaces a modality by "another in-distribution observation from another
trajectory" (the authors' code used the episode's own first observation instead). The
bank keeps a bounded reservoir of CLEAN stacked observations per modality key, each
tagged with its episode, and hands out one that never comes from the current episode.

Two sources:

* ``"warmup"`` (default): only observations of a seeded random-action rollout
  (``warmup``) are drawn. The bank is then frozen: what every model sees depends only on
  (warm-up seed, evaluation seed, episode, step), so the stream stays paired across models
  and the first evaluated episode has something to draw from.
* ``"earlier"``: observations of the evaluation episodes themselves are added as they
  come (``CorruptionWrapper`` calls ``begin_episode`` then ``observe`` with the clean obs
  before corrupting it), plus any warm-up data. Closer to the paper's wording, but what is
  drawn depends on the model's own trajectories, so it is NOT a paired stream.

Warm-up episodes are tagged -1, -2, ...; evaluation episodes are >= 0, so the two never
collide. Use one bank per evaluation run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

SOURCES = ("warmup", "earlier")
BANK_TAG = 0xBA4C  # separates the bank's seeded streams from the corruption stream


class EmptyBank(RuntimeError):
    """The bank has no observation of this key from any episode but the current one."""


class HallucinationBank:
    """A bounded reservoir of clean stacked observations per modality key."""

    def __init__(self, capacity: int = 2000, source: str = "warmup", seed: int = 0):
        if source not in SOURCES:
            raise ValueError(f"hallucination source '{source}' unknown; valid: "
                             f"{', '.join(SOURCES)}")
        if capacity < 1:
            raise ValueError(f"bank capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.source = source
        self.seed = int(seed)
        self.episode: int | None = None  # the episode being evaluated now
        self._obs: dict[str, np.ndarray] = {}
        self._ep: dict[str, np.ndarray] = {}
        self._n: dict[str, int] = {}  # filled slots
        self._seen: dict[str, int] = {}  # observations offered (reservoir sampling)
        self._rng = np.random.default_rng([BANK_TAG, self.seed])

    @classmethod
    def from_params(cls, params: dict[str, Any], seed: int = 0) -> HallucinationBank:
        """A bank configured from the ``hallucination`` parameter table."""
        return cls(capacity=int(params.get("capacity", 2000)),
                   source=str(params.get("source", "warmup")), seed=seed)

    @classmethod
    def for_task(cls, task_name: str, params: dict[str, Any] | None = None, seed: int = 0,
                 task_params: dict[str, Any] | None = None) -> HallucinationBank:
        """``make_bank`` on a fresh copy of the registered task."""
        from mmbench.tasks import make_task

        return make_bank(lambda: make_task(task_name, task_params), seed, params or {})

    # -- filling ---------------------------------------------------------------------
    def begin_episode(self, episode: int) -> None:
        self.episode = int(episode)

    def observe(self, episode: int, obs: dict[str, np.ndarray]) -> None:
        """Offer the clean observation of an evaluation step (kept only if source=earlier)."""
        if self.source == "earlier":
            self._add(int(episode), obs)

    def warmup(self, env: gym.Env, episodes: int = 10, seed: int = 0,
               max_steps: int | None = None) -> HallucinationBank:
        """Fill the bank from ``episodes`` seeded random-action episodes of a CLEAN ``env``.

        Pass a task from ``make_task`` (a corruption wrapper around it is looked through).
        The env's resets are seeded from ``seed``, so the warm-up set is reproducible.
        """
        from mmbench.wrappers import CorruptionWrapper

        while isinstance(env, CorruptionWrapper):
            env = env.env
        seeds = np.random.SeedSequence([BANK_TAG, int(seed)]).generate_state(max(episodes, 1))
        act_rng = np.random.default_rng([BANK_TAG, int(seed), 1])
        space = env.action_space
        uniform = (isinstance(space, spaces.Box) and bool(np.all(np.isfinite(space.low)))
                   and bool(np.all(np.isfinite(space.high))))
        if not uniform:
            space.seed(int(seeds[0]))
        for i in range(int(episodes)):
            tag = -(i + 1)
            obs, _ = env.reset(seed=int(seeds[i]))
            self._add(tag, obs)
            t = 0
            while max_steps is None or t < max_steps:
                if uniform:
                    action = act_rng.uniform(space.low, space.high).astype(space.dtype)
                else:
                    action = space.sample()
                obs, _, terminated, truncated, _ = env.step(action)
                self._add(tag, obs)
                t += 1
                if terminated or truncated:
                    break
        return self

    def _add(self, episode: int, obs: dict[str, np.ndarray]) -> None:
        for key, value in obs.items():
            value = np.asarray(value)
            if key not in self._obs:
                self._obs[key] = np.empty((self.capacity, *value.shape), value.dtype)
                self._ep[key] = np.empty(self.capacity, np.int64)
                self._n[key] = 0
                self._seen[key] = 0
            store = self._obs[key]
            if value.shape != store.shape[1:]:
                raise ValueError(f"bank key {key!r}: observation shape {value.shape} differs "
                                 f"from the stored {store.shape[1:]}")
            n, seen = self._n[key], self._seen[key]
            if n < self.capacity:
                slot = n
                self._n[key] = n + 1
            else:  # reservoir sampling (Algorithm R): a uniform sample of all offered
                slot = int(self._rng.integers(0, seen + 1))
            self._seen[key] = seen + 1
            if slot < self.capacity:
                store[slot] = value
                self._ep[key][slot] = episode

    # -- drawing ---------------------------------------------------------------------
    def size(self, key: str) -> int:
        return self._n.get(key, 0)

    def episodes(self, key: str) -> np.ndarray:
        """The episode tag of every stored observation of ``key``."""
        return self._ep[key][: self.size(key)].copy() if key in self._ep else np.empty(0, int)

    def sample(self, key: str, rng: np.random.Generator,
               exclude_episode: int | None = None) -> np.ndarray:
        """A copy of one stored observation of ``key`` from an episode other than the
        current one (``exclude_episode``, default: the one named by ``begin_episode``)."""
        exclude = self.episode if exclude_episode is None else exclude_episode
        n = self.size(key)
        if n == 0:
            candidates = np.empty(0, np.intp)
        elif exclude is None:
            candidates = np.arange(n)
        else:
            candidates = np.flatnonzero(self._ep[key][:n] != exclude)
        if candidates.size == 0:
            hint = ("call HallucinationBank.warmup(env, episodes, seed) before evaluating"
                    if self.source == "warmup" else
                    "warm it up first, or evaluate another episode before this one")
            raise EmptyBank(f"hallucination bank ({self.source}) holds no observation of "
                            f"{key!r} from an episode other than {exclude}; {hint}")
        return self._obs[key][candidates[int(rng.integers(candidates.size))]].copy()

    def __repr__(self) -> str:
        sizes = ", ".join(f"{k}={n}" for k, n in self._n.items())
        return (f"HallucinationBank(source={self.source!r}, capacity={self.capacity}, "
                f"sizes: {sizes or 'empty'})")


def make_bank(make: Callable[[], gym.Env], seed: int,
              params: dict[str, Any]) -> HallucinationBank:
    """The evaluator's bank: configured from the ``hallucination`` parameter table and
    warmed up on ``make()`` (a fresh clean task, closed afterwards) from ``seed`` alone, so
    every model evaluated with that seed draws from the same set. Warmed up for both
    sources, so the first evaluated episode can hallucinate too."""
    bank = HallucinationBank.from_params(params, seed)
    max_steps = params.get("warmup_max_steps")
    env = make()
    try:
        bank.warmup(env, episodes=int(params.get("warmup_episodes", 10)), seed=seed,
                    max_steps=None if max_steps is None else int(max_steps))
    finally:
        env.close()
    return bank
