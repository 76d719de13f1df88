"""Statistics for the report: the paper's mean ± std over seeds, and intervals that cover.

**The seed is the unit.** All levels and columns of one seed come from one trained agent, so
their returns are correlated: every interval here treats a seed's whole row (its levels,
its columns) as one observation. Resampling levels apart (the stratified bootstrap of
before) shrank the intervals to about 55% coverage where they said 95%
(``bench/coverage.py`` prints the table).

* ``DDOF = 1``: the tables' std over seeds is the sample std (the paper's cells say "mean
  and standard deviation over 5 seeds" without the ddof).
* ``mean_t`` / ``paired_t`` — Student-t intervals over seeds for a mean of per-seed values and
  for a paired difference (per-seed difference averaged over the columns first). Exact for
  normal seed effects at any n, which no bootstrap is at 3-5 seeds.
* ``iqm_t`` — the interquartile mean of the (seeds x columns) matrix with a jackknife-t
  interval: leave one *seed* out, the jackknife standard error, Student t with n - 1
  degrees of freedom. scipy's BCa bootstrap over whole seeds (``scipy.stats.bootstrap``,
  the index trick) was measured first and covers 71% / 83% / 91% at 3 / 5 / 10 seeds
  (``bench/coverage.py``); neither scipy nor rliable offers a studentized interval over
  clustered rows, so these few vectorised lines are written here.
* Below ``MIN_SEEDS`` seeds no interval is given at all: at 2 seeds a bootstrap "95% CI"
  is the range of the two values (51% coverage) and a t interval is ±12.7 standard errors.
* ``normalised_auc`` — the area under a severity curve between a random policy's return (0)
  and the model's own clean return (1): bounded where the clean return crosses zero.
* ``compare_cell`` — ours against a published cell (mean ± std over its seeds, possibly the
  best k of them), with a null distribution simulated for exactly that selection;
  ``stouffer`` pools such cells (a shift shared by a row of cells, which one-by-one tests
  at a report's multiplicity cannot find) and ``NullModel.pooled_mdd`` states the power
  of that pooled rule.
* ``beats_every`` — "ours beats every other model": supported by an intersection-union
  test (every comparator's interval above 0), contradicted only when some comparator beats
  ours after Holm over the comparators. Choosing one comparator by its point estimate
  (the rule before) contradicted identical models 7-17% of the time at a nominal 2.5%.

Every random draw uses its own ``numpy.random.default_rng``: the same results give the same
numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np
from scipy import special as _sp

DDOF = 1
ALPHA = 0.05
#: fewer seeds than this get no interval (see the module docstring)
MIN_SEEDS = 3
#: draws of the simulated null distribution of a published comparison: Benjamini-Hochberg
#: over a report's ~1100 cells compares p with thresholds down to 0.05 / 1100 = 4.5e-5,
#: which 2 million draws put about 90 null draws beyond (200k of before: about 9)
NULL_DRAWS = 2_000_000
#: the draws the MDD's power curve is read from (its Monte-Carlo error ~0.1 point)
POWER_DRAWS = 200_000
#: the draws a pooled MDD's z moments are read from (Monte-Carlo error of a mean ~0.016)
MOMENT_DRAWS = 4_000
POWER = 0.8


@dataclass(frozen=True)
class Interval:
    """A point estimate, its (1 - ALPHA) interval over ``n`` seeds and how it was made.
    ``lo``/``hi`` are NaN when ``n < MIN_SEEDS`` (or nothing to spread)."""

    point: float
    lo: float
    hi: float
    n: int
    method: str

    @property
    def has_ci(self) -> bool:
        return not (np.isnan(self.lo) or np.isnan(self.hi))

    def side(self, null: float = 0.0) -> int:
        """+1 when the interval lies above ``null``, -1 below, 0 when it holds it (or none)."""
        if not self.has_ci:
            return 0
        return 1 if self.lo > null else -1 if self.hi < null else 0

    def text(self, nd: int = 2, why: bool = True) -> str:
        """"p [lo, hi]"; without an interval the point and (``why``) the reason."""
        if np.isnan(self.point):
            return "–"
        p = f"{self.point:.{nd}f}"
        if self.has_ci:
            return f"{p} [{self.lo:.{nd}f}, {self.hi:.{nd}f}]"
        if why and self.n < MIN_SEEDS:
            return f"{p} (n = {self.n}: too few seeds for an interval)"
        return p

    def __iter__(self):  # (point, lo, hi) unpacking, as the tuples of before
        return iter((self.point, self.lo, self.hi))


def _none(n: int = 0, method: str = "") -> Interval:
    return Interval(float("nan"), float("nan"), float("nan"), n, method)


def t_quantile(n: int, alpha: float = ALPHA) -> float:
    # scipy.special's inverse t CDF, which ``scipy.stats.t.ppf`` calls: the same number
    # without importing scipy.stats (1.1-1.3 s of every report process here)
    return float(_sp.stdtrit(n - 1, 1 - alpha / 2))


def t_ci(mean: float, std: float, n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Student-t CI of a mean from its std over ``n`` seeds (NaN bounds for n < 2)."""
    if n < 2 or np.isnan(std):
        return float("nan"), float("nan")
    h = t_quantile(n, alpha) * std / np.sqrt(n)
    return mean - h, mean + h


