"""The paper's published numbers (package data) and the cell-by-cell comparison with ours.

``mmbench/data/published_results.csv`` holds every cell of the paper's 27 result tables
(one row per table, setting, level, model: mean and std over the paper's seeds).

**What a cell's verdict means.** The null hypothesis is "we reproduce the paper": our seeds
and the paper's come from one normal distribution. The statistic is the difference of the
two summaries over its standard error, and its null distribution is simulated for exactly
the seed counts and the selection (``stats.null_model``), so a cell's p-value is right
even when both sides keep only their best 3 of 5 seeds. Beside it: the difference with its
95% interval and the **minimum detectable difference** (MDD) at 80% power for those seed
counts. Cells are flagged after a Benjamini-Hochberg control over the whole report
(false-discovery rate 5%), and every summary says how many raw p < 0.05 are expected by
chance. "No difference detected" is not "reproduced": read it with the MDD.

**Selection** (``--published-selection``). The authors' ``make_tables.py`` kept the **top 3
of 5 seeds** (``shared/paper/README.md``), so the published means are biased upward and
the stds too small. ``top3`` (the default) summarises our cells the same way (mean ± std
of our best 3 seeds) and compares like with like; ``all`` uses every seed of ours against
the published cells read as 5-seed means, as the paper's text says, and flags an
identical method about 18% of the time if the code's selection is what made them.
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
from mmbench.report.tables import ABLATION_LEVEL, Table, tex

PAPER_SEEDS = 5
COMPARES = ("published",)
#: how the published cells were summarised, and ours with them: (ours kept, paper kept of
#: PAPER_SEEDS); None = all of ours
SELECTIONS: dict[str, tuple[int | None, int]] = {"top3": (3, 3), "all": (None, PAPER_SEEDS)}
DEFAULT_SELECTION = "top3"
#: the ablation's level in the paper's text (the caption's 1 is the typo: tables.ABLATION_LEVEL)
ABLATION = "ablation"


@cache
def published() -> pd.DataFrame:
    """The CSV with mmbench's names: task, model, modality (``any`` but in the ablation)."""
    with resources.files("mmbench").joinpath("data/published_results.csv").open() as f:
        df = pd.read_csv(f, keep_default_na=False)
    df["task"] = df["task"].map(FROM_GYM_TASK)
    df["model"] = df["model"].map(FROM_PAPER_MODEL)
    df["modality"] = [FROM_PAPER_SETTING[s] if s else ANY for s in df["setting"]]
    df["level"] = df["level"].astype(float)
    df.loc[df["table"] == ABLATION, "level"] = ABLATION_LEVEL
    df["mods"] = df["mods"].astype(int)
    if df[["task", "model"]].isna().any().any():
        raise ValueError("published_results.csv names a task or model mmbench does not map")
    return df


def published_labels() -> set[str]:
    return set(published()["table"])


def check_selection(selection: str) -> None:
    if selection not in SELECTIONS:
        raise ValueError(f"--published-selection '{selection}'; valid choices: "
                         f"{', '.join(SELECTIONS)}")


def _published_gap(pub: pd.DataFrame) -> pd.Series:
    """Per (table, column): the paper's best mean minus its second best, the smallest
    difference its ranking of that column rests on."""
    col = pub["level"].astype(str) + "|" + pub["modality"]

    def gap(v: pd.Series) -> float:
        top = np.sort(v.to_numpy(float))[::-1]
        return float(top[0] - top[1]) if top.size > 1 else float("nan")

    return pub.assign(col=col).groupby(["table", "col"])["mean"].apply(gap)


def _per_seed_lookup(t: Table) -> tuple[np.ndarray, pd.Series, dict]:
    """The table's per-seed means as one array, each model's rows and each column's index
    found once: a ``.loc`` per published cell cost most of the comparison."""
    rows = pd.Series(range(len(t.per_seed))).groupby(
        t.per_seed.index.get_level_values("model")).apply(list)
    return t.per_seed.to_numpy(float), rows, {c: j for j, c in enumerate(t.per_seed.columns)}


