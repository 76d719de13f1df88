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

from mmbench import stats as S
from mmbench.report import adversary as adv_report
from mmbench.report import aggregate as agg
from mmbench.report.claims import Claim, claims_latex, claims_markdown, evaluate_claims
from mmbench.report.cost import cost_frame, cost_html, cost_latex, cost_markdown
from mmbench.report.figures import figures
from mmbench.report.load import Run, find_runs, load_results, normalise
from mmbench.report.names import OURS, order_models
from mmbench.report.published import (
    COMPARES,
    DEFAULT_SELECTION,
    SELECTIONS,
    check_selection,
    compare,
    comparison_latex,
    comparison_markdown,
)
from mmbench.report.tables import (
    STATS_NOTE,
    ModelStats,
    Table,
    build_tables,
    md,
    random_returns,
    stats_latex,
    stats_markdown,
    table_stats,
    tex,
    to_latex,
    to_markdown,
)
from mmbench.version import __version__

FORMATS = ("markdown", "latex", "html")

__all__ = ["COMPARES", "DEFAULT_SELECTION", "FORMATS", "SELECTIONS", "Report", "Table",
           "build", "build_tables", "figures", "find_runs", "load_results", "render",
           "to_latex", "to_markdown"]


@dataclass
class Report:
    df: pd.DataFrame
    tables: list[Table]
    stats: dict[str, dict[str, ModelStats]]
    comparison: pd.DataFrame | None
    claims: list[Claim]
    selection: str
    #: the budgeted adversaries' rows (``report.adversary``), kept out of the tables above
    adversarial: pd.DataFrame | None = None
    #: rliable's aggregates across the severity tables (``report.aggregate``), or None
    aggregates: agg.Aggregates | None = None


def check_options(fmt: str, compare_with: str | None,
                  selection: str = DEFAULT_SELECTION) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"format '{fmt}'; valid choices: {', '.join(FORMATS)}")
    if compare_with is not None and compare_with not in COMPARES:
        raise ValueError(f"--compare '{compare_with}'; valid choices: {', '.join(COMPARES)}")
    check_selection(selection)


def build(df: pd.DataFrame, compare_with: str | None = None,
          selection: str = DEFAULT_SELECTION) -> Report:
    df, adv = adv_report.split(normalise(df))
    if df.empty and not adv.empty:  # adversaries only: their section, the header from them
        return Report(adv, [], {}, None, [], selection, adv)
    tables = build_tables(df)  # no rows: no table (the CLI refuses an empty store first)
    stats = {t.label: table_stats(t) for t in tables}
    comp = compare(tables, selection) if compare_with == "published" else None
    models = order_models(sorted({m for t in tables for m in t.models}))
    return Report(df, tables, stats, comp, evaluate_claims(tables, stats), selection, adv,
                  agg.aggregates(tables, models, OURS, random_returns()))


def _aggregates_html(r: Report, folder: Path) -> str:
    """The aggregates' section with its performance-profile figure embedded."""
    import base64
    if r.aggregates is None:
        return ""
    path = Path(folder) / "aggregates_profiles.png"
    agg.profile_figure(r.aggregates, path)
    uri = "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()
    return agg.html(r.aggregates, uri)


def _header_lines(h: dict[str, str]) -> list[str]:
    return [f"{k}: {v}" for k, v in h.items()]


def _markdown(r: Report, h: dict[str, str], cost: pd.DataFrame) -> str:
    parts = ["# mmbench report\n\n" + "\n".join(f"- **{k}**: {md(v)}" for k, v in h.items())
             + "\n", STATS_NOTE + "\n"]
    for t in r.tables:
        parts.append(to_markdown(t))
        s = stats_markdown(t, r.stats[t.label])
        if s:
            parts.append(s)
    if r.aggregates is not None:
        parts.append(agg.markdown(r.aggregates))
    if r.comparison is not None:
        parts.append(comparison_markdown(r.comparison))
    if not cost.empty:
        parts.append(cost_markdown(cost))
    if r.adversarial is not None and not r.adversarial.empty:
        parts.append(adv_report.markdown(r.adversarial))
    if r.tables or r.adversarial is None or r.adversarial.empty:  # adversaries alone: none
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


def _latex(r: Report, standalone: bool, h: dict[str, str], cost: pd.DataFrame) -> str:
    parts = ["\\section*{mmbench report}\n\\begin{itemize}\n"
             + "\n".join(f"\\item \\textbf{{{tex(k)}}}: {tex(v)}" for k, v in h.items())
             + "\n\\end{itemize}\n", tex(STATS_NOTE) + "\n"]
    for t in r.tables:
        parts.append(to_latex(t))
        s = stats_latex(t, r.stats[t.label])
        if s:
            parts.append(s)
        if standalone:
            parts.append("\\clearpage\n")  # floats only: flush them, never pile up 18
    if r.aggregates is not None:
        parts.append(agg.latex(r.aggregates))
    if r.comparison is not None:
        parts.append(comparison_latex(r.comparison))
        if standalone:
            parts.append("\\clearpage\n")
    if not cost.empty:
        parts.append(cost_latex(cost))
    if r.adversarial is not None and not r.adversarial.empty:
        parts.append(adv_report.latex(r.adversarial))
    if r.tables or r.adversarial is None or r.adversarial.empty:  # adversaries alone: none
        parts.append(claims_latex(r.claims))
    text = "\n".join(parts)
    return PREAMBLE + text + "\\end{document}\n" if standalone else text


