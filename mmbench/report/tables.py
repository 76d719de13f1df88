"""The paper's tables from result rows, and the statistics under each.

A **severity table** per (task, variant, corruption, mods, persist, checkpoint): rows =
models in the paper's order (MetricMM last, below a rule), columns = levels, cells = mean ±
std over seeds of the per-seed mean return (all seeds, never a best-of), the best mean of
each column in bold (ties at the printed precision all bold, as the paper does).
A **modality table** per (same key, level) where rows name the one corrupted modality (the
paper's ablation): columns = which modality fails, ``any`` = drawn at random.
Tables whose task is in the paper carry its label and are padded to its models and levels,
so a missing model or level is an empty cell.
"""

from __future__ import annotations

import json
import re
import zlib
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.report.load import normalise
from mmbench.report.names import (
    ANY,
    OURS,
    OURS_ORDER,
    PAPER_TASKS,
    display,
    family_display,
    order_modalities,
    order_models,
    setting_display,
    task_display,
)

KEYS = ["task", "variant", "corruption", "mods", "persist", "checkpoint"]
PAPER_LEVELS = [0.1, 0.25, 0.5, 0.75, 0.9, 0.99]
PAPER_MODELS = ["linearcomb", "concat", "curl", "gmc", "amdf", "coral", "metricmm"]
PAPER_SETTINGS = [ANY, "rgb", "depth", "points"]


@dataclass
class Table:
    key: dict[str, object]
    kind: str  # "severity" (columns = levels) | "modality" (columns = corrupted modality)
    columns: list
    models: list[str]
    mean: pd.DataFrame  # models x columns
    std: pd.DataFrame
    n: pd.DataFrame  # seeds per cell
    per_seed: pd.DataFrame  # (model, seed) x columns: per-seed mean return
    rows: pd.DataFrame  # the result rows behind it (model, seed, col, episode, return, ...)
    episodes: tuple[int, int]  # fewest and most episodes behind one per-seed mean
    level: float | None = None  # the modality table's level
    params: list[str] = field(default_factory=list)
    versions: list[str] = field(default_factory=list)
    eval_seeds: list[int] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)

    @property
    def levels(self) -> list[float]:
        return self.columns if self.kind == "severity" else [self.level]

    @property
    def column_labels(self) -> list[str]:
        if self.kind == "severity":
            return [f"{c:g}" for c in self.columns]
        return [setting_display(c) for c in self.columns]

    @property
    def label(self) -> str:
        k = self.key
        task = PAPER_TASKS[k["task"]][1] if k["task"] in PAPER_TASKS else str(
            k["task"]).replace("/", "_")
        stem = "_".join(p for p in (task, str(k["variant"])) if p)  # a variant: not the paper's
        parts = [stem, str(k["corruption"]), f"{k['mods']}mods"]
        if k["persist"] != 1:
            parts.append(f"k{k['persist']}")
        if k["checkpoint"] != "best":
            parts.append(str(k["checkpoint"]))
        if self.kind == "modality":
            if (k["task"] == "fetch/Slide-v4" and not k["variant"] and k["corruption"] == "failure"
                    and k["mods"] == 1 and k["persist"] == 1 and k["checkpoint"] == "best"
                    and self.level == 1.0):
                return "ablation"  # the paper's label
            parts.append(f"modality_l{self.level:g}")
        return "_".join(parts).lower()

    @property
    def caption(self) -> str:
        k = self.key
        mods = int(k["mods"])  # type: ignore[call-overload]
        where = {1: "to one modality", 2: "simultaneously to two modalities"}.get(
            mods, f"simultaneously to {mods} modalities")
        persist = (f", each fault persisting {k['persist']} consecutive steps"
                   if k["persist"] != 1 else "")
        task = task_display(str(k["task"]), str(k["variant"]))
        fam = family_display(str(k["corruption"]))
        if self.kind == "modality":
            return (f"Return of multimodal fusion methods under {fam} corruptions applied to a "
                    f"single modality with probability {self.level:g} on {task}{persist}; "
                    f"each column names the modality that fails (all modalities: the one "
                    f"corrupted at each step is drawn at random).")
        return (f"Return of multimodal fusion methods under {fam} corruptions applied {where} "
                f"on {task}{persist}, for increasing corruption probabilities.")

    @property
    def footer(self) -> str:
        ns = self.n.to_numpy(float)
        ns = ns[~np.isnan(ns) & (ns > 0)]
        lo, hi = (int(ns.min()), int(ns.max())) if ns.size else (0, 0)
        seeds = f"{hi} seed{'s' if hi != 1 else ''}" if lo == hi else f"{lo}-{hi} seeds"
        e0, e1 = self.episodes
        eps = f"{e1}" if e0 == e1 else f"{e0}-{e1}"
        params = "; ".join(_params(p) for p in self.params) or "none recorded"
        ev = ", ".join(str(e) for e in self.eval_seeds)
        ver = ", ".join(self.versions) or "unknown"
        return (f"{seeds} per cell (seeds {', '.join(map(str, self.seeds))}), {eps} episodes "
                f"per seed, {self.key['checkpoint']} checkpoint, evaluation seed {ev}. Cells: "
                f"mean ± std (ddof={S.DDOF}) over seeds of the per-seed mean return; bold: best "
                f"mean of the column; empty: not evaluated. Corruption parameters: {params}. "
                f"mmbench {ver}.")


