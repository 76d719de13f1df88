import pandas as pd

from mmbench.report import build_tables, render


def _df():
    rows = []
    # two models, two seeds, two levels, two episodes
    vals = {("concat", 0, 0.0): [-200, -220], ("concat", 1, 0.0): [-180, -200],
            ("concat", 0, 0.5): [-900, -1100], ("concat", 1, 0.5): [-700, -700],
            ("metricmm", 0, 0.0): [-210, -210], ("metricmm", 1, 0.0): [-190, -230],
            ("metricmm", 0, 0.5): [-300, -300], ("metricmm", 1, 0.5): [-400, -400]}
    for (m, s, lv), rets in vals.items():
        for e, r in enumerate(rets):
            rows.append({"task": "pendulum-av", "variant": "", "model": m, "seed": s,
                         "checkpoint": "best", "corruption": "gaussian", "mods": 1,
                         "persist": 1, "level": lv, "episode": e, "return": float(r)})
    return pd.DataFrame(rows)


GOLDEN_MD = """\
**Table: pendulum-av_gaussian_1mods.** Return on pendulum-av under gaussian corruptions \
applied to 1 modality at a time, for increasing per-step corruption probabilities. Mean ± std \
over 2 seeds of the per-seed mean return over 2 episodes (best checkpoint); best mean in bold.

| Model | 0 | 0.5 |
|---|---|---|
| ConCat | **-200.00 ± 14.14** | -850.00 ± 212.13 |
| MetricMM | -210.00 ± 0.00 | **-350.00 ± 70.71** |
"""

CAPTION_TEX = (r"Return on pendulum-av under gaussian corruptions applied to 1 modality at a "
               r"time, for increasing per-step corruption probabilities. Mean $\pm$ std over 2 "
               r"seeds of the per-seed mean return over 2 episodes (best checkpoint); best mean "
               r"in bold.")
GOLDEN_TEX = r"""\begin{table}[t]
\centering
\small
\caption{CAPTION}
\label{tab:pendulum-av_gaussian_1mods}
\begin{tabular}{lcc}
\toprule
Model & 0 & 0.5 \\
\midrule
ConCat & \textbf{-200.00} $\pm$ \textbf{14.14} & -850.00 $\pm$ 212.13 \\
\midrule
MetricMM & -210.00 $\pm$ 0.00 & \textbf{-350.00} $\pm$ \textbf{70.71} \\
\bottomrule
\end{tabular}
\end{table}
""".replace("CAPTION", CAPTION_TEX)


def test_markdown_golden():
    assert render(_df(), "markdown") == GOLDEN_MD


def test_latex_golden():
    assert render(_df(), "latex") == GOLDEN_TEX


def test_per_seed_mean_then_std_over_seeds():
    (t,) = build_tables(_df())
    # concat @0.5: seed means -1000 and -700 -> mean -850, sample std 212.13
    assert t.mean.loc["concat", 0.5] == -850.0
    assert round(t.std.loc["concat", 0.5], 2) == 212.13


def test_one_table_per_task_corruption_mods():
    df = _df()
    df2 = df.copy()
    df2["mods"] = 2
    df3 = df.copy()
    df3["corruption"] = "failure"
    assert len(build_tables(pd.concat([df, df2, df3]))) == 3
