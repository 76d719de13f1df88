"""The corruption families of the paper's appendix ("Noises")."""

from __future__ import annotations

from typing import Any

import numpy as np

from mmbench.corruptions.base import Context, clip_to

IMAGE_KINDS = frozenset({"rgb", "depth"})
ALL_KINDS = frozenset({"rgb", "depth", "vector", "points"})


def _sigma(params: dict[str, Any], kind: str) -> float:
    return float({"points": params["sigma_points"], "vector": params["sigma_vector"]}
                 .get(kind, params["sigma"]))


def gaussian(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
             ctx: Context) -> np.ndarray:
    """Additive N(0, sigma^2), clipped to the valid range (the authors' cast wrapped)."""
    noise = rng.standard_normal(x.shape, dtype=np.float32) * _sigma(params, ctx.kind)
    return clip_to(x.astype(np.float32) + noise, ctx, x.dtype)


def failure(x: np.ndarray, params: dict[str, Any], rng: np.random.Generator,
            ctx: Context) -> np.ndarray:
    """The sensor returns zeros."""
    return np.zeros_like(x)
