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
from dataclasses import dataclass, field
from functools import cache, cached_property
from importlib import resources

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.io import safe_slug
from mmbench.protocol import PAPER_TABLE_LEVELS
from mmbench.report.load import normalise
from mmbench.report.names import (
    ANY,
    BASELINE_ORDER,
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
#: after a cell the canary flagged (corruption scheduled that did not reach the policy)
CANARY_MARK = "†"
TEX_MARK = "$^\\dagger$"
PAPER_LEVELS = list(PAPER_TABLE_LEVELS)
PAPER_MODELS = [*BASELINE_ORDER, OURS]
PAPER_SETTINGS = [ANY, "rgb", "depth", "points"]
#: the modality ablation's level: its text says 0.99 and its "all modalities" column equals
#: the fetch_slide_failure_1mods 0.99 cells for all 7 models (only its caption says 1)
ABLATION_LEVEL = 0.99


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
    checkpoint_steps: list[int] = field(default_factory=list)  # training steps behind it
    #: (model, column) of the cells whose rows the canary flagged (``canary_flag``)
    flagged: frozenset[tuple[str, object]] = frozenset()
    run_ids: list[str] = field(default_factory=list)  # the runs behind it
    #: training settings its runs differ in, each with its values (``report.settings``)
    mixed: dict[str, list[str]] = field(default_factory=dict)

    @property
    def levels(self) -> list[float]:
        return self.columns if self.kind == "severity" else [self.level]

    @cached_property
    def wide(self) -> pd.DataFrame:
        """Returns by evaluation stream (seed, column, episode, evaluation seed) x model,
        pivoted once: the statistics and each claim pair models on it."""
        return self.rows.pivot_table(index=PAIR_KEYS, columns="model", values="return",
                                     aggfunc="mean")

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
                    and self.level == ABLATION_LEVEL):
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
                    f"corrupted at each step is drawn at random)." + self.mixed_text)
        return (f"Return of multimodal fusion methods under {fam} corruptions applied {where} "
                f"on {task}{persist}, for increasing corruption probabilities."
                + self.mixed_text)

    @property
    def mixed_text(self) -> str:
        """The caption's warning where the table's runs were trained differently."""
        if not self.mixed:
            return ""
        keys = "; ".join(f"{k} {', '.join(v)}" for k, v in self.mixed.items())
        return (f" WARNING: its runs differ in training settings ({keys}): rows trained "
                "differently are not comparable.")

    @property
    def seed_text(self) -> str:
        """How many seeds stand behind the cells: "n = 5 seeds" or "n = 2-3 seeds"."""
        ns = self.n.to_numpy(float)
        ns = ns[~np.isnan(ns) & (ns > 0)]
        lo, hi = (int(ns.min()), int(ns.max())) if ns.size else (0, 0)
        return f"n = {hi} seed{'s' if hi != 1 else ''}" if lo == hi else f"n = {lo}-{hi} seeds"

    @property
    def checkpoint_text(self) -> str:
        steps = sorted(s for s in self.checkpoint_steps if s >= 0)
        at = ("" if not steps else f" (training step {steps[0]})" if len(steps) == 1
              else f" (training steps {steps[0]}-{steps[-1]})")
        return f"{self.key['checkpoint']} checkpoint{at}"

    @property
    def band_text(self) -> str:
        """What a figure of this table draws: for its caption."""
        e0, e1 = self.episodes
        eps = f"{e1}" if e0 == e1 else f"{e0}-{e1}"
        return (f"line: mean, band: ± 1 std (ddof={S.DDOF}) over {self.seed_text} of the "
                f"per-seed mean return; {eps} episodes per seed; {self.checkpoint_text}")

    @property
    def footer(self) -> str:
        e0, e1 = self.episodes
        eps = f"{e1}" if e0 == e1 else f"{e0}-{e1}"
        params = "; ".join(_params(p) for p in self.params) or "none recorded"
        ev = ", ".join(str(e) for e in self.eval_seeds)
        ver = ", ".join(self.versions) or "unknown"
        return (f"{self.seed_text} per cell (seeds {', '.join(map(str, self.seeds))}), {eps} "
                f"episodes per seed, {self.checkpoint_text}, evaluation seed {ev}. Cells: "
                f"mean ± std over seeds (sample std, ddof={S.DDOF}) of the per-seed mean "
                f"return; bold: best mean of the column; empty: not evaluated. Corruption "
                f"parameters: {params}. mmbench {ver}.")

    @property
    def canary_note(self) -> str:
        """The mark's meaning, under a table that has a flagged cell (none: empty)."""
        if not self.flagged:
            return ""
        return (f"{CANARY_MARK} canary: corruption was scheduled in this cell but the "
                "observations the policy received did not differ from the clean ones as "
                "often as the family allows (the rows' canary_flag; `mmbench evaluate` "
                "warned of it): its return may not measure the corruption.")


