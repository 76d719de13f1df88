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
    for iv in (S.mean_t(two), S.iqm_t(two), S.paired_t(two, np.zeros_like(two))):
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


def test_holm_steps_down_where_bonferroni_stops():
    """[.01, .02, .03]: Bonferroni (every p against .05 / 3) rejects one; Holm (.05 / 3,
    .05 / 2, .05) all three. And Holm against its adjusted p-values, written here from
    the definition (running max of (m - i) p_(i)), on random vectors."""
    assert S.holm(np.array([0.03, 0.01, 0.02])).tolist() == [True, True, True]
    rng = np.random.default_rng(11)
    for _ in range(500):
        p = rng.uniform(0, 0.1, int(rng.integers(1, 12))) ** rng.uniform(0.5, 2)
        order = np.argsort(p)
        adj = np.maximum.accumulate(p[order] * (p.size - np.arange(p.size)))
        ref = np.zeros(p.size, bool)
        ref[order] = adj <= S.ALPHA
        assert S.holm(p).tolist() == ref.tolist()


def test_benjamini_hochberg_steps_up_and_is_scipys():
    """[.01, .03, .035, .039] against .0125, .025, .0375, .05: the second fails its own
    threshold but the fourth passes, so step-up rejects all four (step-down: one). And
    scipy's ``false_discovery_control`` on 3000 random vectors."""
    from scipy.stats import false_discovery_control
    assert S.benjamini_hochberg(np.array([0.039, 0.01, 0.035, 0.03])).all()
    rng = np.random.default_rng(12)
    for _ in range(3000):
        p = rng.uniform(0, 0.2, int(rng.integers(1, 30))) ** rng.uniform(0.5, 3)
        ref = false_discovery_control(p) <= S.ALPHA
        assert S.benjamini_hochberg(p).tolist() == ref.tolist()


@pytest.mark.parametrize("n, tabulated", [(3, 4.3027), (5, 2.7764), (10, 2.2622)])
def test_the_t_quantile_has_n_minus_one_degrees_of_freedom(n, tabulated):
    """The printed t tables' 0.975 quantiles at df = 2, 4, 9 (df = n gives 3.18, 2.57,
    2.23: the half-width at 3 seeds 26% too narrow)."""
    assert S.t_quantile(n) == pytest.approx(tabulated, abs=5e-5)


def test_t_intervals_are_scipys():
    from scipy import stats as st
    rng = np.random.default_rng(13)
    for n in (3, 4, 5, 7, 10, 30):
        x = rng.normal(3, 2, n)
        y = x + rng.normal(0.5, 1, n)
        iv = S.mean_t(x)
        ref = st.t.interval(0.95, n - 1, loc=x.mean(), scale=st.sem(x))
        assert (iv.lo, iv.hi) == pytest.approx(ref, rel=1e-12, abs=1e-12)
        d = S.paired_t(y, x)
        ci = st.ttest_rel(y, x).confidence_interval(0.95)
        assert (d.lo, d.hi) == pytest.approx((ci.low, ci.high), rel=1e-12, abs=1e-12)
        assert iv.n == d.n == n


def test_the_iqm_trims_a_quarter_on_asymmetric_data():
    """Skewed values, where trimming 10% or 25% (or none) differ: the middle half of
    [0, 0, 0, 0, 1, 2, 10, 100] is [0, 0, 1, 2]."""
    from scipy import stats as st
    x = np.array([[100.0, 0.0], [0.0, 10.0], [1.0, 0.0], [2.0, 0.0]])
    assert S.iqm(x) == 0.75 == st.trim_mean(x.ravel(), 0.25)
    assert S.iqm(x, axis=0).tolist() == st.trim_mean(x, 0.25, axis=0).tolist()
    assert S.iqm_t(x).point == 0.75


def _reference_jackknife(x: np.ndarray, alpha: float = 0.05) -> tuple[float, float, float]:
    """A leave-one-seed-out jackknife-t interval of the pooled 25% trimmed mean, written
    from the textbook: se² = (n - 1) / n * sum((theta_i - mean theta_i)²), t(n - 1)."""
    from scipy import stats as st
    n = x.shape[0]
    point = st.trim_mean(x.ravel(), 0.25)
    loo = np.array([st.trim_mean(np.delete(x, i, axis=0).ravel(), 0.25) for i in range(n)])
    se = np.sqrt((n - 1) / n * np.sum((loo - loo.mean()) ** 2))
    h = st.t.ppf(1 - alpha / 2, n - 1) * se
    return point, point - h, point + h


