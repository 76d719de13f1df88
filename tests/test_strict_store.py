"""Cell files: written atomically, in the schema's column order and dtypes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from mmbench.store import COLUMNS, cell_name, read_results, write_cell
from tests.helpers import result_row


def rows(n: int = 2, **kw) -> pd.DataFrame:
    return pd.DataFrame([result_row(**{"episode": i, **kw}) for i in range(n)])


def test_columns_reordered_and_cast_exactly(tmp_path):
    df = rows(3)
    df = df[list(reversed(df.columns))]  # the wrong order
    df["seed"] = df["seed"].astype(float)  # 0.0: float where the schema says int
    df["level"] = 1  # int where the schema says float
    df["episode"] = df["episode"].astype(np.int32)
    path = write_cell(tmp_path, "c.parquet", df)
    assert path == tmp_path / "c.parquet"
    schema = pq.read_schema(path)
    assert schema.names == list(COLUMNS)  # the schema's order, nothing else (no index)
    # text is Arrow's large_string from pandas 3, string before: the same to every reader
    types = {n: str(schema.field(n).type).replace("large_string", "string")
             for n in schema.names}
    assert types == {k: {"string": "string", "int64": "int64", "float64": "double",
                         "boolean": "bool"}[v] for k, v in COLUMNS.items()}
    back = pd.read_parquet(path)
    assert {k: str(v) for k, v in back.dtypes.items()} == {
        k: ("string" if v == "string" else v) for k, v in COLUMNS.items()}
    assert back["level"].tolist() == [1.0] * 3 and back["episode"].tolist() == [0, 1, 2]


def test_a_filtered_frame_keeps_no_index(tmp_path):
    df = rows(4)
    df = df[df["episode"] % 2 == 1]  # index 1, 3
    write_cell(tmp_path, "c.parquet", df)
    assert pq.read_schema(tmp_path / "c.parquet").names == list(COLUMNS)
    back = read_results(tmp_path / "c.parquet")  # a single file is read as it is
    assert back.index.tolist() == [0, 1] and back["episode"].tolist() == [1, 3]


@pytest.mark.parametrize("bad", [{"seed": "zero"}, {"seed": 0.5}, {"level": "0.5"},
                                 {"model": 3}, {"return": True}])
def test_values_that_do_not_fit_the_schema_are_refused_and_nothing_written(tmp_path, bad):
    with pytest.raises((ValueError, TypeError), match=next(iter(bad))):
        write_cell(tmp_path / "r", "c.parquet", rows(1, **bad))
    assert list(tmp_path.iterdir()) == []


def test_a_column_outside_the_schema_is_refused_not_dropped(tmp_path):
    df = rows(1).assign(scratch="not in the schema")
    with pytest.raises(ValueError, match="outside the schema.*scratch"):
        write_cell(tmp_path, "c.parquet", df)
    assert list(tmp_path.iterdir()) == []


def test_results_folder_is_created_with_its_parents(tmp_path):
    path = write_cell(tmp_path / "a" / "b", "c.parquet", rows(1))
    assert path.exists() and path.parent == tmp_path / "a" / "b"


def test_no_partial_file_is_ever_visible_under_the_final_name(tmp_path, monkeypatch):
    final = tmp_path / "cell.parquet"
    write_cell(tmp_path, final.name, rows(1, model="old"))
    old_bytes = final.read_bytes()
    seen = {}
    real = pd.DataFrame.to_parquet

    def spy(self, path, *args, **kw):
        real(self, path, *args, **kw)
        path = Path(path)
        # while the new table is being written, the final name still holds the old one,
        # and the temporary file is beside it (same filesystem: the rename is atomic),
        # hidden from readers of *.parquet
        seen["tmp"] = path
        seen["final_during_write"] = final.read_bytes()
        seen["listing"] = sorted(p.name for p in tmp_path.glob("*.parquet"))

    monkeypatch.setattr(pd.DataFrame, "to_parquet", spy)
    write_cell(tmp_path, final.name, rows(2, model="new"))
    assert seen["final_during_write"] == old_bytes
    assert seen["tmp"].parent == tmp_path and seen["tmp"] != final
    assert seen["tmp"].name.startswith(".") and not seen["tmp"].name.endswith(".parquet")
    assert seen["listing"] == ["cell.parquet"]
    assert not seen["tmp"].exists()
    assert read_results(tmp_path)["model"].tolist() == ["new", "new"]


def test_concurrent_writers_use_distinct_temporary_names(tmp_path, monkeypatch):
    names = []
    real = pd.DataFrame.to_parquet

    def spy(self, path, *args, **kw):
        names.append(Path(path).name)
        real(self, path, *args, **kw)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", spy)
    write_cell(tmp_path, "c.parquet", rows(1))
    write_cell(tmp_path, "c.parquet", rows(1))
    assert len(set(names)) == 2 and all(n.startswith(".c.parquet.") for n in names)


class Boom(RuntimeError):
    pass


def half_write(self, path, *args, **kw):
    Path(path).write_bytes(b"PAR1 half a table")  # the bytes written before the crash
    raise Boom("disk full")


def test_a_failure_mid_write_leaves_no_file_and_no_temporary(tmp_path, monkeypatch):
    monkeypatch.setattr(pd.DataFrame, "to_parquet", half_write)
    with pytest.raises(Boom):
        write_cell(tmp_path, "cell.parquet", rows(2))
    assert list(tmp_path.iterdir()) == []


def test_a_failure_mid_rewrite_keeps_the_old_cell_whole(tmp_path, monkeypatch):
    write_cell(tmp_path, "cell.parquet", rows(1, model="old"))
    before = (tmp_path / "cell.parquet").read_bytes()
    monkeypatch.setattr(pd.DataFrame, "to_parquet", half_write)
    with pytest.raises(Boom):
        write_cell(tmp_path, "cell.parquet", rows(2, model="new"))
    assert [p.name for p in tmp_path.iterdir()] == ["cell.parquet"]
    assert (tmp_path / "cell.parquet").read_bytes() == before


def test_a_failed_rename_leaves_no_temporary(tmp_path, monkeypatch):
    def no_rename(src, dst):
        raise Boom("rename refused")

    monkeypatch.setattr(os, "replace", no_rename)  # the os module every writer uses
    with pytest.raises(Boom):
        write_cell(tmp_path, "cell.parquet", rows(1))
    assert list(tmp_path.iterdir()) == []


def test_read_results_concatenates_cells_in_name_order_with_a_fresh_index(tmp_path):
    write_cell(tmp_path, "b.parquet", rows(2, model="b"))
    write_cell(tmp_path, "a.parquet", rows(3, model="a"))
    (tmp_path / "notes.txt").write_text("not a cell")
    df = read_results(tmp_path)
    assert df["model"].tolist() == ["a"] * 3 + ["b"] * 2
    assert df.index.tolist() == list(range(5))
    assert list(df.columns) == list(COLUMNS)


def test_read_results_refuses_an_empty_or_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no results"):
        read_results(tmp_path)
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "none")):
        read_results(tmp_path / "none")


def test_cell_name_names_every_coordinate():
    assert cell_name("task__m__seed1", "patches", 2, 3, "final", 7) == (
        "task__m__seed1__patches__m2__k3__final__e7.parquet")


def test_a_failure_before_any_byte_is_written_raises_the_original_error(tmp_path, monkeypatch):
    def refuse(self, path, *args, **kw):
        raise Boom("cannot open")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", refuse)
    with pytest.raises(Boom, match="cannot open"):
        write_cell(tmp_path, "cell.parquet", rows(1))
    assert list(tmp_path.iterdir()) == []
