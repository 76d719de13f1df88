"""Issue 39: a bundle or run folder from another lab is data, never code and never a path.

Names from results never become paths (hostile labels write nothing outside ``--out`` /
``--figures``, nothing at all without them); checkpoints and snapshots load without
executing (a planted pickle does not run, the command refuses in one line) and are checked
against their recorded sha256; every output format escapes what it quotes; a bundle's
reads are bounded (three bombs under a memory limit: one line, exit 2); films are regular
files inside the results folder. The hostile inputs are built by ``tests/hostile.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mmbench.cli import app
from mmbench.io import file_digest, inside, safe_slug
from tests import hostile
from tests.bad_inputs import TINY, snapshot, train_tiny
from tests.helpers import shared_run

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One finished tiny run and its results cell (levels 0 and 0.5: a severity figure)."""
    base = tmp_path_factory.mktemp("untrusted")
    run = shared_run(tmp_path_factory, "cli-tiny-metricmm-40", train_tiny)
    res = runner.invoke(app, ["evaluate", str(run), "--levels", "0,0.5", "--episodes", "1",
                              "--results", str(base / "res")])
    assert res.exit_code == 0, res.output
    return run, base / "res"


@pytest.fixture(scope="module")
def bundles(made, tmp_path_factory):
    base = tmp_path_factory.mktemp("hostile")
    victim = base / "victim"
    victim.mkdir()
    return hostile.hostile_bundles(made[1], base / "b", victim), victim


def _files(folder: Path) -> set[str]:
    return {str(p) for p in Path(folder).rglob("*") if p.is_file()}


# -- 1. names from data never become paths ---------------------------------------------

def test_safe_slug_keeps_clean_names_and_tells_changed_ones_apart():
    assert safe_slug("pendulum_gaussian_1mods") == "pendulum_gaussian_1mods"
    assert safe_slug("modality_l0.5") == "modality_l0.5"
    for bad in ("/etc/x", "../../x", "a/b", "..", ".hidden", "x" * 400, "a\nb", "", "é"):
        s = safe_slug(bad)
        assert "/" not in s and not s.startswith(".") and 0 < len(s) <= 120, (bad, s)
        assert set(s) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
                             "0123456789._=+-"), s
    assert safe_slug("a/b") != safe_slug("a_b") != safe_slug("a:b")
    assert safe_slug("/v/important") != safe_slug("v_important")


def test_inside_refuses_a_name_that_leaves_its_folder(tmp_path):
    assert inside(tmp_path, "a.png") == tmp_path / "a.png"
    for bad in ("../a.png", "/etc/a.png", "sub/a.png"):
        with pytest.raises(ValueError, match="outside"):
            inside(tmp_path, bad)
    (tmp_path / "link.png").symlink_to("/tmp/elsewhere.png")
    with pytest.raises(ValueError, match="outside"):
        inside(tmp_path, "link.png")


@pytest.mark.parametrize("name", ["absolute", "climb", "tex", "markup"])
def test_hostile_labels_write_only_inside_out_and_figures(bundles, name, tmp_path,
                                                          monkeypatch):
    paths, victim = bundles
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    res = runner.invoke(app, ["report", "--results", str(paths[name]), "--out", "rep/r.md",
                              "--figures", "rep/fig"])
    assert res.exit_code == 0, res.output
    made_here = _files(tmp_path)
    outside = [p for p in made_here if not p.startswith(str(work / "rep") + "/")]
    assert not outside, outside
    assert not _files(victim)
    figs = sorted(Path("rep/fig").glob("*.png"))
    assert figs and all(p.resolve().parent == (work / "rep/fig").resolve() for p in figs)


def test_hostile_labels_write_nothing_without_out_or_figures(bundles, tmp_path, monkeypatch):
    paths, victim = bundles
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    for name in ("absolute", "climb"):
        for fmt in ("markdown", "latex", "html"):
            res = runner.invoke(app, ["report", "--results", str(paths[name]),
                                      "--format", fmt])
            assert res.exit_code == 0, res.output
    assert snapshot(tmp_path) == before
    assert not _files(victim)


# -- 2. loading is never executing ------------------------------------------------------

def _planted_run(run: Path, tmp_path: Path, rechecksum: bool) -> tuple[Path, Path]:
    """A copy of ``run`` whose best checkpoint holds a ``Planted`` object; ``rechecksum``:
    config.json's record rewritten to match (a forger's run: only ``weights_only`` stops
    it)."""
    copy = tmp_path / "runs" / run.name
    shutil.copytree(run, copy)
    marker = tmp_path / "MARKER"
    hostile.plant(copy / "checkpoint_best.pt", marker)
    if rechecksum:
        meta = json.loads((copy / "config.json").read_text())
        ck = copy / "checkpoint_best.pt"
        meta["checksums"]["checkpoint_best.pt"] = {"size": ck.stat().st_size,
                                                   "sha256": file_digest(ck)}
        (copy / "config.json").write_text(json.dumps(meta))
    return copy, marker


