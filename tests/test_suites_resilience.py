"""A suite survives being killed and being run twice at once (and a dead Ray worker:
tests/test_suites_ray.py): killed (SIGKILL, the whole process group, as a machine dying)
during training, during evaluation and during the report, then rerun, a suite ends with
exactly the rows of an uninterrupted run (no missing or duplicate key, identical returns).
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from unittest import mock

import pandas as pd
import pytest

from mmbench.suite import run_suite, runner
from tests.helpers import shared_run, tiny_suite

KEY = ["run_id", "corruption", "mods", "persist", "level", "episode"]
N_CELLS = 2 * 4


def write_suite(root: Path) -> Path:
    return tiny_suite(root, '["gaussian", "failure", "patches", "hallucination"]', episodes=2)


def rows(root: Path) -> pd.DataFrame:
    df = pd.concat([pd.read_parquet(f) for f in sorted((root / "results").glob("*.parquet"))],
                   ignore_index=True)
    key = KEY + (["modality"] if "modality" in df.columns else [])
    assert not df.duplicated(key).any()
    return df.sort_values(key).reset_index(drop=True)[[*key, "return", "length"]]


def uninterrupted(tmp_path_factory) -> pd.DataFrame:
    """The rows of ``write_suite``'s suite run uninterrupted in this process, once per test
    session (``shared_run``: this module and tests/test_suites_ray.py read them). Only its
    rows are read: its report (figures, 6 s) is not written; the runs killed here write
    theirs."""
    def make(out: Path) -> Path:
        out.mkdir()
        with mock.patch.object(runner, "write_report", lambda *_: out / "report.md"):
            run_suite(write_suite(out))
        return out / "results"

    df = rows(shared_run(tmp_path_factory, "resilience-baseline", make).parent)
    assert len(df) == N_CELLS * 2 * 2
    return df


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> pd.DataFrame:
    return uninterrupted(tmp_path_factory)


def start(suite: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"}
    exe = Path(sys.executable).parent / "mmbench"  # the console script of this venv
    return subprocess.Popen([str(exe), "run", str(suite), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, start_new_session=True)


def kill_when(proc: subprocess.Popen, cond, timeout: float = 120.0) -> None:
    t0 = time.time()
    while not cond():
        assert proc.poll() is None, f"finished before the kill point:\n{proc.stdout.read()}"
        assert time.time() - t0 < timeout
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_sigkill_in_training_evaluation_and_report_then_rerun(tmp_path, baseline):
    suite = write_suite(tmp_path)
    results = tmp_path / "results"
    # 1. during training, after a resume point (step 60), before the run finished
    p = start(suite)
    kill_when(p, lambda: any(tmp_path.glob("runs/*/resume.pt")))
    assert not list(results.glob("*.parquet"))
    resumed = [r.parent.name for r in tmp_path.glob("runs/*/resume.pt")]
    # 2. during evaluation: some cells written, not all
    p = start(suite)
    kill_when(p, lambda: len(list(results.glob("*.parquet"))) >= 2)
    n = len(list(results.glob("*.parquet")))
    assert 2 <= n < N_CELLS and not (tmp_path / "report.md").exists()
    # 3. during the report: the cells are all there, the report not yet
    p = start(suite)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True)
    reader.start()
    kill_when(p, lambda: any("report: writing" in x for x in lines))
    assert len(list(results.glob("*.parquet"))) == N_CELLS
    # 4. to the end
    p = start(suite)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out
    assert (tmp_path / "report.md").exists()
    assert resumed and all((tmp_path / "runs" / r / "checkpoint_final.pt").exists()
                           for r in resumed)
    pd.testing.assert_frame_equal(rows(tmp_path), baseline)
    log = pd.read_csv(tmp_path / "runs" / resumed[0] / "log.csv")
    assert not log["step"].duplicated().any()


def test_two_runners_at_once_share_the_work(tmp_path, baseline):
    suite = write_suite(tmp_path)
    a = start(suite)
    b = start(suite)
    out_a, _ = a.communicate(timeout=300)
    out_b, _ = b.communicate(timeout=300)
    assert a.returncode == 0 and b.returncode == 0, out_a + out_b
    assert "another runner" in out_a + out_b  # whoever came second said so
    pd.testing.assert_frame_equal(rows(tmp_path), baseline)
    for log in tmp_path.glob("runs/*/log.csv"):
        assert not pd.read_csv(log)["step"].duplicated().any()  # each run trained once

