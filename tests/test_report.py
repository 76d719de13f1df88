"""The report: golden tables in the paper's layout, the published comparison, the statistics,
the figures, LaTeX that compiles, and bad input."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mmbench import stats as S
from mmbench.cli import app
from mmbench.coverage import published_world, redraw_published, true_sigma
from mmbench.report import build, build_tables, figures, render
from mmbench.report.load import normalise
from mmbench.report.published import compare, published
from mmbench.store import COLUMNS, cell_name, write_cell

PAPER_MODELS = ["linearcomb", "concat", "curl", "gmc", "amdf", "coral", "metricmm"]


def rows(task: str, model: str, seed: int, corruption: str, levels: list[float],
         returns, episodes: int = 2, mods: int = 1, persist: int = 1, variant: str = "",
         modality: str | None = None) -> pd.DataFrame:
    """Result rows of one (run, cell) with ``returns(level, episode)`` as the return."""
    run_id = f"{task.replace('/', '-')}{f'[{variant}]' if variant else ''}__{model}__seed{seed}"
    out = []
    for lv in levels:
        for e in range(episodes):
            out.append({"task": task, "variant": variant, "model": model, "seed": seed,
                        "checkpoint": "best", "checkpoint_step": 1000,
                        "corruption": corruption, "mods": mods, "persist": persist,
                        "level": float(lv), "episode": e, "return": float(returns(lv, e)),
                        "length": 50, "corrupted_steps": "{}", "corrupted_rate": lv,
                        "eval_seed": 0, "run_id": run_id, "config_hash": "abc",
                        "task_params": "{}", "corruption_params": '{"ratio": 0.5}',
                        "version": "0.1.0"})
    df = pd.DataFrame(out)
    if modality is not None:
        df["modality"] = modality
    return df


def write(folder: Path, df: pd.DataFrame) -> None:
    """One Parquet file per (run, cell) through the store (``modality``, which the store's
    schema may not carry yet, is written beside it with pandas)."""
    for (rid, c, m, k), g in df.groupby(["run_id", "corruption", "mods", "persist"]):
        name = cell_name(rid, c, m, k, "best", 0)
        if "modality" in g.columns and g["modality"].notna().any():
            for mod, gg in g.assign(modality=g["modality"].fillna("any")).groupby("modality"):
                cols = list(COLUMNS) + ["modality"]
                gg[cols].to_parquet(folder / name.replace(".parquet", f"__{mod}.parquet"))
        else:
            write_cell(folder, name, g.drop(columns="modality", errors="ignore"))


# -- golden: a synthetic Parquet laid out as the paper's fetch_slide_failure_2mods table --

BASE = {"linearcomb": 5.0, "concat": 6.0, "curl": 6.5, "gmc": 4.0, "amdf": 3.0,
        "metricmm": 9.0}
SLOPE = {"linearcomb": 9.0, "concat": 8.0, "curl": 10.0, "gmc": 8.0, "amdf": 5.0,
         "metricmm": 4.0}
LEVELS = [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99]


def golden_df() -> pd.DataFrame:
    """Six of the paper's seven models (CORAL missing: an empty row), 2 seeds x 2 episodes,
    the paper's levels plus the clean one; AMDF lacks level 0.99 (an empty cell)."""
    frames = []
    for m in BASE:
        for s in (0, 1):
            lv = [x for x in LEVELS if not (m == "amdf" and x == 0.99)]
            frames.append(rows("fetch/Slide-v4", m, s, "failure", lv,
                               lambda lv, e, m=m, s=s: round(BASE[m] - SLOPE[m] * lv
                                                             + 0.5 * s - 0.25 * e, 4),
                               mods=2))
    return pd.concat(frames, ignore_index=True)


GOLDEN_MD = Path(__file__).with_name("golden_report.md")
GOLDEN_TEX = Path(__file__).with_name("golden_report.tex")


def _golden(path: Path, got: str) -> None:
    """Compare with the committed golden file; MMBENCH_REGOLDEN=1 rewrites it (review the
    diff before committing)."""
    if os.environ.get("MMBENCH_REGOLDEN") == "1":  # pragma: no cover
        path.write_text(got)
    assert got == path.read_text()


def test_markdown_golden():
    _golden(GOLDEN_MD, render(golden_df(), "markdown", made_on=False))


def test_latex_golden():
    _golden(GOLDEN_TEX, render(golden_df(), "latex", made_on=False))


