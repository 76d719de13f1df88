"""Simulated experiments of known truth, to check that the report's intervals cover.

An experiment is what one severity table sees: ``n`` seeds x ``L`` levels of per-seed mean
returns, where each seed is one trained agent and so shifts *all* its levels together:

    y[s, l] = mu[l] + b[s] + e[s, l],   b ~ N(0, seed_sd²),  e ~ N(0, level_sd²)

and a paired difference to MetricMM of the same shape, d[s, l] = delta[l] + c[s] + u[s, l].
The truths are known: the mean of ``mu``, the IQM of the pooled population (the
mixture of the levels' normals, integrated numerically), the mean of ``delta`` and its
last value. ``coverage`` runs the report's own interval functions (``mmbench.stats``) on a
batch of such experiments and counts how often each covers its truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

from mmbench import stats as S

STATISTICS = ("mean", "IQM", "paired Δ", "Δ at last level")


@dataclass(frozen=True)
class Design:
    mu: tuple[float, ...] = (0.0, -0.1, -0.3, -0.8, -1.5, -2.2, -3.0)  # a severity curve
    delta: tuple[float, ...] = (0.0, -0.2, -0.4, -0.9, -1.3, -1.8, -2.5)
    seed_sd: float = 1.0  # the seed effect, shared by all levels of a seed
    level_sd: float = 0.6  # what varies from level to level within a seed

    @property
    def true_iqm(self) -> float:
        """IQM of the pooled population: the mean of the mixture between its quartiles."""
        mu = np.asarray(self.mu)
        tau = float(np.hypot(self.seed_sd, self.level_sd))
        x = np.linspace(mu.min() - 9 * tau, mu.max() + 9 * tau, 400_001)
        pdf = _st.norm.pdf((x[:, None] - mu) / tau).mean(axis=1) / tau
        cdf = np.cumsum(pdf) * (x[1] - x[0])
        mid = (cdf >= 0.25) & (cdf <= 0.75)
        return float(np.sum(x[mid] * pdf[mid]) * (x[1] - x[0]) / 0.5)

    def truths(self) -> dict[str, float]:
        return {"mean": float(np.mean(self.mu)), "IQM": self.true_iqm,
                "paired Δ": float(np.mean(self.delta)), "Δ at last level": self.delta[-1]}

    def draw(self, rng: np.random.Generator, experiments: int, n: int
             ) -> tuple[np.ndarray, np.ndarray]:
        """(experiments, n, L) scores of one model and paired differences to another."""
        shape = (experiments, n, len(self.mu))

        def one(centre: tuple[float, ...]) -> np.ndarray:
            return (np.asarray(centre) + rng.normal(0, self.seed_sd, shape[:2] + (1,))
                    + rng.normal(0, self.level_sd, shape))

        return one(self.mu), one(self.delta)


def intervals(y: np.ndarray, d: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(lo, hi) per experiment of each statistic, by the report's methods."""
    lo_m, hi_m, _ = S.t_batch(y.mean(axis=-1))
    lo_q, hi_q, _ = S.iqm_t_batch(y)
    lo_d, hi_d, _ = S.t_batch(d.mean(axis=-1))
    lo_l, hi_l, _ = S.t_batch(d[..., -1])
    return {"mean": (lo_m, hi_m), "IQM": (lo_q, hi_q), "paired Δ": (lo_d, hi_d),
            "Δ at last level": (lo_l, hi_l)}


def coverage(n: int, experiments: int = 4000, seed: int = 0, design: Design | None = None,
             methods=intervals) -> dict[str, float]:
    """Fraction of ``experiments`` whose nominal 95% interval holds the truth, per statistic
    (NaN when the method gives no interval at this ``n``)."""
    design = design or Design()
    rng = np.random.default_rng([seed, n])
    y, d = design.draw(rng, experiments, n)
    truth = design.truths()
    out = {}
    for name, (lo, hi) in methods(y, d).items():
        lo, hi = np.asarray(lo), np.asarray(hi)
        out[name] = float("nan") if np.isnan(lo).all() else float(
            np.mean((lo <= truth[name]) & (truth[name] <= hi)))
    return out


def monte_carlo_error(p: float, experiments: int) -> float:
    """Standard error of a simulated coverage ``p`` from ``experiments`` draws."""
    return float(np.sqrt(p * (1 - p) / experiments))


# -- a synthetic world built from the published numbers ----------------------------------------

#: E[mean of the best 3 of 5 standard normals]
TOP3_MEAN = float(np.mean(S.top_k(np.random.default_rng(9).standard_normal((200_000, 5)), 3)))


def true_sigma(published_std: float) -> float:
    """The seed-to-seed sigma a published best-3-of-5 std implies."""
    return max(float(published_std), 1e-3) / S.null_model(5, 3, 5, 3).sd_bias_paper


def published_world(pub, shift: float = 0.0, target: tuple[str, str] | None = None,
                    seeds: int = 5, rng_seed: int = 0):
    """Result rows drawn from the truths behind published cells ``pub`` (a frame as
    ``report.published.published()`` gives): per cell ``seeds`` seeds ~ N(mu, sigma), with
    sigma from the published std and mu such that the best 3 of 5 average to the published
    mean, as the authors' summary implies; ``shift`` added to ``target`` = (table, model)."""
    import pandas as pd

    rng = np.random.default_rng(rng_seed)
    n = len(pub)
    sigma = np.array([true_sigma(sd) for sd in pub["std"]], dtype=float)
    # one draw of (n, seeds): the same numbers, in the same order, as a draw per cell
    x = (pub["mean"].to_numpy(float) - TOP3_MEAN * sigma)[:, None] \
        + sigma[:, None] * rng.standard_normal((n, seeds))
    if target is not None:
        hit = ((pub["table"] == target[0]) & (pub["model"] == target[1])).to_numpy()
        x[hit] += shift
    cell = np.repeat(np.arange(n), seeds)
    col = {c: pub[c].to_numpy()[cell] for c in ("task", "model", "corruption", "mods",
                                                "level", "modality")}
    return pd.DataFrame({
        "task": col["task"], "variant": "", "model": col["model"],
        "seed": np.tile(np.arange(seeds), n), "checkpoint": "best",
        "corruption": col["corruption"], "mods": col["mods"], "persist": 1,
        "level": col["level"], "episode": 0, "return": x.reshape(-1),
        "modality": col["modality"]})


def redraw_published(pub, rng: np.random.Generator):
    """The published cells re-drawn from their truths (5 seeds, best 3 kept), so that both
    sides of a comparison are random, as its null distribution assumes."""
    paper = pub.copy()
    sig = paper["std"].map(true_sigma).to_numpy()
    draws = S.top_k((paper["mean"].to_numpy() - TOP3_MEAN * sig)[:, None]
                    + sig[:, None] * rng.standard_normal((len(paper), 5)), 3)
    paper["mean"], paper["std"] = draws.mean(axis=1), draws.std(axis=1, ddof=1)
    return paper
