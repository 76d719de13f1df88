"""The result row, declared once: every Parquet column of a cell, its type and its meaning.

The evaluator builds its rows through ``row``, the store checks what it writes with
``conform``, and the documentation's results page is ``markdown_table``: a column added
here reaches all three, and a frame that lacks one or carries another is refused rather
than written with a hole or a stray field that a report would later misread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class Column:
    name: str
    dtype: str  # pandas/arrow dtype name
    doc: str  # one line


#: in Parquet column order (a cell's file lists them so)
COLUMNS: tuple[Column, ...] = (
    Column("task", "string", "registered task the run was trained on (`mmbench list`)"),
    Column("variant", "string", "a suite's name for a task variant; empty for the plain task"),
    Column("model", "string", "registered fusion model of the run"),
    Column("seed", "int64", "training seed of the run"),
    Column("checkpoint", "string", "checkpoint evaluated: `best` (on validation) or `final`"),
    Column("checkpoint_step", "int64", "environment step the checkpoint was saved at "
           "(-1 when the checkpoint does not say)"),
    Column("corruption", "string", "corruption family of the cell"),
    Column("mods", "int64", "modalities corrupted at once at each corrupted step"),
    Column("persist", "int64", "steps a corruption event holds once started (`--persist`)"),
    Column("modality", "string", "the one modality corrupted, or `any`: `mods` of them "
           "drawn uniformly (files written before the column read back as `any`)"),
    Column("level", "float64", "probability that a corruption event starts at a step "
           "with none running; NaN in an adversary's rows (`budget` instead)"),
    Column("adversary", "string", "who chose the corrupted steps: `none` (the random "
           "schedule at `level`) or a budgeted adversary (`random`, `action`, `critic`; "
           "docs/adversary.md); files written before the column read back as `none`"),
    Column("budget", "int64", "an adversary's corrupted steps per episode (each on `mods` "
           "modalities); -1 for the random schedule (and files written before the column)"),
    Column("episode", "int64", "evaluation episode index: the same start state and "
           "corruption stream for every model and seed"),
    Column("return", "float64", "undiscounted return of the episode"),
    Column("length", "int64", "steps the episode lasted"),
    Column("corrupted_steps", "string", "JSON object: corrupted steps per modality"),
    Column("corrupted_rate", "float64", "realised fraction of corrupted chances: corrupted "
           "steps over `mods` x `length` (the first observation is never corrupted)"),
    Column("differed_steps", "string", "JSON object: steps per modality whose observation, "
           "as the policy received it, differed from the clean one (the canary); `null` in "
           "files written before it"),
    Column("canary_flag", "boolean", "true where this level of the cell had corruption "
           "scheduled that did not reach the policy: far fewer differing steps than "
           "scheduled ones (beyond what the family allows), or steps differing unscheduled; "
           "empty (unknown) in files written before the canary"),
    Column("adversary_steps", "string", "JSON object: the steps an adversary spent its "
           "budget on, per modality (`corrupted_steps` counts them); `null` for the random "
           "schedule"),
    Column("eval_seed", "int64", "evaluation seed the start states and streams derive from"),
    Column("run_id", "string", "run folder name: task, variant, model and seed"),
    Column("config_hash", "string", "hash of the run's resolved config"),
    Column("task_params", "string", "JSON object: every parameter that defines the task, "
           "its defaults included"),
    Column("corruption_params", "string", "JSON object: the family's parameters after "
           "the run's and the command line's overrides"),
    Column("version", "string", "mmbench version that trained the run"),
    Column("plugins", "string", "JSON object: for the run's task, its model and the cell's "
           "family, each that came from a plugin, its package and version as evaluated "
           "(`{\"model\": \"my-fusion 0.1.0\"}`); `{}`: all built in"),
    Column("cell_seconds", "float64", "wall time of the whole cell (every level and episode, "
           "the same in each of its rows); NaN in files written before it"),
    Column("steps_per_second", "float64", "environment steps of the cell over its wall time; "
           "NaN in files written before it"),
)

#: the columns that measure the machine, not the policy: they vary run to run, so a test
#: that compares two evaluations for equality leaves them out (``without_timing``)
TIMING: tuple[str, ...] = ("cell_seconds", "steps_per_second")

NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
DTYPES: dict[str, str] = {c.name: c.dtype for c in COLUMNS}

#: what a column added since the first results reads as in a file (or a frame from an older
#: writer) without it: unknown, never a value that would pass for a measurement
LEGACY: dict[str, Any] = {"modality": "any", "differed_steps": "null", "canary_flag": pd.NA,
                          "plugins": "{}",  # no plugin could make results before plugins
                          # adversaries came after the random schedule: older files hold it
                          "adversary": "none", "budget": -1, "adversary_steps": "null",
                          "cell_seconds": float("nan"), "steps_per_second": float("nan")}


def without_timing(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` less the ``TIMING`` columns it has, for comparing two evaluations' rows."""
    return df.drop(columns=[c for c in TIMING if c in df.columns])


