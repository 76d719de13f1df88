"""What a new user meets first (issue 42's bugs): a bundle that reports what its results
folder reports (the probe's section, the films), the fingerprint figure whole and at its
own size, the page's Probe link, result lines that never hard-wrap, the training commit
in ``config.json`` and per run in a bundle, torch's own version, ``python -m mmbench``,
and run folders reached through a symlink."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tarfile
import types
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench import inventory
from mmbench.cli import app
from tests.helpers import result_row, shared_tiny_run

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A tiny run, and a results folder beside it with an evaluated cell (one episode
    filmed) and a probe cell."""
    from mmbench.evaluate import Cell, Evaluator
    from mmbench.probe import ProbeCell, Prober
    run = shared_tiny_run(tmp_path_factory, "concat")
    results = tmp_path_factory.mktemp("lab") / "results"
    Evaluator(run, results=results, batch=2, record=1).evaluate(
        Cell("gaussian", 1, (0.0, 0.5), 2))
    Prober(run, results=results, batch=2).probe(ProbeCell("gaussian", 1, (0.0, 0.5), 2,
                                                          horizon=3))
    return run, results


# -- bug 1: a bundle packs the probe cells and the films --------------------------------

def test_a_bundle_packs_the_probe_cells_and_films_and_reports_the_probe(lab, tmp_path):
    run, results = lab
    out = tmp_path / "b.tar.gz"
    res = runner.invoke(app, ["bundle", str(results), "--out", str(out),
                              "--runs", str(run.parent)])
    assert res.exit_code == 0, res.output
    with tarfile.open(out) as tar:
        names = set(tar.getnames())
    probe = {f"probe/{f.name}" for f in (results / "probe").glob("*.parquet")}
    films = {f"films/{f.name}" for f in results.iterdir()
             if f.suffix in (".gif", ".mp4") or f.name.endswith(".films.json")}
    assert probe and films and probe | films <= names
    from_folder = runner.invoke(app, ["report", "--results", str(results)])
    from_bundle = runner.invoke(app, ["report", "--results", str(out)])
    assert from_bundle.exit_code == 0, from_bundle.output
    section = from_folder.output[from_folder.output.index("## Probe"):]
    assert "## Probe" in from_bundle.output
    assert from_bundle.output[from_bundle.output.index("## Probe"):] == section


# -- bug 2: the fingerprint figure whole, at its own size ----------------------------------

def test_the_fingerprint_title_fits_its_figure_and_the_page_keeps_its_size():
    from mmbench.report.adversary import GROUP, _fingerprint_figure, fingerprint, html_section
    from mmbench.report.html import CSS
    from mmbench.report.plot import pyplot
    rows = [result_row(model="concat", run_id="c0", corruption="failure",
                       level=float("nan"), episode=e, adversary="action", budget=2,
                       variant="mujoco-2mods", modality="any",
                       corrupted_steps=json.dumps({"image": 1, "sound": 1}))
            for e in range(2)]
    adv = pd.DataFrame(rows)
    plt = pyplot()
    for key, g in fingerprint(adv).groupby(GROUP):  # one model, one adversary: narrow bars
        fig = _fingerprint_figure(plt, key, g)
        fig.tight_layout()
        fig.canvas.draw()
        title = fig.axes[0].title.get_window_extent()
        assert 0 <= title.x0 and title.x1 <= fig.bbox.width, (title, fig.bbox)
        plt.close(fig)
    page = html_section(adv)
    assert '<figure class="natural"><img' in page  # not stretched to the page's width
    assert "figure.natural img{width:auto;max-width:100%}" in CSS


# -- bug 3: the page links the probe's section ---------------------------------------------

def test_the_html_navigation_links_the_probe_section(lab):
    _, results = lab
    page = runner.invoke(app, ["report", "--results", str(results), "--format", "html"])
    assert page.exit_code == 0, page.output
    nav = re.search(r"<nav>.*?</nav>", page.output).group(0)
    assert '<a href="#probe">Probe</a>' in nav and '<h2 id="probe">' in page.output


# -- bug 4: result lines never hard-wrap off a terminal ------------------------------------

def test_a_result_line_is_one_line_off_a_terminal(tmp_path):
    from mmbench.store import write_cell
    results = tmp_path / ("a-results-folder-with-a-long-name-" * 2)
    write_cell(results, "c.parquet", pd.DataFrame([result_row(run_id="r")]))
    out = tmp_path / "bundle-with-a-name-long-enough-to-pass-eighty-columns.tar.gz"
    res = runner.invoke(app, ["bundle", str(results), "--out", str(out)])
    assert res.exit_code == 0, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("bundle: ") and "commit" in lines[0]
    assert len(lines[0]) > 80


# -- bug 5: the training commit, in config.json and per run in a bundle --------------------

def test_config_json_records_the_commit_that_trained_and_a_bundle_gives_it(lab, tmp_path):
    run, results = lab
    meta = json.loads((run / "config.json").read_text())
    commit = meta["git_commit"]
    assert re.fullmatch(r"[0-9a-f]{40}", commit)
    subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"],
                   check=True)
    from mmbench.bundle import write_bundle
    manifest = write_bundle(results, tmp_path / "b.tar.gz", run.parent)
    assert manifest["run_commits"] == {meta["run_id"]: commit}