def _params(text: str) -> str:
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return str(text)
    if not isinstance(d, dict):
        return str(d)
    return ", ".join(f"{k}={v}" for k, v in d.items()) or "none"


def _flagged(g: pd.DataFrame, col: str) -> frozenset[tuple[str, object]]:
    """(model, column) with a row the canary flagged; rows written before the canary carry
    no verdict (missing or empty) and flag nothing."""
    if "canary_flag" not in g.columns:
        return frozenset()
    hit = g["canary_flag"].astype("boolean").fillna(False).astype(bool)
    return frozenset(zip(g.loc[hit, "model"], g.loc[hit, col], strict=True))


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
                 sorted(int(s) for s in g["seed"].unique()),
                 sorted(int(s) for s in g["checkpoint_step"].unique()),
                 _flagged(g, col), sorted(set(g["run_id"].astype(str)) - {""}))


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


def canary_mark(t: Table, m: str, c) -> str:
    """The mark after a flagged cell's value (nothing after the others)."""
    return CANARY_MARK if (m, c) in t.flagged else ""


def _md_cell(t: Table, m: str, c, best: bool) -> str:
    p = cell_parts(t, m, c)
    if p is None:
        return " "
    s = f"{p[0]} ± {p[1]}" if p[1] else p[0]
    return (f"**{s}**" if best else s) + canary_mark(t, m, c)


def _tex_cell(t: Table, m: str, c, best: bool) -> str:
    p = cell_parts(t, m, c)
    if p is None:
        return ""
    b = (lambda s: f"\\textbf{{{s}}}") if best else (lambda s: s)
    mark = TEX_MARK if canary_mark(t, m, c) else ""
    return (f"{b(p[0])} $\\pm$ {b(p[1])}" if p[1] else b(p[0])) + mark


def tex(s: str) -> str:
    """Escape plain text for LaTeX: the ten special characters, ``--`` (kept as two hyphens,
    not an en dash: ``--persist``), backticks and quotes (no curly-quote ligatures), an
    underscore a line may break after (long table labels), and ±, Δ, dashes and the like
    as math or ASCII."""
    special = {"\\": "\\textbackslash{}", "_": "\\_\\allowbreak{}", "%": "\\%", "&": "\\&",
               "#": "\\#", "{": "\\{", "}": "\\}", "$": "\\$", "~": "\\textasciitilde{}",
               "^": "\\textasciicircum{}", "`": "\\textasciigrave{}",
               "<": "\\textless{}", ">": "\\textgreater{}", "|": "\\textbar{}"}
    out = "".join(special.get(ch, ch) for ch in s).replace("--", "-{}-")
    return (out.replace("±", "$\\pm$").replace("Δ", "$\\Delta$").replace("–", "--")
            .replace("—", "---").replace("≥", "$\\geq$").replace("≤", "$\\leq$")
            .replace("σ", "$\\sigma$").replace("→", "$\\to$").replace("−", "$-$")
            .replace("…", "\\ldots{}").replace("ρ", "$\\rho$"))


#: what ``md`` replaces: HTML's three, a table's pipe, a link's brackets, code's backtick
_MD = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "|": "\\|", "[": "\\[", "]": "\\]",
       "`": "\\`", "\r": " ", "\n": " "}


_MD_TEXT = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "|": "\\|", "\r": " ", "\n": " "}


def md_text(s: object) -> str:
    """Our own sentence or table cell quoting names from the results, for Markdown: no raw
    HTML, no cell-ending pipe, no line break that starts a heading; its own brackets (the
    intervals) stay as written (``md`` escapes them too, for names alone)."""
    return "".join(_MD_TEXT.get(ch, ch) for ch in str(s))


