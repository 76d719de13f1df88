"""A corruption family: a pure function of one modality's observation, its parameters
and a numpy Generator. It is valid for the modality kinds it names and refuses others."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np


class UnsupportedKind(ValueError):
    pass


@dataclass
class Context:
    """What a family may need beyond the array itself."""

    kind: str
    low: np.ndarray | float = 0
    high: np.ndarray | float = 255
    background: np.ndarray | None = None  # bool mask per stacked frame (rgb only)
    bank: Any = None  # hallucination bank: clean observations of other episodes
    key: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


FamilyFn = Callable[[np.ndarray, dict[str, Any], np.random.Generator, Context], np.ndarray]


@dataclass(frozen=True)
class Family:
    name: str
    kinds: frozenset[str]
    fn: FamilyFn

    def applies_to(self, kind: str) -> bool:
        return kind in self.kinds

    def __call__(self, x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
                 ctx: Context) -> np.ndarray:
        if ctx.kind not in self.kinds:
            raise UnsupportedKind(
                f"corruption '{self.name}' does not apply to {ctx.kind} modalities; "
                f"it applies to: {', '.join(sorted(self.kinds))}")
        return self.fn(x, params, rng, ctx)


def clip_to(x: np.ndarray, ctx: Context, dtype: np.dtype) -> np.ndarray:
    """Clip into the modality's valid range and cast back, never wrapping."""
    return np.clip(x, ctx.low, ctx.high).astype(dtype, copy=False)