def with_legacy(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with each ``LEGACY`` column it lacks filled as unknown, in its own dtype."""
    missing = [n for n in LEGACY if n not in df.columns]
    if not missing:
        return df
    df = df.copy()
    for n in missing:
        df[n] = pd.Series([LEGACY[n]] * len(df), dtype=DTYPES[n], index=df.index)
    return df


def markdown_table() -> str:
    """The schema as the documentation shows it, so the page cannot drift from the code."""
    lines = ["| name | type | meaning |", "| --- | --- | --- |"]
    lines += [f"| `{c.name}` | {c.dtype} | {c.doc.replace('|', chr(92) + '|')} |"
              for c in COLUMNS]
    return "\n".join(lines) + "\n"


def _check_names(names: Any, what: str) -> None:
    missing = sorted(set(NAMES) - set(names))
    extra = sorted(set(names) - set(NAMES))
    if missing or extra:
        parts = ([f"lack columns: {missing}"] if missing else []) + (
            [f"carry columns outside the schema: {extra}"] if extra else [])
        raise ValueError(f"{what} {'; '.join(parts)} (schema: mmbench/results.py)")


def row(**values: Any) -> dict[str, Any]:
    """One result row, in column order; a missing or unknown column is an error here, at
    the writer, not later in a report."""
    _check_names(values, "a result row would")
    return {n: values[n] for n in NAMES}


def _cast(s: pd.Series, dtype: str) -> pd.Series:
    """``s`` as ``dtype``, refusing what the cast would change or invent: text in a number
    column, a fraction in an integer column, a number or a gap in a text column."""
    name = s.name
    if s.empty:
        return s.astype(dtype)
    if dtype == "boolean":
        if not all(v is pd.NA or isinstance(v, (bool, np.bool_)) for v in s.tolist()):
            raise TypeError(f"result column '{name}' holds values that are not true/false")
        return s.astype("boolean")
    if dtype == "string":
        if not all(isinstance(v, str) for v in s.tolist()):
            raise TypeError(f"result column '{name}' holds values that are not text")
        return s.astype("string")
    if str(s.dtype) == dtype:  # a number column already of its type (a conformed frame)
        return s
    if not pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s):
        raise TypeError(f"result column '{name}' is {s.dtype}, not a number ({dtype})")
    out = s.astype(dtype)
    if dtype.startswith("int") and pd.api.types.is_float_dtype(s) and not (out == s).all():
        raise ValueError(f"result column '{name}' holds non-integer values ({dtype})")
    return out


def conform(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` in the schema's column order and dtypes, with a fresh index (none written)."""
    _check_names(df.columns, "result rows")
    out = pd.DataFrame({n: _cast(df[n], DTYPES[n]) for n in NAMES})
    return out.reset_index(drop=True)


def frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Rows made by ``row`` as one conformed frame (an empty list gives the empty schema)."""
    return conform(pd.DataFrame(rows, columns=list(NAMES)))


__all__ = ["COLUMNS", "DTYPES", "LEGACY", "NAMES", "TIMING", "Column", "conform", "frame",
           "markdown_table", "row", "with_legacy", "without_timing"]