def md(s: object) -> str:
    """Plain text (a label, a model's name, a caption quoting a bundle's variant) for
    Markdown: no raw HTML, no cell-ending pipe, no link, no line break that starts a
    heading; a name from another lab's results renders as the text it is."""
    return "".join(_MD.get(ch, ch) for ch in str(s))


def tex_label(t: Table) -> str:
    """The table's ``\\label`` key: its label as a ``safe_slug`` (a key holding ``}`` or
    ``\\`` would end the command and run what follows: ``\\input``, ``\\write18``)."""
    return safe_slug(t.label)


def to_markdown(t: Table) -> str:
    best = best_mask(t)
    head = "| Model | " + " | ".join(md(c) for c in t.column_labels) + " |"
    sep = "|---|" + "---|" * len(t.columns)
    lines = [f"**Table: {md(t.label)}.** {md(t.caption)}", "", head, sep]
    for m in t.models:
        cells = [_md_cell(t, m, c, bool(best.loc[m, c])) for c in t.columns]
        lines.append(f"| {md(display(m))} | " + " | ".join(cells) + " |")
    lines += ["", md(t.footer)] + (["", md(t.canary_note)] if t.flagged else [])
    return "\n".join(lines) + "\n"


def to_latex(t: Table) -> str:
    best = best_mask(t)
    lines = ["\\begin{table}[t]", "\\centering", "\\small",
             f"\\caption{{{tex(t.caption)}}}", f"\\label{{tab:{tex_label(t)}}}",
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
              f"\\par\\smallskip{{\\footnotesize {tex(t.footer)}\\par}}"]
    if t.flagged:
        note = tex(t.canary_note).replace(CANARY_MARK, TEX_MARK)
        lines.append(f"{{\\footnotesize {note}\\par}}")
    lines.append("\\end{table}")
    return "\n".join(lines) + "\n"


# -- statistics beyond the paper ------------------------------------------------------------

@dataclass
class ModelStats:
    iqm: S.Interval  # IQM over seeds x columns, jackknife-t CI over whole seeds
    auc: S.Interval  # normalised AUC (severity tables with level 0), Student t over seeds
    delta: S.Interval  # paired difference to MetricMM, mean over columns, paired t
    delta_last: S.Interval  # ... at the last column (highest level)
    spread: float  # modality tables: max - min of the mean over single-modality columns
    auc_seeds: pd.Series | None = None  # per-seed normalised AUC (the claims pair them)
    #: clean return above a uniform-random policy's (None: no clean level or no stored
    #: random return); False: "not learned", no normalised AUC and no claims comparator
    learned: bool | None = None
    clean: float = float("nan")  # mean clean return over seeds, and the random policy's
    floor: float = float("nan")


@cache
def random_returns() -> dict[str, float]:
    """A uniform-random policy's mean return per task (package data made by
    ``scripts/random_returns.py``): the 0 of the normalised AUC."""
    with resources.files("mmbench").joinpath("data/random_returns.json").open() as f:
        return {k: float(v["mean"]) for k, v in json.load(f)["tasks"].items()}


def _nan_iv(n: int = 0) -> S.Interval:
    return S.Interval(float("nan"), float("nan"), float("nan"), n, "")


PAIR_KEYS = ["seed", "column", "episode", "eval_seed"]


def paired_diff(t: Table, model: str, other: str = OURS) -> pd.DataFrame:
    """(seeds x columns) per-seed mean of ``model - other`` (MetricMM by default) over the
    episodes both have on the same evaluation stream (seed, column, episode, evaluation
    seed)."""
    return paired_diffs(t, [model], other)[model]


def paired_diffs(t: Table, models: list[str], other: str = OURS) -> dict[str, pd.DataFrame]:
    """``paired_diff`` of each of ``models``, from one grouping of all their differences
    (a group's mean skips the streams a model lacks, as dropping them first would)."""
    wide = t.wide
    empty = pd.DataFrame(columns=t.columns, dtype=float)
    have = [m for m in models if m in wide.columns] if other in wide.columns else []
    out = {m: empty for m in models}
    if not have:
        return out
    means = wide[have].sub(wide[other], axis=0).groupby(level=["seed", "column"]).mean()
    for m in have:
        d = means[m].dropna()
        if not d.empty:
            out[m] = d.unstack("column").reindex(columns=t.columns)
    return out


