"""Does the published comparison find a known shift as often as it says it can?

1. A synthetic results folder built from the published numbers (5 seeds per cell drawn from
   the truths behind each best-3-of-5 summary, ``mmbench.coverage.published_world``) with
   ``--shift`` injected into one model on one table: the report's overall verdict, the
   table's verdict and the shifted cells, against the real published CSV.
2. ``--experiments`` repetitions on that table with both sides random (the published cells
   re-drawn from their truths, as the comparison's null assumes): per shifted cell, the
   power the report's MDD implies at that shift against how often the cell was found
   (p < 0.05, and flagged after Benjamini-Hochberg over the table), and the median stated
   MDD against the true one; then the model's row: how often the row test (Stouffer over
   its cells, Holm over the table's rows) flagged it, against the power its pooled MDD at
   the true sigmas states.

    python bench/published_power.py [--shift -2.0] [--table fetch_slide_failure_2mods]
        [--model metricmm] [--experiments 200]
"""

from __future__ import annotations

import argparse

import numpy as np

import mmbench.report.published as P
from mmbench import stats as S
from mmbench.coverage import published_world, redraw_published, true_sigma
from mmbench.report import build, render


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shift", type=float, default=-2.0)
    ap.add_argument("--table", default="fetch_slide_failure_2mods")
    ap.add_argument("--model", default="metricmm")
    ap.add_argument("--experiments", type=int, default=200)
    a = ap.parse_args()
    real = P.published()
    if a.table not in set(real["table"]):
        raise SystemExit(f"error: --table '{a.table}' is not a published table")
    target = (a.table, a.model)
    pub = real[real["table"] != P.ABLATION]

    df = published_world(pub, a.shift, target, rng_seed=1)
    md = render(df, "markdown", compare_with="published", made_on=False)
    print(f"## 1. {len(pub)} published cells, 5 seeds each, {a.shift:+g} on {a.model} in "
          f"{a.table} (the paper's side: the published CSV)\n")
    print(next(ln for ln in md.splitlines() if ln.startswith("Overall:")))
    print(next(ln for ln in md.splitlines() if ln.startswith(f"- {a.table}:")))
    print()
    print(next(ln for ln in md.splitlines() if ln.startswith("| Table | Model")))
    print("|---|---|---|---|---|---|---|---|---|")
    for ln in md.splitlines():
        if ln.startswith(f"| {a.table} | ") and f" | {P.display(a.model)} | " in ln:
            print(ln)

    print(f"\n## 2. {a.experiments} experiments on {a.table}, both sides random\n")
    nm = S.null_model(5, 3, 5, 3)
    cells = real[(real["table"] == a.table) & (real["model"] == a.model)]
    cells = cells.assign(col=[lv if m == "any" else m for lv, m in
                              zip(cells["level"], cells["modality"], strict=True)])
    found = {c: 0 for c in cells["col"]}
    flagged = dict(found)
    row_flagged = any_cell = 0
    mdds: dict = {c: [] for c in cells["col"]}
    rng = np.random.default_rng(7)
    one = real[real["table"] == a.table]
    for i in range(a.experiments):
        paper = redraw_published(one, rng)
        P.published = lambda paper=paper: paper  # noqa: B023 (bound by default argument)
        c = build(published_world(one, a.shift, target, rng_seed=1000 + i),
                  "published").comparison
        c = c[c["model"] == a.model]
        row_flagged += bool(c["row_differs"].any())
        any_cell += bool(c["differs"].any())
        rows = int(c["rows"].iloc[0])
        for r in c.itertuples():
            col = r.level if not r.setting else r.setting
            found[col] += bool(r.p < S.ALPHA)
            flagged[col] += bool(r.differs)
            mdds[col].append(r.mdd)
    print("| cell | published std | true MDD | median stated MDD | power at the shift | "
          "found (p < 0.05) | flagged after BH |")
    print("|---|---|---|---|---|---|---|")
    for r in cells.itertuples():
        sig = true_sigma(r.std)
        print(f"| {r.col} | {r.std:.2f} | {nm.mdd_sigma * sig:.2f} | "
              f"{np.median(mdds[r.col]):.2f} | {100 * nm.power(abs(a.shift) / sig):.0f}% | "
              f"{100 * found[r.col] / a.experiments:.0f}% | "
              f"{100 * flagged[r.col] / a.experiments:.0f}% |")
    sig = cells["std"].map(true_sigma).to_numpy(float)
    pooled = nm.pooled_mdd(sig, 0.0, S.ALPHA / rows)
    power = nm.pooled_power(abs(a.shift) / sig, 0.0, S.ALPHA / rows)
    print(f"\nrow test ({rows} rows, Holm's first threshold {S.ALPHA / rows:.2g}): pooled MDD "
          f"at the true sigmas {pooled:.2f}, power at the shift {100 * power:.0f}%, "
          f"flagged {100 * row_flagged / a.experiments:.0f}%; some cell flagged after BH: "
          f"{100 * any_cell / a.experiments:.0f}%")


if __name__ == "__main__":
    main()
