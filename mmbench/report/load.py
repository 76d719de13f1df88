"""Reading what a report is made from: the results store (Parquet) and run folders."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from mmbench.config import typed
from mmbench.io import read_parquet
from mmbench.report.names import ANY

#: a result row needs these to sit in a table; the rest of store.COLUMNS is optional
REQUIRED = ["task", "model", "seed", "corruption", "mods", "level", "return"]


#: the names a result bundle (``mmbench bundle``) may end with
SUFFIXES = (".tar.gz", ".tgz")


def is_bundle(path: Path) -> bool:
    return str(path).endswith(SUFFIXES)


def label_of(path: Path) -> str:
    """What names a results source beside others (``concat @ lab-x``): its file or folder
    name without a bundle's suffix."""
    name = Path(path).name
    for s in SUFFIXES:
        name = name.removesuffix(s)
    return name


def normalise(df: pd.DataFrame) -> pd.DataFrame:
    """Fill what older or partial result rows lack: ``modality`` = ``any`` (results written
    before the modality ablation), an empty variant, persistence 1, the best checkpoint."""
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise ValueError(f"result rows lack columns {missing}")
    df = df.copy()
    defaults = {"variant": "", "modality": ANY, "persist": 1, "checkpoint": "best",
                "episode": 0, "eval_seed": 0, "corruption_params": "", "version": "",
                "run_id": "", "checkpoint_step": -1, "adversary": "none", "budget": -1}
    for col, val in defaults.items():
        if col not in df.columns:
            df[col] = val
        df[col] = df[col].fillna(val)
    for col in ("variant", "modality", "checkpoint", "task", "model", "corruption"):
        df[col] = df[col].astype(str)
    df["adversary"] = df["adversary"].astype(str)
    for col in ("seed", "mods", "persist", "episode", "eval_seed", "checkpoint_step", "budget"):
        df[col] = df[col].astype("int64")
    df["level"] = df["level"].astype(float)
    df["return"] = df["return"].astype(float)
    return df


def load_results(path: Path) -> pd.DataFrame:
    """Every Parquet file of a results folder (or one file), each read on its own so that a
    corrupt file is named; no file at all is an error, not an empty report."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(path.glob("*.parquet"))
    else:
        raise FileNotFoundError(f"results '{path}' not found (a folder of *.parquet files "
                                "or one Parquet file)")
    if not files:
        raise FileNotFoundError(f"no results (*.parquet) under '{path}'")
    df = pd.concat([read_parquet(f) for f in files], ignore_index=True)
    if df.empty:
        raise ValueError(f"results under '{path}' hold no rows")
    return normalise(df)


@dataclass
class Run:
    """One run folder: where its learning curve (``log.csv``) is, and what training it
    cost (``config.json``'s ``"cost"``; empty for runs trained before it was recorded)."""
    path: Path
    run_id: str
    task: str
    variant: str
    model: str
    seed: int
    log: pd.DataFrame
    cost: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)  # the resolved config it was trained with


def config_files(root: Path) -> list[Path]:
    """Every ``config.json`` under ``root`` at any depth, through symlinked folders too (a
    run folder linked in from another disk, which ``Path.rglob`` of Python 3.11 skips),
    each real folder visited once: a link back up the tree is not followed around."""
    import os
    seen: set[str] = set()
    found = []
    for folder, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(folder)
        if real in seen:
            dirs[:] = []
            continue
        seen.add(real)
        dirs[:] = [d for d in sorted(dirs)
                   if os.path.realpath(os.path.join(folder, d)) not in seen]
        if "config.json" in files:
            found.append(Path(folder) / "config.json")
    return sorted(found)


def find_runs(root: Path, run_ids: set[str] | None = None) -> list[Run]:
    """Run folders under ``root`` (any depth: suites nest them as ``out/variant/run``),
    recognised by ``config.json`` + ``log.csv``; only ``run_ids`` when given (those the
    results came from)."""
    runs = []
    for cfg_path in config_files(Path(root)):
        log = cfg_path.parent / "log.csv"
        if not log.exists():
            continue
        try:
            meta = json.loads(cfg_path.read_text())
            cfg = typed(meta["config"])
            rid = meta.get("run_id", cfg_path.parent.name)
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            continue  # not an mmbench run folder
        if run_ids is not None and rid not in run_ids:
            continue
        try:
            frame = pd.read_csv(log)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            continue
        if not {"step", "eval_return"} <= set(frame.columns):
            continue
        runs.append(Run(cfg_path.parent, rid, cfg.task.name, cfg.variant, cfg.model.name,
                        cfg.seed, frame, meta.get("cost") or {}, dict(meta["config"])))
    return runs
