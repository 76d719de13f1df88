"""How often do the claims' verdicts fire when every model is the same method?

``--models`` identical models (MetricMM and the others), ``--seeds`` seeds each, a seed
effect shared by all models of a seed (the paired evaluation streams) and noise per (seed,
model); ``--experiments`` experiments. Two rules on the same draws:

* before: the comparator is the other model that is best by its point estimate, and its
  95% paired t interval alone decides (above 0: supported, below: contradicted);
* now (``stats.beats_every``): supported when every comparator's interval is above 0
  (intersection-union), contradicted when some comparator beats MetricMM after Holm over
  the comparators at 2.5% one-sided.

Each verdict's nominal rate under this null is at most 2.5%.

    python bench/claims_null.py [--models 7 9] [--seeds 5 10] [--experiments 4000]
"""

from __future__ import annotations

import argparse

import numpy as np

from mmbench import stats as S


def draw(rng: np.random.Generator, models: int, seeds: int) -> np.ndarray:
    """(seeds x models) per-seed values of identical models, MetricMM in column 0."""
    return rng.normal(0, 1, (seeds, 1)) + rng.normal(0, 0.5, (seeds, models))


def old_rule(y: np.ndarray) -> str:
    best = 1 + int(np.argmax(y[:, 1:].mean(axis=0)))
    side = S.paired_t(y[:, 0], y[:, best]).side()
    return S.SUPPORTED if side > 0 else S.CONTRADICTED if side < 0 else S.INCONCLUSIVE


def new_rule(y: np.ndarray) -> str:
    return S.beats_every({j: y[:, 0] - y[:, j] for j in range(1, y.shape[1])}).verdict


def rates(models: int, seeds: int, experiments: int, seed: int = 0) -> dict[str, dict]:
    rng = np.random.default_rng([seed, models, seeds])
    out = {"before": {S.SUPPORTED: 0, S.CONTRADICTED: 0},
           "now": {S.SUPPORTED: 0, S.CONTRADICTED: 0}}
    for _ in range(experiments):
        y = draw(rng, models, seeds)
        for name, rule in (("before", old_rule), ("now", new_rule)):
            v = rule(y)
            if v in out[name]:
                out[name][v] += 1
    return {k: {v: c / experiments for v, c in d.items()} for k, d in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=int, nargs="+", default=[7, 9])
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--experiments", type=int, default=4000)
    a = ap.parse_args()
    print(f"{a.experiments} experiments per row; nominal rate of each verdict <= 2.5% "
          f"(Monte-Carlo error at 2.5%: {100 * np.sqrt(0.025 * 0.975 / a.experiments):.2f} "
          "points)\n")
    print("| models | seeds | supported before | contradicted before | supported now | "
          "contradicted now |")
    print("|---|---|---|---|---|---|")
    for m in a.models:
        for n in a.seeds:
            r = rates(m, n, a.experiments)
            print(f"| {m} | {n} | {100 * r['before'][S.SUPPORTED]:.2f}% | "
                  f"{100 * r['before'][S.CONTRADICTED]:.2f}% | "
                  f"{100 * r['now'][S.SUPPORTED]:.2f}% | "
                  f"{100 * r['now'][S.CONTRADICTED]:.2f}% |")


if __name__ == "__main__":
    main()