def per_seed_auc(t: Table, model: str) -> pd.Series | None:
    """Each seed's normalised AUC (None when the table has no clean level, or the task no
    stored random-policy return)."""
    floor = random_returns().get(str(t.key["task"]))
    if t.kind != "severity" or 0.0 not in t.columns or len(t.columns) < 2 or floor is None:
        return None
    # the levels any model of the table was evaluated at: one missing is a NaN AUC, not an
    # area over fewer levels that would compare unlike with like
    cols = t.mean.dropna(axis=1, how="all").columns
    ps = t.per_seed.loc[model].reindex(columns=cols)
    if 0.0 not in ps.columns or ps.shape[1] < 2:
        return None
    lv = np.array(ps.columns, float)
    return pd.Series([S.normalised_auc(lv, r.to_numpy(float), r[0.0], floor)
                      for _, r in ps.iterrows()], index=ps.index, dtype=float)


def table_stats(t: Table) -> dict[str, ModelStats]:
    out = {}
    diffs = paired_diffs(t, [m for m in t.models if m != OURS])
    for m in t.models:
        if m not in t.per_seed.index.get_level_values("model"):
            continue
        ps = t.per_seed.loc[m].dropna(axis=1, how="all")  # seeds x evaluated columns
        iqm = S.iqm_t(ps.to_numpy(float))
        clean, floor, learned = learned_state(t, m)
        aucs = None if learned is False else per_seed_auc(t, m)
        auc = _nan_iv() if aucs is None else S.mean_t(aucs.dropna().to_numpy(float))
        delta = delta_last = _nan_iv()
        if m != OURS and OURS in t.models:
            d = diffs[m]
            if not d.empty:
                d = d.dropna(axis=1, how="all")
                delta = S.mean_t(d.to_numpy(float))
                if d.shape[1]:
                    delta_last = S.mean_t(d.iloc[:, [-1]].to_numpy(float))
        spread = float("nan")
        if t.kind == "modality":
            single = [c for c in t.columns if c != ANY]
            vals = t.mean.loc[m, single].dropna()
            spread = float(vals.max() - vals.min()) if len(vals) >= 2 else float("nan")
        out[m] = ModelStats(iqm, auc, delta, delta_last, spread, aucs, learned, clean, floor)
    return out


def learned_state(t: Table, m: str) -> tuple[float, float, bool | None]:
    """(mean clean return over seeds, the random policy's, whether the first is above the
    second): a model no better than random when clean has learnt nothing a severity curve
    could measure (its normalised AUC would divide by a gap <= 0, or by noise)."""
    floor = random_returns().get(str(t.key["task"]))
    if t.kind != "severity" or 0.0 not in t.columns or floor is None:
        return float("nan"), float("nan"), None
    clean = float(t.mean.loc[m, 0.0]) if m in t.mean.index else float("nan")
    if np.isnan(clean):
        return clean, float(floor), None
    return clean, float(floor), bool(clean > floor)


def _iv(iv: S.Interval, nd: int = 2, n: int | None = None) -> str:
    """An interval cell; with its n after it where it differs from the row's (``n``)."""
    text = iv.text(nd, why=False)
    if iv.has_ci and n is not None and iv.n != n:
        text += f" (n = {iv.n})"
    return text


def _paired_iv(iv: S.Interval) -> str:
    """A Δ cell: the paired seeds behind it always stated (they may be fewer than either
    model's own)."""
    text = iv.text(why=False)
    return text if text == "–" else f"{text} (paired n = {iv.n})"


def _ci(label: str, ivs: list[S.Interval]) -> str:
    """A column's header: "[95% CI]" only where the column shows an interval."""
    level = f"{100 * (1 - S.ALPHA):g}%"
    return f"{label} [{level} CI]" if any(iv.has_ci for iv in ivs) else label


