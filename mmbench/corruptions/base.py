"""A corruption family: a pure function of one modality's observation, its parameters
and a numpy Generator. It is valid for the modality kinds it names and refuses others.

A family sees ONE modality of one step with all its stacked frames (leading axis K) and
must return an array of the same shape and dtype; ``Family.__call__`` checks both, so a
family bug fails loudly instead of silently changing what the encoders see.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class UnsupportedKind(ValueError):
    """A family applied to a modality kind it does not name."""


@dataclass
class Context:
    """What a family may need beyond the array itself."""

    kind: str
    low: np.ndarray | float = 0
    high: np.ndarray | float = 255
    background: np.ndarray | None = None  # bool mask per stacked frame, True = background
    bank: Any = None  # hallucination bank: clean observations of other episodes
    key: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


FamilyFn = Callable[[np.ndarray, dict[str, Any], np.random.Generator, Context], np.ndarray]


@dataclass(frozen=True)
class Family:
    name: str
    kinds: frozenset[str]
    fn: FamilyFn
    #: needs the task's background mask (tasks skip the extra segmentation render otherwise)
    needs_background: bool = False
    #: needs a bank of clean observations of other episodes (``ctx.bank``), filled by a
    #: seeded warm-up before the first corrupted step
    needs_bank: bool = False

    def applies_to(self, kind: str) -> bool:
        return kind in self.kinds

    def candidates(self, kinds: dict[str, str]) -> list[str]:
        """The modality keys (of a task's ``{key: kind}``) this family can corrupt."""
        return [k for k, kind in kinds.items() if kind in self.kinds]

    def __call__(self, x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                 ctx: Context) -> np.ndarray:
        if ctx.kind not in self.kinds:
            raise UnsupportedKind(
                f"corruption '{self.name}' does not apply to {ctx.kind} modalities"
                f"{f' (key {ctx.key!r})' if ctx.key else ''}; "
                f"it applies to: {', '.join(sorted(self.kinds))}")
        out = self.fn(x, params, rng, ctx)
        if out.shape != x.shape or out.dtype != x.dtype:
            raise RuntimeError(f"corruption '{self.name}' returned {out.dtype}{out.shape} "
                               f"for an input of {x.dtype}{x.shape}")
        return out


def clip_to(x: np.ndarray, ctx: Context, dtype: np.dtype) -> np.ndarray:
    """Clip into the modality's valid range and cast back, never wrapping.

    Integer targets are rounded to nearest first: a plain cast truncates towards zero,
    which would bias additive noise by -0.5 grey levels.
    """
    y = np.clip(x, ctx.low, ctx.high)
    if np.issubdtype(dtype, np.integer):
        y = np.rint(y)
    return y.astype(dtype, copy=False)


def compact_bounds(b: np.ndarray | float) -> np.ndarray | float:
    """The smallest array that broadcasts to ``b``: constant axes collapse to length 1.

    Box bounds of a stacked image are full (K, C, H, W) arrays of one value; comparing and
    clipping against a scalar instead is several times faster and gives the same result.
    """
    a = np.asarray(b)
    if a.ndim == 0:
        return a.item()
    for axis in range(a.ndim):
        first = np.take(a, [0], axis=axis)
        if np.array_equal(a, np.broadcast_to(first, a.shape)):
            a = first
    if a.size == 1:
        return a.reshape(()).item()
    return np.ascontiguousarray(a)


def modality_bounds(env: Any, key: str) -> tuple[np.ndarray | float, np.ndarray | float]:
    """(low, high) that noise on modality ``key`` clips to and salt-and-pepper's extremes
    are: the task's ``valid_bounds(key)`` where it declares one (Fetch's points: the crop
    box, narrower than the observation space, which also admits the all-zero padding
    rows), else the observation space's bounds; compacted (``compact_bounds``)."""
    valid = getattr(env.unwrapped, "valid_bounds", None)
    declared = valid(key) if callable(valid) else None
    if declared is not None:
        lo, hi = declared
        return compact_bounds(np.asarray(lo)), compact_bounds(np.asarray(hi))
    space = env.observation_space[key]
    return compact_bounds(space.low), compact_bounds(space.high)


def scalar_bounds(ctx: Context) -> tuple[float, float] | None:
    """(low, high) as Python numbers when the bounds are uniform, else None."""
    lo, hi = compact_bounds(ctx.low), compact_bounds(ctx.high)
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)):
        return lo, hi
    return None
