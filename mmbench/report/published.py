"""The paper's published numbers (package data) and the cell-by-cell comparison with ours.

``mmbench/data/published_results.csv`` holds every cell of the paper's 27 result tables
(one row per table, setting, level, model: mean and std over the paper's 5 seeds).
A cell **disagrees** when each mean lies outside the other's 95% Student-t CI (ours from our
seeds with ddof=1, the paper's from its std over 5 seeds): outside both CIs. With one seed
of ours there is no CI of ours and the cell is not judged (``n/a``).
"""

from __future__ import annotations

from functools import cache
from importlib import resources

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.report.names import (
    ANY,
    FROM_GYM_TASK,
    FROM_PAPER_MODEL,
    FROM_PAPER_SETTING,
    display,
    setting_display,
)
from mmbench.report.tables import Table, tex

PAPER_SEEDS = 5
COMPARES = ("published",)


@cache
def published() -> pd.DataFrame:
    """The CSV with mmbench's names: task, model, modality (``any`` but in the ablation)."""
    with resources.files("mmbench").joinpath("data/published_results.csv").open() as f:
        df = pd.read_csv(f, keep_default_na=False)
    df["task"] = df["task"].map(FROM_GYM_TASK)
    df["model"] = df["model"].map(FROM_PAPER_MODEL)
    df["modality"] = [FROM_PAPER_SETTING[s] if s else ANY for s in df["setting"]]
    df["level"] = df["level"].astype(float)
    df["mods"] = df["mods"].astype(int)
    if df[["task", "model"]].isna().any().any():
        raise ValueError("published_results.csv names a task or model mmbench does not map")
    return df


def published_labels() -> set[str]:
    return set(published()["table"])


def compare(tables: list[Table]) -> pd.DataFrame:
    """One row per cell that both we and the paper have."""
    pub = published()
    out = []
    for t in tables:
        p = pub[pub["table"] == t.label]
        if p.empty:
            continue
        for r in p.itertuples():
            c = r.level if t.kind == "severity" else r.modality
            if r.model not in t.models or c not in t.columns:
                continue
            mu, sd, n = t.mean.loc[r.model, c], t.std.loc[r.model, c], t.n.loc[r.model, c]
            if pd.isna(mu):
                continue
            n = int(n)
            lo, hi = S.t_ci(mu, sd, n)
            plo, phi = S.t_ci(r.mean, r.std, PAPER_SEEDS)
            outside_paper = not (plo <= mu <= phi)
            if n < 2:
                verdict = "n/a"
            elif outside_paper and not (lo <= r.mean <= hi):
                verdict = "DISAGREE"
            else:
                verdict = "agree"
            z = (mu - r.mean) / r.std if r.std > 0 else float("nan")
            out.append({"table": t.label, "model": r.model, "setting": "" if t.kind ==
                        "severity" else r.modality, "level": r.level, "ours_mean": mu,
                        "ours_std": sd if n > 1 else float("nan"), "ours_seeds": n,
                        "paper_mean": r.mean, "paper_std": r.std, "z": z,
                        "ours_ci": (lo, hi), "paper_ci": (plo, phi), "verdict": verdict})
    return pd.DataFrame(out)


NOTE = ("Δ/σ: (ours − paper) / paper's std. DISAGREE: each mean lies outside the other's 95% "
        "Student-t CI (ours over our seeds with ddof=1, the paper's over its 5 seeds); n/a: one "
        "seed of ours, no CI to judge by.")


def _rows(c: pd.DataFrame) -> list[list[str]]:
    rows = []
    for r in c.itertuples():
        ours = f"{r.ours_mean:.2f}" + ("" if np.isnan(r.ours_std) else f" ± {r.ours_std:.2f}")
        z = "–" if np.isnan(r.z) else f"{r.z:+.2f}"
        setting = setting_display(r.setting) if r.setting else ""
        rows.append([r.table, display(r.model), setting or f"{r.level:g}",
                     f"{ours} ({r.ours_seeds})",
                     f"{r.paper_mean:.2f} ± {r.paper_std:.2f} ({PAPER_SEEDS})", z, r.verdict])
    return rows


HEAD = ["Table", "Model", "Level / setting", "Ours (seeds)", "Paper (seeds)", "Δ/σ", "Verdict"]


def summary_line(c: pd.DataFrame) -> str:
    if c.empty:
        return ("No cell of these results has a published counterpart (the paper's tables are "
                "Fetch's: fetch/PickAndPlace-v4 and fetch/Slide-v4).")
    v = c["verdict"].value_counts()
    return (f"{len(c)} cells compared over {c['table'].nunique()} published tables: "
            f"{v.get('agree', 0)} agree, {v.get('DISAGREE', 0)} disagree, "
            f"{v.get('n/a', 0)} not judged (one seed).")


def comparison_markdown(c: pd.DataFrame) -> str:
    lines = ["## Compared with the published numbers", "", summary_line(c)]
    if not c.empty:
        lines += ["", "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        for r in _rows(c):
            r[-1] = f"**{r[-1]}**" if r[-1] == "DISAGREE" else r[-1]
            lines.append("| " + " | ".join(r) + " |")
        lines += ["", NOTE]
    return "\n".join(lines) + "\n"


def comparison_latex(c: pd.DataFrame) -> str:
    lines = ["\\section*{Compared with the published numbers}", tex(summary_line(c)), ""]
    for label, g in c.groupby("table", sort=False) if not c.empty else []:
        lines += ["\\begin{table}[t]", "\\centering", "\\footnotesize",
                  f"\\caption{{Ours next to the paper's Table~{tex(label)}. {tex(NOTE)}}}",
                  f"\\label{{tab:{label}_vs_paper}}", "\\begin{tabular}{llcccc}", "\\toprule",
                  " & ".join(tex(h) for h in HEAD[1:]) + " \\\\", "\\midrule"]
        for r in _rows(g):
            cells = [tex(x) for x in r[1:]]
            if r[-1] == "DISAGREE":
                cells[-1] = "\\textbf{DISAGREE}"
            lines.append(" & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(lines) + "\n"
