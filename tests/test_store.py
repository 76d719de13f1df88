import pandas as pd
import pytest

from mmbench.store import COLUMNS, read_results, write_cell
from tests.helpers import result_row as _row


def test_write_and_read_cells_append_and_replace(tmp_path):
    write_cell(tmp_path, "a.parquet", pd.DataFrame([_row()]))
    write_cell(tmp_path, "b.parquet", pd.DataFrame([_row(seed=1)]))
    assert len(read_results(tmp_path)) == 2
    write_cell(tmp_path, "a.parquet", pd.DataFrame([_row(episode=1), _row(episode=2)]))
    df = read_results(tmp_path)
    assert len(df) == 3
    assert not list(tmp_path.glob("*.tmp"))
    assert list(df.columns) == list(COLUMNS)


def test_missing_columns_refused_and_nothing_written(tmp_path):
    row = _row()
    del row["config_hash"]
    with pytest.raises(ValueError, match="config_hash"):
        write_cell(tmp_path, "a.parquet", pd.DataFrame([row]))
    assert not list(tmp_path.iterdir())


def test_read_missing_folder_is_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="no results"):
        read_results(tmp_path / "nothing")


# -- the schema (mmbench/results.py) is the store's --------------------------------------
def test_the_store_columns_are_the_schema_in_its_order():
    from mmbench import results
    assert list(COLUMNS) == [c.name for c in results.COLUMNS]
    assert COLUMNS == {c.name: c.dtype for c in results.COLUMNS}
    assert all(c.doc and "\n" not in c.doc for c in results.COLUMNS)


def test_the_markdown_table_has_one_line_per_column_in_order():
    from mmbench import results
    lines = results.markdown_table().splitlines()
    assert lines[0] == "| name | type | meaning |" and len(lines) == 2 + len(COLUMNS)
    assert [line.split("|")[1].strip(" `") for line in lines[2:]] == list(COLUMNS)


def test_a_row_with_a_missing_or_unknown_column_is_refused_at_the_writer():
    from mmbench import results
    full = {**_row(), "modality": "any"}
    assert list(results.row(**full)) == list(COLUMNS)
    with pytest.raises(ValueError, match="lack columns: \\['length'\\]"):
        results.row(**{k: v for k, v in full.items() if k != "length"})
    with pytest.raises(ValueError, match="outside the schema: \\['extra'\\]"):
        results.row(**full, extra=1)
    assert list(results.frame([]).columns) == list(COLUMNS)  # an empty cell keeps the schema