def stats_rows(t: Table, st: dict[str, ModelStats]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the statistics table under ``t`` (plain text cells)."""
    last = t.column_labels[-1] if t.columns else ""
    shown = [m for m in t.models if m in st]
    others = [st[m] for m in shown if m != OURS]
    head = ["Model", "n", _ci("IQM", [st[m].iqm for m in shown])]
    if t.kind == "severity":
        head.append(_ci("norm. AUC", [st[m].auc for m in shown]))
    head.append(_ci("Δ to MetricMM", [s.delta for s in others]))
    if t.kind == "severity":
        head.append(_ci(f"Δ at {last}", [s.delta_last for s in others]))
    else:
        head.append("spread over modalities")
    rows = []
    for m in shown:
        s = st[m]
        name = display(m) + (" (not learned)" if s.learned is False else "")
        r = [name, str(s.iqm.n), _iv(s.iqm)]
        if t.kind == "severity":
            r.append(f"– (clean {s.clean:.2f} ≤ random {s.floor:.2f})" if s.learned is False
                     else _iv(s.auc, 3, s.iqm.n))
        r.append("(reference)" if m == OURS else _paired_iv(s.delta))
        if t.kind == "severity":
            r.append("(reference)" if m == OURS else _paired_iv(s.delta_last))
        else:
            r.append("–" if np.isnan(s.spread) else f"{s.spread:.2f}")
        rows.append(r)
    return head, rows


STATS_NOTE = (
    "Under each result table, statistics beyond the paper; n: seeds, each seed one trained "
    f"agent and the unit of every interval (all its levels and columns together). Below "
    f"{S.MIN_SEEDS} seeds no interval is given. IQM: interquartile mean of the per-seed means "
    "over seeds x columns, 95% jackknife-t CI (leave one seed out, Student t with n - 1 "
    "degrees of freedom). norm. AUC: area under the return rescaled so that a uniform-random "
    "policy's return on the task is 0 and the model's own clean return 1 (stored per task, "
    "scripts/random_returns.py), over the levels, divided by their span; 1 = flat, needs "
    "level 0; 95% Student-t CI over seeds (its n after it where a seed has no AUC). Above 1: "
    "the model's corrupted returns average above its own clean return (noise in the clean "
    "level, or a corruption that does not hurt it), not a better than flat curve. Not "
    "learned: mean clean return not above the random policy's, so no AUC (and no claims "
    "comparator). Δ: model − MetricMM (negative: below MetricMM), paired (same seeds, "
    "episodes and corruption events), per seed first, then the mean over the paired seeds "
    "(paired n, which may be fewer than either model's n) with a 95% paired Student-t CI. "
    "Intervals are per cell, unadjusted for the number of cells. Coverage of these "
    "intervals on simulated experiments with a seed effect: python bench/coverage.py.")


def stats_title(t: Table, st: dict[str, ModelStats]) -> str:
    few = [m for m, s in st.items() if s.iqm.n < S.MIN_SEEDS]
    why = (f"; {'all models' if len(few) == len(st) else ', '.join(map(display, few))}: "
           f"fewer than {S.MIN_SEEDS} seeds, point estimates only, no interval" if few else "")
    above = [display(m) for m, s in st.items() if s.auc.point > 1]
    auc = (f"; norm. AUC above 1 ({', '.join(above)}): corrupted returns averaging above the "
           "model's own clean return, not a curve better than flat" if above else "")
    return (f"Beyond the paper ({t.label}, {t.seed_text}{why}; Δ = model − MetricMM, "
            f"negative below it{auc})")


def stats_markdown(t: Table, st: dict[str, ModelStats]) -> str:
    head, rows = stats_rows(t, st)
    if not rows:
        return ""
    lines = [f"*{md(stats_title(t, st))}.*", "", "| " + " | ".join(head) + " |",
             "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(md(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def stats_latex(t: Table, st: dict[str, ModelStats]) -> str:
    head, rows = stats_rows(t, st)
    if not rows:
        return ""
    lines = ["\\begin{table}[t]", "\\centering", "\\small",
             f"\\caption{{{tex(stats_title(t, st))}: statistics of "
             f"Table~\\ref{{tab:{tex_label(t)}}}.}}",
             f"\\label{{tab:{tex_label(t)}_stats}}",
             f"\\begin{{tabular}}{{l{'c' * (len(head) - 1)}}}", "\\toprule",
             " & ".join(tex(h) for h in head) + " \\\\", "\\midrule"]
    lines += [" & ".join(tex(c) for c in r) + " \\\\" for r in rows]
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"
