"""rliable's aggregates (``mmbench.report.aggregate``): the definitions against hand
computations and brute force, and the stratified-bootstrap intervals' coverage on simulated
experiments of known truth."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from mmbench.report import aggregate as A


def test_iqm_is_the_25_percent_trimmed_mean_of_all_scores():
    x = np.array([[0, 0, 0, 1], [2, 10, 50, 100]], float)  # asymmetric: trims tell apart
    assert A.iqm(x) == 3.25 == stats.trim_mean(x.ravel(), 0.25)
    assert A.iqm(x) != stats.trim_mean(x.ravel(), 0.1)


def test_probability_of_improvement_by_hand_and_by_brute_force():
    assert A.probability_of_improvement([[1.0], [3.0]], [[2.0], [2.0]]) == 0.5
    assert A.probability_of_improvement([[2.0]], [[2.0]]) == 0.5  # a tie counts a half
    assert A.probability_of_improvement([[1.0, 0.0]], [[0.0, 1.0]]) == 0.5  # task mean
    assert A.probability_of_improvement([[3.0, 3.0], [4.0, 4.0]], [[1.0, 1.0]]) == 1.0
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, (5, 3)).astype(float), rng.integers(0, 4, (7, 3)).astype(float)
    brute = np.mean([np.mean([1.0 if a > b else 0.5 if a == b else 0.0
                              for a in x[:, m] for b in y[:, m]]) for m in range(3)])
    assert A.probability_of_improvement(x, y) == pytest.approx(brute, abs=1e-15)


def test_performance_profile_is_the_fraction_above_each_threshold():
    x = np.array([[0.1, 0.5], [0.9, 1.2]])
    assert A.performance_profile(x, np.array([0.0, 0.5, 1.0, 2.0])).tolist() == [
        1.0, 0.5, 0.25, 0.0]


def test_the_bootstrap_resamples_runs_within_each_task():
    """Each resample's column holds only that task's values (stratified), drawn with
    replacement (some resample repeats a run)."""
    x = np.arange(12, dtype=float).reshape(4, 3)  # task m holds m, m + 3, m + 6, m + 9
    boot = A._resample(x, np.random.default_rng(1), 50)
    assert boot.shape == (50, 4, 3)
    for m in range(3):
        assert set(np.unique(boot[:, :, m])) <= set(x[:, m])
    assert any(len(set(b[:, 0])) < 4 for b in boot)


def test_intervals_are_seeded_and_contain_the_point():
    rng = np.random.default_rng(2)
    x, y = rng.normal(0.5, 1, (10, 6)), rng.normal(0.0, 1, (5, 6))
    a, b = A.improvement_interval(x, y, reps=300), A.improvement_interval(x, y, reps=300)
    assert a == b and a.lo <= a.point <= a.hi and a.n == 5
    e = A.iqm_interval(x, reps=300)
    assert e.lo <= e.point <= e.hi and e.n == 10


@pytest.mark.parametrize("n", [5, 10])
def test_the_95_percent_intervals_cover_the_truth(n):
    """200 simulated studies of known truth (six tasks, X ~ N(0.3, 1), Y ~ N(0, 1) per run
    and task): P(X > Y) = Phi(0.3 / sqrt 2) = 0.584 and the IQM of X, 0.3, are inside the
    stated 95% intervals in 88-99% of them (the percentile bootstrap is known to run a
    little under nominal at few seeds; a binomial 95% band for 200 draws is +-3%)."""
    rng = np.random.default_rng(n)
    truth = stats.norm.cdf(0.3 / math.sqrt(2))
    hits_p = hits_iqm = 0
    for k in range(200):
        x, y = rng.normal(0.3, 1, (n, 6)), rng.normal(0.0, 1, (n, 6))
        p = A.improvement_interval(x, y, reps=400, seed=k)
        q = A.iqm_interval(x, reps=400, seed=k)
        hits_p += p.lo <= truth <= p.hi
        hits_iqm += q.lo <= 0.3 <= q.hi
    assert 0.88 <= hits_p / 200 <= 0.99, hits_p
    assert 0.88 <= hits_iqm / 200 <= 0.99, hits_iqm


def test_profile_band_brackets_the_profile():
    rng = np.random.default_rng(3)
    x = rng.normal(0.5, 0.3, (8, 5))
    taus = np.linspace(0, 1, 11)
    prof, lo, hi = A.profile_band(x, taus, reps=300)
    assert np.all(lo <= prof + 1e-12) and np.all(prof <= hi + 1e-12)
    assert np.all(np.diff(prof) <= 0)  # a survival function falls


# -- the report's section ---------------------------------------------------------------------
def _study(seeds: int, gap: float):
    """Results of MetricMM and ConCat on the pendulum under two families at three levels:
    MetricMM's return ``gap`` above ConCat's at every level, per seed a small offset."""
    import pandas as pd

    from tests.test_report import rows
    frames = []
    for model, base in (("metricmm", -200.0 + gap), ("concat", -200.0)):
        for s in range(seeds):
            for fam in ("gaussian", "failure"):
                frames.append(rows("pendulum-av", model, s, fam, [0.0, 0.5, 0.99],
                                   lambda lv, e, b=base, s=s: b - 100 * lv + 3 * s + e))
    return pd.concat(frames, ignore_index=True)


def test_the_report_s_aggregates_by_hand():
    """Two tables, 4 seeds each: MetricMM 50 above ConCat everywhere, so P(MetricMM > ConCat)
    is 1 in every table and its interval [1, 1]; the scores are what the normalisation
    says (random -1232.7 per data/random_returns.json, best clean = MetricMM's)."""
    from mmbench.report import build, render
    from mmbench.report.tables import random_returns
    df = _study(4, 50.0)
    r = build(df)
    a = r.aggregates
    assert a is not None and a.models == ["concat", "metricmm"] and len(a.tables) == 2
    assert (a.improvement["concat"].point, a.improvement["concat"].lo) == (1.0, 1.0)
    floor = random_returns()["pendulum-av"]
    best = -150.0 + 0.5 + 4.5  # MetricMM's clean mean: -150 + mean episode 0.5 + mean 3s 4.5
    seed0 = np.mean([-150.0 - 100 * lv + 0.5 for lv in (0.0, 0.5, 0.99)])
    assert a.scores["metricmm"][0, 0] == pytest.approx((seed0 - floor) / (best - floor))
    text = render(df, "markdown", made_on=False)
    assert "## Aggregates across tables" in text and "| ConCat | 4 |" in text
    assert "1.00 [1.00, 1.00]" in text
    tex = render(df, "latex", made_on=False)
    assert "Aggregates across tables" in tex and "P(MetricMM" in tex and "1.00 [1.00, 1.00]" in tex
    page = render(df, "html", made_on=False)
    assert 'id="aggregates"' in page and "data:image/png;base64," in page


def test_no_aggregates_below_three_seeds():
    from mmbench.report import build, render
    df = _study(2, 50.0)
    assert build(df).aggregates is None
    assert "Aggregates across tables" not in render(df, "markdown", made_on=False)
