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