def test_paper_layout():
    (t,) = build_tables(golden_df())
    assert t.label == "fetch_slide_failure_2mods"  # the paper's label: joins its numbers
    assert t.models == PAPER_MODELS  # paper order, MetricMM last, CORAL padded in
    assert t.columns == LEVELS
    md = render(golden_df(), "markdown")
    assert "| CORAL |   |   |" in md  # a missing model: empty cells, never an error
    tex = render(golden_df(), "latex")
    rows_ = tex.split("\\midrule")
    assert "MetricMM" in rows_[-1].split("\\bottomrule")[0]  # MetricMM under its own rule
    assert "\\textbf{9.12} $\\pm$ \\textbf{0.35}" in tex  # bold best at level 0


def test_per_seed_mean_then_std_over_seeds():
    (t,) = build_tables(golden_df())
    # metricmm @0: seed means 8.875 and 9.375 -> mean 9.125, sample std (ddof=1) 0.354
    assert t.mean.loc["metricmm", 0.0] == pytest.approx(9.125)
    assert t.std.loc["metricmm", 0.0] == pytest.approx(np.std([8.875, 9.375], ddof=1))
    assert t.n.loc["metricmm", 0.0] == 2


def test_one_table_per_key_and_modality_table():
    df = golden_df()
    df2 = df.assign(mods=1)
    df3 = df.assign(persist=3)
    tabs = build_tables(pd.concat([df, df2, df3]))
    assert [t.label for t in tabs] == ["fetch_slide_failure_1mods", "fetch_slide_failure_2mods",
                                       "fetch_slide_failure_2mods_k3"]
    (v,) = build_tables(df.assign(variant="fast"))  # not the paper's table: not its label
    assert v.label == "fetch_slide_fast_failure_2mods"
    abl = pd.concat([rows("fetch/Slide-v4", m, s, "failure", [0.99], lambda lv, e, m=m: 1.0,
                          modality=mod) for m in ("concat", "metricmm") for s in (0, 1)
                     for mod in ("any", "rgb", "depth", "points")])
    sev, t = build_tables(abl)  # the "any" rows also make a (one-level) severity table
    assert sev.kind == "severity" and sev.label == "fetch_slide_failure_1mods"
    assert t.label == "ablation" and t.kind == "modality"
    assert t.column_labels == ["all modalities", "image only", "depth only",
                               "point cloud only"]
    older = abl[abl["modality"] == "any"].drop(columns="modality")  # no modality column
    (t2,) = build_tables(older)
    assert t2.kind == "severity" and t2.columns[-1] == 0.99
    at_one = abl.assign(level=1.0)  # the caption's "1" is not the paper's ablation
    assert "ablation" not in {t.label for t in build_tables(at_one)}


def test_the_ablation_is_at_0_99_as_the_papers_text_says():
    """Its "all modalities" column equals the fetch_slide_failure_1mods 0.99 cells for all
    7 models, and the failure tables keep the paper's columns (no level 1)."""
    p = published()
    abl = p[(p["table"] == "ablation") & (p["modality"] == "any")].set_index("model")
    f1 = p[(p["table"] == "fetch_slide_failure_1mods") & (p["level"] == 0.99)].set_index(
        "model")
    assert len(abl) == 7 and set(abl["level"]) == {0.99}
    assert (abl["mean"] == f1.loc[abl.index, "mean"]).all()
    assert (abl["std"] == f1.loc[abl.index, "std"]).all()
    assert 1.0 not in set(p["level"])


# -- the published comparison ------------------------------------------------------------

def test_published_csv_is_package_data_with_mmbench_names():
    p = published()
    assert p["table"].nunique() == 27 and len(p) == 1120
    assert set(p["task"]) == {"fetch/PickAndPlace-v4", "fetch/Slide-v4"}
    assert set(p["model"]) == set(PAPER_MODELS)
    assert set(p.loc[p["table"] == "ablation", "modality"]) == {"any", "rgb", "depth", "points"}


