"""Whether the paper's qualitative claims hold in our numbers, with their uncertainty.

Each claim becomes, on every table it applies to, one statistic where a positive value is
what the paper claims, computed per seed (seeds are paired across models: the same
evaluation streams) and given a 95% paired Student-t interval over seeds. Its verdict on
that table is **supported** (the interval lies above 0), **contradicted** (below 0) or
**inconclusive at n seeds** (it holds 0, or there are fewer than ``stats.MIN_SEEDS`` seeds
for an interval); never a verdict from a point estimate. The comparator is the other model
that is best by its point estimate (a selection; it makes the test harder, not easier).

1. *Flattest severity curve*: normalised AUC of MetricMM minus the best other's.
2. *Advantage grows with the level*: (MetricMM − best other) at the highest level minus the
   same at the lowest, the best other being the best by its mean over the table.
3. *Uniform sensitivity across modalities* (modality tables): the best other's spread (max −
   min over the single-modality columns) minus MetricMM's.
4. *Most reliable under persistence K = 3 and 10*: MetricMM minus the best other, mean over
   the corrupted levels (> 0), for tables with persist 3 or 10.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.report.names import ANY, OURS, display, task_display
from mmbench.report.tables import ModelStats, Table, paired_diff, tex

SUPPORTED, CONTRADICTED = "supported", "contradicted"


@dataclass
class Test:
    table: str
    task: str
    measure: str  # what the interval is of, in words
    interval: S.Interval

    @property
    def verdict(self) -> str:
        side = self.interval.side()
        if side > 0:
            return SUPPORTED
        if side < 0:
            return CONTRADICTED
        return f"inconclusive at n = {self.interval.n} seeds"

    def sentence(self) -> str:
        return (f"on {self.task} (table {self.table}): {self.verdict} — {self.measure} "
                f"{self.interval.text()}")


@dataclass
class Claim:
    title: str
    paper: str  # where the paper says it (and on which tasks)
    tests: list[Test] = field(default_factory=list)
    detail: str = ""

    @property
    def verdict(self) -> str:
        if not self.tests:
            return "not testable here"
        v = [t.verdict for t in self.tests]
        sup, con = v.count(SUPPORTED), v.count(CONTRADICTED)
        inc = len(v) - sup - con
        parts = [f"{k} {what}" for k, what in ((sup, SUPPORTED), (inc, "inconclusive"),
                                                (con, CONTRADICTED)) if k]
        return ", ".join(parts) + f" (of {len(v)} table{'s' if len(v) != 1 else ''})"

    def lines(self) -> list[str]:
        head = f"{self.title} (the paper: {self.paper}): {self.verdict}"
        if not self.tests:
            return [f"{head} — {self.detail}."]
        return [head] + [t.sentence() for t in self.tests]


def _others(t: Table, st: dict[str, ModelStats]) -> list[str]:
    return [m for m in t.models if m != OURS and m in st and not t.mean.loc[m].isna().all()]


def _best(values: dict[str, float], highest: bool = True) -> str | None:
    v = {m: x for m, x in values.items() if not np.isnan(x)}
    if not v:
        return None
    return (max if highest else min)(v, key=v.get)


def _paired(ours: pd.Series, other: pd.Series) -> S.Interval:
    """Mean over seeds of ``ours - other`` where both have the seed, Student t."""
    j = pd.concat([ours, other], axis=1, join="inner").dropna()
    return S.paired_t(j.iloc[:, 0].to_numpy(float), j.iloc[:, 1].to_numpy(float))


def _gap(t: Table, other: str, cols: list) -> pd.DataFrame:
    """(seeds x cols) per-seed MetricMM − ``other`` on the same evaluation streams."""
    return -paired_diff(t, other).reindex(columns=cols)


def _flattest(t: Table, st: dict[str, ModelStats]) -> Test | None:
    auc = {m: st[m].auc.point for m in _others(t, st) if st[m].auc_seeds is not None}
    best = _best(auc)
    if best is None or st[OURS].auc_seeds is None or np.isnan(st[OURS].auc.point):
        return None
    return Test(t.label, _task(t), f"norm. AUC of MetricMM − {display(best)}",
                _paired(st[OURS].auc_seeds, st[best].auc_seeds))


def _grows(t: Table, st: dict[str, ModelStats]) -> Test | None:
    cols = [c for c in t.columns if not np.isnan(t.mean.loc[OURS, c])]
    best = _best({m: float(t.mean.loc[m, cols].mean()) for m in _others(t, st)})
    if best is None or len(cols) < 3:
        return None
    g = _gap(t, best, cols).dropna(axis=1, how="all")
    if g.shape[1] < 3:
        return None
    growth = (g.iloc[:, -1] - g.iloc[:, 0]).dropna()
    return Test(t.label, _task(t), f"(MetricMM − {display(best)}) at level {g.columns[-1]:g} "
                f"minus at {g.columns[0]:g}", S.mean_t(growth.to_numpy(float)))


def _persistent(t: Table, st: dict[str, ModelStats]) -> Test | None:
    corrupted = [c for c in t.columns if c > 0 and not np.isnan(t.mean.loc[OURS, c])]
    best = _best({m: float(t.mean.loc[m, corrupted].mean(skipna=False))
                  for m in _others(t, st)})
    if best is None or not corrupted:
        return None
    g = _gap(t, best, corrupted).dropna()
    return Test(t.label, _task(t), f"MetricMM − {display(best)}, mean over the corrupted "
                "levels", S.mean_t(g.to_numpy(float)))


def _per_seed_spread(t: Table, m: str) -> pd.Series:
    single = [c for c in t.columns if c != ANY]
    ps = t.per_seed.loc[m].reindex(columns=single).dropna(axis=1, how="all")
    if ps.shape[1] < 2:
        return pd.Series(dtype=float)
    return (ps.max(axis=1, skipna=False) - ps.min(axis=1, skipna=False)).dropna()


def _uniform(t: Table, st: dict[str, ModelStats]) -> Test | None:
    best = _best({m: st[m].spread for m in _others(t, st)}, highest=False)
    if best is None or np.isnan(st[OURS].spread):
        return None
    return Test(t.label, _task(t), f"spread of {display(best)} − spread of MetricMM",
                _paired(_per_seed_spread(t, best), _per_seed_spread(t, OURS)))


def _task(t: Table) -> str:
    return task_display(str(t.key["task"]), str(t.key["variant"]))


def evaluate_claims(tables: list[Table], stats: dict[str, dict[str, ModelStats]]
                    ) -> list[Claim]:
    flat = Claim("MetricMM has the flattest severity curve", "Results on MuJoCo (i)")
    grow = Claim("Its advantage grows with the level", "Results on MuJoCo (iii) and Fetch")
    unif = Claim("Its sensitivity is uniform across modalities", "Table ablation, Fetch–Slide")
    pers = Claim("Under persistence K = 3 and 10 it stays the most reliable",
                 "Figure sticky, Fetch")
    for t in tables:
        st = stats.get(t.label, {})
        if OURS not in st or t.mean.loc[OURS].isna().all() or not _others(t, st):
            continue
        if t.kind == "severity":
            tests = [(flat, _flattest(t, st)), (grow, _grows(t, st))]
            if t.key["persist"] in (3, 10):
                tests.append((pers, _persistent(t, st)))
        else:
            tests = [(unif, _uniform(t, st))]
        for claim, test in tests:
            if test is not None:
                claim.tests.append(test)
    flat.detail = ("needs severity tables with the clean level 0, another model and a task "
                   "with a stored random-policy return")
    grow.detail = "needs severity tables with three or more levels and another model"
    unif.detail = "needs results with a `modality` column naming the failed modality"
    pers.detail = "needs results evaluated with --persist 3 or 10"
    return [flat, grow, unif, pers]


METHOD = ("Each claim is tested on every table it applies to by one per-seed statistic that "
          "is positive when the claim holds, paired across models by seed (same evaluation "
          "streams), with a 95% Student-t interval over the n seeds: supported = the "
          "interval lies above 0, contradicted = below 0, inconclusive = it holds 0 or n < "
          f"{S.MIN_SEEDS} (no interval). The comparator is the best other model by its "
          "point estimate. Intervals are per table, not corrected for testing several.")


def claims_markdown(claims: list[Claim]) -> str:
    lines = ["## The paper's claims in these numbers", ""]
    for c in claims:
        first, *rest = c.lines()
        lines.append(f"- {first}")
        lines += [f"  - {x}" for x in rest]
    return "\n".join(lines + ["", METHOD]) + "\n"


def claims_latex(claims: list[Claim]) -> str:
    lines = ["\\section*{The paper's claims in these numbers}", "\\begin{itemize}"]
    for c in claims:
        first, *rest = c.lines()
        lines.append(f"\\item {tex(first)}")
        if rest:
            lines.append("\\begin{itemize}")
            lines += [f"\\item {tex(x)}" for x in rest]
            lines.append("\\end{itemize}")
    return "\n".join(lines + ["\\end{itemize}", tex(METHOD), ""]) + "\n"
