"""``mmbench report``: the paper's tables, figures and claims from the results store, side
by side with the published numbers.

``render(df, fmt)`` gives the whole report as Markdown, LaTeX (booktabs; ``standalone``
wraps it in a document that compiles) or one self-contained HTML page; ``figures(df,
folder)`` writes every figure as PNG and PDF. Modules: ``tables`` (the paper's layout and
the statistics under each table), ``published`` (the paper's numbers and the comparison),
``claims`` (the generated summary), ``figures``, ``html``, ``load`` (Parquet and run
folders), ``names`` (the paper's names met with mmbench's in one place).
"""

from __future__ import annotations

import json
import platform
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from mmbench import __version__
from mmbench import stats as S
from mmbench.report.claims import Claim, claims_latex, claims_markdown, evaluate_claims
from mmbench.report.figures import figures
from mmbench.report.load import Run, find_runs, load_results, normalise
from mmbench.report.published import COMPARES, compare, comparison_latex, comparison_markdown
from mmbench.report.tables import (
    STATS_NOTE,
    ModelStats,
    Table,
    build_tables,
    stats_latex,
    stats_markdown,
    table_stats,
    tex,
    to_latex,
    to_markdown,
)

FORMATS = ("markdown", "latex", "html")

__all__ = ["COMPARES", "FORMATS", "Report", "Table", "build", "build_tables", "figures",
           "find_runs", "load_results", "render", "to_latex", "to_markdown"]


@dataclass
class Report:
    df: pd.DataFrame
    tables: list[Table]
    stats: dict[str, dict[str, ModelStats]]
    comparison: pd.DataFrame | None
    claims: list[Claim]
    seed: int
    reps: int


def check_options(fmt: str, compare_with: str | None) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"format '{fmt}'; valid choices: {', '.join(FORMATS)}")
    if compare_with is not None and compare_with not in COMPARES:
        raise ValueError(f"--compare '{compare_with}'; valid choices: {', '.join(COMPARES)}")


def build(df: pd.DataFrame, compare_with: str | None = None, seed: int = 0,
          reps: int = S.REPS) -> Report:
    df = normalise(df)
    tables = build_tables(df)  # no rows: no table (the CLI refuses an empty store first)
    stats = {t.label: table_stats(t, seed, reps) for t in tables}
    comp = compare(tables) if compare_with == "published" else None
    return Report(df, tables, stats, comp, evaluate_claims(tables, stats), seed, reps)


def _markdown(r: Report) -> str:
    parts = [STATS_NOTE.format(reps=r.reps, seed=r.seed) + "\n"]
    for t in r.tables:
        parts.append(to_markdown(t))
        s = stats_markdown(t, r.stats[t.label])
        if s:
            parts.append(s)
    if r.comparison is not None:
        parts.append(comparison_markdown(r.comparison))
    parts.append(claims_markdown(r.claims))
    return "\n".join(parts)


PREAMBLE = r"""\documentclass[10pt]{article}
\usepackage[T1]{fontenc}
\usepackage[utf8]{inputenc}
\usepackage[margin=1.8cm,landscape]{geometry}
\usepackage{booktabs}
\setcounter{topnumber}{4}
\setcounter{totalnumber}{6}
\renewcommand{\topfraction}{0.95}
\renewcommand{\textfraction}{0.05}
\begin{document}
"""


def _latex(r: Report, standalone: bool) -> str:
    parts = [tex(STATS_NOTE.format(reps=r.reps, seed=r.seed)) + "\n"]
    for t in r.tables:
        parts.append(to_latex(t))
        s = stats_latex(t, r.stats[t.label])
        if s:
            parts.append(s)
        if standalone:
            parts.append("\\clearpage\n")  # floats only: flush them, never pile up 18
    if r.comparison is not None:
        parts.append(comparison_latex(r.comparison))
        if standalone:
            parts.append("\\clearpage\n")
    parts.append(claims_latex(r.claims))
    text = "\n".join(parts)
    return PREAMBLE + text + "\\end{document}\n" if standalone else text


def header(r: Report, source: str | None = None, runs: list[Run] | None = None
           ) -> dict[str, str]:
    """What was run: for the HTML page's header."""
    df = r.df
    h = {}
    if source:
        h["results"] = source
        if Path(source).parent.name == "results":  # suites write results/<suite>/
            h["suite"] = Path(source).name
    ids = sorted(set(df["run_id"].astype(str)) - {""})
    h["runs"] = f"{len(ids)} run(s)" if ids else "run ids not recorded"
    h["tasks"] = ", ".join(sorted(df["task"].unique()))
    variants = sorted(set(df["variant"]) - {""})
    if variants:
        h["variants"] = ", ".join(variants)
    h["models"] = ", ".join(sorted(df["model"].unique()))
    h["seeds"] = ", ".join(str(s) for s in sorted(df["seed"].unique()))
    h["corruptions"] = ", ".join(sorted(df["corruption"].unique()))
    h["levels"] = ", ".join(f"{x:g}" for x in sorted(df["level"].unique()))
    h["persistence K"] = ", ".join(str(k) for k in sorted(df["persist"].unique()))
    h["checkpoints"] = ", ".join(sorted(df["checkpoint"].unique()))
    vers = sorted(set(df["version"].astype(str)) - {""})
    h["mmbench versions (results)"] = ", ".join(vers) or "not recorded"
    if runs:
        roots = sorted({str(ru.path.parent) for ru in runs})
        h["run folders"] = f"{len(runs)} with log.csv, in {', '.join(roots)}"
        devs = set()
        for ru in runs:
            try:
                meta = json.loads((ru.path / "config.json").read_text())
                devs.add(f"{meta.get('device', '?')} (torch {meta.get('torch', '?')})")
            except (OSError, ValueError):
                pass
        if devs:
            h["trained on"] = ", ".join(sorted(devs))
    h["report made on"] = (f"{platform.platform()}, {platform.machine()}, Python "
                           f"{platform.python_version()}, mmbench {__version__}")
    h["statistics"] = (f"mean ± std with ddof={S.DDOF}; bootstrap {r.reps} resamples, "
                       f"seed {r.seed}")
    return h


def render(df: pd.DataFrame, fmt: str = "markdown", *, compare_with: str | None = None,
           standalone: bool = False, seed: int = 0, reps: int = S.REPS,
           runs: Path | None = None, figures_dir: Path | None = None,
           source: str | None = None) -> str:
    """The whole report as text. HTML always carries the published comparison and every
    figure (made in a temporary folder unless ``figures_dir`` is given)."""
    check_options(fmt, compare_with)
    if fmt == "html":
        compare_with = "published"
    r = build(df, compare_with, seed, reps)
    if fmt == "markdown":
        return _markdown(r)
    if fmt == "latex":
        return _latex(r, standalone)
    from mmbench.report.html import page
    ids = set(r.df["run_id"].astype(str)) - {""}
    found = find_runs(runs, ids or None) if runs is not None else []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(figures_dir) if figures_dir is not None else Path(tmp)
        paths = figures(r.df, folder, found, tables=r.tables, pdf=figures_dir is not None)
        return page(r.tables, r.stats, r.comparison, r.claims, paths,
                    header(r, source, found), seed, reps)
