"""Bad input and faults of the machine: one line, exit code 2, nothing written, no traceback.

A matrix of bad ``--set`` / ``--config`` values, a property test over random ``--set``
pairs, damaged files (truncated checkpoint, config, Parquet), a path that is a file, a
full disk in the middle of a checkpoint, and two processes training one run folder.
"""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import mmbench.train as T
from mmbench.cli import app
from mmbench.config import describe
from tests import bad_inputs
from tests.helpers import shared_run

runner = CliRunner()
TINY = ["--set", "task.params.image_size=24", "--set", "train.learning_starts=20",
        "--set", "sac.batch_size=8", "--set", "train.eval_every=40",
        "--set", "train.eval_episodes=1", "--set", "task.params.max_steps=20",
        "--set", "train.device=cpu", "--no-progress"]


def _files(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*")) if path.exists() else []


def _one_error_line(res, after_work: bool = False) -> str:
    """The error line; ``after_work``: a fault met while working may follow progress lines."""
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    errors = [x for x in lines if x.startswith("error: ")]
    assert len(errors) == 1 and errors[0] == lines[-1], res.output
    assert after_work or len(lines) == 1, res.output
    assert "Traceback" not in res.output
    return errors[0]


BAD_SETS = [
    ("sac.batch_size=abc", "sac.batch_size: 'abc' is not an integer"),
    ("train.steps=-5", "train.steps: -5 must be >= 1"),
    ("train.eval_every=0", "train.eval_every: 0 must be >= 1"),
    ("sac.gamma=1.5", "sac.gamma: 1.5 must be <= 1"),
    ("sac.lr_actor=0", "sac.lr_actor: 0 must be > 0"),
    ("sac.critic_input=foo", "sac.critic_input: 'foo' is not one of state, latent"),
    ("train.device=tpu", "train.device: 'tpu' is not one of auto, cpu, cuda"),
    ("train.bf16=1", "train.bf16: 1 is not true or false"),
    ("seed=-1", "seed: -1 must be >= 0"),
    ("seed=4294967296", "seed: 4294967296 must be <="),
    ("sac.batchsize=64", "unknown config key 'sac.batchsize'; did you mean 'batch_size'?"),
    ("evaluate.episodes=3", "unknown config key 'evaluate'"),
    ("model.metricmm.w_invv=1", "unknown parameter 'model.metricmm.w_invv'; did you mean "
                                "'w_inv'?"),
    ("model.metricmm.norm=3", "model.metricmm.norm: 3 is not a string"),
    ("model.nosuch.x=1", "unknown config key 'model.nosuch'"),
    ("task.params.nosuch=1", "unknown parameter 'task.params.nosuch'; valid: image_size"),
    ("task.params.image_size=big", "task.params.image_size: 'big' is not an integer"),
    ("corruption.gaussian.sigmaa=3", "did you mean 'sigma'?"),
    ("corruption.nosuch.x=1", "unknown corruption 'nosuch'"),
    ("sac=3", "sac: 3 is not a table"),
    ("nokey", "--set 'nokey' is not key=value"),
    (".x=1", "is not a dotted key"),
]


@pytest.mark.parametrize("item,message", BAD_SETS, ids=[b[0] for b in BAD_SETS])
def test_bad_set_is_one_line_and_writes_nothing(tmp_path, item, message):
    out = tmp_path / "runs"
    res = runner.invoke(app, ["train", "--steps", "10", "--out", str(out), "--set", item])
    assert message in _one_error_line(res)
    assert not out.exists()


@pytest.mark.parametrize("text,message", [
    ("[sac]\nbatch_size = 'x'\n", "sac.batch_size: 'x' is not an integer"),
    ("[evaluate]\nepisodes = 3\n", "unknown config key 'evaluate'"),
    ("[sac\n", "not valid TOML"),
])
def test_bad_config_file(tmp_path, text, message):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    out = tmp_path / "runs"
    res = runner.invoke(app, ["train", "--steps", "10", "--out", str(out), "--config", str(cfg)])
    assert message in _one_error_line(res)
    assert not out.exists()


KEYS = [k for k, _, _ in describe()] + ["sac.nosuch", "task.params.image_size",
                                        "task.params.sigma", "model.metricmm.w_inv", "x.y"]
VALUES = st.one_of(st.integers(-3, 300), st.floats(-2, 2, allow_nan=False),
                   st.sampled_from(["true", "abc", '"cpu"', '"state"', "[1, 2]", "{}", ""]))


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pairs=st.lists(st.tuples(st.sampled_from(KEYS), VALUES), min_size=1, max_size=3))
def test_random_sets_exit_0_or_2_and_write_nothing_on_2(tmp_path_factory, monkeypatch, pairs):
    calls = []
    monkeypatch.setattr(T, "train", lambda cfg, out, progress=True, **kw: calls.append(cfg) or out)
    out = tmp_path_factory.mktemp("prop") / "runs"
    args = ["train", "--out", str(out), "--no-progress"]
    for k, v in pairs:
        args += ["--set", f"{k}={v}"]
    res = runner.invoke(app, args)
    assert res.exit_code in (0, 2), res.output
    assert "Traceback" not in res.output and res.exception is None or res.exit_code == 2
    if res.exit_code == 2:
        _one_error_line(res)
        assert not calls and not out.exists()
    else:
        assert len(calls) == 1


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    assert TINY == list(bad_inputs.TINY)  # the run test_values trains: made once, shared
    return shared_run(tmp_path_factory, "cli-tiny-metricmm-40", bad_inputs.train_tiny)