COMMANDS = {
    "evaluate": lambda r, t: ["evaluate", str(r), "--levels", "0", "--episodes", "1",
                              "--results", str(t / "res")],
    "probe": lambda r, t: ["probe", str(r), "--levels", "0", "--episodes", "1",
                           "--results", str(t / "res")],
    "record": lambda r, t: ["record", str(r), "--episodes", "1", "--out", str(t / "f.gif")],
}


@pytest.mark.parametrize("rechecksum", [False, True], ids=["checksum", "forged-checksum"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_planted_pickle_does_not_run(made, tmp_path, command, rechecksum):
    run, marker = _planted_run(made[0], tmp_path, rechecksum)
    res = runner.invoke(app, COMMANDS[command](run, tmp_path))
    assert not marker.exists(), "the planted pickle ran"
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "checkpoint_best.pt" in lines[0]
    why = "would run code" if rechecksum else "differs from the sha256"
    assert why in lines[0], lines[0]
    assert not (tmp_path / "res").exists() and not (tmp_path / "f.gif").exists()


def test_planted_snapshot_does_not_run_and_config_is_kept(made, tmp_path):
    """A resume.pt carrying code: ``train`` refuses it in one line, the code does not run
    and ``config.json`` keeps its bytes (the cost and checksum records a rewrite drops)."""
    import torch
    out = tmp_path / "runs"
    run = out / "pendulum-av__metricmm__seed0"
    run.mkdir(parents=True)
    marker = tmp_path / "MARKER"
    torch.save({"agent": {}, "step": 0, "planted": hostile.Planted(marker)},
               run / "resume.pt")
    shutil.copy(made[0] / "config.json", run / "config.json")  # its cost and checksums
    before = (run / "config.json").read_bytes()
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    assert not marker.exists(), "the planted pickle ran"
    assert res.exit_code == 2, res.output
    errors = [x for x in res.output.splitlines() if x.startswith("error: ")]
    assert len(errors) == 1 and "resume.pt" in errors[0] and "would run code" in errors[0]
    assert (run / "config.json").read_bytes() == before


def test_corrupt_snapshot_leaves_config_json_byte_for_byte(made, tmp_path):
    out = tmp_path / "runs"
    run = out / "pendulum-av__metricmm__seed0"
    run.mkdir(parents=True)
    (run / "resume.pt").write_bytes(b"PK\x03\x04 not a whole archive")
    shutil.copy(made[0] / "config.json", run / "config.json")
    assert {"cost", "checksums"} <= set(json.loads((run / "config.json").read_text()))
    before = (run / "config.json").read_bytes()
    res = runner.invoke(app, ["train", "--steps", "40", "--out", str(out), *TINY])
    assert res.exit_code == 2, res.output
    assert "resume.pt" in res.output
    assert (run / "config.json").read_bytes() == before


def test_real_checkpoints_and_snapshots_load_weights_only(made, tmp_path):
    """What mmbench writes loads under ``weights_only``: the checkpoints, and a snapshot
    (numpy replay arrays and RNG states) taken from a live trainer."""
    import mmbench.train as T
    from mmbench.config import typed
    from mmbench.io import load_torch
    for name in ("checkpoint_best.pt", "checkpoint_final.pt"):
        assert "agent" in load_torch(made[0] / name)
    meta = json.loads((made[0] / "config.json").read_text())
    tr = T.Trainer(typed(meta["config"]), tmp_path, progress=False)
    try:
        import torch
        tr.begin_episodes()
        for _ in range(5):
            tr.collect_step()
        torch.save(tr.snapshot(), tmp_path / "resume.pt")
    finally:
        tr.close()
    state = load_torch(tmp_path / "resume.pt")
    assert set(state) == set(T.Trainer.keys_to_save)
    import numpy as np
    replay = state["replay"][0]
    assert isinstance(replay["action"], np.ndarray) and len(replay["action"]) == replay["t"] > 0


def test_foreign_checkpoint_is_one_line(made, tmp_path):
    """Another model's weights in a run folder (checksums made to match) name the file."""
    import torch
    copy = tmp_path / "runs" / made[0].name
    shutil.copytree(made[0], copy)
    ck = copy / "checkpoint_best.pt"
    torch.save({"agent": {"encoder.weight": torch.zeros(3)}, "step": 1}, ck)
    meta = json.loads((copy / "config.json").read_text())
    meta["checksums"]["checkpoint_best.pt"] = {"size": ck.stat().st_size,
                                               "sha256": file_digest(ck)}
    (copy / "config.json").write_text(json.dumps(meta))
    for argv in (COMMANDS["evaluate"](copy, tmp_path), COMMANDS["record"](copy, tmp_path)):
        res = runner.invoke(app, argv)
        assert res.exit_code == 2, res.output
        lines = [x for x in res.output.splitlines() if x.strip()]  # after progress lines
        errors = [x for x in lines if x.startswith("error: ")]
        assert errors == lines[-1:] and "Traceback" not in res.output, res.output
        assert "checkpoint_best.pt: not a checkpoint of this run's model" in errors[0]
        assert "Missing key" in errors[0] or "Unexpected key" in errors[0], errors[0]


# -- 3. every output format escapes what it quotes ------------------------------------

def _render(bundle: Path, fmt: str) -> str:
    res = runner.invoke(app, ["report", "--results", str(bundle), "--format", fmt])
    assert res.exit_code == 0, res.output
    return res.stdout


def test_markdown_quotes_hostile_labels_as_text(bundles):
    text = _render(bundles[0]["markup"], "markdown")
    assert "<svg" not in text and "<script" not in text
    assert not any(line.startswith("# heading") for line in text.splitlines())
    assert "a\\|b # heading" in text and "&lt;svg onload=alert(1)&gt;" in text
    for line in text.splitlines():  # every table row keeps its column count
        if line.startswith("| a"):
            assert line.replace("\\|", "").count("|") in (4, 7), line


def test_latex_quotes_hostile_labels_as_text(bundles):
    text = _render(bundles[0]["tex"], "latex")
    assert "\\input{" not in text and "\\immediate" not in text and "\\iffalse" not in text
    labels = [x for x in text.splitlines() if "\\label{" in x or "\\ref{" in x]
    assert labels
    for x in labels:
        key = x.split("{tab:", 1)[1].split("}", 1)[0]
        assert key == safe_slug(key), x


def test_html_quotes_hostile_labels_as_text(bundles):
    for name in ("markup", "tex"):
        text = _render(bundles[0][name], "html")
        assert "<svg" not in text and "<script" not in text


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="no TeX installed")
def test_latex_of_hostile_labels_compiles_without_running_them(bundles, tmp_path):
    res = runner.invoke(app, ["report", "--results", str(bundles[0]["tex"]), "--format",
                              "latex", "--standalone", "--out", str(tmp_path / "r.tex")])
    assert res.exit_code == 0, res.output
    out = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-no-shell-escape",
                          "r.tex"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-2000:]
    assert not (tmp_path / "pwned").exists()
    assert "root:" not in out.stdout  # /etc/passwd was not read in