def _seed_rows(x: np.ndarray) -> np.ndarray:
    """(seeds x columns), seeds with a missing column dropped: a seed is one observation,
    so it counts only whole."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    return x[~np.isnan(x).any(axis=1)]


def t_batch(v: np.ndarray, alpha: float = ALPHA) -> tuple[np.ndarray, ...]:
    """(lo, hi, point) of the Student-t interval of the mean over the last axis (seeds) of
    ``v``, batched over the others; NaN bounds below ``MIN_SEEDS``."""
    n = v.shape[-1]
    point = v.mean(axis=-1)
    if n < MIN_SEEDS:
        nan = np.full(np.shape(point), np.nan)
        return nan, nan, point
    h = t_quantile(n, alpha) * v.std(axis=-1, ddof=1) / np.sqrt(n)
    return point - h, point + h, point


def mean_t(x: np.ndarray, alpha: float = ALPHA) -> Interval:
    """Mean of per-seed values (rows averaged over their columns first), Student-t CI."""
    v = _seed_rows(x).mean(axis=1)
    if v.size == 0:
        return _none(0, "Student t")
    lo, hi, p = t_batch(v, alpha)
    return Interval(float(p), float(lo), float(hi), int(v.size), "Student t")


def paired_t(a: np.ndarray, b: np.ndarray, alpha: float = ALPHA) -> Interval:
    """Mean of ``a - b`` over paired seeds (rows, same evaluation streams), Student-t CI on
    the per-seed differences: what the two share (episode starts, corruption events)
    cancels before the interval is made."""
    return mean_t(np.asarray(a, float) - np.asarray(b, float), alpha)


def _trim_mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """``scipy.stats.trim_mean(x, 0.25, axis)`` of a float array without scipy's dispatch,
    which costs ~0.8 ms a call (a jackknife interval makes one call per seed, a report
    thousands): the same partition and mean, so bit for bit scipy's on NaN-free input; a
    slice with a NaN gives NaN, as scipy's ``propagate`` (which then sums the others in
    another order). ``tests/test_stats.py`` checks both."""
    n = x.shape[axis]
    lo = int(0.25 * n)
    middle = [slice(None)] * x.ndim
    middle[axis] = slice(lo, n - lo)  # a view, as scipy's: a copy would sum in another order
    mean = np.partition(x, (lo, n - lo - 1), axis)[tuple(middle)].mean(axis)
    nan = np.isnan(x).any(axis)
    return np.where(nan, np.nan, mean) if nan.any() else mean


def iqm(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (scipy's 25% trimmed mean)."""
    x = np.asarray(x, float)
    if axis is None:
        return float(_trim_mean(x.ravel()))
    return _trim_mean(x, axis)


def _pooled_iqm(x: np.ndarray) -> np.ndarray:
    """IQM over the last two axes (seeds x columns) pooled, batched over the others."""
    return _trim_mean(x.reshape(*x.shape[:-2], -1))


