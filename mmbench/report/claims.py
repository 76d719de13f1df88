"""Whether the paper's qualitative claims hold in our numbers: a generated summary.

Each claim is tested on every table it applies to, and reported as "holds in X of Y
tables", with the tables where it fails named; a claim no table can test says so.

1. *Flattest severity curve*: MetricMM has the highest normalised AUC of the table
   (severity tables with level 0 and at least one other model).
2. *Advantage grows with the level*: the paired gap MetricMM − best other model (by mean at
   each level) rises with the level (Spearman rho > 0 over the levels), is larger at the
   highest level than at the lowest, and is an advantage there (> 0).
3. *Uniform sensitivity across modalities* (the ablation): MetricMM's spread (max − min of
   its mean over the single-modality columns) is the smallest of the table.
4. *Most reliable under persistence K = 3 and 10*: MetricMM's mean over the corrupted
   levels (> 0) is the highest of the table, for tables with persist 3 or 10.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmbench import stats as S
from mmbench.report.names import OURS
from mmbench.report.tables import ModelStats, Table, tex


@dataclass
class Claim:
    title: str
    paper: str  # where the paper says it
    tested: int
    held: list[str]
    failed: list[str]
    detail: str = ""

    @property
    def verdict(self) -> str:
        if not self.tested:
            return "not testable here"
        if len(self.held) == self.tested:
            return "holds"
        return "holds partly" if self.held else "does not hold"

    def sentence(self) -> str:
        if not self.tested:
            return f"{self.title} ({self.paper}): not testable here — {self.detail}."
        s = (f"{self.title} ({self.paper}): {self.verdict} — in {len(self.held)} of "
             f"{self.tested} table{'s' if self.tested != 1 else ''}")
        if self.failed:
            shown = ", ".join(self.failed[:8]) + (" …" if len(self.failed) > 8 else "")
            s += f"; not in {shown}"
        return s + (f". {self.detail}" if self.detail else ".")


def _others(t: Table) -> list[str]:
    return [m for m in t.models if m != OURS and not t.mean.loc[m].isna().all()]


def evaluate_claims(tables: list[Table], stats: dict[str, dict[str, ModelStats]]
                    ) -> list[Claim]:
    flat = Claim("MetricMM has the flattest severity curve", "Results on MuJoCo (i)", 0, [], [])
    grow = Claim("Its advantage grows with the level", "Results on MuJoCo (iii), Fetch", 0,
                 [], [])
    unif = Claim("Its sensitivity is uniform across modalities", "Table ablation", 0, [], [])
    pers = Claim("Under persistence K = 3 and 10 it stays the most reliable", "Figure sticky",
                 0, [], [])
    for t in tables:
        if OURS not in t.models or t.mean.loc[OURS].isna().all() or not _others(t):
            continue
        st = stats.get(t.label, {})
        if t.kind == "severity":
            aucs = {m: st[m].auc[0] for m in st if not np.isnan(st[m].auc[0])}
            if OURS in aucs and len(aucs) > 1:
                flat.tested += 1
                best = max(aucs, key=aucs.get)
                (flat.held if aucs[OURS] >= aucs[best] - 1e-12 else flat.failed).append(
                    t.label)
            lv = [c for c in t.columns if not np.isnan(t.mean.loc[OURS, c])]
            others = _others(t)
            gap = []
            for c in lv:
                col = t.mean.loc[others, c].dropna()
                if not col.empty:
                    gap.append((c, t.mean.loc[OURS, c] - col.max()))
            if len(gap) >= 3:
                grow.tested += 1
                x, y = np.array(gap).T
                rho = S.spearman(x, y)
                ok = not np.isnan(rho) and rho > 0 and y[-1] > y[0] and y[-1] > 0
                (grow.held if ok else grow.failed).append(t.label)
            if t.key["persist"] in (3, 10):
                corrupted = [c for c in t.columns if c > 0]
                means = t.mean.loc[:, corrupted].mean(axis=1, skipna=False).dropna()
                if OURS in means and len(means) > 1:
                    pers.tested += 1
                    ok = means[OURS] >= means.max() - 1e-12
                    (pers.held if ok else pers.failed).append(t.label)
        else:
            spreads = {m: st[m].spread for m in st if not np.isnan(st[m].spread)}
            if OURS in spreads and len(spreads) > 1:
                unif.tested += 1
                ok = spreads[OURS] <= min(spreads.values()) + 1e-12
                (unif.held if ok else unif.failed).append(t.label)
    if not flat.tested:
        flat.detail = "needs severity tables with the clean level 0 and another model"
    if not grow.tested:
        grow.detail = "needs severity tables with three or more levels and another model"
    if not unif.tested:
        unif.detail = "needs results with a `modality` column naming the failed modality"
    if not pers.tested:
        pers.detail = "needs results evaluated with --persist 3 or 10"
    return [flat, grow, unif, pers]


METHOD = ("Tests: flattest = highest normalised AUC (a model that fails even when clean is "
          "flat too: read it with the returns); grows = Spearman rho > 0 between level "
          "and the gap MetricMM − best other model, a larger gap at the highest level "
          "than at the lowest, and a positive one there; uniform = smallest spread of the "
          "mean over single-modality columns; most reliable = highest mean over the "
          "corrupted levels (point estimates; the CIs are in the statistics tables).")


def claims_markdown(claims: list[Claim]) -> str:
    lines = ["## The paper's claims in these numbers", ""]
    lines += [f"- {c.sentence()}" for c in claims]
    return "\n".join(lines + ["", METHOD]) + "\n"


def claims_latex(claims: list[Claim]) -> str:
    lines = ["\\section*{The paper's claims in these numbers}", "\\begin{itemize}"]
    lines += [f"\\item {tex(c.sentence())}" for c in claims]
    return "\n".join(lines + ["\\end{itemize}", tex(METHOD), ""]) + "\n"
