"""Whether the paper's qualitative claims hold in our numbers, with their uncertainty.

Each claim says MetricMM does better than the other models. On every table it applies to,
it becomes, for each other model X, one per-seed statistic of MetricMM against X where a
positive value is what the paper claims (seeds are paired across models: the same
evaluation streams), with a 95% paired Student-t interval over the paired seeds. The
verdict on that table (``stats.beats_every``) is **supported** when every other model's
interval lies above 0 (an intersection-union test: valid however the closest comparator
came to be the closest), **contradicted** when some model beats MetricMM after Holm's
correction over the comparators (one-sided, 2.5%), **inconclusive at n seeds** otherwise;
never a verdict from a point estimate. Choosing the comparator by its point estimate and
testing it alone, as before, contradicted identical models 7-17% of the time at a nominal
2.5% (``bench/claims_null.py``).

A model whose clean return is not above a uniform-random policy's (``tables.learned``) is
"not learned": no comparator (a flat curve at the floor is not robustness) and the section
says so.

1. *Flattest severity curve*: normalised AUC of MetricMM minus X's.
2. *Advantage grows with the level*: (MetricMM − X) at the highest level minus the same at
   the lowest.
3. *Uniform sensitivity across modalities* (modality tables): X's spread (max − min over the
   single-modality columns) minus MetricMM's.
4. *Most reliable under persistence K = 3 and 10*: MetricMM minus X, mean over the
   corrupted levels (> 0), for tables with persist 3 or 10.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.report.names import ANY, OURS, display, task_display
from mmbench.report.tables import ModelStats, Table, md_text, paired_diff, tex

SUPPORTED, CONTRADICTED = S.SUPPORTED, S.CONTRADICTED
#: the claims' interval level: 95% two-sided, so each verdict's error rate is <= 2.5%
ALPHA = S.ALPHA


@dataclass
class Test:
    table: str
    task: str
    measure: Callable[[str], str]  # what the interval is of, in words, for comparator x
    result: S.Verdict

    @property
    def interval(self) -> S.Interval:
        """The interval of the comparator the verdict rests on."""
        return self.result.intervals[self.result.deciding]

    @property
    def verdict(self) -> str:
        v = self.result.verdict
        if v in (SUPPORTED, CONTRADICTED):
            return v
        return f"inconclusive at n = {self.interval.n} seeds"

    def sentence(self) -> str:
        r, k = self.result, len(self.result.intervals)
        x = r.deciding
        iv = self.interval
        n = f" (n = {iv.n} paired seeds)" if iv.has_ci or iv.n >= S.MIN_SEEDS else ""
        why = {SUPPORTED: f"above 0 against all {k} other model{'s' if k != 1 else ''}, "
                          f"the closest shown",
               CONTRADICTED: f"{display(x)} beats MetricMM after Holm over the {k} "
                             f"comparators (one-sided p = {_p(r.p_worse[x])})"}.get(
            r.verdict, f"the closest of {k} other model{'s' if k != 1 else ''} shown")
        return (f"on {self.task} (table {self.table}): {self.verdict} — {self.measure(x)} "
                f"{iv.text()}{n}; {why}")


def _p(p: float) -> str:
    return f"{p:.1e}" if p < 0.001 else f"{p:.3f}"


@dataclass
class Claim:
    title: str
    paper: str  # where the paper says it (and on which tasks)
    tests: list[Test] = field(default_factory=list)
    detail: str = ""
    #: the models left out as comparators and why, one phrase each
    excluded: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if not self.tests:
            return "not testable here"
        v = [t.result.verdict for t in self.tests]
        sup, con = v.count(SUPPORTED), v.count(CONTRADICTED)
        inc = len(v) - sup - con
        parts = [f"{k} {what}" for k, what in ((sup, SUPPORTED), (inc, "inconclusive"),
                                                (con, CONTRADICTED)) if k]
        n = len(v)
        fam = (f"; {self.supported_after_holm()} {SUPPORTED} after Holm over the {n} tables "
               f"(family-wise 2.5%)" if n > 1 else "")
        return ", ".join(parts) + f" (of {n} table{'s' if n != 1 else ''}{fam})"

    def supported_after_holm(self) -> int:
        """Tables where the claim is supported with the claim's tables corrected together:
        each table's intersection-union p (the largest over comparators of the one-sided p
        of "ours is not above it"; 1 without an interval), Holm at 2.5% over the tables."""
        def p_above(iv: S.Interval, p_worse: float) -> float:
            if not iv.has_ci:
                return 1.0
            if iv.lo == iv.hi:  # no spread over seeds: certain either way, 0 is not above
                return 0.0 if iv.point > 0 else 1.0
            return 1.0 - p_worse

        ps = [max((p_above(t.result.intervals[k], t.result.p_worse[k])
                   for k in t.result.p_worse), default=1.0) for t in self.tests]
        return int(S.holm(np.array(ps), S.ALPHA / 2).sum()) if ps else 0

    def lines(self) -> list[str]:
        head = f"{self.title} (the paper: {self.paper}): {self.verdict}"
        out = [f"{head} — {self.detail}."] if not self.tests else [
            head] + [t.sentence() for t in self.tests]
        if self.excluded:
            out.append("not comparators (not learned: clean return not above a uniform-"
                       "random policy's): " + "; ".join(self.excluded))
        return out


def _others(t: Table, st: dict[str, ModelStats]) -> list[str]:
    """The comparators: every other model with a value, but those not learned."""
    return [m for m in t.models if m != OURS and m in st and st[m].learned is not False
            and not t.mean.loc[m].isna().all()]


def not_learned(t: Table, st: dict[str, ModelStats]) -> list[str]:
    return [m for m in t.models if m in st and st[m].learned is False]


def _aligned(ours: pd.Series, other: pd.Series) -> np.ndarray:
    """Per seed ``ours - other`` where both have the seed."""
    j = pd.concat([ours, other], axis=1, join="inner").dropna()
    return (j.iloc[:, 0] - j.iloc[:, 1]).to_numpy(float)


def _gap(t: Table, other: str, cols: list) -> pd.DataFrame:
    """(seeds x cols) per-seed MetricMM − ``other`` on the same evaluation streams."""
    return -paired_diff(t, other).reindex(columns=cols)


def _test(t: Table, diffs: dict[str, np.ndarray], measure: Callable[[str], str]
          ) -> Test | None:
    if not diffs:
        return None
    return Test(t.label, _task(t), measure, S.beats_every(diffs, ALPHA))


def _flattest(t: Table, st: dict[str, ModelStats]) -> Test | None:
    if st[OURS].auc_seeds is None or np.isnan(st[OURS].auc.point):
        return None
    diffs = {m: _aligned(st[OURS].auc_seeds, st[m].auc_seeds) for m in _others(t, st)
             if st[m].auc_seeds is not None and not np.isnan(st[m].auc.point)}
    return _test(t, diffs, lambda x: f"norm. AUC of MetricMM − {display(x)}")


def _grows(t: Table, st: dict[str, ModelStats]) -> Test | None:
    cols = [c for c in t.columns if not np.isnan(t.mean.loc[OURS, c])]
    if len(cols) < 3:
        return None
    diffs, span = {}, {}
    for m in _others(t, st):
        g = _gap(t, m, cols).dropna(axis=1, how="all")
        if g.shape[1] >= 3:
            diffs[m] = (g.iloc[:, -1] - g.iloc[:, 0]).dropna().to_numpy(float)
            span[m] = (g.columns[-1], g.columns[0])
    return _test(t, diffs, lambda x: f"(MetricMM − {display(x)}) at level {span[x][0]:g} "
                 f"minus at {span[x][1]:g}")


def _persistent(t: Table, st: dict[str, ModelStats]) -> Test | None:
    corrupted = [c for c in t.columns if c > 0 and not np.isnan(t.mean.loc[OURS, c])]
    if not corrupted:
        return None
    diffs = {}
    for m in _others(t, st):
        if np.isnan(t.mean.loc[m, corrupted].mean(skipna=False)):
            continue
        diffs[m] = _gap(t, m, corrupted).dropna().to_numpy(float)
    return _test(t, diffs, lambda x: f"MetricMM − {display(x)}, mean over the corrupted "
                 "levels")


def _per_seed_spread(t: Table, m: str) -> pd.Series:
    single = [c for c in t.columns if c != ANY]
    ps = t.per_seed.loc[m].reindex(columns=single).dropna(axis=1, how="all")
    if ps.shape[1] < 2:
        return pd.Series(dtype=float)
    return (ps.max(axis=1, skipna=False) - ps.min(axis=1, skipna=False)).dropna()


def _uniform(t: Table, st: dict[str, ModelStats]) -> Test | None:
    if np.isnan(st[OURS].spread):
        return None
    ours = _per_seed_spread(t, OURS)
    diffs = {m: _aligned(_per_seed_spread(t, m), ours) for m in _others(t, st)
             if not np.isnan(st[m].spread)}
    return _test(t, diffs, lambda x: f"spread of {display(x)} − spread of MetricMM")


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
        gone = [f"{display(m)} on {t.label} (clean {st[m].clean:.2f} vs random "
                f"{st[m].floor:.2f})" for m in not_learned(t, st) if m != OURS]
        for claim in ((flat, grow) + ((pers,) if t.key["persist"] in (3, 10) else ())
                      if t.kind == "severity" else (unif,)):
            claim.excluded += gone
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


METHOD = ("Each claim is tested on every table it applies to against every other model X by "
          "one per-seed statistic of MetricMM against X that is positive when the claim "
          "holds (sign: MetricMM − X, or X − MetricMM for a spread, so positive is always "
          "the paper's side), paired by seed (same evaluation streams), with a 95% "
          "Student-t interval over the n paired seeds: supported = every X's interval "
          "lies above 0 (intersection-union test, error <= 2.5% whichever X is closest), "
          "contradicted = some X beats MetricMM after Holm over the comparators (one-sided "
          f"2.5%), inconclusive otherwise or when n < {S.MIN_SEEDS} (no interval). The "
          "interval shown is the closest comparator's (or the one that beats MetricMM). "
          "Not learned models (clean return not above a uniform-random policy's) are no "
          "comparators. Per table: several tables are not corrected for together.")


def claims_markdown(claims: list[Claim]) -> str:
    lines = ["## The paper's claims in these numbers", ""]
    for c in claims:
        first, *rest = (md_text(x) for x in c.lines())  # it quotes names from the results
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