def test_comparison_marks_a_known_disagreement():
    """Paper, fetch_slide_failure_2mods @0.1: MetricMM 9.26 ± 0.21, ConCat 7.01 ± 1.64.
    Ours: MetricMM at 9.25 (no difference), ConCat at 1.0 ± ~0.01 over 3 seeds (differs)."""
    frames = []
    for s in range(3):
        frames.append(rows("fetch/Slide-v4", "metricmm", s, "failure", [0.1],
                           lambda lv, e, s=s: 9.25 + 0.1 * (s - 1), mods=2))
        frames.append(rows("fetch/Slide-v4", "concat", s, "failure", [0.1],
                           lambda lv, e, s=s: 1.0 + 0.01 * (s - 1), mods=2))
    df = pd.concat(frames)
    md = render(df, "markdown", compare_with="published")
    lines = [ln for ln in md.splitlines() if ln.startswith("| fetch_slide_failure_2mods")]
    assert len(lines) == 2
    concat, ours = (ln.split(" | ") for ln in lines)
    assert concat[3:5] == ["1.00 ± 0.01 (3)", "7.01 ± 1.64 (3 of 5)"]
    assert concat[-1] == "**DIFFERS** |" and ours[-1] == "no difference detected |"
    assert concat[5].startswith("-6.01 [") and ours[5].startswith("-0.01 [")
    assert "selection top3" in md
    assert "Overall: inconsistent in 1 cell" in md
    assert "2 of 2 cells judged: 1 with p < 0.05 where 0.1 are expected by chance" in md
    md_all = render(df, "markdown", compare_with="published", selection="all")
    assert "7.01 ± 1.64 (5)" in md_all and "selection all" in md_all
    two = render(df[df["seed"] < 2], "markdown", compare_with="published")
    assert "not judged (fewer than 3 seeds" in two and "n/a (n < 3)" in two


def _published_results(shift: float = 0.0, seeds: int = 5, rng_seed: int = 0,
                       table: str | None = None) -> pd.DataFrame:
    """Results built from the published numbers (``coverage.published_world``), ``shift``
    on MetricMM in fetch_slide_failure_2mods; ``table``: that table's cells only."""
    pub = published()
    pub = pub[pub["table"] != "ablation"] if table is None else pub[pub["table"] == table]
    return published_world(pub, shift, ("fetch_slide_failure_2mods", "metricmm"), seeds,
                           rng_seed)


def test_results_built_from_the_published_numbers_are_consistent_with_them():
    """Our seeds drawn around the published cells (the paper's side fixed at its numbers):
    no cell flagged after BH, and few raw p < 0.05 (fewer than 5%: only our side varies)."""
    df = _published_results()
    c = build(df, "published").comparison
    assert len(c) == 1092 and int(c["differs"].sum()) == 0
    assert float((c["p"] < S.ALPHA).mean()) < 0.05
    assert "Overall: underpowered" in render(df, "markdown", compare_with="published")


def test_a_shift_injected_into_one_model_is_found_at_the_power_the_report_states(
        monkeypatch):
    """-2.0 injected into MetricMM on Slide failure-2mods (5 seeds, top3 selection). Both
    sides random, as the test assumes: the paper's cells re-drawn (5 seeds, best 3 kept)
    around the truths behind the published numbers, 60 synthetic experiments. Each cell
    is found (p < 0.05) about as often as the power its MDD implies at that shift, and the
    report's MDD sits near the true one."""
    import mmbench.report.published as P

    table, shift, reps = "fetch_slide_failure_2mods", -2.0, 60
    real = published()
    target = real[(real["table"] == table) & (real["model"] == "metricmm")].set_index("level")
    nm = S.null_model(5, 3, 5, 3)
    predicted = {lv: nm.power(abs(shift) / true_sigma(sd)) for lv, sd in target["std"].items()}
    found = {lv: 0 for lv in target.index}
    mdds: dict[float, list[float]] = {lv: [] for lv in target.index}
    rng = np.random.default_rng(42)
    for i in range(reps):
        paper = redraw_published(real[real["table"] == table], rng)
        monkeypatch.setattr(P, "published", lambda paper=paper: paper)
        df = _published_results(shift, rng_seed=100 + i, table=table)
        # the report's comparison without the per-table statistics and claims that
        # ``build`` also computes (the comparison reads neither): the first experiment
        # checks it is ``build(df, "published").comparison``
        c = compare(build_tables(normalise(df)))
        if i == 0:
            pd.testing.assert_frame_equal(c, build(df, "published").comparison)
        t = c[c["model"] == "metricmm"].set_index("level")
        for lv in target.index:
            found[lv] += bool(t.loc[lv, "p"] < S.ALPHA)
            mdds[lv].append(t.loc[lv, "mdd"])
    for lv in target.index:
        assert abs(found[lv] / reps - predicted[lv]) < 0.17, (lv, found[lv], predicted[lv])
        true_mdd = nm.mdd_sigma * true_sigma(target.loc[lv, "std"])
        assert 0.6 * true_mdd < np.median(mdds[lv]) < 1.4 * true_mdd
    assert predicted[0.1] > 0.8  # the one cell sharp enough for a shift of 2


