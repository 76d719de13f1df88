"""Named planted bugs: realistic mistakes once missed by the tests (issue 40), each planted
alone in a scratch copy of the repository and run against the tests that cover it.

    python scripts/planted.py [NAME ...]      # all by default; scripts/mutate.sh planted

A bug is *killed* when its covering tests fail with it planted. Before planting, the same
tests are run on the unplanted copy, which must pass (else the table says nothing). The
scratch copy is ``.mutation/planted/``; the working tree is never edited. Prints one
Markdown row per bug and exits 1 when one survives that is not marked equivalent.
``docs/mutation.md`` lists them.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / ".mutation" / "planted"


@dataclass(frozen=True)
class Bug:
    name: str
    file: str
    old: str  # must occur exactly once in ``file``
    new: str
    tests: tuple[str, ...]  # pytest node ids or files that must go red
    what: str
    #: no input can tell it from the code (the reason in ``what``): green planted is right
    equivalent: bool = False


BUGS = [
    Bug("t-df-n", "mmbench/stats.py", "_sp.stdtrit(n - 1, 1 - alpha / 2)",
        "_sp.stdtrit(n, 1 - alpha / 2)",
        ("tests/test_stats.py::test_the_t_quantile_has_n_minus_one_degrees_of_freedom",),
        "t quantile with df = n instead of n - 1"),
    Bug("bh-step-down", "mmbench/stats.py",
        "reject[order[: np.flatnonzero(ok).max() + 1]] = True",
        "reject[order[: int(np.argmin(ok)) if not ok.all() else ok.size]] = True",
        ("tests/test_stats.py::test_benjamini_hochberg_steps_up_and_is_scipys",),
        "Benjamini-Hochberg as step-down (stops at the first failure)"),
    Bug("holm-bonferroni", "mmbench/stats.py", "if p[i] > alpha / (p.size - rank):",
        "if p[i] > alpha / p.size:",
        ("tests/test_stats.py::test_holm_steps_down_where_bonferroni_stops",),
        "Holm replaced by Bonferroni"),
    Bug("iqm-trim-10", "mmbench/stats.py", "        return float(_trim_mean(x.ravel()))",
        "        from scipy import stats as _st\n"
        "        return float(_st.trim_mean(x.ravel(), 0.1))",
        ("tests/test_stats.py::test_the_iqm_trims_a_quarter_on_asymmetric_data",),
        "iqm(axis=None) trims 10%"),
    Bug("jackknife-factor", "mmbench/stats.py",
        "se = np.sqrt((n - 1) / n * ((loo - loo.mean(-1, keepdims=True)) ** 2).sum(-1))",
        "se = np.sqrt(((loo - loo.mean(-1, keepdims=True)) ** 2).sum(-1))",
        ("tests/test_stats.py::test_the_iqm_interval_is_a_reference_jackknife",),
        "the jackknife's (n - 1) / n factor dropped"),
    Bug("mdd-no-selection-bias", "mmbench/stats.py",
        "s_paper = paper_std / nm.sd_bias_paper", "s_paper = paper_std",
        ("tests/test_stats.py::test_the_mdd_scales_the_papers_std_by_its_selection_bias",),
        "MDD without the top-3 selection correction"),
    Bug("published-our-std", "mmbench/report/published.py",
        "S.compare_cell(x, r.mean, r.std, PAPER_SEEDS, k_paper, k_ours)",
        "S.compare_cell(x, r.mean, float(sel.std(ddof=1)), PAPER_SEEDS, k_paper, k_ours)",
        ("tests/test_report.py::test_the_comparison_uses_the_papers_std_not_ours",),
        "the published comparison uses our std in place of the paper's"),
    Bug("spearman-pearson", "mmbench/probe.py",
        "rho = float(stats.spearmanr(g, np.round(d / d.max(), 9)).statistic)",
        "rho = float(stats.pearsonr(g, np.round(d / d.max(), 9)).statistic)",
        ("tests/test_planted_bugs.py::test_spearman_ranks_a_monotone_nonlinear_latent",),
        '"Spearman" computed as Pearson on unranked values'),
    Bug("claims-90", "mmbench/report/claims.py", "ALPHA = S.ALPHA", "ALPHA = 0.10",
        ("tests/test_report.py::test_the_claims_intervals_are_95_percent",),
        "claims' interval at 90%"),
    Bug("claims-best-by-point", "mmbench/stats.py",
        "    if all(iv.has_ci and iv.lo > 0 for iv in ivs.values()):",
        "    best = min(keys, key=lambda k: ivs[k].point)\n"
        "    if ivs[best].side() < 0:\n"
        "        return Verdict(CONTRADICTED, ivs, p, rej, best)\n"
        "    if all(iv.has_ci and iv.lo > 0 for iv in ivs.values()):",
        ("tests/test_stats.py::test_each_claims_verdict_keeps_its_nominal_rate_among_"
         "identical_models",),
        "contradicted by the comparator that looks best, tested alone (the rule of before)"),
    Bug("claims-holm-5pct", "mmbench/stats.py",
        "holm(np.array([p[k] for k in keys]), alpha / 2)",
        "holm(np.array([p[k] for k in keys]), alpha)",
        ("tests/test_stats.py::test_beats_every_is_an_intersection_of_95_intervals_and_holm_"
         "over_comparators",),
        "contradicted at one-sided 5% instead of 2.5%"),
    Bug("p-fixed-3", "mmbench/report/published.py",
        'return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"', 'return f"{p:.3f}"',
        ("tests/test_report.py::test_p_below_a_thousandth_prints_in_scientific_notation",),
        'p < 0.001 printed as "0.000"'),
    Bug("no-row-test", "mmbench/report/published.py",
        'c["row_differs"] = [bool(reject.get(k, False)) for k in key]',
        'c["row_differs"] = [False for k in key]',
        ("tests/test_report.py::test_a_shift_across_one_table_is_found_by_the_row_test_at_its_"
         "stated_power",),
        "no pooled row test (cells one by one only)"),
    Bug("paired-n-own-n", "mmbench/report/tables.py",
        'return text if text == "–" else f"{text} (paired n = {iv.n})"', "return text",
        ("tests/test_report.py::test_the_statistics_table_states_n_sign_and_paired_n",),
        "Δ without its paired n"),
    Bug("not-learned-comparator", "mmbench/report/claims.py",
        "if m != OURS and m in st and st[m].learned is not False",
        "if m != OURS and m in st",
        ("tests/test_report.py::test_a_model_not_above_random_is_not_learned_and_no_"
         "comparator",),
        "a model below random stays a claims comparator"),
    Bug("eval-seed-train-seed", "mmbench/evaluate.py",
        "played = run(agent, groups, self.eval_seed, on_episode=self.on_episode)",
        "played = run(agent, groups, self.eval_seed + self.cfg.seed, "
        "on_episode=self.on_episode)",
        ("tests/test_planted_bugs.py::test_runs_of_different_training_seeds_meet_the_same_"
         "episodes",),
        "the Evaluator's episode seed mixes in the training seed (levels together)"),
    Bug("eval-seed-train-seed-level", "mmbench/evaluate.py",
        "played = run_episodes(agent, envs, cell.episodes, self.eval_seed,",
        "played = run_episodes(agent, envs, cell.episodes, self.eval_seed + self.cfg.seed,",
        ("tests/test_planted_bugs.py::test_runs_of_different_training_seeds_meet_the_same_"
         "episodes",),
        "the Evaluator's episode seed mixes in the training seed (a level at a time)"),
    Bug("null-unseeded", "mmbench/stats.py",
        "rng = np.random.default_rng(20261218 + 1009 * n_ours + 101 * k_ours + 11 * n_paper "
        "+ k_paper)", "rng = np.random.default_rng()",
        ("tests/test_report.py::test_the_report_is_deterministic",),
        "the published comparison's null simulated from an unseeded generator"),
    Bug("cost-one-q", "mmbench/train.py",
        '"critic": count_parameters(self.agent.critic)}',
        '"critic": count_parameters(self.agent.critic.q1)}',
        ("tests/test_cost.py::test_the_recorded_parameter_counts_are_the_networks_widths",),
        "the recorded critic count is one Q network of the two"),
    Bug("nan-one-key", "mmbench/config.py",
        "if t is float and isinstance(value, float) and not math.isfinite(value):",
        "if t is float and isinstance(value, float) and not math.isfinite(value) \\\n"
        "            and key != \"corruption.gaussian.mean_vector\":",
        ("tests/test_values.py::test_every_numeric_key_refuses_nan_and_an_integer_of_10_to_"
         "the_30",),
        "one key (corruption.gaussian.mean_vector) lets NaN through"),
    Bug("suite-params-stale", "mmbench/suite/units.py",
        "and {json.loads(p) == params for p in set(d[\"corruption_params\"])} == {True})",
        ")",
        ("tests/test_planted_bugs.py::test_a_changed_corruption_parameter_makes_the_cell_"
         "stale",),
        "a cell's staleness ignores its corruption parameters (kept stale by the config "
        "hash, which holds the corruption overrides: equivalent)", equivalent=True),
]


def _pytest(tests: tuple[str, ...]) -> tuple[int, float]:
    t0 = time.time()
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-x", "-q",
                        *tests], cwd=WORK, capture_output=True, text=True)
    return r.returncode, time.time() - t0


def main(names: list[str]) -> int:
    known = {b.name: b for b in BUGS}
    bad = [n for n in names if n not in known]
    if bad:
        print(f"planted: unknown bug '{bad[0]}'; valid: {', '.join(known)}", file=sys.stderr)
        return 2
    chosen = [known[n] for n in names] if names else BUGS
    shutil.rmtree(WORK, ignore_errors=True)
    WORK.mkdir(parents=True)
    for part in ("mmbench", "tests", "pyproject.toml", "suites"):
        src = ROOT / part
        (shutil.copytree if src.is_dir() else shutil.copy2)(
            src, WORK / part, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                 if src.is_dir() else {}))
    where = subprocess.run([sys.executable, "-c", "import mmbench; print(mmbench.__file__)"],
                           cwd=WORK, capture_output=True, text=True).stdout.strip()
    if not where.startswith(str(WORK)):
        print(f"planted: the scratch copy imports mmbench from {where}", file=sys.stderr)
        return 1
    print("| bug | where | covering test | unplanted | planted |")
    print("|---|---|---|---|---|")
    survived = 0
    for b in chosen:
        path = WORK / b.file
        text = path.read_text()
        if text.count(b.old) != 1:
            print(f"| {b.name} | {b.file} | – | – | not planted: the line changed |")
            survived += 1
            continue
        rc0, _ = _pytest(b.tests)
        path.write_text(text.replace(b.old, b.new))
        try:
            rc1, s = _pytest(b.tests)
        finally:
            path.write_text(text)
        killed = rc0 == 0 and rc1 != 0
        survived += not killed and not (b.equivalent and rc0 == 0)
        planted = ("red (killed)" if rc1 != 0 else "green (equivalent)" if b.equivalent
                   else "green (SURVIVED)")
        print(f"| {b.name}: {b.what} | {b.file} | {' '.join(b.tests)} | "
              f"{'green' if rc0 == 0 else f'RED ({rc0})'} | {planted}, {s:.0f} s |",
              flush=True)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