def iqm_t(x: np.ndarray, alpha: float = ALPHA) -> Interval:
    """IQM of a (seeds x columns) matrix with its jackknife-t CI over whole seeds."""
    s = _seed_rows(x)
    n = s.shape[0]
    if n == 0:
        return _none(0, "jackknife-t")
    lo, hi, p = iqm_t_batch(s[None], alpha)
    return Interval(float(p[0]), float(lo[0]), float(hi[0]), n, "jackknife-t")


def iqm_t_batch(x: np.ndarray, alpha: float = ALPHA) -> tuple[np.ndarray, ...]:
    """(lo, hi, point) of the jackknife-t IQM interval for each matrix of a batch
    (batch, seeds, columns); NaN bounds below ``MIN_SEEDS``."""
    n = x.shape[-2]
    point = _pooled_iqm(x)
    if n < MIN_SEEDS:
        nan = np.full(point.shape, np.nan)
        return nan, nan, point
    keep = ~np.eye(n, dtype=bool)
    loo = np.stack([_pooled_iqm(x[..., keep[i], :]) for i in range(n)], axis=-1)
    se = np.sqrt((n - 1) / n * ((loo - loo.mean(-1, keepdims=True)) ** 2).sum(-1))
    h = t_quantile(n, alpha) * se
    return point - h, point + h, point


# -- normalised area under a severity curve ---------------------------------------------------

def normalised_curve(curve: np.ndarray, clean: float, floor: float) -> np.ndarray:
    """Return rescaled so that a random policy's return (``floor``) is 0 and the model's own
    clean return is 1: (R - floor) / (clean - floor). The denominator is how much the model
    learnt, which is far from 0 for any model worth comparing; NaN when it is not positive
    (a model no better than random when clean has no curve to be flat)."""
    gap = clean - floor
    if np.isnan(gap) or gap <= 0:
        return np.full(np.shape(curve), np.nan)
    return (np.asarray(curve, float) - floor) / gap


def normalised_auc(levels: np.ndarray, curve: np.ndarray, clean: float, floor: float) -> float:
    """Area under ``normalised_curve`` over the levels, divided by their span (1 = flat, 0 =
    down to random at once). Trapezoidal over the evaluated levels (the clean level 0
    included, 1 there by definition). NaN when a value, the clean return or the floor is
    missing, or the clean return is not above the floor."""
    lv = np.asarray(levels, float)
    r = normalised_curve(curve, clean, floor)
    if lv.size < 2 or np.isnan(r).any():
        return float("nan")
    span = lv.max() - lv.min()
    return float(np.sum((r[1:] + r[:-1]) / 2 * np.diff(lv)) / span)


# -- ours against a published cell -------------------------------------------------------------

def top_k(x: np.ndarray, k: int | None) -> np.ndarray:
    """The ``k`` highest values of the last axis (all when ``k`` is None or >= n)."""
    x = np.asarray(x, float)
    if k is None or k >= x.shape[-1]:
        return x
    return np.sort(x, axis=-1)[..., -k:]


