"""The reference study (issue 41): its suite file states the study the issue asks for, and
``suite.seeds_by_model`` gives the compared models more seeds than the rest."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from mmbench.corruptions import CORRUPTIONS
from mmbench.suite import load_suite
from mmbench.suite.loader import SuiteError

ROOT = Path(__file__).resolve().parents[1]
NINE = {"metricmm", "concat", "metricmm-noinv", "metricmm-nometric", "linearcomb", "curl",
        "gmc", "amdf", "coral"}

SMALL = """
[suite]
tasks = ["pendulum-av"]
models = ["metricmm", "concat", "gmc"]
seeds = [0, 1]
{extra}
[evaluate]
corruptions = ["failure"]
"""


def _load(tmp_path, extra: str):
    path = tmp_path / "s.toml"
    path.write_text(SMALL.format(extra=extra))
    return load_suite(path)


def test_seeds_by_model_replaces_the_seeds_of_the_models_it_names(tmp_path):
    suite = _load(tmp_path, "[suite.seeds_by_model]\nmetricmm = [0, 1, 2, 3]\nconcat = [5]")
    seeds: dict[str, list[int]] = {}
    for cfg in suite.runs:
        seeds.setdefault(cfg.model.name, []).append(cfg.seed)
    assert seeds == {"metricmm": [0, 1, 2, 3], "concat": [5], "gmc": [0, 1]}


@pytest.mark.parametrize("extra, key", [
    ("[suite.seeds_by_model]\ncurl = [0, 1]", "suite.seeds_by_model.curl"),
    ("[suite.seeds_by_model]\nmetricmm = [0, 0]", "suite.seeds_by_model.metricmm"),
    ("[suite.seeds_by_model]\nmetricmm = \"all\"", "suite.seeds_by_model.metricmm"),
])
def test_a_bad_seeds_by_model_is_one_line_naming_the_key(tmp_path, extra, key):
    with pytest.raises(SuiteError) as e:
        _load(tmp_path, extra)
    assert key in str(e.value) and "\n" not in str(e.value)


def test_the_reference_suite_is_the_study_the_issue_asks_for():
    """Nine models, 10 seeds for MetricMM and ConCat and 5 for the rest; every family at
    mods 1 and 2; failure persisting 3 and 10 frames; failure of each modality alone; a
    probe on every run; all at the paper's seven levels."""
    suite = load_suite(ROOT / "suites" / "reference.toml")
    per_model = Counter(cfg.model.name for cfg in suite.runs)
    assert set(per_model) == NINE
    assert per_model["metricmm"] == per_model["concat"] == 10
    assert all(per_model[m] >= 5 for m in NINE)
    assert {cfg.train.steps for cfg in suite.runs} == {8000}
    kinds = {"image": "rgb", "sound": "vector"}
    everything, persist, ablation = suite.grids
    assert everything.corruptions == "all" and everything.mods == [1, 2]
    assert set(everything.families(kinds, 1)) == set(CORRUPTIONS.names())
    assert (persist.corruptions, persist.persist) == (["failure"], [3, 10])
    assert (ablation.corruptions, ablation.modality) == (["failure"], ["image", "sound"])
    assert all(len(g.levels) == 7 for g in suite.grids)
    assert suite.probes and suite.probes[0].grid.levels == [0.0, 0.5]


# -- a new model against the shipped reference, without retraining it ---------------------
FIXTURE = ROOT / "tests" / "data"
PLUGIN = '''
from mmbench.models.concat import ConCat
from mmbench.plugins import register


class TinyFusion(ConCat):
    """ConCat under another name: the new method of a lab."""


register("model", "tiny-fusion", TinyFusion)
'''


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``mmbench run reference-tiny.toml --models tiny-fusion``: the plugin model alone,
    with the tiny reference's settings, in a scratch folder."""
    import os

    from mmbench import plugins
    from mmbench.suite import run_suite
    root = tmp_path_factory.mktemp("lab")
    (root / "tiny_fusion.py").write_text(PLUGIN)
    cwd = os.getcwd()
    os.chdir(root)
    try:
        plugins.load(str(root / "tiny_fusion.py"))
        report = run_suite(FIXTURE / "reference-tiny.toml", models=["tiny-fusion"])
    finally:
        os.chdir(cwd)
    return root, report


