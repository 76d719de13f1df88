"""The results store: a folder of Parquet files, one per evaluated cell.

A cell is (run, corruption, mods, persist, targeted modality, checkpoint, evaluation seed)
and holds one row per (level, episode). ``modality`` is ``any`` (the default: the corrupted
modalities are drawn uniformly) or the one modality a targeted evaluation corrupts; files
written before the column existed read back as ``any``. Each file is written to a
temporary name and renamed into place, so concurrent writers and interrupted runs never
leave a half-written table; re-evaluating a cell replaces its file, evaluating a new cell
adds one. Columns added since (the canary's, the adversary's) read back as unknown from older
files (the adversary's as ``none``, budget -1: the random schedule).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from mmbench import results as schema
from mmbench.io import atomic_write, read_parquet, remove_dead_temporaries

#: column name -> dtype, in file order (declared with their meanings in ``mmbench.results``)
COLUMNS: dict[str, str] = dict(schema.DTYPES)
#: beside a cell's file (``evaluate --record``): the index of its films, ``<cell>.films.json``
FILMS_SUFFIX = ".films.json"


def cell_name(run_id: str, corruption: str, mods: int, persist: int, checkpoint: str,
              eval_seed: int, modality: str | None = None, adversary: str | None = None,
              budget: int | None = None) -> str:
    """The cell's file name; a targeted modality adds ``__on<name>`` (the default ``any``
    keeps the names of earlier results, so suites still skip them), an adversary
    ``__adv<name>__b<budget>`` (one cell per budget; the random schedule's names stay)."""
    target = "" if modality in (None, "any") else f"__on{modality}"
    adv = "" if adversary in (None, "none") else f"__adv{adversary}__b{int(budget)}"
    return (f"{run_id}__{corruption}__m{mods}__k{persist}{target}{adv}__{checkpoint}"
            f"__e{eval_seed}.parquet")


def write_cell(results: Path, name: str, df: pd.DataFrame) -> Path:
    """Write one cell checked against the schema: a missing or extra column, or a value
    its column's type cannot hold exactly, is refused before any file is touched."""
    df = schema.conform(schema.with_legacy(df))  # older writers: the newer columns unknown
    results.mkdir(parents=True, exist_ok=True)
    remove_dead_temporaries(results)  # what writers killed mid-cell left
    return atomic_write(results / name, lambda p: df.to_parquet(p, index=False))


def read_results(results: Path) -> pd.DataFrame:
    results = Path(results)
    if results.is_file():
        return schema.with_legacy(pd.read_parquet(results))
    files = sorted(results.glob("*.parquet")) if results.exists() else []
    if not files:
        raise FileNotFoundError(f"no results (*.parquet) under {results}")
    return pd.concat([schema.with_legacy(_read_cell(f)) for f in files], ignore_index=True)


def _read_cell(path: Path) -> pd.DataFrame:
    return read_parquet(path)