# -- 4. bounded reads -----------------------------------------------------------------

#: the address space a report may use here: the interpreter with torch, pandas and
#: matplotlib (about 1.5 GiB mapped) and room to spare; the bombs before the fix needed
#: 2.5 GB (zeros) and 24 GB (rows) resident
LIMIT = 4 << 30


@pytest.fixture(scope="module")
def bombs(made, tmp_path_factory):
    if shutil.which("tar") is None:
        pytest.skip("no tar to write the sparse bomb")
    from mmbench.bundle import MAX_BYTES, MAX_ROWS
    base = tmp_path_factory.mktemp("bombs")
    return {"sparse": hostile.sparse_bomb(base / "sparse.tar.gz"),
            "zeros": hostile.zeros_bomb(base / "zeros.tar.gz", MAX_BYTES + (64 << 20)),
            "rows": hostile.rows_bomb(base / "rows.tar.gz", made[1], 10 * MAX_ROWS)}


@pytest.mark.parametrize("kind", ["sparse", "zeros", "rows"])
def test_bombs_are_one_line_under_a_memory_limit(bombs, kind, tmp_path):
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, "
            f"({LIMIT}, {LIMIT})); sys.argv[0] = 'mmbench'; "
            "from mmbench.cli import main; main()")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code, "report", "--results",
                          str(bombs[kind]), "--out", str(tmp_path / "r.md")],
                         capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    lines = [x for x in (out.stdout + out.stderr).splitlines() if x.strip()]
    assert out.returncode == 2, out.stdout + out.stderr
    assert len(lines) == 1 and lines[0].startswith("error: bundle "), lines
    assert "refused" in lines[0]
    assert not (tmp_path / "r.md").exists()


