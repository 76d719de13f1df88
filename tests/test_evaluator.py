"""The Evaluator: one run read once, cells evaluated through named steps, rows through the
schema; a cell's rows do not depend on the cells evaluated before it."""

from __future__ import annotations

import pandas as pd
import pytest

import mmbench.evaluate as E
from mmbench import results
from mmbench.evaluate import Cell, Evaluator
from mmbench.resolve import resolve
from mmbench.results import without_timing
from mmbench.store import COLUMNS, read_results

TINY = {"task": {"params": {"image_size": 24, "max_steps": 30}}, "sac": {"batch_size": 16},
        "variant": "small",
        "train": {"steps": 90, "learning_starts": 40, "eval_every": 60, "eval_episodes": 1,
                  "device": "cpu", "threads": 1, "buffer_size": 500}}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from mmbench.train import train
    return train(resolve(TINY, {"model": {"name": "concat"}}), tmp_path_factory.mktemp("runs"),
                 progress=False)


CELLS = [Cell("gaussian", 1, (0.0, 0.5), 3), Cell("failure", 1, (0.5,), 2, persist=2),
         Cell("patches", 1, (0.75,), 2, modality="image"), Cell("hallucination", 1, (0.5,), 2)]


def test_cells_of_one_evaluator_equal_one_evaluator_each_and_read_the_checkpoint_once(
        run, tmp_path, monkeypatch):
    loads = []
    real = E.load_torch
    monkeypatch.setattr(E, "load_torch", lambda *a, **kw: loads.append(a) or real(*a, **kw))
    ev = Evaluator(run, batch=2, results=tmp_path / "a")
    got = [ev.evaluate(c) for c in CELLS]
    assert len(loads) == 1
    want = [Evaluator(run, batch=2, results=tmp_path / "b").evaluate(c) for c in CELLS]
    for a, b in zip(got, want, strict=True):
        pd.testing.assert_frame_equal(without_timing(a), without_timing(b))
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == sorted(
        p.name for p in (tmp_path / "b").iterdir())


def test_a_cell_is_rows_of_the_schema_read_from_the_typed_config(run, tmp_path):
    df = Evaluator(run, checkpoint="final", eval_seed=4, batch=2,
                   results=tmp_path).evaluate(CELLS[1])
    assert list(df.columns) == list(COLUMNS)
    assert {k: str(v) for k, v in df.dtypes.items()} == dict(results.DTYPES)
    pd.testing.assert_frame_equal(read_results(tmp_path), df)
    row = df.iloc[0]
    assert (row["task"], row["variant"], row["model"], row["seed"]) == (
        "pendulum-av", "small", "concat", 0)
    assert (row["checkpoint"], row["eval_seed"], row["persist"], row["modality"]) == (
        "final", 4, 2, "any")
    assert row["checkpoint_step"] == 90


@pytest.mark.parametrize("cell,match", [(Cell(levels=(1.5,)), "outside"),
                                        (Cell(mods=3), "--mods 3"),
                                        (Cell(persist=0), "--persist"),
                                        (Cell(modality="depth"), "depth")])
def test_a_bad_cell_is_refused_before_any_env_or_file(run, tmp_path, monkeypatch, cell, match):
    monkeypatch.setattr(E, "make_env", lambda *a, **kw: pytest.fail("an env was built"))
    with pytest.raises(ValueError, match=match):
        Evaluator(run, results=tmp_path / "r").evaluate(cell)
    assert not (tmp_path / "r").exists()


def test_a_bad_checkpoint_name_or_missing_run_is_refused(run, tmp_path):
    with pytest.raises(ValueError, match="valid choices: best, final"):
        Evaluator(run, checkpoint="last", results=tmp_path).evaluate(Cell())
    with pytest.raises(FileNotFoundError, match="not found"):
        Evaluator(tmp_path / "nothing")