def _params(text: str) -> str:
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return str(text)
    if not isinstance(d, dict):
        return str(d)
    return ", ".join(f"{k}={v}" for k, v in d.items()) or "none"


def _natural(key: tuple) -> tuple:
    """Sort keys with their digits as numbers: variant sigma5 before sigma10."""
    return tuple(tuple((0, int(t)) if t.isdigit() else (1, t)
                       for t in re.split(r"(\d+)", str(k))) for k in key)


def _make(key: dict, kind: str, g: pd.DataFrame, col: str, columns: list, models: list[str],
          level: float | None = None) -> Table:
    per_seed = g.groupby(["model", "seed", col])["return"].mean().unstack(col)
    per_seed = per_seed.reindex(columns=columns)
    grp = per_seed.groupby(level="model")
    mean = grp.mean().reindex(index=models, columns=columns)
    std = grp.std(ddof=S.DDOF).reindex(index=models, columns=columns)
    n = grp.count().reindex(index=models, columns=columns)
    sizes = g.groupby(["model", "seed", col]).size()
    rows = g[["model", "seed", col, "episode", "eval_seed", "return"]].rename(
        columns={col: "column"})
    return Table(key, kind, columns, models, mean, std, n, per_seed, rows,
                 (int(sizes.min()), int(sizes.max())), level,
                 sorted(g["corruption_params"].astype(str).unique().tolist()),
                 sorted(v for v in g["version"].astype(str).unique() if v),
                 sorted(int(e) for e in g["eval_seed"].unique()),
                 sorted(int(s) for s in g["seed"].unique()))


def build_tables(df: pd.DataFrame, pad_paper: bool = True) -> list[Table]:
    """Every severity and modality table the rows allow, in a stable natural order."""
    df = normalise(df)
    out: list[tuple[tuple, Table]] = []
    sev = df[df["modality"] == ANY]
    for key, g in sev.groupby(KEYS):
        k = dict(zip(KEYS, key, strict=True))
        levels = sorted(g["level"].unique().tolist())
        models = order_models(g["model"].unique().tolist())
        if pad_paper and k["task"] in PAPER_TASKS:
            levels = sorted(set(levels) | set(PAPER_LEVELS))
            models = order_models(list(set(models) | set(PAPER_MODELS)))
        out.append(((*key, 0, 0.0), _make(k, "severity", g, "level", levels, models)))
    one = df[df["modality"] != ANY]
    for key, g1 in one.groupby([*KEYS, "level"]):
        k = dict(zip(KEYS, key[:-1], strict=True))
        level = float(key[-1])
        anyrows = sev[(sev[KEYS] == pd.Series(k)).all(axis=1) & (sev["level"] == level)]
        g = pd.concat([g1, anyrows], ignore_index=True)
        mods = order_modalities(g["modality"].unique().tolist())
        models = order_models(g["model"].unique().tolist())
        if pad_paper and k["task"] in PAPER_TASKS:
            mods = order_modalities(list(set(mods) | set(PAPER_SETTINGS)))
            models = order_models(list(set(models) | set(PAPER_MODELS)))
        out.append(((*key[:-1], 1, level),
                    _make(k, "modality", g, "modality", mods, models, level)))
    out.sort(key=lambda kv: _natural(kv[0]))
    return [t for _, t in out]


# -- cells --------------------------------------------------------------------------------

def _f(x: float) -> str:
    return f"{x:.2f}"


def best_mask(t: Table) -> pd.DataFrame:
    """Best mean per column at the printed precision (ties all best, as in the paper)."""
    r = t.mean.round(2)
    return r.eq(r.max(axis=0), axis=1) & r.notna()


def cell_parts(t: Table, m: str, c) -> tuple[str, str] | None:
    mu, sd, n = t.mean.loc[m, c], t.std.loc[m, c], t.n.loc[m, c]
    if pd.isna(mu):
        return None
    return _f(mu), (_f(sd) if n and n > 1 and not pd.isna(sd) else "")


