"""Issue 22: every value checked before work, every output path before work, every write
atomic, OS faults as one line, leftovers of dead writers removed, finished runs verified.

``tests/bad_inputs.py`` holds the table of the issue's cases (``bench/bad_inputs.py`` runs
the same table from the command line). Here each runs in process; a read-only folder
and a full disk are simulated by patching the calls that write (running as root, a
folder's mode does not stop writes): read-only refuses ``os.open``/``open`` for writing,
``mkdir`` and ``os.replace`` under it with EROFS; a full disk lets files be created (as a
full tmpfs does) and fails their writing and renaming with ENOSPC.
"""

from __future__ import annotations

import builtins
import errno
import io
import math
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import mmbench.train as T
from mmbench.cli import app
from mmbench.config import describe
from mmbench.resolve import CORRUPTION_PARAMS, TASK_PARAMS
from tests.bad_inputs import (
    CASES,
    GAPS,
    MORE,
    TINY,
    apply_setup,
    argv_of,
    changes,
    prepare,
    snapshot,
    train_tiny,
)
from tests.helpers import shared_run

runner = CliRunner()


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One finished tiny run and one results cell, copied into every case's workspace."""
    base = tmp_path_factory.mktemp("made")
    run = shared_run(tmp_path_factory, "cli-tiny-metricmm-40", train_tiny)  # = test_hardening's
    res = runner.invoke(app, ["evaluate", str(run), "--levels", "0,0.5", "--episodes", "1",
                              "--results", str(base / "res")])
    assert res.exit_code == 0, res.output
    return run, base / "res"


def _under(path: object, folder: Path) -> bool:
    try:
        p = Path(os.fsdecode(path)).absolute()
    except TypeError:
        return False
    return p == folder or folder in p.parents


def _writes(mode: str) -> bool:
    return any(c in mode for c in "wax+")


def install_fault(monkeypatch, fault: str, base: Path) -> None:
    """``ro:<folder>`` or ``full:<folder>`` (relative to ``base``), as the module says."""
    if not fault:
        return
    kind, _, rel = fault.partition(":")
    folder = (base / rel).absolute()
    code = errno.EROFS if kind == "ro" else errno.ENOSPC
    err = os.strerror(code)
    real_open, real_os_open = builtins.open, os.open
    real_mkdir, real_replace = os.mkdir, os.replace

    def _open(file, mode="r", *a, **kw):
        if _writes(mode) and _under(file, folder):
            raise OSError(code, err, str(file))
        return real_open(file, mode, *a, **kw)

    def _os_open(path, flags, *a, **kw):
        if kind == "ro" and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT) \
                and _under(path, folder):
            raise OSError(code, err, str(path))
        return real_os_open(path, flags, *a, **kw)

    def _mkdir(path, *a, **kw):
        if kind == "ro" and _under(path, folder):
            raise OSError(code, err, str(path))
        return real_mkdir(path, *a, **kw)

    def _replace(src, dst, *a, **kw):
        if _under(dst, folder):
            raise OSError(code, err, str(src), None, str(dst))
        return real_replace(src, dst, *a, **kw)

    monkeypatch.setattr(builtins, "open", _open)
    monkeypatch.setattr(io, "open", _open)
    monkeypatch.setattr(os, "open", _os_open)
    monkeypatch.setattr(os, "mkdir", _mkdir)
    monkeypatch.setattr(os, "replace", _replace)
    monkeypatch.setattr(os, "rename", _replace)


def _error_lines(output: str) -> tuple[list[str], list[str]]:
    lines = [x for x in output.splitlines() if x.strip()]
    return lines, [x for x in lines if x.startswith("error: ")]


