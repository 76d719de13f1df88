"""The report's intervals: coverage on simulated experiments of known truth, small-sample
honesty, the normalised AUC's floor, and the published comparison's calibration."""

from __future__ import annotations

import numpy as np
import pytest

from mmbench import stats as S
from mmbench.coverage import STATISTICS, Design, coverage, monte_carlo_error

EXPERIMENTS = 2500  # Monte-Carlo error of a 95% coverage: 0.44 points


@pytest.mark.parametrize("n, lo, hi", [(3, 0.90, 0.97), (5, 0.93, 0.97), (10, 0.93, 0.97)])
def test_nominal_95_intervals_cover_with_a_seed_effect_shared_across_levels(n, lo, hi):
    assert monte_carlo_error(0.95, EXPERIMENTS) < 0.015
    cov = coverage(n, EXPERIMENTS, seed=0)
    assert set(cov) == set(STATISTICS)
    for stat, c in cov.items():
        assert lo <= c <= hi, f"{stat} at n = {n}: {c:.3f}"


def test_the_stratified_bootstrap_of_before_would_fail_the_coverage_test():
    """Resampling levels apart (the old IQM interval) under-covers on the same design: the
    test above can fail."""
    rng = np.random.default_rng(0)
    y, _ = Design().draw(rng, 300, 5)
    truth = Design().true_iqm
    hits = 0
    for i in range(y.shape[0]):
        idx = rng.integers(0, 5, size=(500, 5, 7))
        boot = np.take_along_axis(np.broadcast_to(y[i], (500, 5, 7)), idx, axis=1)
        lo, hi = np.quantile(S.iqm(boot.reshape(500, -1), axis=1), [0.025, 0.975])
        hits += lo <= truth <= hi
    assert hits / y.shape[0] < 0.75


def test_below_three_seeds_no_interval_is_given():
    two = np.array([[1.0, 2.0], [3.0, 5.0]])
    for iv in (S.mean_t(two), S.iqm_t(two), S.paired_t(two, np.zeros_like(two)),
               S.seed_bootstrap(two)):
        assert not iv.has_ci and iv.n == 2 and iv.side() == 0
        assert "n = 2: too few seeds for an interval" in iv.text()
    iv = S.mean_t(np.array([[1.0], [2.0], [4.0]]))
    assert iv.has_ci and iv.n == 3 and iv.method == "Student t"
    assert (iv.lo, iv.hi) == pytest.approx(S.t_ci(7 / 3, np.std([1, 2, 4], ddof=1), 3))


def test_a_seed_counts_only_whole_and_intervals_are_paired():
    a = np.array([[1.0, 2.0], [2.0, np.nan], [3.0, 4.0], [5.0, 5.0]])
    assert S.mean_t(a).n == 3
    rng = np.random.default_rng(1)
    seed_effect = rng.normal(0, 100, (6, 1))
    x = seed_effect + rng.normal(0, 1, (6, 4))
    iv = S.paired_t(x + 2.0, x)  # the seed effect cancels: a zero-width interval at 2
    assert iv.point == pytest.approx(2.0) and iv.hi - iv.lo == pytest.approx(0.0, abs=1e-9)


def test_seed_bootstrap_resamples_whole_seeds_within_tasks():
    rng = np.random.default_rng(2)
    x = rng.normal(0, 1, (8, 3))
    strata = np.array([0] * 4 + [1] * 4)
    a = S.seed_bootstrap(x, "mean", strata, reps=500, seed=3)
    assert a == S.seed_bootstrap(x, "mean", strata, reps=500, seed=3)
    assert a != S.seed_bootstrap(x, "mean", strata, reps=500, seed=4)
    assert a.lo < a.point < a.hi
    # a seed's levels move together: a constant row offset widens nothing within a row
    assert not S.seed_bootstrap(x[:2], "mean").has_ci