def _report(root, *args):
    from typer.testing import CliRunner

    from mmbench.cli import app
    return CliRunner().invoke(app, ["report", "--results",
                                    str(root / "results" / "reference-tiny"), *args])


def test_a_new_model_is_reported_beside_the_shipped_baselines(trained):
    root, report = trained
    assert report.name == "reference-tiny--tiny-fusion.md"  # the suite's report untouched
    runs = {p.name for p in (root / "runs" / "reference-tiny").iterdir()
            if not p.name.startswith(".")}  # not the suite's .locks
    assert all("tiny-fusion" in r for r in runs) and len(runs) == 2  # nothing retrained
    res = _report(root, "--runs", str(root / "runs"), "--with",
                  str(FIXTURE / "reference-tiny.tar.gz"))
    assert res.exit_code == 0, res.output
    table = res.stdout.split("**Table: pendulum-av_failure_1mods.**")[1].split("\n\n")[1]
    models = [line.split("|")[1].strip() for line in table.splitlines()[2:]]
    assert {"tiny-fusion", "ConCat", "MetricMM"} <= set(models), table
    # tiny-fusion is ConCat under another name, trained apart with the same seeds: paired
    # streams and equal settings give it ConCat's numbers cell for cell, where the fixture
    # was made on this CPU kind (float results are exact per kind, not across kinds)
    import json
    import tarfile

    from mmbench.train import cpu_kind
    with tarfile.open(FIXTURE / "reference-tiny.tar.gz") as tar:
        made_on = json.load(tar.extractfile("manifest.json"))["machine"]["cpu"]
    cells = {line.split("|")[1].strip(): line.split("|")[2:] for line in table.splitlines()[2:]}
    if made_on == cpu_kind():
        assert cells["tiny-fusion"] == cells["ConCat"] != cells["MetricMM"]
    assert "with the reference" in res.stdout


def test_other_settings_are_refused_naming_the_keys(trained, tmp_path):
    import json
    import shutil
    root, _ = trained
    runs = tmp_path / "runs"
    shutil.copytree(root / "runs", runs)
    for cfg in runs.rglob("config.json"):
        meta = json.loads(cfg.read_text())
        meta["config"]["train"]["steps"] = 60
        meta["config"]["sac"]["batch_size"] = 16
        cfg.write_text(json.dumps(meta))
    res = _report(root, "--runs", str(runs), "--with", str(FIXTURE / "reference-tiny.tar.gz"))
    assert res.exit_code == 2
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "not comparable" in err[0]
    assert "sac.batch_size = 16 vs 8" in err[0] and "train.steps = 60 vs 50" in err[0]


def test_unknown_settings_or_a_model_in_both_are_refused(trained):
    root, _ = trained
    res = _report(root, "--with", str(FIXTURE / "reference-tiny.tar.gz"))  # no --runs
    assert res.exit_code == 2 and "settings of run" in res.stderr and "--runs" in res.stderr
    res = _report(root, "--runs", str(root / "runs"), "--with",
                  str(root / "results" / "reference-tiny"))
    assert res.exit_code == 2 and "verified bundle" in res.stderr


def test_the_tiny_reference_fixture_is_the_tiny_suite_s():
    """The committed fixture's run configs are what the committed suite resolves to (so a
    change of defaults that would make the fixture stale fails here, not in a user's
    comparison)."""
    from mmbench.reference import _configs_of_bundle, compared
    shipped = _configs_of_bundle(FIXTURE / "reference-tiny.tar.gz")
    suite = load_suite(FIXTURE / "reference-tiny.toml")
    assert len(shipped) == len(suite.runs) == 4
    want = {compared(cfg.raw) == compared(next(iter(shipped.values()))) for cfg in suite.runs}
    assert want == {True}