def _copy_run(run_dir: Path, dest: Path) -> Path:
    import shutil
    shutil.copytree(run_dir, dest)
    return dest


def test_truncated_checkpoint_is_one_line(run_dir, tmp_path):
    run = _copy_run(run_dir, tmp_path / "r")
    ck = run / "checkpoint_best.pt"
    ck.write_bytes(ck.read_bytes()[:100])
    res = runner.invoke(app, ["evaluate", str(run), "--levels", "0", "--episodes", "1",
                              "--results", str(tmp_path / "res")])
    assert f"{ck}: truncated or corrupt file" in _one_error_line(res)
    assert not (tmp_path / "res").exists()


def test_truncated_config_is_one_line(run_dir, tmp_path):
    run = _copy_run(run_dir, tmp_path / run_dir.name)
    cfg = run / "config.json"
    cfg.write_text(cfg.read_text()[:50])
    res = runner.invoke(app, ["evaluate", str(run), "--levels", "0", "--episodes", "1",
                              "--results", str(tmp_path / "res")])
    assert f"{cfg}: truncated or corrupt JSON" in _one_error_line(res)
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(tmp_path), *TINY])
    _one_error_line(res)
    assert not (tmp_path / "res").exists()


def test_corrupt_parquet_is_one_line(tmp_path):
    res_dir = tmp_path / "res"
    res_dir.mkdir()
    (res_dir / "x.parquet").write_bytes(b"PAR1 not really")
    res = runner.invoke(app, ["report", "--results", str(res_dir)])
    line = _one_error_line(res)
    assert "x.parquet" in line and "corrupt" in line


@pytest.mark.parametrize("levels", [",", "0,0.5,0.5", "0,2", "a,b"])
def test_bad_levels(run_dir, tmp_path, levels):
    res = runner.invoke(app, ["evaluate", str(run_dir), "--levels", levels,
                              "--results", str(tmp_path / "res")])
    assert "--levels" in _one_error_line(res)  # names the bad text
    assert not (tmp_path / "res").exists()


def test_output_path_that_is_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    res = runner.invoke(app, ["train", "--steps", "10", "--out", str(f), *TINY])
    line = _one_error_line(res)
    assert str(f) in line and "is a file" in line
    assert f.read_text() == "x"


def test_full_disk_mid_checkpoint_leaves_no_temporary_file(tmp_path, monkeypatch):
    real = torch.save

    def save(obj, f, *a, **kw):  # f: the open file io.save_torch hands torch
        name = str(getattr(f, "name", f))
        if "checkpoint_best" in name:
            f.write(b"x" * 10)  # half a file, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device", name)
        return real(obj, f, *a, **kw)

    monkeypatch.setattr(torch, "save", save)
    out = tmp_path / "runs"
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    assert "No space left on device" in _one_error_line(res, after_work=True)
    run = out / "pendulum-av__metricmm__seed0"
    assert not [p for p in _files(out) if p.name.endswith(".tmp")]
    assert not (run / "checkpoint_best.pt").exists()
    monkeypatch.setattr(torch, "save", real)  # space again: the same command completes
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    assert res.exit_code == 0, res.output
    assert (run / "checkpoint_final.pt").exists()
    assert not [p for p in _files(out) if p.name.endswith(".tmp")]


def test_two_processes_on_one_run_folder_wait_instead_of_racing(tmp_path):
    out = tmp_path / "runs"
    # 200 steps: the first keeps the folder long enough for the second to arrive and wait,
    # however slowly either process starts
    cmd = [sys.executable, "-m", "mmbench.cli", "train", "--steps", "200", "--out", str(out),
           *TINY]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert sum("waiting for it" in err for _, err in outs) == 1, outs
    run = out / "pendulum-av__metricmm__seed0"
    assert (run / "checkpoint_final.pt").exists() and not (run / "resume.pt").exists()
    assert not [p for p in _files(out) if p.name.endswith(".tmp")]
    log = (run / "log.csv").read_text().splitlines()
    assert log[-1].split(",")[0] == "200"