@dataclass(frozen=True)
class NullModel:
    """The comparison statistic T = (m_ours - m_paper) / sqrt(s_ours²/k_o + s_paper²/k_p)
    simulated under "both sides are the same method": each side's seeds i.i.d. normal with
    one sigma, each summarised by the mean ± std of its best ``k`` of ``n`` seeds (all when
    k = n). Under normality T's distribution depends only on (n_o, k_o, n_p, k_p), so one
    simulation serves every cell with those counts."""

    crit: float  # |T| exceeded with probability ALPHA under the null
    t_null: np.ndarray  # sorted |T| draws
    t_signed: np.ndarray  # sorted T draws (not symmetric when only one side is selected)
    dm: np.ndarray  # POWER_DRAWS of the mean differences and standard errors, sigma units
    se: np.ndarray
    sd_bias_ours: float  # E[s_ours / sigma], E[s_paper / sigma] for the selection
    sd_bias_paper: float

    def p_value(self, t: float) -> float:
        """Two-sided: the share of null draws with |T| at least ``|t|`` (+1 for the
        observed one, so never 0: its floor is 1 / (NULL_DRAWS + 1))."""
        over = self.t_null.size - np.searchsorted(self.t_null, abs(t), side="left")
        return float((over + 1) / (self.t_null.size + 1))

    def z(self, t: np.ndarray | float) -> np.ndarray:
        """Signed normal score of T under the simulated null: Phi^-1(F(t)), F the null
        CDF of T (mid-rank, so never 0 or 1). Standard normal under the null whatever the
        selection, so cells of different seed counts pool (``stouffer``)."""
        n = self.t_signed.size
        t = np.asarray(t, float)
        below = np.searchsorted(self.t_signed, t, side="left")
        ties = np.searchsorted(self.t_signed, t, side="right") - below
        return _sp.ndtri((below + 0.5 * ties + 0.5) / (n + 1))

    def power(self, shift: float) -> float:
        """P(|T| > crit) when our seeds are shifted by ``shift`` sigma: the raw 5% test's."""
        return float(np.mean(np.abs((self.dm + shift) / self.se) > self.crit))

    def _solve(self, power) -> float:
        """The smallest shift (sigma units) whose ``power(shift)`` reaches ``POWER``."""
        lo, hi = 0.0, 1.0
        while power(hi) < POWER:
            lo, hi = hi, hi * 2
        for _ in range(30):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if power(mid) < POWER else (lo, mid)
        return hi

    @cached_property
    def mdd_sigma(self) -> float:
        """The smallest shift, in sigma units, the raw 5% test of one cell detects with
        probability ``POWER``."""
        return self._solve(self.power)

    @cached_property
    def z_curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(shifts, mean, variance) of a cell's z when our seeds are shifted by each shift
        (sigma units, a 0.05 grid to 40), from the first ``MOMENT_DRAWS`` power draws: the
        pooled MDD of every row reads it (interpolated) instead of re-simulating."""
        grid = np.arange(0.0, 40.0 + 1e-9, 0.05)
        d, se = self.dm[:MOMENT_DRAWS], self.se[:MOMENT_DRAWS]
        z = np.stack([self.z((d + g) / se) for g in grid])
        return grid, z.mean(axis=1), z.var(axis=1)

    def pooled_power(self, shifts: np.ndarray, rho: float = 0.0,
                     alpha: float = ALPHA) -> float:
        """P(``stouffer`` over cells rejects at two-sided ``alpha``) when our seeds of each
        cell are shifted by ``shifts`` (sigma units, one per cell, same sign): each cell's
        z has the simulated moments at its shift, the sum is normal with the cells'
        equicorrelation ``rho`` (the shift scales no spread)."""
        grid, mu, var = self.z_curve
        x = np.minimum(np.abs(np.asarray(shifts, float)), grid[-1])
        m = x.size
        sd0 = float(np.sqrt(m + m * (m - 1) * max(rho, 0.0)))
        mean = float(np.interp(x, grid, mu).sum()) / sd0
        sd = float(np.sqrt(np.interp(x, grid, var).mean()))
        zc = float(_sp.ndtri(1 - alpha / 2))
        return float(_sp.ndtr((abs(mean) - zc) / sd) + _sp.ndtr((-abs(mean) - zc) / sd))

    def pooled_mdd(self, sigmas: np.ndarray, rho: float = 0.0, alpha: float = ALPHA
                   ) -> float:
        """The smallest shift (return units) shared by cells of seed-to-seed ``sigmas``
        that ``stouffer`` over them finds with probability ``POWER`` at ``alpha``."""
        s = np.maximum(np.asarray(sigmas, float), 1e-9)
        return self._solve(lambda d: self.pooled_power(d / s, rho, alpha))


def _null_draws(rng: np.random.Generator, draws: int, n: int, k: int,
                chunk: int = 250_000) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of the best ``k`` of ``n`` standard normals, ``draws`` times, made in
    chunks (2 million x 5 at once would hold 80 MB per side)."""
    m, s = [], []
    for i in range(0, draws, chunk):
        x = top_k(rng.standard_normal((min(chunk, draws - i), n)), k)
        m.append(x.mean(axis=1))
        s.append(x.std(axis=1, ddof=1))
    return np.concatenate(m), np.concatenate(s)


