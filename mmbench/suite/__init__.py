"""Suites: one TOML file per experiment, planned into units (training runs, evaluation
cells) that are keyed, claimed, run on a backend (local pool or Ray) and accounted for.

``loader`` reads and checks a suite, ``units`` defines a unit (key, artefact, claim),
``runner`` plans, runs, reports and prints status, ``backends`` runs units, ``cost``
estimates hours from measured per-step times.
"""

from mmbench.suite.loader import EvalGrid, Suite, SuiteError, load_suite
from mmbench.suite.runner import (
    Plan,
    SuiteFailed,
    dry_run_text,
    plan_suite,
    run_suite,
    status_text,
)

__all__ = ["EvalGrid", "Plan", "Suite", "SuiteError", "SuiteFailed", "dry_run_text",
           "load_suite", "plan_suite", "run_suite", "status_text"]