@pytest.mark.parametrize("case", CASES + MORE + GAPS, ids=[c.id for c in CASES + MORE + GAPS])
def test_bad_input_table(case, made, tmp_path, monkeypatch):
    base = tmp_path / "ws"
    base.mkdir()
    fields = prepare(base, *made)
    apply_setup(case, base, fields)
    monkeypatch.chdir(base)
    kept = Path(fields["run"]) / ".log.csv.1.0badf00d.tmp"  # pid 1 is alive: not removed
    if case.gone:
        kept.write_bytes(b"")
    before = snapshot(base)
    install_fault(monkeypatch, case.fault, base)
    res = runner.invoke(app, argv_of(case, fields))
    monkeypatch.undo()
    monkeypatch.chdir(base)
    created, modified, removed = changes(before, snapshot(base))
    out = res.output
    assert res.exit_code == case.exit, out
    assert "Traceback" not in out and (res.exception is None
                                       or isinstance(res.exception, SystemExit)), out
    lines, errors = _error_lines(out)
    gone = sorted(str(Path(g.format(**fields)).absolute().relative_to(base))
                  for g in case.gone)
    if case.exit == 0:
        assert not errors, out
        assert sorted(set(removed) & set(gone)) == gone, removed
        assert kept.exists()
        return
    assert len(errors) == 1 and errors[0] == lines[-1], out
    if not case.work:
        assert len(lines) == 1, out
    if case.names:
        assert case.names.format(**fields) in errors[0], errors[0]
    assert not [p for p in created if p.endswith(".tmp") or "/.report-" in p], created
    empty = [p for p in created if (base / p).is_dir() and not any((base / p).iterdir())]
    assert not empty, f"empty folders left: {empty}"
    assert not modified, modified
    if not case.work:
        assert not created, created
        assert not removed, removed


# -- the property test: every numeric key, drawn from NaN, infinities, huge, negative ------

def _numeric_keys() -> list[tuple[str, type]]:
    keys = [(k, type(d)) for k, d, _ in describe()
            if isinstance(d, int | float) and not isinstance(d, bool)]
    from mmbench.tasks import task_parameters
    keys += [(f"task.params.{k}", type(d)) for k, d in task_parameters("pendulum-av").items()
             if isinstance(d, int | float) and not isinstance(d, bool)]
    from mmbench.corruptions import PARAMS
    for fam, table in PARAMS["pendulum"].items():
        keys += [(f"corruption.{fam}.{k}", type(d)) for k, d in table.items()
                 if isinstance(d, int | float) and not isinstance(d, bool)]
    from mmbench.models import MODELS
    keys += [(f"model.metricmm.{k}", type(d)) for k, d in MODELS.get("metricmm").defaults
             .items() if isinstance(d, int | float) and not isinstance(d, bool)]
    keys += [("train.corruption.level", float), ("train.corruption.persist", int),
             ("train.corruption.mods", int)]
    return keys


KEYS = _numeric_keys()
BAD = ["nan", "inf", "-inf", "1e30", str(10**30), "-1", "-1e30", str(-10**30)]


def test_property_keys_cover_the_declared_ranges():
    names = {k for k, _ in KEYS}
    assert {f"task.params.{k}" for k in ("sigma", "image_size", "max_steps")} <= names
    assert {"corruption.gaussian.sigma", "corruption.salt_pepper.ratio"} <= names
    assert set(TASK_PARAMS) >= {"sigma", "image_size", "max_steps", "points", "quality"}
    assert "gaussian" in CORRUPTION_PARAMS


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(KEYS), value=st.sampled_from(BAD))
def test_property_every_numeric_key(tmp_path_factory, monkeypatch, key, value):
    """NaN and the infinities are refused for every key, integers of 10**30 too (every
    integer has an upper bound); a refusal names the key and writes nothing; what is
    accepted reaches training (here a stub) without a traceback."""
    name, typ = key
    calls = []
    monkeypatch.setattr(T, "train", lambda cfg, out, progress=True, **kw: calls.append(cfg) or out)
    out = tmp_path_factory.mktemp("prop") / "runs"
    res = runner.invoke(app, ["train", "--out", str(out), "--no-progress",
                              "--set", f"{name}={value}"])
    assert res.exit_code in (0, 2), res.output
    nonfinite = value in ("nan", "inf", "-inf")
    if nonfinite or (typ is int and abs(float(value)) >= 1e30):
        assert res.exit_code == 2, (name, value, res.output)
    if res.exit_code == 2:
        lines, errors = _error_lines(res.output)
        assert errors == lines and len(errors) == 1, res.output
        assert name in errors[0], errors[0]
        assert not calls and not out.exists()
    else:
        assert len(calls) == 1 and "Traceback" not in res.output
        v = float(value)
        assert math.isfinite(v)