@cache
def null_model(n_ours: int, k_ours: int, n_paper: int, k_paper: int,
               draws: int = NULL_DRAWS, alpha: float = ALPHA) -> NullModel:
    rng = np.random.default_rng(20261218 + 1009 * n_ours + 101 * k_ours + 11 * n_paper + k_paper)
    mo, so = _null_draws(rng, draws, n_ours, k_ours)
    mp, sp = _null_draws(rng, draws, n_paper, k_paper)
    dm = mo - mp
    se = np.sqrt(so ** 2 / k_ours + sp ** 2 / k_paper)
    t = dm / se
    t_abs = np.sort(np.abs(t))
    crit = float(np.quantile(t_abs, 1 - alpha))
    keep = min(POWER_DRAWS, draws)
    return NullModel(crit, t_abs, np.sort(t), dm[:keep].copy(), se[:keep].copy(),
                     float(so.mean()), float(sp.mean()))


@dataclass(frozen=True)
class CellTest:
    diff: float  # m_ours - m_paper, both as selected
    lo: float
    hi: float
    p: float
    mdd: float  # minimum detectable difference at POWER of the raw 5% test, return units
    sigma: float  # the seed-to-seed sigma the MDD is scaled by
    z: float = float("nan")  # T's signed normal score under the simulated null


def compare_cell(ours: np.ndarray, paper_mean: float, paper_std: float, n_paper: int,
                 k_paper: int, k_ours: int | None) -> CellTest | None:
    """Our per-seed means against a published mean ± std of the best ``k_paper`` of
    ``n_paper`` seeds; ours summarised by the best ``k_ours`` (None: all). None when we
    have fewer than ``MIN_SEEDS`` seeds (or fewer than the selection needs)."""
    x = np.asarray(ours, float)
    x = x[~np.isnan(x)]
    n = x.size
    k = n if k_ours is None else k_ours
    if n < MIN_SEEDS or k < 2 or k > n:
        return None
    sel = top_k(x, k)
    mo, so = float(sel.mean()), float(sel.std(ddof=1))
    nm = null_model(n, k, n_paper, k_paper)
    se = float(np.sqrt(so ** 2 / k + paper_std ** 2 / k_paper))
    diff = mo - paper_mean
    t = diff / se if se > 0 else (0.0 if diff == 0 else np.copysign(np.inf, diff))
    # sigma from every seed of ours and the paper's std corrected for its selection
    s_ours = float(x.std(ddof=1))
    s_paper = paper_std / nm.sd_bias_paper
    sigma = float(np.sqrt(((n - 1) * s_ours ** 2 + (n_paper - 1) * s_paper ** 2)
                          / (n + n_paper - 2)))
    return CellTest(diff, diff - nm.crit * se, diff + nm.crit * se, nm.p_value(t),
                    nm.mdd_sigma * sigma, sigma, float(nm.z(t)))


def stouffer(z: np.ndarray, rho: float = 0.0) -> tuple[float, float]:
    """(Z, two-sided p) of Stouffer's combination of standard-normal scores ``z`` whose
    pairwise correlation is ``rho`` (0: independent): Z = sum(z) / sqrt(m + m(m-1) rho).
    One test of "no shift shared by these cells": a shift of 3 sigma in each of 6 cells,
    which a per-cell Benjamini-Hochberg over 1100 cells misses, gives Z near 7."""
    z = np.asarray(z, float)
    z = z[~np.isnan(z)]
    m = z.size
    if m == 0:
        return float("nan"), float("nan")
    zz = float(z.sum() / np.sqrt(m + m * (m - 1) * max(rho, 0.0)))
    return zz, float(2 * _sp.ndtr(-abs(zz)))


