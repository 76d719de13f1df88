"""The corruption registry. A new family is one function plus one registration line
(and its parameters in each suite's table in ``params.py``)."""

from __future__ import annotations

from mmbench.corruptions import families as F
from mmbench.corruptions.base import Context, Family, FamilyFn, UnsupportedKind
from mmbench.corruptions.params import PARAMS, params_for
from mmbench.registry import Registry

CORRUPTIONS: Registry[Family] = Registry("corruption")


def _reg(name: str, kinds: frozenset[str], fn: FamilyFn, description: str,
         needs_background: bool = False) -> None:
    CORRUPTIONS.register(name, Family(name, kinds, fn, needs_background), description,
                         kinds=sorted(kinds))


_reg("gaussian", F.ALL_KINDS, F.gaussian,
     "additive N(0, sigma^2) noise, clipped to the valid range")
_reg("salt_pepper", F.ALL_KINDS, F.salt_pepper,
     "each element set to its min or max with probability ratio (50/50)")
_reg("patches", F.IMAGE_KINDS, F.patches, "a random rectangle of the image (area fraction) zeroed")
_reg("puzzle", F.IMAGE_KINDS, F.puzzle, "the image cut into a 3x3 grid and the tiles shuffled")
_reg("texture", F.RGB_ONLY, F.texture, "the background replaced by a procedural texture",
     needs_background=True)
_reg("failure", F.ALL_KINDS, F.failure, "the modality is set to zeros")
_reg("hallucination", F.ALL_KINDS, F.hallucination,
     "replaced by a clean observation of the same modality from another episode")

# after CORRUPTIONS exists: schedule.py imports it from this (partly initialised) module
from mmbench.corruptions.bank import EmptyBank, HallucinationBank, make_bank  # noqa: E402
from mmbench.corruptions.schedule import (  # noqa: E402
    CorruptionSchedule,
    CorruptionWrapper,
    stream_rng,
)

__all__ = ["CORRUPTIONS", "Context", "CorruptionSchedule", "CorruptionWrapper", "EmptyBank",
           "Family", "HallucinationBank", "PARAMS", "UnsupportedKind", "make_bank",
           "params_for", "stream_rng"]