def test_every_numeric_key_refuses_nan_and_an_integer_of_10_to_the_30(tmp_path, monkeypatch):
    """Every key, not a sample of them (the property test above draws 60 of the 384 key x
    value pairs, so a regression in one key slipped past it about 63% of the time): NaN is
    refused for each, naming the key, and so is 10**30 for each integer key, and nothing
    reaches training."""
    calls = []
    monkeypatch.setattr(T, "train", lambda cfg, out, progress=True, **kw: calls.append(cfg) or out)
    for name, typ in KEYS:
        for value in ("nan", *([str(10**30)] if typ is int else [])):
            out = tmp_path / f"{name}-{len(value)}"
            res = runner.invoke(app, ["train", "--out", str(out), "--no-progress",
                                      "--set", f"{name}={value}"])
            assert res.exit_code == 2, (name, value, res.output)
            assert name in _error_lines(res.output)[1][0] and not out.exists()
    assert not calls


def test_evaluate_checks_corruption_values_like_train(made, tmp_path):
    run, _ = made
    for item, msg in (("corruption.salt_pepper.ratio=1.5", "must be <= 1"),
                      ("corruption.gaussian.sigma_vector=[0.1, nan]", "sigma_vector[1]"),
                      ("sac.batch_size=8", "a training setting is the run's own")):
        res = runner.invoke(app, ["evaluate", str(run), "--levels", "0", "--episodes", "1",
                                  "--results", str(tmp_path / "r"), "--set", item])
        lines, errors = _error_lines(res.output)
        assert res.exit_code == 2 and len(lines) == 1 and msg in errors[0], res.output
    assert not (tmp_path / "r").exists()


# -- atomic report, full disk per command, torch's writer, checksums ------------------------

def test_report_previous_file_intact_after_failed_write(made, tmp_path, monkeypatch):
    _, res_dir = made
    out = tmp_path / "r.md"
    out.write_text("previous")
    real = os.replace

    def fail(src, dst, *a, **kw):
        if Path(dst) == out:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(src), None, str(dst))
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", fail)
    res = runner.invoke(app, ["report", "--results", str(res_dir), "--out", str(out)])
    lines, errors = _error_lines(res.output)
    assert res.exit_code == 2 and errors == lines, res.output
    assert str(out) in errors[0] and "No space left on device" in errors[0]
    assert out.read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.md"]


def test_report_figures_are_renamed_into_place(made, tmp_path, monkeypatch):
    _, res_dir = made
    figs = tmp_path / "figs"
    written = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda s, d: written.append(Path(d)) or real(s, d))
    res = runner.invoke(app, ["report", "--results", str(res_dir), "--figures", str(figs)])
    assert res.exit_code == 0, res.output
    pngs = sorted(figs.glob("*.png"))
    assert pngs and set(pngs) <= set(written)
    assert not [p for p in figs.iterdir() if p.name.endswith(".tmp")]


def test_torch_writer_failure_is_one_line_naming_the_checkpoint(tmp_path, monkeypatch):
    """torch's C++ writer raises a RuntimeError without errno; with no space left it is
    told as ENOSPC naming the file (shutil.disk_usage patched to say so)."""
    import shutil

    import torch
    real = torch.save

    def save(obj, path, *a, **kw):
        if "checkpoint_best" in str(path):
            raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos "
                               "64 vs 0")
        return real(obj, path, *a, **kw)

    monkeypatch.setattr(torch, "save", save)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(1, 1, 0))
    out = tmp_path / "runs"
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    lines, errors = _error_lines(res.output)
    assert res.exit_code == 2 and len(errors) == 1 and errors[0] == lines[-1], res.output
    assert "checkpoint_best.pt" in errors[0] and "No space left on device" in errors[0]
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def test_finished_run_carries_checksums_and_a_damaged_one_is_named(made, tmp_path):
    import json
    import shutil
    run, _ = made
    meta = json.loads((run / "config.json").read_text())
    assert set(meta["checksums"]) == {"checkpoint_final.pt", "checkpoint_best.pt"}
    copy = tmp_path / "runs" / run.name
    shutil.copytree(run, copy)
    assert T.is_finished(copy)
    ck = copy / "checkpoint_best.pt"
    data = bytearray(ck.read_bytes())
    data[200] ^= 0xFF  # same size, a flipped byte: only the checksum tells
    ck.write_bytes(bytes(data))
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(tmp_path / "runs"),
                              *TINY])
    lines, errors = _error_lines(res.output)
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert str(ck) in errors[0] and "checksum" in errors[0]


