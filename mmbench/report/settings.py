"""Runs trained differently in one table: the report flags them before it misleads.

A table puts models side by side as if trained alike; a 400-step run beside a 5,000-step
one is not. Each run's training settings are read from its ``config.json`` (run folders of
``--runs``, or the configs a bundle packed) and, where no config is at hand, from the
result rows' ``task_params``; a table whose runs differ in any of them (steps, task
parameters, SAC settings, train-time corruption...) says so in its caption with the keys
and their values, and the report's header names the keys.
"""

from __future__ import annotations

import json
from typing import Any

import pandas as pd

from mmbench.config import HASH_RULES, NEVER, _dotted
from mmbench.report.load import Run

#: the config sections that say how a run was trained (the model's own table is what a
#: row compares, the seed what its statistics average over)
SECTIONS = ("task", "train", "sac")
#: keys of those sections that are where or how fast, not what was trained
NOT_SETTINGS = {"task.name", "train.device"} | {k for k, r in HASH_RULES.items() if r is NEVER}


def _show(v: Any) -> str:
    return json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else str(v)


def settings_of(config: dict[str, Any]) -> dict[str, str]:
    """The training settings of one resolved run config, by dotted key."""
    flat = _dotted({k: config[k] for k in SECTIONS if isinstance(config.get(k), dict)})
    return {k: _show(v) for k, v in flat.items() if k not in NOT_SETTINGS}


def _from_rows(df: pd.DataFrame) -> dict[str, dict[str, str]]:
    """Each run's task parameters as its result rows recorded them."""
    out: dict[str, dict[str, str]] = {}
    if "task_params" not in df.columns:
        return out
    for rid, text in df.groupby("run_id")["task_params"].first().items():
        try:
            params = json.loads(str(text))
        except ValueError:
            continue
        if isinstance(params, dict) and params:
            out[str(rid)] = {f"task.params.{k}": _show(v) for k, v in params.items()}
    return out


def run_settings(df: pd.DataFrame, runs: list[Run]) -> dict[str, dict[str, str]]:
    """Each run's training settings by run id: its config where one is at hand, else what
    its rows recorded."""
    out = _from_rows(df)
    for ru in runs:
        if ru.config:
            out[ru.run_id] = settings_of(ru.config)
    return out


def differing(run_ids: list[str], settings: dict[str, dict[str, str]]) -> dict[str, list[str]]:
    """The keys on which the runs (those with known settings) disagree, each with its
    values in order; a key some runs lack counts as differing ("–" for those)."""
    known = [settings[r] for r in run_ids if r in settings]
    if len(known) < 2:
        return {}
    keys = sorted(set().union(*known))
    out = {}
    for k in keys:
        values = {s.get(k, "–") for s in known}
        if len(values) > 1:
            out[k] = sorted(values, key=lambda v: (len(v), v))
    return out


def flag_tables(tables: list[Any], df: pd.DataFrame, runs: list[Run]) -> str:
    """Mark each table whose runs were trained differently (``Table.mixed``, shown in its
    caption); the header's line naming every key that differs, empty where none does."""
    settings = run_settings(df, runs)
    keys: dict[str, set[str]] = {}
    for t in tables:
        t.mixed = differing(t.run_ids, settings)
        for k, v in t.mixed.items():
            keys.setdefault(k, set()).update(v)
    if not keys:
        return ""
    n = sum(bool(t.mixed) for t in tables)
    what = "; ".join(f"{k} {', '.join(sorted(v, key=lambda x: (len(x), x)))}"
                     for k, v in sorted(keys.items()))
    return (f"WARNING: {n} table(s) put runs trained differently side by side ({what}); "
            "see their captions")


__all__ = ["differing", "flag_tables", "run_settings", "settings_of"]