def test_the_iqm_interval_is_a_reference_jackknife():
    rng = np.random.default_rng(14)
    for n in (3, 4, 5, 8, 10):
        x = rng.gamma(2.0, 3.0, (n, 7)) + rng.normal(0, 2, (n, 1))
        iv = S.iqm_t(x)
        assert tuple(iv) == pytest.approx(_reference_jackknife(x), rel=1e-12, abs=1e-12)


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


def test_the_mdd_scales_the_papers_std_by_its_selection_bias():
    """The std of the best 3 of 5 seeds underestimates sigma (E[s] = 0.61 sigma, from a
    simulation of its own here): a cell's sigma and MDD divide the paper's std by it."""
    rng = np.random.default_rng(15)
    bias = float(S.top_k(rng.standard_normal((400_000, 5)), 3).std(axis=1, ddof=1).mean())
    ours = np.array([1.0, 2.0, 4.0, 3.0, 5.0])
    cell = S.compare_cell(ours, 3.0, 0.8, 5, 3, 3)
    sigma = np.sqrt((4 * ours.var(ddof=1) + 4 * (0.8 / bias) ** 2) / 8)
    assert cell.sigma == pytest.approx(sigma, rel=2e-3)
    assert cell.mdd == pytest.approx(S.null_model(5, 3, 5, 3).mdd_sigma * sigma, rel=2e-3)


def test_a_cells_null_score_is_standard_normal_and_pools():
    """Under the null, each cell's z (its T through the simulated null CDF) is N(0, 1)
    for either selection (T itself is not symmetric under ``all``), so Stouffer over
    independent cells is N(0, 1) too; Stouffer's arithmetic by hand."""
    from scipy import stats as st
    rng = np.random.default_rng(16)
    for k_ours, k_paper in ((3, 3), (5, 5), (None, 3)):
        nm = S.null_model(5, k_ours or 5, 5, k_paper)
        z = []
        for _ in range(3000):
            o, p = rng.normal(0, 1, 5), S.top_k(rng.normal(0, 1, 5), k_paper)
            z.append(S.compare_cell(o, p.mean(), p.std(ddof=1), 5, k_paper, k_ours).z)
        assert st.kstest(z, "norm").pvalue > 0.01, (k_ours, k_paper)
        assert abs(np.mean(z)) < 0.06 and abs(np.std(z) - 1) < 0.05
        assert nm.z(0.0) == pytest.approx(0.0, abs=0.01) or k_ours is None
    zz, p = S.stouffer(np.array([1.0, 2.0, -0.5, np.nan]))
    assert zz == pytest.approx(2.5 / np.sqrt(3)) and p == pytest.approx(2 * st.norm.sf(zz))
    zz, _ = S.stouffer(np.array([1.0, 2.0, -0.5]), rho=0.5)
    assert zz == pytest.approx(2.5 / np.sqrt(3 + 6 * 0.5))


@pytest.mark.parametrize("sigmas, rho", [((1.0,) * 6, 0.0), ((0.5, 1.0, 2.0, 1.0, 3.0), 0.0),
                                         ((1.0,) * 6, 0.4)])
def test_the_pooled_mdd_has_the_power_it_states(sigmas, rho):
    """A shift of the stated pooled MDD shared by a row's cells (each at its own sigma,
    equicorrelated ``rho`` on both sides, as the null draws) is found by Stouffer over the
    cells at Holm's first threshold over 7 rows about 80% of the time (86% at rho 0.4:
    the normal approximation of the pooled Z is on the safe side there)."""
    nm = S.null_model(5, 3, 5, 3)
    s = np.array(sigmas)
    alpha = S.ALPHA / 7
    d = nm.pooled_mdd(s, rho, alpha)
    rng = np.random.default_rng(17)
    m, trials, hits = s.size, 1500, 0
    cov = np.full((m, m), rho) + (1 - rho) * np.eye(m)
    chol = np.linalg.cholesky(cov)
    for _ in range(trials):
        o = (chol @ rng.standard_normal((m, 5))) * s[:, None] - d
        p = S.top_k((chol @ rng.standard_normal((m, 5))) * s[:, None], 3)
        z = [S.compare_cell(o[c], p[c].mean(), p[c].std(ddof=1), 5, 3, 3).z for c in range(m)]
        hits += S.stouffer(np.array(z), rho)[1] < alpha
    assert 0.74 <= hits / trials <= 0.89, (d, hits / trials)