# -- a study resumed from its committed bundles ---------------------------------------------
def test_a_suite_whose_cells_come_from_a_bundle_trains_nothing(tmp_path, monkeypatch):
    """``mmbench unbundle`` puts the tiny reference's verified cells into the suite's
    results folder; ``mmbench run`` then trains none of their runs (no run folder is made)
    and reports them; a second unbundle keeps what is there."""
    from typer.testing import CliRunner

    from mmbench.cli import app
    from mmbench.suite import run_suite
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["unbundle", str(FIXTURE / "reference-tiny.tar.gz"),
                                   "--results", "results/reference-tiny"])
    assert res.exit_code == 0, res.output
    assert "4 cell(s) written, 0 already there" in res.stdout  # a cell per run
    report = run_suite(FIXTURE / "reference-tiny.toml")
    assert not (tmp_path / "runs" / "reference-tiny").exists() or not [
        p for p in (tmp_path / "runs" / "reference-tiny").iterdir()
        if not p.name.startswith(".")]
    text = report.read_text()
    assert "MetricMM" in text and "ConCat" in text
    res = CliRunner().invoke(app, ["unbundle", str(FIXTURE / "reference-tiny.tar.gz"),
                                   "--results", "results/reference-tiny"])
    assert "0 cell(s) written, 4 already there (kept)" in res.stdout


def test_unbundle_refuses_a_member_that_is_not_a_plain_cell_name(tmp_path, monkeypatch):
    import mmbench.bundle as B
    from mmbench.reference import extract
    real = B.verified_members(FIXTURE / "reference-tiny.tar.gz")
    name = next(n for n in real if n.startswith("results/"))
    for bad in ("results/sub/x.parquet", "results/.hidden.parquet", "probe/../x.parquet"):
        files = {**real, bad: real[name]}
        monkeypatch.setattr(B, "verified_members", lambda path, files=files: files)
        with pytest.raises(ValueError, match="not a plain cell name"):
            extract(FIXTURE / "reference-tiny.tar.gz", tmp_path / "r")
        assert not (tmp_path / "r").exists()  # nothing written


def test_run_models_and_seeds_pick_a_slice_of_the_study(tmp_path):
    """``--models`` and ``--seeds`` pick the runs of a slice (each model its own seeds of the
    suite), the report named after them; a seed the suite lacks is one line."""
    suite = load_suite(ROOT / "suites" / "reference.toml", ["metricmm", "gmc"], [0, 7])
    assert sorted((c.model.name, c.seed) for c in suite.runs) == [
        ("gmc", 0), ("metricmm", 0), ("metricmm", 7)]
    assert suite.report.name == "reference--metricmm+gmc--s0+7.md"
    with pytest.raises(SuiteError, match=r"--seeds: \[12\]: no run .* valid choices: 0, 1"):
        load_suite(ROOT / "suites" / "reference.toml", None, [12])


def test_a_bundle_says_when_how_where_and_which_seeds(tmp_path):
    """A reference bundle carries the commit, the date, the machine kind (CPU model and
    instruction set), the command and each model's seeds."""
    import datetime
    import sys

    from mmbench.bundle import write_bundle
    from mmbench.reference import extract
    from mmbench.train import cpu_kind
    extract(FIXTURE / "reference-tiny.tar.gz", tmp_path / "cells")
    argv = sys.argv
    sys.argv = ["mmbench", "bundle", "cells", "--out", "b.tar.gz"]
    try:
        m = write_bundle(tmp_path / "cells", tmp_path / "b.tar.gz")
    finally:
        sys.argv = argv
    assert m["command"] == "mmbench bundle cells --out b.tar.gz"
    assert m["seeds"] == {"concat": [0, 1], "metricmm": [0, 1]}
    assert m["machine"]["cpu"] == cpu_kind() and "git_commit" in m
    made = datetime.datetime.strptime(m["created"], "%Y-%m-%dT%H:%M:%SZ")
    now = datetime.datetime.now(datetime.UTC).replace(tzinfo=None)
    assert abs((now - made).total_seconds()) < 600


def test_the_stochastic_slice_shares_the_reference_s_sigma_0_runs():
    """sigma 0 / 5 / 10 for MetricMM and ConCat at 5 seeds, every other setting the
    reference's: its sigma-0 runs are the reference's own (same config, same folder), so
    only sigma 5 and 10 are new; evaluated under hallucination alone, no probe."""
    from mmbench.config import config_hash
    core = {config_hash(c) for c in load_suite(ROOT / "suites" / "reference.toml").runs}
    st = load_suite(ROOT / "suites" / "reference-stochastic.toml")
    assert Counter((c.model.name, c.variant) for c in st.runs) == {
        (m, v): 5 for m in ("metricmm", "concat") for v in ("", "sigma5", "sigma10")}
    assert {c.task.params.get("sigma", 0.0) for c in st.runs} == {0.0, 5.0, 10.0}
    shared = [c for c in st.runs if config_hash(c) in core]
    assert len(shared) == 10 and {c.variant for c in shared} == {""}
    assert [g.corruptions for g in st.grids] == [["hallucination"]] and not st.probes
    assert st.out == load_suite(ROOT / "suites" / "reference.toml").out