def compare(tables: list[Table], selection: str = DEFAULT_SELECTION) -> pd.DataFrame:
    """One row per cell that both we and the paper have, with its test."""
    check_selection(selection)
    k_ours, k_paper = SELECTIONS[selection]
    pub = published()
    gaps = _published_gap(pub)
    out = []
    for t in tables:
        p = pub[pub["table"] == t.label]
        if p.empty:
            continue
        seeds, rows, col = _per_seed_lookup(t)
        for r in p.itertuples():
            c = r.level if t.kind == "severity" else r.modality
            if r.model not in t.models or c not in t.columns:
                continue
            if pd.isna(t.mean.at[r.model, c]):
                continue
            x = seeds[rows[r.model], col[c]]
            x = x[~np.isnan(x)]
            sel = S.top_k(x, k_ours)
            test = S.compare_cell(x, r.mean, r.std, PAPER_SEEDS, k_paper, k_ours)
            nan = float("nan")
            out.append({
                "table": t.label, "model": r.model,
                "setting": "" if t.kind == "severity" else r.modality, "level": r.level,
                "ours_mean": float(sel.mean()),
                "ours_std": float(sel.std(ddof=1)) if sel.size > 1 else nan,
                "ours_seeds": int(x.size), "ours_kept": int(sel.size),
                "paper_mean": r.mean, "paper_std": r.std, "paper_kept": k_paper,
                "diff": nan if test is None else test.diff,
                "diff_lo": nan if test is None else test.lo,
                "diff_hi": nan if test is None else test.hi,
                "p": nan if test is None else test.p, "mdd": nan if test is None else test.mdd,
                "paper_gap": float(gaps.get((t.label, f"{r.level}|{r.modality}"), nan)),
                "selection": selection})
    c = pd.DataFrame(out)
    if c.empty:
        return c
    judged = c["p"].notna().to_numpy()
    flag = np.zeros(len(c), bool)
    flag[judged] = S.benjamini_hochberg(c.loc[judged, "p"].to_numpy(float))
    holm = np.zeros(len(c), bool)
    holm[judged] = S.holm(c.loc[judged, "p"].to_numpy(float))
    c["differs"], c["holm"] = flag, holm
    c["verdict"] = np.where(~judged, f"n/a (n < {S.MIN_SEEDS})",
                            np.where(flag, "DIFFERS", "no difference detected"))
    return c


def verdict(c: pd.DataFrame) -> str:
    """One verdict for a set of compared cells."""
    j = c[c["p"].notna()] if not c.empty else c
    if j.empty:
        return f"not judged (fewer than {S.MIN_SEEDS} seeds of ours in every cell)"
    k = int(j["differs"].sum())
    if k:
        return f"inconsistent in {k} cell{'s' if k != 1 else ''}"
    mdd, gap = float(j["mdd"].median()), float(j["paper_gap"].median())
    if not np.isnan(gap) and mdd > gap:
        return (f"underpowered (median MDD {mdd:.2f} > median published gap {gap:.2f} "
                "between a column's best and second-best model)")
    return f"consistent (median MDD {mdd:.2f})"


def _counts(c: pd.DataFrame) -> str:
    j = c[c["p"].notna()]
    raw = int((j["p"] < S.ALPHA).sum())
    return (f"{len(j)} of {len(c)} cells judged: {raw} with p < {S.ALPHA:g} where "
            f"{S.ALPHA * len(j):.1f} are expected by chance; {int(j['differs'].sum())} "
            f"differ after Benjamini-Hochberg (Holm: {int(j['holm'].sum())})")


def per_table(c: pd.DataFrame) -> list[tuple[str, str, str]]:
    """(table, counts, verdict) per published table."""
    return [(label, _counts(g), verdict(g)) for label, g in c.groupby("table", sort=False)]