def _runs_header(runs: list[Run]) -> dict[str, str]:
    """Where the run folders are and what they were trained on."""
    h = {}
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
    return h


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
    h["levels"] = ", ".join(f"{x:g}" for x in sorted(df["level"].dropna().unique()))
    adv = r.adversarial
    if adv is not None and not adv.empty:  # absent without an adversary's rows
        if not h["levels"]:
            h.pop("levels")
        h["adversaries"] = ", ".join(adv_report._adversaries(adv))
        h["adversary budgets"] = ", ".join(str(b) for b in sorted(adv["budget"].unique()))
    h["persistence K"] = ", ".join(str(k) for k in sorted(df["persist"].unique()))
    h["checkpoints"] = ", ".join(sorted(df["checkpoint"].unique()))
    vers = sorted(set(df["version"].astype(str)) - {""})
    h["mmbench versions (results)"] = ", ".join(vers) or "not recorded"
    if runs:
        h.update(_runs_header(runs))
    h["report made on"] = (f"{platform.platform()}, {platform.machine()}, Python "
                           f"{platform.python_version()}, mmbench {__version__}")
    n = df.groupby(["task", "variant", "model"])["seed"].nunique()
    h["seeds per model"] = (f"n = {int(n.min())}" if n.min() == n.max()
                            else f"n = {int(n.min())}-{int(n.max())}")
    eps = df.groupby(["run_id", "corruption", "mods", "persist", "modality", "level",
                      "adversary", "budget"], dropna=False).size()  # an adversary's: no level
    h["episodes per seed and cell"] = (f"{int(eps.min())}" if eps.min() == eps.max()
                                       else f"{int(eps.min())}-{int(eps.max())}")
    steps = sorted(int(s) for s in df["checkpoint_step"].unique() if s >= 0)
    if steps:
        h["checkpoint training steps"] = (f"{steps[0]}" if len(steps) == 1
                                          else f"{steps[0]}-{steps[-1]}")
    h["statistics"] = (f"cells mean ± std (ddof={S.DDOF}) over seeds; intervals 95% over "
                       f"whole seeds (t, jackknife-t), none below {S.MIN_SEEDS} seeds")
    if r.comparison is not None:
        h["published comparison"] = f"selection {r.selection}"
    return h


def render(df: pd.DataFrame, fmt: str = "markdown", *, compare_with: str | None = None,
           standalone: bool = False, selection: str = DEFAULT_SELECTION,
           runs: Path | None = None, figures_dir: Path | None = None,
           source: str | None = None, made_on: bool = True,
           cost_runs: list[Run] | None = None, films_dir: Path | None = None) -> str:
    """The whole report as text, each format opening with the same header (what was run;
    ``made_on=False`` leaves out the machine line, for golden files). HTML always carries
    the published comparison and every figure (made in a temporary folder unless
    ``figures_dir`` is given). ``runs``: the run folders, for the learning curves and the
    cost table and figure; ``cost_runs``: runs known only by their cost record (a
    bundle's packed configs), added to the cost table and figure."""
    check_options(fmt, compare_with, selection)
    if fmt == "html":
        compare_with = "published"
    r = build(df, compare_with, selection)
    ids = set(r.df["run_id"].astype(str)) - {""}
    found = find_runs(runs, ids or None) if runs is not None else []
    h = header(r, source, found)
    from mmbench.report.settings import flag_tables
    mixed = flag_tables(r.tables, r.df, found + list(cost_runs or []))
    if mixed:  # runs trained differently in one table: said before any table
        h["training settings"] = mixed
    if not made_on:
        h.pop("report made on", None)
    cost = cost_frame(found + list(cost_runs or []), r.df)
    if fmt == "markdown":
        return _markdown(r, h, cost)
    if fmt == "latex":
        return _latex(r, standalone, h, cost)
    from mmbench.report.html import page
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(figures_dir) if figures_dir is not None else Path(tmp)
        paths = figures(r.df, folder, found, tables=r.tables, pdf=figures_dir is not None,
                        cost_runs=cost_runs)
        adv = adv_report.html_section(r.adversarial if r.adversarial is not None
                                      else r.df.iloc[0:0], figures_dir)
        return page(r.tables, r.stats, r.comparison, r.claims, paths, h, cost_html(cost),
                    adversaries=adv, aggregates=_aggregates_html(r, folder),
                    films_dir=films_dir)