def holm(p: np.ndarray, alpha: float = ALPHA) -> np.ndarray:
    """Holm's step-down rejections (family-wise error <= alpha) for p-values ``p``."""
    p = np.asarray(p, float)
    order = np.argsort(p)
    reject = np.zeros(p.size, bool)
    for rank, i in enumerate(order):
        if p[i] > alpha / (p.size - rank):
            break
        reject[i] = True
    return reject


def benjamini_hochberg(p: np.ndarray, alpha: float = ALPHA) -> np.ndarray:
    """Benjamini-Hochberg rejections (false-discovery rate <= alpha)."""
    p = np.asarray(p, float)
    if p.size == 0:
        return np.zeros(0, bool)
    order = np.argsort(p)
    ok = p[order] <= alpha * np.arange(1, p.size + 1) / p.size
    reject = np.zeros(p.size, bool)
    if ok.any():
        reject[order[: np.flatnonzero(ok).max() + 1]] = True
    return reject


# -- "ours beats every other model", valid whichever comparator looks best ----------------

SUPPORTED, CONTRADICTED, INCONCLUSIVE = "supported", "contradicted", "inconclusive"


@dataclass(frozen=True)
class Verdict:
    """``beats_every``'s answer: the verdict, each comparator's interval of ours − it and
    one-sided p of "it beats ours", and the comparator the verdict rests on."""

    verdict: str
    intervals: dict[str, Interval]
    p_worse: dict[str, float]
    holm: dict[str, bool]  # rejected "ours is not below it" after Holm over comparators
    deciding: str | None  # the smallest margin (supported, inconclusive) or the
    #                      comparator beating ours with the smallest p (contradicted)


def _p_below(iv: Interval, d: np.ndarray) -> float:
    """One-sided Student-t p of "mean of ``d`` >= 0" against "< 0" (1 without an interval:
    no evidence either way)."""
    if not iv.has_ci:
        return 1.0
    n, sd = d.size, float(d.std(ddof=1))
    if sd == 0:
        return 0.0 if iv.point < 0 else 1.0
    return float(_sp.stdtr(n - 1, iv.point / (sd / np.sqrt(n))))


def beats_every(diffs: dict[str, np.ndarray], alpha: float = ALPHA) -> Verdict:
    """Is ours above every comparator? ``diffs[x]``: per-seed values of ours − x (paired
    seeds, a seed's columns averaged first as ``mean_t`` does).

    * **supported** when every comparator's (1 - alpha) interval lies above 0: an
      intersection-union test, so "ours beats them all" is claimed wrongly at most
      alpha / 2 of the time without any correction, whichever comparator is closest;
    * **contradicted** when some comparator beats ours after Holm's correction over the
      comparators at alpha / 2 (one-sided, as the interval's lower tail): picking the
      comparator that looks best and testing it alone (the rule before) contradicted
      identical models 7-17% of the time at a nominal 2.5%;
    * **inconclusive** otherwise (or without comparators, or below ``MIN_SEEDS``)."""
    keys = list(diffs)
    if not keys:
        return Verdict(INCONCLUSIVE, {}, {}, {}, None)
    rows = {k: _seed_rows(diffs[k]).mean(axis=1) for k in keys}
    ivs = {k: mean_t(rows[k], alpha) for k in keys}
    p = {k: _p_below(ivs[k], rows[k]) for k in keys}
    rej = dict(zip(keys, holm(np.array([p[k] for k in keys]), alpha / 2).tolist(),
                   strict=True))
    if all(iv.has_ci and iv.lo > 0 for iv in ivs.values()):
        return Verdict(SUPPORTED, ivs, p, rej, min(keys, key=lambda k: ivs[k].lo))
    beaten = [k for k in keys if rej[k]]
    if beaten:
        return Verdict(CONTRADICTED, ivs, p, rej, min(beaten, key=lambda k: p[k]))
    with_ci = [k for k in keys if ivs[k].has_ci]
    closest = (min(with_ci, key=lambda k: ivs[k].lo) if with_ci
               else min(keys, key=lambda k: ivs[k].point if not np.isnan(ivs[k].point)
                        else np.inf))
    return Verdict(INCONCLUSIVE, ivs, p, rej, closest)
