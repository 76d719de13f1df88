"""Test-time corruptions: the family registry (``registry.py``), the families, their
parameters per suite, and the per-step schedule wrapper."""

from __future__ import annotations

from mmbench.corruptions.bank import EmptyBank, HallucinationBank, make_bank
from mmbench.corruptions.base import Context, Family, FamilyFn, UnsupportedKind
from mmbench.corruptions.params import PARAMS, params_for
from mmbench.corruptions.registry import CORRUPTIONS
from mmbench.corruptions.schedule import CorruptionSchedule, CorruptionWrapper, stream_rng

__all__ = ["CORRUPTIONS", "Context", "CorruptionSchedule", "CorruptionWrapper", "EmptyBank",
           "Family", "FamilyFn", "HallucinationBank", "PARAMS", "UnsupportedKind", "make_bank",
           "params_for", "stream_rng"]
