"""The budgeted adversaries' part of the report (``mmbench.adversary``): the worst-case
table and the reliance fingerprint, in Markdown, LaTeX and HTML, and the fingerprint's
figure.

* **Worst case** — per (task, variant, corruption, mods, modality): for each model and
  budget, the mean return against each adversary with a Student-t interval over seeds (a
  seed's value is its mean over the cell's episodes; ``mmbench.stats.mean_t``, none below
  ``MIN_SEEDS`` seeds), ``random`` (the matched baseline: the same budget on uniformly
  drawn steps and modalities) first, beside the others.
* **Reliance fingerprint** — per model and adversary, the share of the spent budget that
  went to each modality (all budgets and seeds together; ``corrupted_steps`` summed): an
  adversary that scores the policy spends where the policy looks. A family that applies
  to one modality only (patches: images) has a trivial fingerprint.

Rows of the random schedule (``adversary`` = ``none``) never enter these tables, and the
rest of the report never sees an adversary's rows (``split``).
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.report.names import display

#: the order adversaries are shown in: the matched baseline first
ORDER = ["random", "action", "critic", "pgd"]
GROUP = ["task", "variant", "corruption", "mods", "modality"]
WHITE_BOX = {"critic", "pgd"}

NOTE = ("Mean return against a budgeted adversary (B corrupted steps per episode, each on "
        "`mods` modalities, with the family's own parameters; the random schedule at "
        "probability p = B / (H - 1) spends as many on average), over seeds, each seed's "
        "value its mean over the cell's episodes, with a 95% Student-t interval over seeds "
        f"(none below {S.MIN_SEEDS} seeds). `random` is the matched baseline; `action` is "
        "black box (the policy's action), `critic` white box (the agent's own critic), "
        "`pgd` white box (gradient descent on that critic within the gaussian family's "
        "scale).")
FP_NOTE = ("Share of the spent budget that each adversary put on each modality (all budgets "
           "and seeds together); `spent` counts the corrupted steps. Where the family "
           "applies to one modality only, every adversary spends it all there.")


def split(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(the random schedule's rows, the adversaries' rows)."""
    if "adversary" not in df.columns:
        return df, df.iloc[0:0]
    adv = df["adversary"].fillna("none").astype(str) != "none"
    return df[~adv], df[adv]


def _adversaries(df: pd.DataFrame) -> list[str]:
    names = sorted(set(df["adversary"].astype(str)))
    return [a for a in ORDER if a in names] + [a for a in names if a not in ORDER]


def _models(df: pd.DataFrame) -> list[str]:
    from mmbench.report.names import BASELINE_ORDER, OURS_ORDER
    known = BASELINE_ORDER + OURS_ORDER
    got = sorted(set(df["model"].astype(str)))
    return [m for m in known if m in got] + [m for m in got if m not in known]


def _title(key: tuple) -> str:
    task, variant, fam, mods, modality = key
    parts = [task + (f" ({variant})" if variant else ""), fam, f"mods {mods}"]
    if modality != "any":
        parts.append(f"on {modality} only")
    return ", ".join(parts)


def worst_case(adv: pd.DataFrame) -> pd.DataFrame:
    """One row per (group, model, budget, adversary): the interval over seeds, its n and
    the per-seed means (JSON)."""
    rows = []
    seeds = (adv.groupby([*GROUP, "model", "budget", "adversary", "seed"], sort=True)
             ["return"].mean().reset_index())
    for key, g in seeds.groupby([*GROUP, "model", "budget", "adversary"], sort=True):
        iv = S.mean_t(g["return"].to_numpy(float))
        rows.append({**dict(zip([*GROUP, "model", "budget", "adversary"], key, strict=True)),
                     "point": iv.point, "lo": iv.lo, "hi": iv.hi, "n": iv.n,
                     "per_seed": json.dumps([round(float(v), 2) for v in g["return"]])})
    return pd.DataFrame(rows)


def fingerprint(adv: pd.DataFrame) -> pd.DataFrame:
    """One row per (group less modality, model, adversary, modality key): steps and share."""
    rows = []
    keys = [*GROUP, "model", "adversary"]
    for key, g in adv.groupby(keys, sort=True):
        total: dict[str, int] = {}
        for c in g["corrupted_steps"]:
            for k, v in json.loads(c).items():
                total[k] = total.get(k, 0) + int(v)
        spent = sum(total.values())
        for k in sorted(total):
            rows.append({**dict(zip(keys, key, strict=True)), "key": k, "steps": total[k],
                         "spent": spent, "share": total[k] / spent if spent else float("nan")})
    return pd.DataFrame(rows)


def _cell(r: pd.Series) -> str:
    if np.isnan(r["point"]):
        return "–"
    if np.isnan(r["lo"]):
        return f"{r['point']:.1f}"
    return f"{r['point']:.1f} [{r['lo']:.1f}, {r['hi']:.1f}]"