def test_bundle_members_are_read_against_the_cap(bombs, made, tmp_path):
    from mmbench.bundle import _read_members, write_bundle
    ok = write_bundle(made[1], tmp_path / "ok.tar.gz")
    assert ok["files"]
    files = _read_members(tmp_path / "ok.tar.gz")
    total = sum(len(v) for v in files.values())
    with pytest.raises(ValueError, match="would unpack past"):
        _read_members(tmp_path / "ok.tar.gz", max_bytes=total - 1)
    assert _read_members(tmp_path / "ok.tar.gz", max_bytes=total) == files


# -- 6. films ---------------------------------------------------------------------------

def _film_index(folder: Path, name: str) -> None:
    (folder / "cell.films.json").write_text(json.dumps({
        "task": "pendulum-av", "variant": "", "model": "concat", "corruption": "gaussian",
        "seed": 0, "films": [{"file": name, "level": 0.5, "episode": 0, "return": 1.0,
                              "length": 3}]}))


def test_films_are_regular_files_inside_the_results_folder(tmp_path):
    from mmbench.report.html import _films, find_films
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"GIF89a the secret bytes")
    res = tmp_path / "res"
    res.mkdir()
    (res / "secret.gif").symlink_to(secret)
    _film_index(res, "secret.gif")
    assert find_films(res) == []
    assert "data:image/gif" not in _films(find_films(res))
    (res / "secret.gif").unlink()
    (res / "secret.gif").write_bytes(b"GIF89a a film")
    assert [p.name for _, _, p in find_films(res)] == ["secret.gif"]
    assert "data:image/gif" in _films(find_films(res))
    os.replace(res / "cell.films.json", tmp_path / "index.json")  # the index as a link
    (res / "cell.films.json").symlink_to(tmp_path / "index.json")
    assert find_films(res) == []


# -- 7. values no run writes -------------------------------------------------------------

@pytest.mark.parametrize("column,value,says", [
    ("return", float("nan"), "return nan"), ("return", float("inf"), "return inf"),
    ("seed", 2**62, f"seed {2**62} outside"),
], ids=["return-nan", "return-inf", "seed-2^62"])
def test_bundle_values_no_run_writes_are_one_line(made, tmp_path, column, value, says):
    b = hostile.bundle(made[1], tmp_path / "odd.tar.gz", **{column: value})
    res = runner.invoke(app, ["report", "--results", str(b), "--out", str(tmp_path / "r.md")])
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: bundle '{b}': {says}"), lines
    assert "RuntimeWarning" not in res.output and not (tmp_path / "r.md").exists()


def test_a_failure_that_could_not_be_recorded_is_counted_unknown(tmp_path, monkeypatch):
    """A unit failing on a full disk (its ``.failed`` record refused too): ``status`` counts
    it as unknown, not failed 0 / left, and ``run`` then says it failed."""
    import errno

    import mmbench.suite.units as U
    from tests.bad_inputs import SUITE_SETUPS
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(SUITE_SETUPS["plain"])

    def fail(self, *a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device", "runs/x")

    def refuse(path, text):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    monkeypatch.setattr(U.TrainUnit, "run", fail)
    monkeypatch.setattr(U, "atomic_write_text", refuse)
    res = runner.invoke(app, ["run", "s.toml"])
    assert res.exit_code == 1, res.output
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["status", "s.toml"])
    assert res.exit_code == 0, res.output
    line = next(x for x in res.output.splitlines() if x.startswith("training runs"))
    assert "failed 0, left 0, unknown 1" in line, res.output


def test_claims_and_cost_sections_quote_names_as_text(monkeypatch):
    """The claims' and the cost table's Markdown quote the model names they carry (from
    another lab's results): no raw HTML, no new heading, no broken table row."""
    import pandas as pd

    from mmbench.report import cost as C
    from mmbench.report.claims import claims_markdown

    class Stub:
        def lines(self):
            return ["<script>x</script> beats <b>ConCat</b>\n# heading",
                    "on a\nb: 0.10 [0.05, 0.15]"]

    text = claims_markdown([Stub()])
    assert "<script" not in text and "<b>" not in text
    assert not any(line.startswith("# heading") for line in text.splitlines())
    assert "0.10 [0.05, 0.15]" in text  # the intervals' own brackets stay
    monkeypatch.setattr(C, "_cells", lambda frame: [["<img src=x>|a\n# h", "1"]])
    table = C.cost_markdown(pd.DataFrame([{"model": "x"}]))
    assert "<img" not in table and not any(x.startswith("# h") for x in table.splitlines())
    row = next(x for x in table.splitlines() if "img" in x)
    assert row.replace("\\|", "").count("|") == 3  # two cells, the name's pipe escaped