# -- statistics ----------------------------------------------------------------------------

def test_the_report_is_deterministic():
    """Rendered in two fresh processes with different hash seeds (set orders, module
    caches and any unseeded generator all start anew), three seeds so that every interval,
    comparison p-value and claim is computed: the same bytes, and this process's too."""
    import sys
    code = ("import sys; sys.path.insert(0, '.'); from tests.test_report import three_seeds; "
            "from mmbench.report import render; "
            "sys.stdout.write(render(three_seeds(), 'markdown', compare_with='published', "
            "made_on=False))")
    outs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True, cwd=Path(__file__).parent.parent,
                           env={**os.environ, "PYTHONHASHSEED": str(h)}).stdout
            for h in (1, 2)]
    assert outs[0] == outs[1] == render(three_seeds(), "markdown", compare_with="published",
                                        made_on=False)
    assert "## Compared with the published numbers" in outs[0] and "| 0.0" in outs[0]


def three_seeds() -> pd.DataFrame:
    """The golden rows with a third seed (seed 1's rows plus an offset): every statistic,
    comparison p-value and claim interval is computed."""
    g = golden_df()
    return pd.concat([g, g.query("seed == 1").assign(seed=2, **{"return": lambda d: d[
        "return"] + 0.37 * np.sin(d["level"] * 7 + d["episode"])})], ignore_index=True)


def test_normalised_auc_and_paired_difference():
    df = pd.concat([golden_df(), golden_df().query("seed == 1").assign(seed=2)])
    r = build(df)
    st = r.stats["fetch_slide_failure_2mods"]
    # concat - metricmm per level: (6 - 8 lv) - (9 - 4 lv) = -3 - 4 lv, no seed noise
    d, lo, hi = st["concat"].delta
    assert d == pytest.approx(np.mean([-3 - 4 * x for x in LEVELS]))
    assert lo == pytest.approx(d) and hi == pytest.approx(d)  # paired: seed effects cancel
    assert st["concat"].delta.n == 3 and st["concat"].delta.method == "Student t"
    assert st["metricmm"].auc.point > st["concat"].auc.point
    two = build(golden_df()).stats["fetch_slide_failure_2mods"]
    assert not two["concat"].delta.has_ci  # 2 seeds: no interval
    assert "n = 2: too few seeds for an interval" in render(golden_df(), "markdown")


def _claims_df(seeds: int, gap: float) -> pd.DataFrame:
    """pendulum-av, MetricMM flat at -150, ConCat dropping with the level; a seed effect and
    noise per (seed, level)."""
    rng = np.random.default_rng(seeds)
    frames = []
    for s in range(seeds):
        for m, slope in (("metricmm", 0.1 * gap), ("concat", gap)):
            b = rng.normal(0, 20)
            noise = dict(zip(LEVELS, rng.normal(0, 10, len(LEVELS)), strict=True))
            frames.append(rows("pendulum-av", m, s, "gaussian", LEVELS,
                               lambda lv, e, b=b, sl=slope, nz=noise: -150 + b - sl * lv
                               + nz[lv]))
    return pd.concat(frames, ignore_index=True)


def test_claims_summary():
    md = render(golden_df(), "markdown")
    assert "MetricMM has the flattest severity curve (the paper: Results on MuJoCo (i)): " \
           "1 inconclusive (of 1 table)" in md
    assert "on Fetch–Slide (table fetch_slide_failure_2mods): inconclusive at n = 2 seeds" in md
    assert "Its sensitivity is uniform across modalities (the paper: Table ablation, " \
           "Fetch–Slide): not testable" in md
    assert "holds —" not in md and "holds partly" not in md
    five = render(_claims_df(5, 400.0), "markdown")
    assert "MetricMM has the flattest severity curve (the paper: Results on MuJoCo (i)): " \
           "1 supported (of 1 table)" in five
    assert "on pendulum-av (table pendulum-av_gaussian_1mods): supported — norm. AUC of " \
           "MetricMM − ConCat" in five
    assert "Its advantage grows with the level (the paper: Results on MuJoCo (iii) and " \
           "Fetch): 1 supported" in five
    flipped = render(_claims_df(5, -400.0), "markdown")
    assert "grows with the level (the paper: Results on MuJoCo (iii) and Fetch): " \
           "1 contradicted" in flipped
    small = render(_claims_df(5, 2.0), "markdown")
    assert "inconclusive at n = 5 seeds" in small