def _md_cell(t: Table, m: str, c, best: bool) -> str:
    p = cell_parts(t, m, c)
    if p is None:
        return " "
    s = f"{p[0]} ± {p[1]}" if p[1] else p[0]
    return f"**{s}**" if best else s


def _tex_cell(t: Table, m: str, c, best: bool) -> str:
    p = cell_parts(t, m, c)
    if p is None:
        return ""
    b = (lambda s: f"\\textbf{{{s}}}") if best else (lambda s: s)
    return f"{b(p[0])} $\\pm$ {b(p[1])}" if p[1] else b(p[0])


def tex(s: str) -> str:
    """Escape plain text for LaTeX (keeps ±, Δ, dashes as math or ASCII)."""
    out = (s.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%")
           .replace("&", "\\&").replace("#", "\\#").replace("{", "\\{").replace("}", "\\}")
           .replace("$", "\\$"))
    return (out.replace("±", "$\\pm$").replace("Δ", "$\\Delta$").replace("–", "--")
            .replace("—", "---").replace("≥", "$\\geq$").replace("≤", "$\\leq$")
            .replace("σ", "$\\sigma$").replace("→", "$\\to$").replace("−", "$-$")
            .replace("…", "\\ldots{}").replace("ρ", "$\\rho$"))


def to_markdown(t: Table) -> str:
    best = best_mask(t)
    head = "| Model | " + " | ".join(t.column_labels) + " |"
    sep = "|---|" + "---|" * len(t.columns)
    lines = [f"**Table: {t.label}.** {t.caption}", "", head, sep]
    for m in t.models:
        cells = [_md_cell(t, m, c, bool(best.loc[m, c])) for c in t.columns]
        lines.append(f"| {display(m)} | " + " | ".join(cells) + " |")
    lines += ["", t.footer]
    return "\n".join(lines) + "\n"


def to_latex(t: Table) -> str:
    best = best_mask(t)
    lines = ["\\begin{table}[t]", "\\centering", "\\small",
             f"\\caption{{{tex(t.caption)}}}", f"\\label{{tab:{t.label}}}",
             f"\\begin{{tabular}}{{l{'c' * len(t.columns)}}}", "\\toprule",
             "Model & " + " & ".join(tex(c) for c in t.column_labels) + " \\\\", "\\midrule"]
    ours_started = False
    for m in t.models:
        if m in OURS_ORDER and not ours_started and any(x not in OURS_ORDER for x in t.models):
            lines.append("\\midrule")
        ours_started = ours_started or m in OURS_ORDER
        cells = [_tex_cell(t, m, c, bool(best.loc[m, c])) for c in t.columns]
        name = display(m, tex=True) if m in OURS_ORDER else tex(display(m))
        lines.append(f"{name} & " + " & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}",
              f"\\par\\smallskip{{\\footnotesize {tex(t.footer)}\\par}}", "\\end{table}"]
    return "\n".join(lines) + "\n"


# -- statistics beyond the paper ------------------------------------------------------------

@dataclass
class ModelStats:
    iqm: tuple[float, float, float]  # IQM over seeds x columns, stratified-bootstrap CI
    auc: tuple[float, float, float]  # normalised AUC (severity tables with level 0)
    delta: tuple[float, float, float]  # paired difference to MetricMM, mean over columns
    delta_last: tuple[float, float, float]  # ... at the last column (highest level)
    spread: float  # modality tables: max - min of the mean over single-modality columns


def _seed(base: int, *parts: object) -> int:
    return (base * 1_000_003 + zlib.crc32("|".join(map(str, parts)).encode())) % 2**32


def _nan3() -> tuple[float, float, float]:
    return (float("nan"),) * 3


PAIR_KEYS = ["seed", "column", "episode", "eval_seed"]


def paired_wide(t: Table) -> pd.DataFrame:
    """Returns by evaluation stream (seed, column, episode, evaluation seed) x model."""
    return t.rows.pivot_table(index=PAIR_KEYS, columns="model", values="return",
                              aggfunc="mean")


def paired_diff(t: Table, model: str, wide: pd.DataFrame | None = None) -> pd.DataFrame:
    """(seeds x columns) per-seed mean of ``model - MetricMM`` over the episodes both have
    on the same evaluation stream (seed, column, episode, evaluation seed)."""
    wide = paired_wide(t) if wide is None else wide
    if model not in wide.columns or OURS not in wide.columns:
        return pd.DataFrame(columns=t.columns, dtype=float)
    d = (wide[model] - wide[OURS]).dropna()
    if d.empty:
        return pd.DataFrame(columns=t.columns, dtype=float)
    return d.groupby(level=["seed", "column"]).mean().unstack("column").reindex(
        columns=t.columns)


