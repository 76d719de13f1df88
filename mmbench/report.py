"""``mmbench report``: the paper's tables from the results store.

One table per (task, variant, corruption, mods, persist, checkpoint): rows = models,
columns = levels, cells ``mean ± std`` over seeds of the per-seed mean return (all
seeds, never a best-of), the best mean of each column in bold.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

#: the paper's row order: baselines, then MetricMM and its ablations below a rule
BASELINE_ORDER = ["linearcomb", "concat", "curl", "gmc", "amdf", "coral"]
OURS_ORDER = ["metricmm", "metricmm-noinv", "metricmm-nometric"]
DISPLAY = {"linearcomb": "LinearComb", "concat": "ConCat", "curl": "CURL", "gmc": "GMC",
           "amdf": "AMDF", "coral": "CORAL", "metricmm": "MetricMM",
           "metricmm-noinv": "MetricMM w/o L_inv", "metricmm-nometric": "MetricMM w/o L+/L-"}
KEYS = ["task", "variant", "corruption", "mods", "persist", "checkpoint"]
FORMATS = ("markdown", "latex")


@dataclass
class Table:
    key: dict[str, object]
    levels: list[float]
    models: list[str]
    mean: pd.DataFrame  # models x levels
    std: pd.DataFrame
    seeds: pd.DataFrame  # number of seeds per cell
    episodes: int

    @property
    def caption(self) -> str:
        k = self.key
        mods = f"{k['mods']} modality" + ("" if k["mods"] == 1 else "ies")
        mods = mods.replace("modalityies", "modalities")
        task = k["task"] + (f" ({k['variant']})" if k["variant"] else "")
        persist = f", each fault persisting {k['persist']} steps" if k["persist"] != 1 else ""
        n = int(self.seeds.max().max())
        return (f"Return on {task} under {k['corruption']} corruptions applied to {mods} at a "
                f"time{persist}, for increasing per-step corruption probabilities. Mean ± std "
                f"over {n} seed{'s' if n != 1 else ''} of the per-seed mean return over "
                f"{self.episodes} episodes ({k['checkpoint']} checkpoint); best mean in bold.")

    @property
    def label(self) -> str:
        k = self.key
        parts = [str(k["task"]).replace("/", "_"), str(k["variant"]), str(k["corruption"]),
                 f"{k['mods']}mods"]
        if k["persist"] != 1:
            parts.append(f"k{k['persist']}")
        return "_".join(p for p in parts if p).lower()


def _order(models: list[str]) -> list[str]:
    known = BASELINE_ORDER + OURS_ORDER
    return [m for m in known if m in models] + sorted(m for m in models if m not in known)


def _natural(key: tuple) -> tuple:
    """Sort keys with their digits as numbers: variant sigma5 before sigma10."""
    return tuple(tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(k)))
                 for k in key)


def build_tables(df: pd.DataFrame) -> list[Table]:
    df = df.copy()
    df["variant"] = df["variant"].fillna("")
    tables = []
    groups = sorted(df.groupby(KEYS), key=lambda kv: _natural(kv[0]))
    for key, g in groups:
        per_seed = g.groupby(["model", "seed", "level"])["return"].mean().reset_index()
        agg = per_seed.groupby(["model", "level"])["return"].agg(["mean", "std", "count"])
        models = _order(sorted(g["model"].unique()))
        levels = sorted(g["level"].unique())
        mean = agg["mean"].unstack("level").reindex(index=models, columns=levels)
        std = agg["std"].fillna(0.0).unstack("level").reindex(index=models, columns=levels)
        seeds = agg["count"].unstack("level").reindex(index=models, columns=levels)
        episodes = int(g.groupby(["model", "seed", "level"]).size().max())
        tables.append(Table(dict(zip(KEYS, key, strict=True)), levels, models, mean, std,
                            seeds, episodes))
    return tables


def _fmt(x: float) -> str:
    return "–" if pd.isna(x) else f"{x:.2f}"


def _is_best(t: Table, m: str, lv: float) -> bool:
    col = t.mean[lv]
    return not pd.isna(t.mean.loc[m, lv]) and t.mean.loc[m, lv] >= col.max() - 1e-12


def _level(lv: float) -> str:
    return f"{lv:g}"


def to_markdown(t: Table) -> str:
    head = "| Model | " + " | ".join(_level(lv) for lv in t.levels) + " |"
    sep = "|---|" + "---|" * len(t.levels)
    lines = [f"**Table: {t.label}.** {t.caption}", "", head, sep]
    for m in t.models:
        cells = []
        for lv in t.levels:
            c = f"{_fmt(t.mean.loc[m, lv])} ± {_fmt(t.std.loc[m, lv])}"
            cells.append(f"**{c}**" if _is_best(t, m, lv) else c)
        lines.append(f"| {DISPLAY.get(m, m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _tex(s: str) -> str:
    return (s.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%")
            .replace("&", "\\&").replace("#", "\\#").replace("±", "$\\pm$"))


def to_latex(t: Table) -> str:
    cols = "l" + "c" * len(t.levels)
    lines = ["\\begin{table}[t]", "\\centering", "\\small",
             f"\\caption{{{_tex(t.caption)}}}", f"\\label{{tab:{t.label}}}",
             f"\\begin{{tabular}}{{{cols}}}", "\\toprule",
             "Model & " + " & ".join(_level(lv) for lv in t.levels) + " \\\\", "\\midrule"]
    ours_started = False
    for m in t.models:
        if m in OURS_ORDER and not ours_started and any(x not in OURS_ORDER for x in t.models):
            lines.append("\\midrule")
        ours_started = ours_started or m in OURS_ORDER
        cells = []
        for lv in t.levels:
            mu, sd = _fmt(t.mean.loc[m, lv]), _fmt(t.std.loc[m, lv])
            cells.append(f"\\textbf{{{mu}}} $\\pm$ \\textbf{{{sd}}}" if _is_best(t, m, lv)
                         else f"{mu} $\\pm$ {sd}")
        lines.append(f"{_tex(DISPLAY.get(m, m))} & " + " & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def render(df: pd.DataFrame, fmt: str = "markdown") -> str:
    if fmt not in FORMATS:
        raise ValueError(f"format '{fmt}'; valid choices: {', '.join(FORMATS)}")
    one = to_markdown if fmt == "markdown" else to_latex
    return "\n".join(one(t) for t in build_tables(df))


def figures(df: pd.DataFrame, out_dir: Path) -> list[Path]:
    """One severity-curve PNG per table: mean return vs level, ± std over seeds."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for t in build_tables(df):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for m in t.models:
            mu, sd = t.mean.loc[m].to_numpy(float), t.std.loc[m].to_numpy(float)
            ax.plot(t.levels, mu, marker="o", label=DISPLAY.get(m, m))
            ax.fill_between(t.levels, mu - sd, mu + sd, alpha=0.2)
        ax.set_xlabel("corruption probability per step")
        ax.set_ylabel("return")
        ax.set_title(f"{t.key['task']} {t.key['variant']} {t.key['corruption']} "
                     f"({t.key['mods']} mod)".replace("  ", " "), fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / f"{t.label}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    return paths
