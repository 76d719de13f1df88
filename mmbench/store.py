"""The results store: a folder of Parquet files, one per evaluated cell.

A cell is (run, corruption, mods, persist, checkpoint, evaluation seed) and holds one row
per (level, episode). Each file is written to a temporary name and renamed into place, so
concurrent writers and interrupted runs never leave a half-written table; re-evaluating a
cell replaces its file, evaluating a new cell adds one.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pandas as pd

COLUMNS = {
    "task": "string", "variant": "string", "model": "string", "seed": "int64",
    "checkpoint": "string", "checkpoint_step": "int64", "corruption": "string",
    "mods": "int64", "persist": "int64", "level": "float64", "episode": "int64",
    "return": "float64", "length": "int64", "corrupted_steps": "string",
    "corrupted_rate": "float64", "eval_seed": "int64", "run_id": "string",
    "config_hash": "string", "task_params": "string", "corruption_params": "string",
    "version": "string",
}


def cell_name(run_id: str, corruption: str, mods: int, persist: int, checkpoint: str,
              eval_seed: int) -> str:
    return f"{run_id}__{corruption}__m{mods}__k{persist}__{checkpoint}__e{eval_seed}.parquet"


def write_cell(results: Path, name: str, df: pd.DataFrame) -> Path:
    results.mkdir(parents=True, exist_ok=True)
    missing = set(COLUMNS) - set(df.columns)
    if missing:
        raise ValueError(f"result rows lack columns: {sorted(missing)}")
    df = df[list(COLUMNS)].astype(COLUMNS)
    path = results / name
    tmp = results / f".{name}.{uuid.uuid4().hex}.tmp"
    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    except BaseException:  # a failed or interrupted write leaves no temporary file behind
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_results(results: Path) -> pd.DataFrame:
    results = Path(results)
    if results.is_file():
        return pd.read_parquet(results)
    files = sorted(results.glob("*.parquet")) if results.exists() else []
    if not files:
        raise FileNotFoundError(f"no results (*.parquet) under {results}")
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
