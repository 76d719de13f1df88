"""Do the report's 95% intervals cover? Simulated experiments of known truth, before and after.

Each experiment is one severity table: n seeds x 7 levels, a seed effect shared by all the
levels of a seed (``mmbench.coverage.Design``). "after" runs the report's own interval
functions (Student t over seeds for means and paired differences, jackknife-t over whole
seeds for the IQM); "before" re-implements, here only, the intervals the report used until
2026-12-18: percentile bootstraps of per-seed values, the IQM's stratified by level (seeds
resampled independently within each level). "BCa" is scipy's BCa bootstrap over whole seeds
(the index trick), measured and rejected for the IQM.

It ends with the published comparison's false-positive rate for an identical method under
each way of summarising ours against each way the published cells may have been made.

    python bench/coverage.py [--experiments 4000] [--before-experiments 1000]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy import stats as _st

from mmbench import stats as S
from mmbench.coverage import STATISTICS, Design, coverage, monte_carlo_error

REPS = 1000


def _pct(vals: np.ndarray) -> tuple[float, float]:
    lo, hi = np.quantile(vals, [0.025, 0.975])
    return float(lo), float(hi)


def before(y: np.ndarray, d: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The intervals of before, one experiment at a time (they were not vectorised)."""
    rng = np.random.default_rng(7)
    e, n, levels = y.shape
    out = {k: (np.empty(e), np.empty(e)) for k in STATISTICS}
    for i in range(e):
        idx = rng.integers(0, n, size=(REPS, n))
        res = {"mean": _pct(y[i].mean(axis=1)[idx].mean(axis=1)),
               "paired Δ": _pct(d[i][idx].mean(axis=(1, 2))),
               "Δ at last level": _pct(d[i][idx, -1].mean(axis=1))}
        per_level = rng.integers(0, n, size=(REPS, n, levels))
        strat = np.take_along_axis(np.broadcast_to(y[i], (REPS, n, levels)), per_level, axis=1)
        res["IQM"] = _pct(_st.trim_mean(strat.reshape(REPS, -1), 0.25, axis=1))
        for k, (lo, hi) in res.items():
            out[k][0][i], out[k][1][i] = lo, hi
    return out


def bca(y: np.ndarray, d: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """scipy's BCa bootstrap of the IQM resampling whole seeds (rows through an index)."""
    e, n, _ = y.shape
    lo, hi = np.empty(e), np.empty(e)
    rng = np.random.default_rng(11)
    for i in range(e):
        yi = y[i]

        def stat(ix: np.ndarray, axis: int = -1, yi: np.ndarray = yi) -> np.ndarray:
            rows = yi[np.asarray(ix, int)]  # (..., n, L)
            return _st.trim_mean(rows.reshape(*rows.shape[:-2], -1), 0.25, axis=-1)

        r = _st.bootstrap((np.arange(n),), stat, vectorized=True, n_resamples=REPS,
                          method="BCa", rng=rng)
        lo[i], hi[i] = r.confidence_interval
    return {"IQM": (lo, hi)}


def selection_rates(trials: int = 4000) -> None:
    """How often an identical method is flagged (p < 0.05) by ``stats.compare_cell``."""
    rng = np.random.default_rng(6)
    print("\n| ours summarised as | published cells made from | flagged (nominal 5%) |")
    print("|---|---|---|")
    for ours_sel, k_ours, k_paper, made in (("all 5 seeds", None, 5, 3),
                                            ("best 3 of 5 (top3)", 3, 3, 3),
                                            ("all 5 seeds", None, 5, None)):
        paper = S.top_k(rng.normal(0, 1, (trials, 5)), made)
        ours = rng.normal(0, 1, (trials, 5))
        f = np.mean([S.compare_cell(ours[i], paper[i].mean(), paper[i].std(ddof=1), 5,
                                    k_paper, k_ours).p < S.ALPHA for i in range(trials)])
        src = "all 5 seeds" if made is None else f"the best {made} of 5"
        print(f"| {ours_sel} | {src} | {100 * f:.1f}% (MC error "
              f"{100 * monte_carlo_error(f, trials):.1f}) |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiments", type=int, default=4000)
    ap.add_argument("--before-experiments", type=int, default=1000)
    ap.add_argument("--seeds", default="2,3,5,10")
    a = ap.parse_args()
    ns = [int(x) for x in a.seeds.split(",")]
    print(f"nominal 95%; after: {a.experiments} experiments (MC error <= "
          f"{100 * monte_carlo_error(0.95, a.experiments):.1f} pt at 95%), before and BCa: "
          f"{a.before_experiments} ({REPS} resamples each); design {Design()}")
    print("| statistic | n seeds | before | after | after's method |")
    print("|---|---|---|---|---|")
    method = {"mean": "Student t", "IQM": "jackknife-t", "paired Δ": "paired Student t",
              "Δ at last level": "paired Student t"}
    for stat in STATISTICS:
        for n in ns:
            aft = coverage(n, a.experiments)[stat]
            bef = coverage(n, a.before_experiments, seed=1, methods=before)[stat]
            a_txt = (f"no interval (n < {S.MIN_SEEDS})" if np.isnan(aft)
                     else f"{100 * aft:.1f}%")
            print(f"| {stat} | {n} | {100 * bef:.1f}% | {a_txt} | {method[stat]} |")
    for n in ns:
        if n >= S.MIN_SEEDS:
            c = coverage(n, a.before_experiments, seed=2, methods=bca)["IQM"]
            print(f"| IQM, BCa over whole seeds (scipy) | {n} | | {100 * c:.1f}% | rejected |")
    selection_rates()


if __name__ == "__main__":
    main()