def _tables(adv: pd.DataFrame) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of each worst-case table and each fingerprint table."""
    out = []
    wc, fp = worst_case(adv), fingerprint(adv)
    for key, g in wc.groupby(GROUP, sort=True):
        advs = _adversaries(g)
        head = ["model", "budget", "n", *[a + (" (white box)" if a in WHITE_BOX else "")
                                          for a in advs]]
        body = []
        for m in _models(g):
            for b in sorted(set(g[g["model"] == m]["budget"])):
                cells = g[(g["model"] == m) & (g["budget"] == b)].set_index("adversary")
                n = int(cells["n"].min()) if len(cells) else 0
                body.append([display(m), str(int(b)), str(n)]
                            + [_cell(cells.loc[a]) if a in cells.index else "–" for a in advs])
        out.append((f"Worst case: {_title(key)}", head, body))
    for key, g in fp.groupby(GROUP, sort=True):
        mods_ = sorted(set(g["key"]))
        head = ["model", "adversary", *mods_, "spent"]
        body = []
        for m in _models(g):
            for a in _adversaries(g[g["model"] == m]):
                cells = g[(g["model"] == m) & (g["adversary"] == a)].set_index("key")
                body.append([display(m), a]
                            + [f"{100 * cells.loc[k, 'share']:.0f}%" if k in cells.index
                               else "–" for k in mods_]
                            + [str(int(cells["spent"].iloc[0]))])
        out.append((f"Reliance fingerprint: {_title(key)}", head, body))
    return out


def markdown(adv: pd.DataFrame) -> str:
    from mmbench.report.tables import md_text
    if adv.empty:
        return ""
    parts = ["## Budgeted adversaries\n", NOTE + "\n"]
    fp_noted = False
    for title, head, body in _tables(adv):
        if title.startswith("Reliance") and not fp_noted:
            parts.append(FP_NOTE + "\n")
            fp_noted = True
        lines = [f"### {md_text(title)}\n", "| " + " | ".join(head) + " |",
                 "| " + " | ".join("---" for _ in head) + " |"]
        lines += ["| " + " | ".join(md_text(x) for x in r) + " |" for r in body]  # names: data
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)


def latex(adv: pd.DataFrame) -> str:
    if adv.empty:
        return ""
    from mmbench.report.tables import tex
    parts = ["\\section*{Budgeted adversaries}\n" + tex(NOTE.replace("`", "")) + "\n"]
    for title, head, body in _tables(adv):
        cols = "l" + "c" * (len(head) - 1)
        lines = ["\\begin{table}[ht]\\centering\\small", f"\\caption{{{tex(title)}}}",
                 f"\\begin{{tabular}}{{{cols}}}", "\\toprule",
                 " & ".join(tex(h) for h in head) + " \\\\", "\\midrule"]
        lines += [" & ".join(tex(c) for c in r) + " \\\\" for r in body]
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        parts.append("\n".join(lines) + "\n")
    parts.append(tex(FP_NOTE.replace("`", "")) + "\n")
    return "\n".join(parts)


def html_section(adv: pd.DataFrame, figure_dir: Path | None = None) -> str:
    """The section of the HTML page (its fingerprint figure embedded), empty without rows."""
    if adv.empty:
        return ""
    e = html.escape
    out = ['<h2 id="adversaries">Budgeted adversaries</h2>', f'<p class="note">{e(NOTE)}</p>']
    for title, head, body in _tables(adv):
        rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in body)
        out.append(f"<table><caption>{e(title)}</caption><thead><tr>"
                   + "".join(f"<th>{e(h)}</th>" for h in head)
                   + f"</tr></thead><tbody>{rows}</tbody></table>")
    out.append(f'<p class="note">{e(FP_NOTE)}</p>')
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        for p in fingerprint_figures(adv, Path(figure_dir or tmp), pdf=False):
            data = base64.b64encode(p.read_bytes()).decode("ascii")
            out.append(f'<figure class="natural"><img alt="{e(p.stem)}" '
                       f'src="data:image/png;base64,{data}"><figcaption>{e(p.stem)}'
                       "</figcaption></figure>")
    return "\n".join(out)


#: inches per character of the 8 pt title and legend (DejaVu Sans averages 0.55 em)
CHAR_IN = 0.062


def _fingerprint_figure(plt, key: tuple, g: pd.DataFrame):
    """The figure of one (task, variant, corruption, mods, modality): wide enough for its
    bars, its legend and its whole title (a figure sized by its bars alone cut a short
    title's ends off)."""
    models, advs, keys = _models(g), _adversaries(g), sorted(set(g["key"]))
    title = f"Reliance fingerprint: {_title(key)}"
    legend_in = 0.5 + CHAR_IN * max(map(len, keys))
    bars_in = 1.2 + 0.9 * len(models) * len(advs) + legend_in
    fig, ax = plt.subplots(figsize=(max(bars_in, 0.8 + legend_in + CHAR_IN * len(title)), 2.6))
    x, labels = 0.0, []
    colours = plt.get_cmap("tab10")
    ticks = []
    for m in models:
        for a in advs:
            cells = g[(g["model"] == m) & (g["adversary"] == a)].set_index("key")
            bottom = 0.0
            for i, k in enumerate(keys):
                share = float(cells.loc[k, "share"]) if k in cells.index else 0.0
                ax.bar(x, share, 0.8, bottom=bottom, color=colours(i),
                       label=k if (m, a) == (models[0], advs[0]) else None)
                bottom += share
            ticks.append(x)
            labels.append(f"{display(m)}\n{a}")
            x += 1.0
        x += 0.5
    ax.set_xticks(ticks, labels)
    ax.set_ylim(0, 1)
    ax.set_ylabel("share of spent budget")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return fig


def fingerprint_figures(adv: pd.DataFrame, out_dir: Path, pdf: bool = True) -> list[Path]:
    """One figure per (task, variant, corruption, mods, modality): for each model, a
    stacked bar per adversary of the share of its spent budget on each modality."""
    if adv.empty:
        return []
    from mmbench.report.plot import pyplot as _plt
    from mmbench.report.plot import save as _save
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, g in fingerprint(adv).groupby(GROUP, sort=True):
        fig = _fingerprint_figure(plt, key, g)
        task, variant, fam, mods, modality = key
        name = f"reliance_{task}_{variant}_{fam}_m{mods}_{modality}".replace("/", "-")
        paths += _save(fig, out_dir, name.replace("__", "_"), pdf)
        plt.close(fig)
    return paths


__all__ = ["fingerprint", "fingerprint_figures", "html_section", "latex", "markdown", "split",
           "worst_case"]