def test_the_adversarial_slice_is_the_reference_s_runs_against_three_adversaries():
    """Random, action and critic at budgets 5 / 20 / 50 (and random at 0, the clean
    reference) under failure and patches, on MetricMM and ConCat at 5 seeds: the reference's
    own runs (same unit keys, same folder), no probe."""
    from mmbench.suite.runner import plan_suite
    ref = plan_suite(load_suite(ROOT / "suites" / "reference.toml"))
    adv = plan_suite(load_suite(ROOT / "suites" / "reference-adversarial.toml"))
    assert Counter(u.cfg.model.name for u in adv.train) == {"metricmm": 5, "concat": 5}
    keys = {u.run_dir: u.key for u in ref.train}
    assert all(keys.get(u.run_dir) == u.key for u in adv.train)
    grids = adv.suite.grids
    assert [(g.adversary, g.budgets) for g in grids] == [
        (["random", "action", "critic"], [5, 20, 50]), (["random"], [0])]
    assert all(g.corruptions == ["failure", "patches"] for g in grids) and not adv.probes
    assert len(adv.cells) == 10 * 2 * (3 * 3 + 1)

def test_the_quickstart_is_the_reference_study_s_first_slice():
    """Its runs and cells are the reference's (same unit keys: the same training and the
    same evaluation streams), so its numbers read against the shipped ones; a setting
    changed in one suite and not the other turns this red."""
    from mmbench.suite.runner import plan_suite
    quick = plan_suite(load_suite(ROOT / "suites/quickstart.toml"))
    ref = plan_suite(load_suite(ROOT / "suites/reference.toml"))
    ref_cells = {u.path.name: u.key for u in ref.cells}
    assert len(quick.cells) == 8
    assert all(ref_cells.get(u.path.name) == u.key for u in quick.cells)
    ref_runs = {u.run_dir.name: u.key for u in ref.train}
    assert all(ref_runs.get(u.run_dir.name) == u.key for u in quick.train)
    assert "results/reference/report.md" in quick.suite.see_also


def test_see_also_opens_the_report_under_its_title_quoted(tmp_path):
    from types import SimpleNamespace

    from mmbench.suite.runner import _see_also
    plan = SimpleNamespace(suite=SimpleNamespace(see_also="read <b>this</b> | \\input{x}"))
    md = _see_also(plan, "markdown", "# mmbench report\n\n- rows\n")
    quoted = "> read &lt;b&gt;this&lt;/b&gt; \\| \\input{x}"
    assert md.splitlines()[:3] == ["# mmbench report", "", quoted]
    tex = _see_also(plan, "latex", "\\section*{mmbench report}\nbody\n")
    assert tex.startswith("\\section*{mmbench report}\n\n\\noindent read") and "\\input{" not in tex
    plan.suite.see_also = ""
    assert _see_also(plan, "markdown", "# t\n") == "# t\n"
    with pytest.raises(SuiteError, match="suite.see_also"):
        _load(tmp_path, "see_also = 3")


def test_runs_trained_with_other_numerics_are_paired_with_a_note():
    """Another CPU kind or torch thread count rounds otherwise (as another seed would):
    still paired and comparable, but the report says they are not the reference's numbers
    bit for bit; none when every run matches a reference run's numerics."""
    from mmbench.reference import numerics_note

    def meta(threads, isa="AVX512"):
        return {"cost": {"cpu": {"model": "AMD EPYC", "isa": isa}, "torch_threads": threads}}
    ref = {"a": meta(1), "b": meta(1)}
    assert numerics_note({"x": meta(1)}, ref, Path("r.tar.gz")) == ""
    note = numerics_note({"x": meta(2)}, ref, Path("r.tar.gz"))
    assert "2 torch thread(s)" in note and "r.tar.gz on AMD EPYC AVX512, 1 torch" in note
    assert "AVX2" in numerics_note({"x": meta(1, "AVX2")}, ref, Path("r.tar.gz"))
    assert "?" in numerics_note({"x": {}}, ref, Path("r.tar.gz"))  # an older config.json