def _rows(c: pd.DataFrame) -> list[list[str]]:
    rows = []
    for r in c.itertuples():
        ours = f"{r.ours_mean:.2f}" + ("" if np.isnan(r.ours_std) else f" ± {r.ours_std:.2f}")
        kept = (f"{r.ours_kept} of {r.ours_seeds}" if r.ours_kept != r.ours_seeds
                else f"{r.ours_seeds}")
        paper_kept = (f"{r.paper_kept} of {PAPER_SEEDS}" if r.paper_kept != PAPER_SEEDS
                      else f"{PAPER_SEEDS}")
        diff = ("–" if np.isnan(r.diff) else
                f"{r.diff:+.2f} [{r.diff_lo:+.2f}, {r.diff_hi:+.2f}]")
        setting = setting_display(r.setting) if r.setting else ""
        rows.append([r.table, display(r.model), setting or f"{r.level:g}",
                     f"{ours} ({kept})", f"{r.paper_mean:.2f} ± {r.paper_std:.2f} "
                     f"({paper_kept})", diff, "–" if np.isnan(r.mdd) else f"{r.mdd:.2f}",
                     "–" if np.isnan(r.p) else f"{r.p:.3f}", r.verdict])
    return rows


HEAD = ["Table", "Model", "Level / setting", "Ours (seeds)", "Paper (seeds)",
        "Δ [95% CI]", "MDD (80%)", "p", "Verdict"]


def note(selection: str) -> str:
    k_ours, k_paper = SELECTIONS[selection]
    how = (f"selection {selection}: ours and the paper's each the mean ± std of their best "
           f"{k_paper} seeds (the paper's {k_paper} of {PAPER_SEEDS}, as its make_tables.py "
           "kept)" if k_ours else
           f"selection {selection}: every seed of ours; the paper's cells read as means over "
           f"{PAPER_SEEDS} seeds (if they are its code's best 3 of 5, their std is too small "
           "and identical methods are flagged about 18% of the time)")
    return (f"{how}. Δ: ours − paper, 95% interval; p: two-sided, null distribution simulated "
            "for these seed counts and this selection (normal seeds, one sigma); MDD: the "
            "shift detected with 80% power at this cell's seed counts and pooled sigma; "
            "DIFFERS: flagged after Benjamini-Hochberg at 5% over all judged cells; n/a: fewer "
            f"than {S.MIN_SEEDS} seeds of ours.")


def summary_line(c: pd.DataFrame) -> str:
    if c.empty:
        return ("No cell of these results has a published counterpart (the paper's tables are "
                "Fetch's: fetch/PickAndPlace-v4 and fetch/Slide-v4).")
    return (f"Overall: {verdict(c)} — {len(c)} cells over {c['table'].nunique()} published "
            f"tables, {_counts(c)}; selection {c['selection'].iloc[0]}.")


def comparison_markdown(c: pd.DataFrame) -> str:
    lines = ["## Compared with the published numbers", "", summary_line(c)]
    if not c.empty:
        lines += [""] + [f"- {label}: {v} — {n}." for label, n, v in per_table(c)]
        lines += ["", "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        for r in _rows(c):
            r[-1] = f"**{r[-1]}**" if r[-1] == "DIFFERS" else r[-1]
            lines.append("| " + " | ".join(r) + " |")
        lines += ["", note(c["selection"].iloc[0])]
    return "\n".join(lines) + "\n"


def comparison_latex(c: pd.DataFrame) -> str:
    lines = ["\\section*{Compared with the published numbers}", tex(summary_line(c)), ""]
    for label, g in c.groupby("table", sort=False) if not c.empty else []:
        lines += ["\\begin{table}[t]", "\\centering", "\\footnotesize",
                  f"\\caption{{Ours next to the paper's Table~{tex(label)}: {tex(verdict(g))}; "
                  f"{tex(_counts(g))}. {tex(note(g['selection'].iloc[0]))}}}",
                  f"\\label{{tab:{label}_vs_paper}}", "\\begin{tabular}{llcccccc}",
                  "\\toprule",
                  " & ".join(tex(h) for h in HEAD[1:]) + " \\\\", "\\midrule"]
        for r in _rows(g):
            cells = [tex(x) for x in r[1:]]
            if r[-1] == "DIFFERS":
                cells[-1] = "\\textbf{DIFFERS}"
            lines.append(" & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(lines) + "\n"
