"""The paper's published numbers (package data) and the cell-by-cell comparison with ours.

``mmbench/data/published_results.csv`` holds every cell of the paper's 27 result tables
(one row per table, setting, level, model: mean and std over the paper's seeds).

**What a cell's verdict means.** The null hypothesis is "we reproduce the paper": our seeds
and the paper's come from one normal distribution. The statistic is the difference of the
two summaries over its standard error, and its null distribution is simulated for exactly
the seed counts and the selection (``stats.null_model``), so a cell's p-value is right
even when both sides keep only their best 3 of 5 seeds. Beside it: the difference with its
95% interval and the **minimum detectable difference** (MDD) at 80% power for those seed
counts, labelled "raw 5%": the power of that cell's test alone. Cells are flagged after a
Benjamini-Hochberg control over the whole report (false-discovery rate 5%), and every
summary says how many raw p < 0.05 are expected by chance. "No difference detected" is not
"reproduced": read it with the MDD of the rule the verdict uses.

**A shift shared by a row.** One flag among ~1100 cells needs |T| near 27 (p < 4.5e-5),
80% power only at about 7 times the raw MDD: a -10 shift in every MetricMM cell of a
table, p <= 0.006 in each, was flagged nowhere. So beside the cells, each model's row of a
table is tested as one: Stouffer's Z over its cells' signed null scores (``NullModel.z``),
the cells' correlation (one trained agent behind all levels of a seed) estimated from our
seeds, and the rows flagged after Holm over every row of the report. A table's verdict
names the shifted rows, and when nothing is flagged states the MDD of that pooled rule
(a shift shared by a row's cells, at Holm's first threshold over the report's rows).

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
from mmbench.io import safe_slug
from mmbench.report.names import (
    ANY,
    FROM_GYM_TASK,
    FROM_PAPER_MODEL,
    FROM_PAPER_SETTING,
    display,
    setting_display,
)
from mmbench.report.tables import ABLATION_LEVEL, Table, md_text, tex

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


def _cell_correlation(t: Table) -> float:
    """The mean correlation between a table's columns of our per-seed means, over seeds
    and averaged over models (clipped at 0, rounded to 0.05): how much a seed shared by all
    levels ties a row's cells together, which Stouffer's Z must not count as independent
    evidence. The paper's side is taken to be tied as much (the null: the same method)."""
    rs = []
    for _, ps in t.per_seed.groupby(level="model"):
        ps = ps.dropna(axis=1, how="all").dropna()
        if len(ps) < S.MIN_SEEDS or ps.shape[1] < 2:
            continue
        with np.errstate(invalid="ignore", divide="ignore"):  # a constant column: NaN
            r = np.corrcoef(ps.to_numpy(float).T)
        off = r[~np.eye(len(r), dtype=bool)]
        if np.isfinite(off).all():
            rs.append(float(off.mean()))
    rho = float(np.mean(rs)) if rs else 0.0
    return round(min(max(rho, 0.0), 1.0) * 20) / 20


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
        rho = _cell_correlation(t)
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
                "z": nan if test is None else test.z,
                "sigma": nan if test is None else test.sigma, "rho": rho,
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
    return _pool_rows(c, k_ours, k_paper)


def _pool_rows(c: pd.DataFrame, k_ours: int | None, k_paper: int) -> pd.DataFrame:
    """Each (table, model) row's Stouffer test over its judged cells, flagged after Holm
    over every row of the report; the pooled rule's MDD (the shift shared by the row's
    cells found with 80% power at Holm's first threshold alpha / rows, each cell at its
    own sigma), in return units."""
    j = c[c["p"].notna()]
    keys = list(j.groupby(["table", "model"], sort=False).groups)
    z, p, mdd = {}, {}, {}
    for key, g in j.groupby(["table", "model"], sort=False):
        z[key], p[key] = S.stouffer(g["z"].to_numpy(float), float(g["rho"].iloc[0]))
    rows = len(keys)
    reject = dict(zip(keys, S.holm(np.array([p[k] for k in keys])).tolist(), strict=True)) \
        if keys else {}
    for key, g in j.groupby(["table", "model"], sort=False):
        n = int(g["ours_seeds"].mode().iloc[0])
        nm = S.null_model(n, n if k_ours is None else k_ours, PAPER_SEEDS, k_paper)
        mdd[key] = nm.pooled_mdd(g["sigma"].to_numpy(float), float(g["rho"].iloc[0]),
                                 S.ALPHA / rows)
    key = list(zip(c["table"], c["model"], strict=True))
    nan = float("nan")
    c["row_z"] = [z.get(k, nan) for k in key]
    c["row_p"] = [p.get(k, nan) for k in key]
    c["row_differs"] = [bool(reject.get(k, False)) for k in key]
    c["row_mdd"] = [mdd.get(k, nan) for k in key]
    c["rows"] = rows
    return c


def fmt_p(p: float, simulated: bool = True) -> str:
    """p to three decimals, in scientific notation below 0.001 (never "0.000"), and a
    simulated p at its floor (no null draw as extreme) as the bound it is."""
    if np.isnan(p):
        return "–"
    floor = 1 / (S.NULL_DRAWS + 1)
    if simulated and p <= floor * 1.000001:
        return f"< {floor * 1.000001:.0e}".replace("e-0", "e-")
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def _shifted_rows(c: pd.DataFrame) -> list[str]:
    j = c[c["p"].notna() & c["row_differs"]]
    out = []
    for (table, model), g in j.groupby(["table", "model"], sort=False):
        out.append(f"{display(model)} in {table} shifted by {g['diff'].mean():+.2f} on "
                   f"average over its {len(g)} cells (pooled Z {g['row_z'].iloc[0]:+.2f}, "
                   f"p {fmt_p(float(g['row_p'].iloc[0]), False)})")
    return out