# -- figures -------------------------------------------------------------------------------

def test_figures_png_and_pdf(tmp_path):
    df = pd.concat([golden_df(), golden_df().assign(persist=3), golden_df().assign(persist=10)])
    paths = figures(df, tmp_path / "figs")
    names = {p.name for p in paths}
    assert {"fetch_slide_failure_2mods.png", "fetch_slide_failure_2mods.pdf",
            "persistence_fetch_slide-v4_failure_2mods.png"} <= names
    assert all(p.stat().st_size > 1000 for p in paths)
    assert (tmp_path / "figs" / "fetch_slide_failure_2mods.png").read_bytes()[:4] == b"\x89PNG"


def test_learning_curves_from_run_folders(tmp_path):
    df = golden_df()
    for rid in df["run_id"].unique():
        run = tmp_path / "runs" / rid
        run.mkdir(parents=True)
        model, seed = rid.split("__")[1], int(rid.split("seed")[-1])
        (run / "config.json").write_text(json.dumps({
            "run_id": rid, "config": {"task": {"name": "fetch/Slide-v4"},
                                      "model": {"name": model}, "seed": seed}}))
        steps = np.arange(0, 5000, 500)
        pd.DataFrame({"step": steps, "episode": steps // 50, "episode_return": 0.0,
                      "episode_length": 50,
                      "eval_return": np.where(steps % 1000 == 0, steps / 1000 + seed, np.nan),
                      "losses": "{}"}).to_csv(run / "log.csv", index=False)
    paths = figures(df, tmp_path / "figs", runs=tmp_path / "runs")
    assert tmp_path / "figs" / "learning_fetch_slide-v4.png" in paths


# -- LaTeX compiles --------------------------------------------------------------------------