def test_normalised_auc_cannot_explode_near_a_zero_clean_return():
    lv = np.array([0.0, 0.5, 1.0])
    # Fetch-like: random policy at -10, clean return 0.05 -> the curve is bounded
    auc = S.normalised_auc(lv, np.array([0.05, -2.0, -5.0]), 0.05, floor=-10.0)
    assert 0.0 < auc < 1.0
    assert auc == pytest.approx(((1 + (8 / 10.05)) / 2 * 0.5 + ((8 / 10.05) + (5 / 10.05))
                                 / 2 * 0.5) / 1.0)
    # the old normalisation, 1 + (R - R0)/|R0|, gave -19.9 on a similar curve
    assert S.normalised_auc(lv, np.array([10.0, 10.0, 10.0]), 10.0, floor=0.0) == 1.0
    assert S.normalised_auc(lv, np.array([10.0, 5.0, 0.0]), 10.0, floor=0.0) == 0.5
    # a clean return not above a random policy's has no curve to be flat
    assert np.isnan(S.normalised_auc(lv, np.array([-12.0, -12.0, -12.0]), -12.0, floor=-10.0))


def test_holm_and_benjamini_hochberg():
    p = np.array([0.001, 0.01, 0.02, 0.04, 0.5])
    assert S.holm(p).tolist() == [True, True, False, False, False]
    assert S.benjamini_hochberg(p).tolist() == [True, True, True, True, False]
    assert not S.benjamini_hochberg(np.array([0.2, 0.6])).any()


@pytest.mark.parametrize("selection", [(None, 5), (3, 3)])
def test_the_published_comparison_is_calibrated_and_has_the_power_it_states(selection):
    """An identical method is flagged at about 5% (per cell, before any multiple-comparison
    control), and a shift of the stated minimum detectable difference at about 80%."""
    k_ours, k_paper = selection
    rng = np.random.default_rng(5)
    sigma, trials = 0.7, 1500
    paper = rng.normal(9.0, sigma, (trials, 5))
    sel = S.top_k(paper, k_paper)
    pm, ps = sel.mean(axis=1), sel.std(axis=1, ddof=1)
    ours = rng.normal(9.0, sigma, (trials, 5))
    flagged = [S.compare_cell(ours[i], pm[i], ps[i], 5, k_paper, k_ours).p < 0.05
               for i in range(trials)]
    assert 0.035 <= np.mean(flagged) <= 0.065
    mdd = S.compare_cell(ours[0], pm[0], ps[0], 5, k_paper, k_ours).mdd
    nm = S.null_model(5, k_ours or 5, 5, k_paper)
    shift = nm.mdd_sigma * sigma  # the MDD at the true sigma
    hit = [S.compare_cell(ours[i] - shift, pm[i], ps[i], 5, k_paper, k_ours).p < 0.05
           for i in range(trials)]
    assert 0.76 <= np.mean(hit) <= 0.84
    assert 0.3 * shift < mdd < 3 * shift  # one cell's estimate of it, from its own sigmas


def test_comparing_all_our_seeds_with_a_top3_summary_is_biased():
    """Why the selection matters: every seed of ours against the best 3 of 5 of theirs flags
    an identical method far more often than 5%."""
    rng = np.random.default_rng(6)
    trials = 1000
    paper = S.top_k(rng.normal(0, 1, (trials, 5)), 3)
    ours = rng.normal(0, 1, (trials, 5))
    flagged = [S.compare_cell(ours[i], paper[i].mean(), paper[i].std(ddof=1), 5, 5,
                              None).p < 0.05 for i in range(trials)]
    assert np.mean(flagged) > 0.12


def test_the_iqm_is_scipys_trimmed_mean():
    """``S.iqm`` skips scipy's dispatch but not its arithmetic: bit for bit scipy's
    25% trimmed mean on NaN-free arrays of any shape and axis (ties included), and NaN
    exactly where scipy's is NaN (the rest then equal to rounding)."""
    from scipy import stats as st
    rng = np.random.default_rng(1)
    for _ in range(150):
        shape = tuple(int(v) for v in rng.integers(1, 25, rng.integers(1, 4)))
        x = rng.normal(size=shape) * 10.0 ** rng.integers(-3, 4)
        if rng.random() < 0.3:
            x = np.round(x, 1)
        axis = int(rng.integers(-len(shape), len(shape)))
        assert np.array_equal(S.iqm(x, axis), st.trim_mean(x, 0.25, axis=axis))
        x.flat[rng.integers(0, x.size)] = np.nan
        ours, theirs = S.iqm(x, axis), st.trim_mean(x, 0.25, axis=axis)
        assert np.array_equal(np.isnan(ours), np.isnan(theirs))
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12 * np.nanmax(abs(x)))
    assert S.iqm(np.arange(8.0)) == st.trim_mean(np.arange(8.0), 0.25) == 3.5