def test_the_commit_is_absent_off_a_checkout_and_every_attempts_is_kept(monkeypatch,
                                                                        tmp_path):
    from mmbench.train import _commits
    # installed into a venv inside someone else's repository: that commit is not ours
    git = ["git", "-C", str(tmp_path), "-c", "user.name=u", "-c", "user.email=u@x"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "theirs"], check=True)
    fake = tmp_path / "venv" / "site-packages" / "mmbench" / "inventory.py"
    fake.parent.mkdir(parents=True)
    monkeypatch.setattr(inventory, "__file__", str(fake))
    assert inventory.checkout_commit() is None  # no .git beside the package
    assert _commits({}) == {}
    monkeypatch.setattr(inventory, "checkout_commit", lambda: "b" * 40)
    assert _commits({}) == {"git_commit": "b" * 40}
    assert _commits({"git_commit": "a" * 40}) == {"git_commit": "a" * 40,
                                                  "git_commits": ["a" * 40, "b" * 40]}


# -- bug 6: torch's own version, its build tag included ------------------------------------

def test_version_prints_torchs_own_version_with_its_build_tag(monkeypatch):
    fake = types.ModuleType("torch")
    fake.__version__ = "2.14.1+cu130"
    monkeypatch.setitem(sys.modules, "torch", fake)
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and "torch 2.14.1+cu130" in res.output


# -- bug 7: python -m mmbench ---------------------------------------------------------------

def test_python_dash_m_mmbench_runs_the_command_line():
    res = subprocess.run([sys.executable, "-m", "mmbench", "--version"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("mmbench ")


# -- bug 8: run folders through a symlink, without looping ---------------------------------

def test_report_runs_follows_symlinked_run_folders_without_looping(lab, tmp_path):
    from mmbench.report.load import find_runs
    run, _ = lab
    root = tmp_path / "runs"
    root.mkdir()
    os.symlink(run.parent, root / "linked")
    os.symlink(root, root / "linked-back-up")  # a loop: visited once
    found = find_runs(root)
    assert [r.run_id for r in found] == [run.name]
    assert found[0].path == root / "linked" / run.name


# -- a film says what it shows -------------------------------------------------------------

def test_a_film_frame_names_its_run_model_seed_family_and_level_and_labels_its_lanes(
        lab, tmp_path):
    import numpy as np
    from PIL import Image

    from mmbench import record as R
    from mmbench.evaluate import Cell, Evaluator
    run, _ = lab
    ev = Evaluator(run)
    cell = Cell("failure", 1, (0.5,), 2)
    title = ev.film_title(cell, 0.5)
    assert title == (run.name, "model concat, seed 0", "failure at level 0.5")
    out = ev.record(cell, 0, tmp_path / "f.gif", 96)["path"]
    frame = np.asarray(Image.open(out).convert("RGB")).astype(int)
    lay = R.Layout([None, None], 96, title=title)
    assert frame.shape[:2] == (lay.height, lay.width)

    def inked(rows: slice, cols: slice) -> int:  # dark text pixels on the white page
        return int((frame[rows, cols].sum(axis=2) < 200).sum())

    assert inked(slice(0, lay.top), slice(0, lay.width)) > 100  # three lines of title
    y0 = lay.panel_top(2) - R.LABEL + 4
    for i in range(2):  # each lane's name in the column left of it
        y = y0 + i * (lay.lane + 1)
        assert inked(slice(y, y + lay.lane), slice(0, R.LANE_KEY)) > 5, i


def test_a_bundle_s_html_page_embeds_the_films_it_packed(lab, tmp_path):
    """The films a bundle packed are in its HTML page as they are in the folder's (issue 42's
    remainder), and none is looked for beside the bundle's own file."""
    import re
    run, results = lab
    out = tmp_path / "b.tar.gz"
    assert runner.invoke(app, ["bundle", str(results), "--out", str(out),
                               "--runs", str(run.parent)]).exit_code == 0
    from_folder = runner.invoke(app, ["report", "--results", str(results), "--format", "html"])
    from_bundle = runner.invoke(app, ["report", "--results", str(out), "--format", "html"])
    assert from_bundle.exit_code == 0, from_bundle.output

    def films(page: str) -> list[str]:
        return re.findall(r'<figure class="film">.*?</figure>', page, re.S)
    assert films(from_folder.stdout) and films(from_bundle.stdout) == films(from_folder.stdout)
    # a bundle that packed no film, in a folder holding films: those are not the bundle's
    import shutil
    beside = tmp_path / "beside"
    shutil.copytree(results, beside)
    for f in results.iterdir():
        if f.suffix in (".gif", ".mp4") or f.name.endswith(".films.json"):
            f.unlink()
    none = beside / "none.tar.gz"
    assert runner.invoke(app, ["bundle", str(results), "--out", str(none),
                               "--runs", str(run.parent)]).exit_code == 0
    page = runner.invoke(app, ["report", "--results", str(none), "--format", "html"]).stdout
    assert "<html" in page and not films(page)