def test_standalone_latex_compiles(tmp_path):
    engine = shutil.which("pdflatex") or shutil.which("lualatex") or shutil.which("xelatex")
    if engine is None:
        pytest.skip("no TeX engine (pdflatex/lualatex/xelatex) installed: LaTeX not compiled")
    kp = shutil.which("kpsewhich")
    for sty in ("booktabs.sty", "geometry.sty"):
        if kp and not subprocess.run([kp, sty], capture_output=True, text=True).stdout.strip():
            pytest.skip(f"TeX engine {engine} found but {sty} is not installed "
                        "(Debian: texlive-latex-recommended)")
    df = pd.concat([golden_df(), golden_df().assign(mods=1)])
    (tmp_path / "r.tex").write_text(render(df, "latex", standalone=True,
                                           compare_with="published"))
    p = subprocess.run([engine, "-interaction=nonstopmode", "-halt-on-error", "r.tex"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout[-3000:]
    assert (tmp_path / "r.pdf").stat().st_size > 1000


# -- bad input: one line, exit 2, nothing written -------------------------------------------

@pytest.fixture
def results(tmp_path):
    folder = tmp_path / "results"
    write(folder, golden_df())
    return folder


def _bad(tmp_path, args):
    out = tmp_path / "out" / "report.md"
    r = CliRunner().invoke(app, ["report", *args, "--out", str(out),
                                 "--figures", str(tmp_path / "out" / "figs")])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert not (tmp_path / "out").exists()
    return lines[0]


def test_bad_format(tmp_path, results):
    line = _bad(tmp_path, ["--results", str(results), "--format", "pdf"])
    assert "'pdf'" in line and "markdown, latex, html" in line


def test_bad_compare(tmp_path, results):
    line = _bad(tmp_path, ["--results", str(results), "--compare", "arxiv"])
    assert "'arxiv'" in line and "published" in line


def test_empty_results_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    assert "no results" in _bad(tmp_path, ["--results", str(tmp_path / "empty")])


def test_corrupt_parquet(tmp_path, results):
    (results / "zz.parquet").write_bytes(b"PAR1 this is not a parquet file")
    line = _bad(tmp_path, ["--results", str(results)])
    assert "corrupt results file" in line and "zz.parquet" in line


def test_cli_writes_every_format(tmp_path, results):
    for fmt, ext in (("markdown", "md"), ("latex", "tex")):
        out = tmp_path / f"r.{ext}"
        r = CliRunner().invoke(app, ["report", "--results", str(results), "--format", fmt,
                                     "--out", str(out), "--compare", "published"])
        assert r.exit_code == 0, r.output
        assert "fetch_slide_failure_2mods" in out.read_text()
    r = CliRunner().invoke(app, ["report", "--results", str(results), "--format", "latex",
                                 "--standalone"])
    assert r.exit_code == 0 and r.output.startswith("\\documentclass")


def test_the_papers_27_tables_regenerate_from_results_with_its_numbers():
    """Results made to have, per cell, the published mean and std over 5 seeds give back the
    paper's 27 tables: its labels, its numbers, its bold marks (the ablation table is typeset
    without any bold in the paper: our best-per-column rule marks it anyway), and a
    comparison where every cell agrees at zero distance."""
    pub = published()
    z = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / np.std([-2, -1, 0, 1, 2], ddof=1)
    cells = pub.loc[pub.index.repeat(5)].reset_index(drop=True)  # 5 seeds per cell
    df = pd.DataFrame({
        "task": cells["task"], "variant": "", "model": cells["model"],
        "seed": np.tile(np.arange(5), len(pub)), "checkpoint": "best",
        "corruption": cells["corruption"], "mods": cells["mods"], "persist": 1,
        "level": cells["level"], "episode": 0,
        "return": cells["mean"].to_numpy(float) + cells["std"].to_numpy(float)
        * np.tile(z, len(pub)), "modality": cells["modality"]})
    rep = build(df, "published", selection="all")
    labels = {t.label for t in rep.tables}
    assert set(pub["table"]) <= labels and len(set(pub["table"])) == 27
    for t in rep.tables:
        best = t.mean.round(2).eq(t.mean.round(2).max(axis=0), axis=1)
        for r in pub[pub["table"] == t.label].itertuples():
            c = r.level if t.kind == "severity" else r.modality
            assert round(t.mean.loc[r.model, c], 2) == pytest.approx(r.mean, abs=1e-9)
            assert round(t.std.loc[r.model, c], 2) == pytest.approx(r.std, abs=1e-9)
            if t.label != "ablation":
                assert bool(best.loc[r.model, c]) == (str(r.bold) == "True"), r
    c = rep.comparison
    assert len(c) == len(pub) and set(c["verdict"]) == {"no difference detected"}
    assert np.nanmax(np.abs(c["diff"])) < 1e-6 and (c["p"] > 0.99).all()


def test_latex_escaper_keeps_what_a_reader_typed():
    from mmbench.report.tables import tex

    assert tex("--persist 3") == "-{}-persist 3"  # not an en dash
    assert tex("`mmbench`") == "\\textasciigrave{}mmbench\\textasciigrave{}"
    assert tex("a_b 5% & #1 ~x^2") == ("a\\_\\allowbreak{}b 5\\% \\& \\#1 "
                                       "\\textasciitilde{}x\\textasciicircum{}2")
    assert tex("{x} $y$ \\") == "\\{x\\} \\$y\\$ \\textbackslash{}"
    assert tex("± Δ – —") == "$\\pm$ $\\Delta$ -- ---"


# -- issue 40: verdicts under selection and multiplicity, and what the tables state --------

def test_the_comparison_uses_the_papers_std_not_ours():
    """Our 3 seeds spread 0.5, the paper's cell 0.21: the interval's half-width is the
    null's critical |T| times sqrt(ours² / 3 + paper² / 3), each side's own std."""
    frames = [rows("fetch/Slide-v4", "metricmm", s, "failure", [0.1],
                   lambda lv, e, s=s: 9.25 + 0.5 * (s - 1), mods=2) for s in range(3)]
    c = compare(build_tables(normalise(pd.concat(frames))))
    r = c.iloc[0]
    assert (r["ours_std"], r["paper_std"]) == pytest.approx((0.5, 0.21))
    crit = S.null_model(3, 3, 5, 3).crit
    half = crit * np.sqrt(0.5 ** 2 / 3 + 0.21 ** 2 / 3)
    assert (r["diff_hi"] - r["diff_lo"]) / 2 == pytest.approx(half, rel=1e-9)


def test_p_below_a_thousandth_prints_in_scientific_notation():
    import mmbench.report.published as P
    assert P.fmt_p(0.0123) == "0.012" and P.fmt_p(2.4e-4) == "2.4e-04"
    assert P.fmt_p(1 / (S.NULL_DRAWS + 1)) == "< 5e-7"  # the simulated null's floor
    assert P.fmt_p(3e-12, simulated=False) == "3.0e-12"
    assert "0.000" not in P.fmt_p(1e-5)


def _one_table_experiment(P, real, table: str, shift: float, rng, i: int, monkeypatch):
    """One synthetic experiment on ``table`` alone, both sides random (the paper's cells
    re-drawn from their truths), ``shift`` on MetricMM: the comparison's rows."""
    paper = redraw_published(real[real["table"] == table], rng)
    monkeypatch.setattr(P, "published", lambda paper=paper: paper)
    pub = real[real["table"] == table]
    df = published_world(pub, shift, (table, "metricmm"), 5, 1000 + i)
    return compare(build_tables(normalise(df)))


def test_a_shift_across_one_table_is_found_by_the_row_test_at_its_stated_power(monkeypatch):
    """PickAndPlace puzzle-2mods alone (7 model rows, so Holm's first threshold 0.05 / 7),
    both sides random, 40 experiments. A shift of the pooled rule's MDD for MetricMM's row
    at the true sigmas is found about 80% of the time by the row test, where Benjamini-
    Hochberg over the table's 42 cells flags some MetricMM cell far less often; -10 is found
    every time, and with no shift no row is flagged in more than a few experiments."""
    import mmbench.report.published as P
    from mmbench.coverage import true_sigma

    table = "fetch_pick_and_place_puzzle_2mods"
    real = published()
    target = real[(real["table"] == table) & (real["model"] == "metricmm")]
    sig = target["std"].map(true_sigma).to_numpy(float)
    mdd = S.null_model(5, 3, 5, 3).pooled_mdd(sig, 0.0, S.ALPHA / 7)
    rng = np.random.default_rng(43)
    reps = 40
    found = {0.0: 0, -mdd: 0, -10.0: 0}
    cells = dict(found)
    for shift in found:
        for i in range(reps):
            c = _one_table_experiment(P, real, table, shift, rng, i, monkeypatch)
            ours = c[c["model"] == "metricmm"]
            found[shift] += bool(ours["row_differs"].iloc[0])
            cells[shift] += bool(ours["differs"].any()) if shift else bool(
                c["row_differs"].any())
            assert int(ours["rows"].iloc[0]) == 7
    assert found[-10.0] == reps
    assert abs(found[-mdd] / reps - 0.8) <= 0.2, (mdd, found)
    assert cells[-mdd] < found[-mdd] - 8  # the cells one by one miss what the row finds
    assert cells[0.0] <= 4  # any row flagged with no shift: family-wise 5% (expected 2)


def test_the_verdict_names_the_shifted_row_and_states_the_pooled_rules_mdd():
    """-5 in every MetricMM cell of one table, the paper's side at its numbers: no cell
    flagged one by one, the row is (its mean shift and pooled p in the verdict); a table
    with no shift states the MDD of the pooled rule, not the raw 5% test's."""
    df = _published_results(-5.0, rng_seed=1, table=None)
    c = build(df, "published").comparison
    g = c[c["table"] == "fetch_slide_failure_2mods"]
    from mmbench.report.published import verdict as v
    assert v(g).startswith("inconsistent") and "MetricMM in fetch_slide_failure_2mods " \
        "shifted by -" in v(g)
    other = c[c["table"] == "fetch_slide_failure_1mods"]
    assert "of the pooled row test" in v(other) and "MDD" in v(other)
    md = render(df, "markdown", compare_with="published")
    assert "Δ [95% CI, unadjusted]" in md and "MDD (raw 5%, 80%)" in md
    assert "| 0.000 |" not in md


def _persist_claim_df(t: float) -> pd.DataFrame:
    """Five seeds, persistence 3: MetricMM − ConCat per seed at every level is
    base + t * se(base), so the claims' t statistic is exactly ``t``."""
    base = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    d = base + t * base.std(ddof=1) / np.sqrt(5)
    frames = []
    for s in range(5):
        for m, v in (("metricmm", -100.0 + d[s]), ("concat", -100.0)):
            frames.append(rows("pendulum-av", m, s, "gaussian", [0.0, 0.5, 1.0],
                               lambda lv, e, v=v, s=s: v + 3.0 * s, persist=3))
    return pd.concat(frames, ignore_index=True)


def test_the_claims_intervals_are_95_percent():
    """t = 2.5 at 5 seeds lies outside a 90% interval (2.13) and inside the 95% one
    (2.78): inconclusive; t = 3: supported."""
    pers = "Under persistence K = 3 and 10 it stays the most reliable (the paper: Figure " \
           "sticky, Fetch): "
    assert pers + "1 inconclusive" in render(_persist_claim_df(2.5), "markdown")
    assert pers + "1 supported" in render(_persist_claim_df(3.0), "markdown")


def test_a_model_not_above_random_is_not_learned_and_no_comparator():
    """ConCat's clean return below the random policy's (-1200.7 on pendulum-av): its row
    says "not learned", it gets no normalised AUC, and the claims compare MetricMM with
    the other models only, naming it as excluded."""
    frames = []
    rng = np.random.default_rng(3)
    for s in range(4):
        for m, base, slope in (("metricmm", -150, 100), ("curl", -200, 400),
                               ("concat", -1300, 0)):
            noise = rng.normal(0, 5, len(LEVELS))
            frames.append(rows("pendulum-av", m, s, "gaussian", LEVELS,
                               lambda lv, e, b=base, sl=slope, nz=noise, s=s:
                               b - sl * lv + nz[LEVELS.index(lv)] + 2 * s))
    df = pd.concat(frames, ignore_index=True)
    r = build(df)
    st = r.stats["pendulum-av_gaussian_1mods"]
    assert st["concat"].learned is False and np.isnan(st["concat"].auc.point)
    assert st["curl"].learned is True and st["metricmm"].learned is True
    md = render(df, "markdown")
    assert "| ConCat (not learned) | 4 | " in md
    assert "| – (clean -1297.22 ≤ random -1200.70) |" in md
    flat = next(ln for ln in md.splitlines() if "norm. AUC of MetricMM −" in ln)
    assert "CURL" in flat and "ConCat" not in flat and "against all 1 other model" in flat
    # the claims that read returns, not AUCs, leave it out too
    tested = [ln for ln in md.splitlines() if ln.startswith("  - on pendulum-av")]
    assert len(tested) == 2 and all("ConCat" not in ln and " 1 other model" in ln
                                    for ln in tested), tested
    assert "not comparators (not learned: clean return not above a uniform-random " \
           "policy's): ConCat on pendulum-av_gaussian_1mods (clean -1" in md


def test_the_statistics_table_states_n_sign_and_paired_n():
    """ConCat with 5 seeds, MetricMM with 3: the row's n is 5, its Δ is over the 3 paired
    seeds and says so; the caption states the sign of Δ; with 2 seeds (no interval) the
    header has no "[95% CI]"."""
    frames = []
    for s in range(5):
        frames.append(rows("fetch/Slide-v4", "concat", s, "failure", LEVELS,
                           lambda lv, e, s=s: 6 - 8 * lv + 0.3 * s, mods=2))
        if s < 3:
            frames.append(rows("fetch/Slide-v4", "metricmm", s, "failure", LEVELS,
                               lambda lv, e, s=s: 9 - 4 * lv + 0.1 * s ** 2, mods=2))
    md = render(pd.concat(frames), "markdown")
    line = next(ln for ln in md.splitlines() if ln.startswith("| ConCat | 5 |"))
    assert line.count("(paired n = 3)") == 2
    assert "Δ = model − MetricMM, negative below it" in md
    assert "| IQM [95% CI] | norm. AUC [95% CI] | Δ to MetricMM [95% CI] |" in md
    two = render(golden_df(), "markdown")
    assert "| Model | n | IQM | norm. AUC | Δ to MetricMM | Δ at 0.99 |" in two


def test_a_normalised_auc_above_one_is_explained():
    frames = []
    for s in range(3):
        for m, slope in (("metricmm", -50.0), ("concat", 300.0)):
            frames.append(rows("pendulum-av", m, s, "gaussian", LEVELS,
                               lambda lv, e, sl=slope, s=s: -300 - sl * lv + 7 * s))
    md = render(pd.concat(frames), "markdown")
    assert "norm. AUC above 1 (MetricMM): corrupted returns averaging above the model's own " \
           "clean return" in md