def test_dead_temporaries_go_live_ones_stay(tmp_path):
    from mmbench.io import HOST_TAG, remove_dead_temporaries, temp_dir, temp_path
    mine = temp_path(tmp_path / "a.pt")
    mine.write_text("")
    dead = tmp_path / f".a.pt.999999999.{HOST_TAG}0badf00d.tmp"
    other_host = tmp_path / ".a.pt.999999999.ffffffff0badf00d.tmp"
    legacy = tmp_path / ".a.pt.999999999.0badf00d.tmp"
    for p in (dead, other_host, legacy):
        p.write_text("")
    d = temp_dir(tmp_path, "report")
    dead_dir = tmp_path / f".report-999999999-{HOST_TAG}-x1"
    dead_dir.mkdir()
    user = tmp_path / "notes.tmp"
    user.write_text("")
    removed = remove_dead_temporaries(tmp_path)
    assert sorted(removed) == sorted([dead, legacy, dead_dir])
    assert mine.exists() and other_host.exists() and d.exists() and user.exists()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS, errno.ENAMETOOLONG,
                                  errno.ENOTDIR])
def test_os_faults_of_evaluate_are_one_line(made, tmp_path, monkeypatch, code):
    """Every OS fault of a write names the path and what failed (evaluate's cell here;
    train's and report's in the table above)."""
    run, _ = made
    real = os.replace
    res_dir = tmp_path / "res"

    def fail(src, dst, *a, **kw):
        if _under(dst, res_dir.absolute()):
            raise OSError(code, os.strerror(code), str(src), None, str(dst))
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", fail)
    res = runner.invoke(app, ["evaluate", str(run), "--levels", "0", "--episodes", "1",
                              "--results", str(res_dir)])
    lines, errors = _error_lines(res.output)
    assert res.exit_code == 2 and len(errors) == 1 and errors[0] == lines[-1], res.output
    assert str(res_dir) in errors[0] and os.strerror(code) in errors[0]
    assert not [p for p in res_dir.rglob("*") if p.name.endswith(".tmp")]


def test_name_too_long_is_refused_before_work(tmp_path):
    out = tmp_path / ("x" * 300)
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    lines, errors = _error_lines(res.output)
    assert res.exit_code == 2 and len(lines) == 1 and "File name too long" in errors[0]
    assert list(tmp_path.iterdir()) == []


def test_model_tables_have_physical_ranges():
    """Loss weights, temperatures, widths: a negative weight or a zero temperature is one
    line naming the key, before any folder."""
    from mmbench.config import ConfigError
    from mmbench.models import MODELS
    from mmbench.resolve import model_ranges, resolve

    r = model_ranges(MODELS.get("metricmm").defaults)
    assert r["w_inv"] == {"ge": 0} and r["delta"] == {"gt": 0}
    assert r["transition_hidden"] == {"ge": 1} and "norm" not in r
    assert model_ranges(MODELS.get("curl").defaults)["momentum"] == {"ge": 0, "le": 1}
    for bad, key in ((("metricmm", "w_inv", -1.0)), "model.metricmm.w_inv"), \
            ((("curl", "temperature", 0.0)), "model.curl.temperature"), \
            ((("coral", "decoder_layers", 0)), "model.coral.decoder_layers"):
        model, k, v = bad
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            resolve({"model": {"name": model, model: {k: v}}})
    resolve({"model": {"name": "metricmm", "metricmm": {"w_inv": 0.0}}})  # 0: the ablation
