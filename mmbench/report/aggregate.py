"""Aggregates across a report's tables, with rliable's definitions (Agarwal et al., "Deep
RL at the edge of the statistical precipice", 2021): the interquartile mean of normalised
scores, the probability of improvement of one model over another, and performance profiles,
each with a stratified-bootstrap 95% interval over seeds.

Why not the ``rliable`` package itself: rliable 1.2 needs ``arch``, whose 7.2 (the newest)
fails to import under the pandas 3.1 that mmbench locks (a ``deprecate_kwarg`` signature
change), and it would bring seaborn, statsmodels and five more packages for about a hundred
lines of arithmetic. The definitions below are rliable's, and ``tests/test_aggregate.py``
checks them against hand computations and the intervals' coverage on simulated experiments.

A **score** is one run's mean return over one severity table's levels, normalised per table
so that a uniform-random policy is 0 and the best model's mean clean return there is 1:
``(R - random) / (best clean - random)``. The probability of improvement does not depend on
that normalisation (it compares models within a table); the IQM and the profiles do, and say
so. The **tasks** of rliable are here the severity tables (family x mods x persistence x
modality) every compared model was evaluated on, the **runs** a model's seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: bootstrap resamples (rliable's examples use 2,000-50,000); the seed owns the draws
REPS = 2000
BOOTSTRAP_SEED = 0


def iqm(scores: np.ndarray) -> float:
    """rliable's interquartile mean: the mean of the middle 50% of all (run, task) scores
    (25% trimmed from each end, pooled over tasks)."""
    x = np.sort(np.asarray(scores, float).ravel())
    n = x.size
    lo, hi = int(np.floor(0.25 * n)), n - int(np.floor(0.25 * n))
    return float(x[lo:hi].mean())


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y), rliable's definition: over tasks m, the mean of the Mann-Whitney
    statistic P(X_m > Y_m) = (1 / NK) sum_i sum_j S(x_im, y_jm), S = 1 if x > y, 1/2 if
    equal, 0 else; ``x`` (N runs x M tasks), ``y`` (K runs x M tasks)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    diff = x[:, None, :] - y[None, :, :]  # N x K x M
    s = (diff > 0) + 0.5 * (diff == 0)
    return float(s.mean(axis=(0, 1)).mean())


def performance_profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """rliable's run-score distribution: for each threshold tau, the fraction of all
    (run, task) scores above it."""
    x = np.asarray(scores, float).ravel()
    return (x[None, :] > np.asarray(taus, float)[:, None]).mean(axis=1)


def _resample(x: np.ndarray, rng: np.random.Generator, reps: int) -> np.ndarray:
    """``reps`` stratified resamples of ``x`` (runs x tasks): within each task its runs
    drawn with replacement, independently per task (rliable's ``StratifiedBootstrap``).
    Shape reps x runs x tasks."""
    n, m = x.shape
    idx = rng.integers(0, n, size=(reps, n, m))
    return np.take_along_axis(np.broadcast_to(x, (reps, n, m)), idx, axis=1)


@dataclass(frozen=True)
class Estimate:
    point: float
    lo: float
    hi: float
    n: int  # runs (seeds) behind it; for a pair, the fewer of the two


def _percentile(point: float, boot: np.ndarray, n: int) -> Estimate:
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return Estimate(point, float(lo), float(hi), n)


def iqm_interval(scores: np.ndarray, reps: int = REPS, seed: int = BOOTSTRAP_SEED) -> Estimate:
    """The IQM and its 95% percentile interval under the stratified bootstrap."""
    x = np.asarray(scores, float)
    boot = _resample(x, np.random.default_rng(seed), reps)
    flat = np.sort(boot.reshape(reps, -1), axis=1)
    k = int(np.floor(0.25 * flat.shape[1]))
    vals = flat[:, k:flat.shape[1] - k].mean(axis=1)
    return _percentile(iqm(x), vals, x.shape[0])


def improvement_interval(x: np.ndarray, y: np.ndarray, reps: int = REPS,
                         seed: int = BOOTSTRAP_SEED) -> Estimate:
    """P(X > Y) and its 95% percentile interval, both models' runs resampled within each
    task, independently (rliable's pairing of two score matrices)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    rng = np.random.default_rng(seed)
    bx, by = _resample(x, rng, reps), _resample(y, rng, reps)
    diff = bx[:, :, None, :] - by[:, None, :, :]  # reps x N x K x M
    vals = ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(1, 2, 3))
    return _percentile(probability_of_improvement(x, y), vals, min(x.shape[0], y.shape[0]))


def profile_band(scores: np.ndarray, taus: np.ndarray, reps: int = REPS,
                 seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The performance profile at ``taus`` and its pointwise 95% percentile band."""
    x = np.asarray(scores, float)
    boot = _resample(x, np.random.default_rng(seed), reps).reshape(reps, -1)
    prof = (boot[:, None, :] > np.asarray(taus, float)[None, :, None]).mean(axis=2)
    lo, hi = np.percentile(prof, [2.5, 97.5], axis=0)
    return performance_profile(x, taus), lo, hi


def score_matrices(tables: list, models: list[str], floors: dict[str, float]
                   ) -> tuple[dict[str, np.ndarray], list[str]]:
    """Each model's scores, seeds x tables, over the severity tables every model has a
    clean level and all its seeds' values in (``floors``: the random policy's return per
    task); and those tables' labels. A model's rows are the seeds it has in all of them."""
    kept, per_table = [], []
    for t in tables:
        floor = floors.get(str(t.key.get("task")))
        if t.kind != "severity" or 0.0 not in t.columns or floor is None:
            continue
        if not set(models) <= set(t.per_seed.index.get_level_values("model")):
            continue
        best = max(float(t.mean.loc[m, 0.0]) for m in models)
        if not np.isfinite(best) or best <= floor:
            continue
        means = {m: t.per_seed.loc[m].mean(axis=1) for m in models}  # seed -> mean over levels
        if any(v.isna().any() for v in means.values()):
            continue
        kept.append(t.label)
        per_table.append({m: (v - floor) / (best - floor) for m, v in means.items()})
    out = {}
    for m in models:
        if not per_table:
            out[m] = np.empty((0, 0))
            continue
        seeds = sorted(set.intersection(*(set(p[m].index) for p in per_table)))
        out[m] = np.array([[float(p[m][s]) for p in per_table] for s in seeds])
    return out, kept


# -- the report's section ---------------------------------------------------------------------
#: fewest seeds per model for an aggregate (below it a bootstrap over seeds says nothing)
MIN_SEEDS = 3
#: thresholds of the performance profiles (normalised score)
TAUS = np.linspace(0.0, 1.2, 25)


@dataclass
class Aggregates:
    models: list[str]
    tables: list[str]  # the severity tables pooled (rliable's tasks)
    iqm: dict[str, Estimate]
    improvement: dict[str, Estimate]  # P(MetricMM > X) per other model X
    scores: dict[str, np.ndarray]


def aggregates(tables: list, models: list[str], ours: str, floors: dict[str, float]
               ) -> Aggregates | None:
    """The section's numbers, or None when fewer than two models have ``MIN_SEEDS`` seeds
    in the tables they share (no severity table with a clean level pooled, no section)."""
    scores, kept = score_matrices(tables, models, floors)
    models = [m for m in models if scores[m].shape[0] >= MIN_SEEDS and scores[m].shape[1]]
    if len(models) < 2 or not kept:
        return None
    if len(models) < len(scores):  # a model dropped: the tables are re-picked without it
        scores, kept = score_matrices(tables, models, floors)
    iq = {m: iqm_interval(scores[m]) for m in models}
    poi = ({m: improvement_interval(scores[ours], scores[m]) for m in models if m != ours}
           if ours in models else {})
    return Aggregates(models, kept, iq, poi, scores)


NOTE = ("Across the {k} severity tables every model below was evaluated on (rliable's "
        "definitions; `mmbench.report.aggregate`): a score is a seed's mean return over a "
        "table's levels, normalised so that a uniform-random policy is 0 and the best "
        "model's mean clean return in that table is 1. IQM: the mean of the middle 50% of "
        "all (seed, table) scores. P(MetricMM > X): over tables, the probability that a "
        "MetricMM seed scores above a seed of X (ties a half). 95% intervals: percentile, "
        "stratified bootstrap over seeds within each table ({reps} resamples, seed {seed}); "
        "checked for coverage in tests/test_aggregate.py (90-96% at 5-10 seeds). n: seeds.")


def _iv(e: Estimate, digits: int = 2) -> str:
    return f"{e.point:.{digits}f} [{e.lo:.{digits}f}, {e.hi:.{digits}f}]"


def _rows(a: Aggregates, name) -> list[list[str]]:
    return [[name(m), str(a.iqm[m].n), _iv(a.iqm[m]),
             _iv(a.improvement[m]) if m in a.improvement else "—"] for m in a.models]


HEAD = ["Model", "n", "IQM [95% CI]", "P(MetricMM > model) [95% CI]"]


def markdown(a: Aggregates) -> str:
    from mmbench.report.names import display
    from mmbench.report.tables import md
    lines = ["## Aggregates across tables", "",
             NOTE.format(k=len(a.tables), reps=REPS, seed=BOOTSTRAP_SEED), "",
             "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
    # numbers are ours; the model's name may come from another lab's results: escaped
    lines += ["| " + " | ".join([md(row[0]), *row[1:]]) + " |" for row in _rows(a, display)]
    return "\n".join(lines) + "\n"


def latex(a: Aggregates) -> str:
    from mmbench.report.names import display
    from mmbench.report.tables import tex
    head = " & ".join(tex(h) for h in HEAD) + r" \\"
    body = "\n".join(" & ".join(tex(c) for c in row) + r" \\"
                     for row in _rows(a, lambda m: display(m)))
    return ("\\subsection*{Aggregates across tables}\n"
            + tex(NOTE.format(k=len(a.tables), reps=REPS, seed=BOOTSTRAP_SEED)) + "\n\n"
            "\\begin{tabular}{lrll}\n\\toprule\n" + head + "\n\\midrule\n" + body
            + "\n\\bottomrule\n\\end{tabular}\n")


def html(a: Aggregates, figure: str | None = None) -> str:
    """The section as HTML (every cell escaped); ``figure``: a data URI of the profiles."""
    from html import escape

    from mmbench.report.names import display
    rows = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>"
                   for row in _rows(a, display))
    img = (f'<figure><img src="{escape(figure)}" alt="performance profiles"></figure>'
           if figure else "")
    return (f'<section id="aggregates"><h2>Aggregates across tables</h2><p>'
            f"{escape(NOTE.format(k=len(a.tables), reps=REPS, seed=BOOTSTRAP_SEED))}</p>"
            "<table><thead><tr>" + "".join(f"<th>{escape(h)}</th>" for h in HEAD)
            + f"</tr></thead><tbody>{rows}</tbody></table>{img}</section>")


def profile_figure(a: Aggregates, path) -> None:
    """Performance profiles with their 95% bands, one curve per model (PNG at ``path``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mmbench.report.names import display
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for m in a.models:
        prof, lo, hi = profile_band(a.scores[m], TAUS)
        ax.plot(TAUS, prof, label=f"{display(m)} (n = {a.scores[m].shape[0]})")
        ax.fill_between(TAUS, lo, hi, alpha=0.15)
    ax.set_xlabel("normalised score τ")
    ax.set_ylabel("fraction of (seed, table) scores > τ")
    ax.set_title(f"Performance profiles over {len(a.tables)} tables")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