def _identical_models(rng: np.random.Generator, models: int, seeds: int) -> np.ndarray:
    """(seeds x models) per-seed values of identical methods, MetricMM in column 0: a seed
    effect shared by a seed's models (paired streams) and noise per (seed, model)."""
    return rng.normal(0, 1, (seeds, 1)) + rng.normal(0, 0.5, (seeds, models))


def _best_by_point_estimate(y: np.ndarray) -> int:
    """The rule of before: one comparator, the best other by its mean, tested alone."""
    best = 1 + int(np.argmax(y[:, 1:].mean(axis=0)))
    return S.paired_t(y[:, 0], y[:, best]).side()


@pytest.mark.parametrize("models, seeds", [(7, 5), (7, 10), (9, 5), (9, 10)])
def test_each_claims_verdict_keeps_its_nominal_rate_among_identical_models(models, seeds):
    """With every model the same method, "supported" and "contradicted" each come out at
    most 2.5% of the time (2000 experiments: Monte-Carlo error 0.35 points), where picking
    the comparator by its point estimate contradicted 8-11% (asserted too, so the
    simulation can tell the two rules apart)."""
    rng = np.random.default_rng([18, models, seeds])
    trials, sup, con, old = 2000, 0, 0, 0
    for _ in range(trials):
        y = _identical_models(rng, models, seeds)
        v = S.beats_every({j: y[:, 0] - y[:, j] for j in range(1, models)}).verdict
        sup += v == S.SUPPORTED
        con += v == S.CONTRADICTED
        old += _best_by_point_estimate(y) < 0
    assert sup / trials <= 0.025 + 0.007 and con / trials <= 0.025 + 0.007, (sup, con)
    assert old / trials > 0.06


def test_beats_every_is_an_intersection_of_95_intervals_and_holm_over_comparators():
    """Per-seed differences with t = 2.5 at 5 seeds: outside the 90% interval (2.13),
    inside the 95% one (2.78), so inconclusive; t = 3 against each comparator: supported;
    one comparator below is enough to withhold "supported", and "contradicted" needs it
    to pass Holm (one-sided p below 0.025 / comparators at the first step)."""
    base = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    se = base.std(ddof=1) / np.sqrt(5)

    def at(t: float) -> np.ndarray:
        return base + t * se

    assert S.beats_every({"a": at(2.5)}).verdict == S.INCONCLUSIVE
    assert S.beats_every({"a": at(3.0), "b": at(4.0)}).verdict == S.SUPPORTED
    r = S.beats_every({"a": at(3.0), "b": at(-1.0)})
    assert r.verdict == S.INCONCLUSIVE and r.deciding == "b"
    # one-sided p at t = -3.2, df 4: 0.0164, below 0.025 alone, above 0.025 / 2
    assert S.beats_every({"a": at(-3.2)}).verdict == S.CONTRADICTED
    r = S.beats_every({"a": at(-3.2), "b": at(1.0)})
    assert r.verdict == S.INCONCLUSIVE and r.p_worse["a"] == pytest.approx(0.0164, abs=5e-4)
    r = S.beats_every({"a": at(-6.0), "b": at(1.0)})
    assert r.verdict == S.CONTRADICTED and r.deciding == "a" and r.holm == {"a": True,
                                                                           "b": False}
    assert not S.beats_every({"a": at(5.0)[:2]}).intervals["a"].has_ci


def test_a_claims_tables_are_corrected_together_by_holm():
    """A claim tested on k tables says how many stay supported with the k tests corrected
    together (Holm at 2.5% over the tables' intersection-union p): two tables supported at
    p 0.01 and 0.02 each alone, of 13, keep none (0.025 / 13 = 0.0019); one at 1e-4 stays."""
    from types import SimpleNamespace

    from mmbench.report.claims import Claim

    def table(p_above: float, verdict: str):
        iv = S.Interval(1.0, 0.5, 1.5, 4, "t")
        return SimpleNamespace(result=SimpleNamespace(
            verdict=verdict, intervals={"concat": iv}, p_worse={"concat": 1.0 - p_above}))

    weak = [table(0.01, "supported"), table(0.02, "supported")] + [
        table(0.5, "inconclusive") for _ in range(11)]
    c = Claim("flattest", "paper", tests=weak)
    assert c.supported_after_holm() == 0
    assert c.verdict == ("2 supported, 11 inconclusive (of 13 tables; 0 supported after "
                         "Holm over the 13 tables (family-wise 2.5%))")
    strong = Claim("flattest", "paper", tests=[table(1e-4, "supported"), *weak[1:]])
    assert strong.supported_after_holm() == 1
    assert Claim("x", "p", tests=[table(0.01, "supported")]).verdict == "1 supported (of 1 table)"
