"""Statistics for the report: the paper's mean ± std over seeds, and what a careful reader
wants beyond it.

* ``mean_std`` — the mean and the sample standard deviation (``DDOF = 1``) of per-seed means:
  the paper's cells ("mean and standard deviation over 5 seeds"); it does not say which
  ddof, so mmbench states its own.
* ``iqm`` / ``stratified_bootstrap`` — the interquartile mean (25% trimmed from each end)
  with a percentile stratified-bootstrap CI over seeds, as Agarwal et al. (NeurIPS 2021,
  "Deep RL at the Edge of the Statistical Precipice") recommend for few-seed RL results:
  runs (seeds) are resampled with replacement inside each stratum (a severity level, a
  task). Written here with numpy and scipy rather than taken from ``rliable``: that package
  pulls in ``arch`` and ``seaborn`` for what is a few vectorised lines, and takes a seeded
  ``numpy.random.Generator`` less directly.
* ``normalised_auc`` — the area under a severity curve relative to the model's own clean
  return, so models of different clean skill compare by how they degrade.
* ``paired_bootstrap`` — a CI for the difference of two models whose evaluation streams are
  paired (same episodes, same corruption events): resampling the shared seed index keeps
  the pairs.

Every bootstrap takes a seed and uses its own ``numpy.random.default_rng``: the same
results give the same CIs.
"""

from __future__ import annotations

import numpy as np
from scipy import stats as _st

DDOF = 1
#: bootstrap resamples; 2000 puts the Monte-Carlo error of a 95% percentile bound well
#: below the seed-to-seed spread at 2-10 seeds
REPS = 2000
ALPHA = 0.05


def mean_std(x: np.ndarray, ddof: int = DDOF) -> tuple[float, float]:
    """Mean and std of per-seed means; the std of one seed is 0 (nothing to spread)."""
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    return float(x.mean()), float(x.std(ddof=ddof)) if x.size > ddof else 0.0


def t_ci(mean: float, std: float, n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Student-t CI of a mean from its std over ``n`` seeds (NaN bounds for n < 2)."""
    if n < 2 or np.isnan(std):
        return float("nan"), float("nan")
    h = float(_st.t.ppf(1 - alpha / 2, n - 1)) * std / np.sqrt(n)
    return mean - h, mean + h


def iqm(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (scipy's 25% trimmed mean)."""
    x = np.asarray(x, float)
    if axis is None:
        return float(_st.trim_mean(x.ravel(), 0.25))
    return _st.trim_mean(x, 0.25, axis=axis)


def stratified_bootstrap(scores: np.ndarray, statistic: str = "iqm", reps: int = REPS,
                         alpha: float = ALPHA, seed: int = 0) -> tuple[float, float, float]:
    """Point estimate and percentile CI of the IQM (or mean) of a (seeds x strata) matrix.

    Each resample draws, independently for every stratum (column), as many seeds as that
    column holds, with replacement, and pools the draws of all strata into one statistic.
    NaN entries (a seed missing from a stratum) are dropped from their column.
    """
    fn = {"iqm": lambda v: _st.trim_mean(v, 0.25, axis=1),
          "mean": lambda v: v.mean(axis=1)}[statistic]
    s = np.asarray(scores, float)
    if s.ndim == 1:
        s = s[:, None]
    cols = [s[~np.isnan(s[:, j]), j] for j in range(s.shape[1])]
    cols = [c for c in cols if c.size]
    if not cols:
        return float("nan"), float("nan"), float("nan")
    point = float(fn(np.concatenate(cols)[None])[0])
    if max(c.size for c in cols) < 2:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boot = np.concatenate([c[rng.integers(0, c.size, size=(reps, c.size))] for c in cols],
                          axis=1)
    lo, hi = np.quantile(fn(boot), [alpha / 2, 1 - alpha / 2])
    return point, float(lo), float(hi)


def iqm_ci(scores: np.ndarray, reps: int = REPS, alpha: float = ALPHA, seed: int = 0
           ) -> tuple[float, float, float]:
    """IQM of a (seeds x strata) matrix with its stratified-bootstrap percentile CI."""
    return stratified_bootstrap(scores, reps=reps, alpha=alpha, seed=seed)


def mean_ci(x: np.ndarray, reps: int = REPS, alpha: float = ALPHA, seed: int = 0
            ) -> tuple[float, float, float]:
    """Mean of per-seed values with a percentile bootstrap CI over seeds."""
    x = np.asarray(x, float)
    x = x[~np.isnan(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    vals = x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1)
    lo, hi = np.quantile(vals, [alpha / 2, 1 - alpha / 2])
    return float(x.mean()), float(lo), float(hi)


def paired_bootstrap(a: np.ndarray, b: np.ndarray, reps: int = REPS, alpha: float = ALPHA,
                     seed: int = 0) -> tuple[float, float, float]:
    """Mean of ``a - b`` over paired seeds (rows) with a bootstrap CI that keeps the pairs.

    ``a`` and ``b`` are (seeds x levels) per-seed means on the same evaluation streams;
    each resample draws seed indices once and uses them for both models, so what the two
    share (the episode starts, the corruption events) cancels in the difference.
    """
    d = np.asarray(a, float) - np.asarray(b, float)
    if d.ndim == 1:
        d = d[:, None]
    d = d[~np.isnan(d).any(axis=1)]
    if d.shape[0] == 0:
        return float("nan"), float("nan"), float("nan")
    point = float(d.mean())
    if d.shape[0] == 1:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.shape[0], size=(reps, d.shape[0]))
    vals = d[idx].mean(axis=(1, 2))
    lo, hi = np.quantile(vals, [alpha / 2, 1 - alpha / 2])
    return point, float(lo), float(hi)


def retention(curve: np.ndarray, clean: float) -> np.ndarray:
    """Return relative to the clean return, sign-safe: 1 at the clean return, below 1 worse.

    ``1 + (R - R0) / |R0|``: equals ``R / R0`` for positive returns and keeps "higher is
    better" for negative ones (the pendulum's), where ``R / R0`` would invert.
    """
    if np.isnan(clean) or abs(clean) < 1e-9:
        return np.full(np.shape(curve), np.nan)
    return 1.0 + (np.asarray(curve, float) - clean) / abs(clean)


def normalised_auc(levels: np.ndarray, curve: np.ndarray, clean: float) -> float:
    """Area under ``retention`` over the levels, divided by the level span (1 = flat).

    Trapezoidal over the evaluated levels (including the clean level 0 itself, where the
    retention is 1 by definition). NaN when a level's value or the clean return is missing.
    """
    lv = np.asarray(levels, float)
    r = retention(curve, clean)
    if lv.size < 2 or np.isnan(r).any():
        return float("nan")
    span = lv.max() - lv.min()
    return float(np.sum((r[1:] + r[:-1]) / 2 * np.diff(lv)) / span)


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (NaN when either side is constant or too short)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(_st.spearmanr(x, y).statistic)