def verdict(c: pd.DataFrame) -> str:
    """One verdict for a set of compared cells: the cells flagged one by one, then the
    rows flagged by the pooled test; without either, "underpowered" or "consistent" by the
    MDD of the pooled rule (the raw 5% test's MDD describes no rule this verdict uses)."""
    j = c[c["p"].notna()] if not c.empty else c
    if j.empty:
        return f"not judged (fewer than {S.MIN_SEEDS} seeds of ours in every cell)"
    k = int(j["differs"].sum())
    shifted = _shifted_rows(j)
    if k or shifted:
        parts = [f"inconsistent in {k} cell{'s' if k != 1 else ''}"] if k else [
            "inconsistent"]
        if shifted:
            rows = int(j["rows"].iloc[0])
            parts.append(f"{len(shifted)} row{'s' if len(shifted) != 1 else ''} shifted "
                         f"after Holm over {rows} rows: " + "; ".join(shifted))
        return "; ".join(parts)
    mdd, gap = float(j["row_mdd"].median()), float(j["paper_gap"].median())
    rule = (f"median MDD {mdd:.2f} of the pooled row test, a shift shared by a model's "
            f"cells at Holm's first threshold over {int(j['rows'].iloc[0])} rows")
    if not np.isnan(gap) and mdd > gap:
        return (f"underpowered ({rule} > median published gap {gap:.2f} between a "
                "column's best and second-best model)")
    return f"consistent ({rule})"


def _counts(c: pd.DataFrame) -> str:
    j = c[c["p"].notna()]
    raw = int((j["p"] < S.ALPHA).sum())
    rows = j.drop_duplicates(["table", "model"])
    return (f"{len(j)} of {len(c)} cells judged: {raw} with p < {S.ALPHA:g} where "
            f"{S.ALPHA * len(j):.1f} are expected by chance; {int(j['differs'].sum())} "
            f"differ after Benjamini-Hochberg (Holm: {int(j['holm'].sum())}); "
            f"{int(rows['row_differs'].sum())} of {len(rows)} model rows shifted by the "
            "pooled test")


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
                     fmt_p(r.p), r.verdict])
    return rows


HEAD = ["Table", "Model", "Level / setting", "Ours (seeds)", "Paper (seeds)",
        "Δ [95% CI, unadjusted]", "MDD (raw 5%, 80%)", "p", "Verdict"]


def note(selection: str) -> str:
    k_ours, k_paper = SELECTIONS[selection]
    how = (f"selection {selection}: ours and the paper's each the mean ± std of their best "
           f"{k_paper} seeds (the paper's {k_paper} of {PAPER_SEEDS}, as its make_tables.py "
           "kept)" if k_ours else
           f"selection {selection}: every seed of ours; the paper's cells read as means over "
           f"{PAPER_SEEDS} seeds (if they are its code's best 3 of 5, their std is too small "
           "and identical methods are flagged about 18% of the time)")
    return (f"{how}. Δ: ours − paper (negative: ours below the paper's), 95% interval of "
            "the cell alone, unadjusted for the number of cells; p: two-sided, null "
            "distribution simulated for these seed counts and this selection (normal seeds, "
            f"one sigma; {S.NULL_DRAWS:,} draws); MDD (raw 5%): the shift the cell's own 5% "
            "test detects with 80% power at its seed counts and pooled sigma, not the power "
            "of the Benjamini-Hochberg flag; DIFFERS: flagged after Benjamini-Hochberg at "
            "5% over all judged cells; a model's row is tested as one (Stouffer over its "
            "cells, their correlation from our seeds, Holm over the report's rows), and the "
            f"verdicts give that rule's MDD; n/a: fewer than {S.MIN_SEEDS} seeds of ours.")


def summary_line(c: pd.DataFrame) -> str:
    if c.empty:
        return ("No cell of these results has a published counterpart (the paper's tables are "
                "Fetch's: fetch/PickAndPlace-v4 and fetch/Slide-v4).")
    rows = c[c["p"].notna()].drop_duplicates(["table", "model"])
    zz, pp = S.stouffer(rows["row_z"].to_numpy(float))
    overall = ("" if rows.empty else f"; all {len(rows)} rows pooled (a shift of the whole "
               f"reproduction): Z {zz:+.2f}, p {fmt_p(pp, False)}")
    return (f"Overall: {verdict(c)} — {len(c)} cells over {c['table'].nunique()} published "
            f"tables, {_counts(c)}{overall}; selection {c['selection'].iloc[0]}.")


def comparison_markdown(c: pd.DataFrame) -> str:
    lines = ["## Compared with the published numbers", "", summary_line(c)]
    if not c.empty:
        lines += [""] + [f"- {md_text(label)}: {v} — {n}." for label, n, v in per_table(c)]
        lines += ["", "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
        for r in _rows(c):
            r = [md_text(r[0]), md_text(r[1]), *r[2:]]  # the table and model: data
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
                  f"\\label{{tab:{safe_slug(label)}_vs_paper}}", "\\begin{tabular}{llcccccc}",
                  "\\toprule",
                  " & ".join(tex(h) for h in HEAD[1:]) + " \\\\", "\\midrule"]
        for r in _rows(g):
            cells = [tex(x) for x in r[1:]]
            if r[-1] == "DIFFERS":
                cells[-1] = "\\textbf{DIFFERS}"
            lines.append(" & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(lines) + "\n"