def table_stats(t: Table, seed: int = 0, reps: int = S.REPS) -> dict[str, ModelStats]:
    out = {}
    wide = paired_wide(t)
    for m in t.models:
        if m not in t.per_seed.index.get_level_values("model"):
            continue
        ps = t.per_seed.loc[m]  # seeds x columns
        iqm = S.iqm_ci(ps.to_numpy(float), reps=reps, seed=_seed(seed, t.label, m, "iqm"))
        auc = _nan3()
        if t.kind == "severity" and 0.0 in t.columns and len(t.columns) > 1:
            lv = np.array(t.columns, float)
            per = [S.normalised_auc(lv, r.to_numpy(float), r[0.0]) for _, r in ps.iterrows()]
            auc = S.mean_ci(np.array(per), reps=reps, seed=_seed(seed, t.label, m, "auc"))
        delta = delta_last = _nan3()
        if m != OURS and OURS in t.models:
            d = paired_diff(t, m, wide)
            if not d.empty:
                d = d.dropna(axis=1, how="all")
                delta = S.paired_bootstrap(d.to_numpy(float), np.zeros(d.shape), reps=reps,
                                           seed=_seed(seed, t.label, m, "delta"))
                if d.shape[1]:
                    last = d.iloc[:, [-1]].to_numpy(float)
                    delta_last = S.paired_bootstrap(last, np.zeros(last.shape), reps=reps,
                                                    seed=_seed(seed, t.label, m, "last"))
        spread = float("nan")
        if t.kind == "modality":
            single = [c for c in t.columns if c != ANY]
            vals = t.mean.loc[m, single].dropna()
            spread = float(vals.max() - vals.min()) if len(vals) >= 2 else float("nan")
        out[m] = ModelStats(iqm, auc, delta, delta_last, spread)
    return out


def _ci(v: tuple[float, float, float], nd: int = 2) -> str:
    p, lo, hi = v
    if np.isnan(p):
        return "–"
    if np.isnan(lo):
        return f"{p:.{nd}f}"
    return f"{p:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def stats_rows(t: Table, st: dict[str, ModelStats]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the statistics table under ``t`` (plain text cells)."""
    last = t.column_labels[-1] if t.columns else ""
    head = ["Model", "IQM [95% CI]"]
    if t.kind == "severity":
        head.append("norm. AUC [95% CI]")
    head.append("Δ to MetricMM [95% CI]")
    if t.kind == "severity":
        head.append(f"Δ at {last} [95% CI]")
    else:
        head.append("spread over modalities")
    rows = []
    for m in t.models:
        if m not in st:
            continue
        s = st[m]
        r = [display(m), _ci(s.iqm)]
        if t.kind == "severity":
            r.append(_ci(s.auc, 3))
        r.append("(reference)" if m == OURS else _ci(s.delta))
        if t.kind == "severity":
            r.append("(reference)" if m == OURS else _ci(s.delta_last))
        else:
            r.append("–" if np.isnan(s.spread) else f"{s.spread:.2f}")
        rows.append(r)
    return head, rows


STATS_NOTE = (
    "Under each result table, statistics beyond the paper. IQM: interquartile mean of the "
    "per-seed means over seeds x columns, percentile "
    "stratified-bootstrap 95% CI (seeds resampled within each column; Agarwal et al., 2021). "
    "norm. AUC: area under the return relative to the model's own clean return "
    "(1 + (R - R0)/|R0|), over the levels, divided by their span; 1 = flat, needs level 0. "
    "Δ: paired difference to MetricMM (same seeds, episodes and corruption events), "
    "mean over columns, bootstrap 95% CI over seeds. {reps} resamples, seed {seed}; with "
    "few seeds a bootstrap CI is rough (2 seeds give 3 distinct resamples).")


def stats_markdown(t: Table, st: dict[str, ModelStats]) -> str:
    head, rows = stats_rows(t, st)
    if not rows:
        return ""
    lines = [f"*Beyond the paper ({t.label}).*", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def stats_latex(t: Table, st: dict[str, ModelStats]) -> str:
    head, rows = stats_rows(t, st)
    if not rows:
        return ""
    lines = ["\\begin{table}[t]", "\\centering", "\\small",
             f"\\caption{{Beyond the paper: statistics of Table~\\ref{{tab:{t.label}}}.}}",
             f"\\label{{tab:{t.label}_stats}}",
             f"\\begin{{tabular}}{{l{'c' * (len(head) - 1)}}}", "\\toprule",
             " & ".join(tex(h) for h in head) + " \\\\", "\\midrule"]
    lines += [" & ".join(tex(c) for c in r) + " \\\\" for r in rows]
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"
