"""Test-time corruptions: the family type and the paper's families (``families.py``), their
registry (``registry.py``), their parameters per suite (``params.py``), the hallucination
bank (``bank.py``) and the canary (``canary.py``). The per-step schedule that applies them
is a wrapper, ``mmbench.wrappers.CorruptionWrapper``, beside the frame stack.

This package's names are what a corruption plugin needs; it imports nothing that builds
tasks, so the wrappers and the tasks can import it."""

from __future__ import annotations

from mmbench.corruptions.families import (
    Context,
    Family,
    FamilyFn,
    UnsupportedKind,
    clip_to,
    compact_bounds,
    modality_bounds,
)
from mmbench.corruptions.params import PARAMS, params_for
from mmbench.corruptions.registry import CORRUPTIONS

__all__ = ["CORRUPTIONS", "Context", "Family", "FamilyFn", "PARAMS", "UnsupportedKind",
           "clip_to", "compact_bounds", "modality_bounds", "params_for"]
