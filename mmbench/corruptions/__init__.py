"""The corruption registry. A new family is one function plus one registration line."""

from __future__ import annotations

from mmbench.corruptions import families as F
from mmbench.corruptions.base import Context, Family, UnsupportedKind
from mmbench.corruptions.params import PARAMS, params_for
from mmbench.registry import Registry

CORRUPTIONS: Registry[Family] = Registry("corruption")


def _reg(name: str, kinds: frozenset[str], fn, description: str) -> None:
    CORRUPTIONS.register(name, Family(name, kinds, fn), description)


_reg("gaussian", F.ALL_KINDS, F.gaussian, "additive N(0, sigma^2) noise, clipped to the valid range")
_reg("failure", F.ALL_KINDS, F.failure, "the modality is set to zeros")

__all__ = ["CORRUPTIONS", "Context", "Family", "PARAMS", "UnsupportedKind", "params_for"]
