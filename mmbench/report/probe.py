"""The probe's part of the report (``mmbench probe`` cells under ``<results>/probe/``): a
table per (task, variant, family, mods, modality) — model x level rows, the probe's metrics
as columns, each the mean over seeds with a 95% Student-t interval over seeds
(``stats.mean_t``, none below ``MIN_SEEDS``) and n — in Markdown, LaTeX and HTML, and
three figures: latent distance against step distance, ROC curves per family, and a PCA
projection of one episode's fused latent trajectory, clean beside corrupted, coloured by
the pendulum's angle.

Nothing here runs unless the results have probe cells: a report without them is the
report of before, byte for byte.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mmbench import stats as S
from mmbench.probe import FPR_GRID, FUSED, read_probe
from mmbench.report.names import display, family_display, order_models, task_display
from mmbench.report.tables import tex

#: (column, header, decimals) of the fused row's metrics, in table order
METRICS: tuple[tuple[str, str, int], ...] = (
    ("spearman", "Spearman ρ", 2), ("step_norm_mean", "mean ‖Δz‖", 3),
    ("auroc", "AUROC", 2), ("weight_corrupted", "w corrupted", 2),
    ("weight_clean", "w clean", 2), ("r2", "R²", 2),
)
KEY = ["task", "variant", "corruption", "mods", "modality"]
#: the HTML page's navigation link to the probe's section (``with_probe``)
PROBE_LINK = "Probe"

NOTE = (
    "Probe (mmbench probe; docs/probe.md): the fused policy features unless named. Spearman "
    "ρ: rank correlation of latent distance with step distance over the pairs of an episode "
    "at most `horizon` steps apart (1: a perfect metric latent). mean ‖Δz‖: successive "
    "latents' distance (MetricMM's L+ target: 1; for the others what they learned "
    "unasked). AUROC: the per-modality anomaly score (distance to the transition "
    "prediction where the model has one, else to the mean of the other modalities) for "
    "corrupted against clean modality observations, pooled over modalities; AUROC <key>: "
    "that modality's alone. w: mean fusion weight on corrupted / clean modality "
    "observations (models that expose weights). R²: ridge from the latent to the true "
    "state, fitted on clean episodes of another evaluation seed. Each cell: mean over "
    f"seeds [95% Student-t interval over seeds]; n seeds; no interval below {S.MIN_SEEDS} "
    "seeds; – where undefined (no corrupted observation at level 0, no weights).")


@dataclass
class ProbeTable:
    key: dict[str, object]
    columns: list[tuple[str, str, int]]  # (name, header, decimals)
    rows: list[dict[str, object]]  # model, level, n, and per column an Interval

    @property
    def title(self) -> str:
        k = self.key
        on = "" if k["modality"] == "any" else f", on {k['modality']}"
        return (f"Probe: {task_display(str(k['task']), str(k['variant']))}, "
                f"{family_display(str(k['corruption']))} (mods {k['mods']}{on})")


def _per_seed(g: pd.DataFrame, col: str) -> np.ndarray:
    """One value per seed (the mean over its eval seeds and horizons), NaNs dropped."""
    v = g.groupby("seed")[col].mean().to_numpy(float)
    return v[~np.isnan(v)]


def probe_tables(df: pd.DataFrame) -> list[ProbeTable]:
    """A table per (task, variant, family, mods, modality) of the probe rows."""
    out = []
    for key, g in df.groupby(KEY, sort=True):
        keys = sorted(set(g["latent"]) - {FUSED})
        cols = list(METRICS[:3]) + [(f"auroc:{k}", f"AUROC {k}", 2) for k in keys] + list(
            METRICS[3:])
        rows = []
        for m in order_models(list(g["model"].unique())):
            gm = g[g["model"] == m]
            for level in sorted(gm["level"].unique()):
                gl = gm[gm["level"] == level]
                fused = gl[gl["latent"] == FUSED]
                r: dict[str, object] = {"model": m, "level": float(level),
                                        "n": int(fused["seed"].nunique())}
                for name, _, _ in cols:
                    if name.startswith("auroc:"):
                        sub, col = gl[gl["latent"] == name.split(":", 1)[1]], "auroc"
                    else:
                        sub, col = fused, name
                    r[name] = S.mean_t(_per_seed(sub, col))
                rows.append(r)
        out.append(ProbeTable(dict(zip(KEY, key, strict=True)), cols, rows))
    return out


def _cell(iv: S.Interval, nd: int) -> str:
    return iv.text(nd, why=False)


def probe_markdown(tables: list[ProbeTable]) -> str:
    parts = []
    for t in tables:
        head = "| Model | level | n | " + " | ".join(h for _, h, _ in t.columns) + " |"
        lines = [f"**{t.title}.**", "", head, "|---|---|---|" + "---|" * len(t.columns)]
        for r in t.rows:
            cells = [_cell(r[c], nd) for c, _, nd in t.columns]
            lines.append(f"| {display(str(r['model']))} | {r['level']:g} | {r['n']} | "
                         + " | ".join(cells) + " |")
        parts.append("\n".join(lines) + "\n")
    return "## Probe\n\n" + NOTE + "\n\n" + "\n".join(parts)


def probe_latex(tables: list[ProbeTable]) -> str:
    parts = ["\\subsection*{Probe}\n" + tex(NOTE) + "\n"]
    for t in tables:
        spec = "llr" + "c" * len(t.columns)
        head = " & ".join(["Model", "level", "n", *(tex(h) for _, h, _ in t.columns)])
        body = [" & ".join([tex(display(str(r["model"]))), f"{r['level']:g}", str(r["n"]),
                            *(tex(_cell(r[c], nd)) for c, _, nd in t.columns)]) + " \\\\"
                for r in t.rows]
        parts.append("\\begin{table}[t]\n\\centering\\scriptsize\n\\caption{"
                     + tex(t.title) + "}\n\\begin{tabular}{" + spec + "}\n\\toprule\n"
                     + head + " \\\\\n\\midrule\n" + "\n".join(body)
                     + "\n\\bottomrule\n\\end{tabular}\n\\end{table}\n")
    return "\n".join(parts)


def probe_html(tables: list[ProbeTable], figure_paths: list[Path]) -> str:
    e = html.escape
    out = ['<h2 id="probe">Probe</h2>', f'<p class="note">{e(NOTE)}</p>']
    for t in tables:
        head = "".join(f"<th>{e(h)}</th>" for h in ["Model", "level", "n",
                                                     *(h for _, h, _ in t.columns)])
        body = "".join(
            "<tr>" + "".join(f"<td>{e(str(v))}</td>" for v in [
                display(str(r["model"])), f"{r['level']:g}", r["n"],
                *(_cell(r[c], nd) for c, _, nd in t.columns)]) + "</tr>" for r in t.rows)
        out.append(f"<table><caption>{e(t.title)}</caption><thead><tr>{head}</tr></thead>"
                   f"<tbody>{body}</tbody></table>")
    for p in figure_paths:
        if p.suffix != ".png":
            continue
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        out.append(f'<figure class="wide"><img alt="{e(p.stem)}" '
                   f'src="data:image/png;base64,{data}"><figcaption>{e(p.stem)}</figcaption>'
                   "</figure>")
    return "".join(out)


# -- figures -------------------------------------------------------------------------------

def _stem(*parts: object) -> str:
    return "_".join(str(p).replace("/", "_") for p in parts if p != "").lower()


def _gap_curve(g: pd.DataFrame) -> np.ndarray:
    """Mean over seeds of the per-seed mean distance at each step distance."""
    per_seed = []
    for _, gs in g.groupby("seed"):
        curves = [json.loads(x) for x in gs["dist_gap"]]
        arr = np.array([[np.nan if v is None else v for v in c] for c in curves], float)
        per_seed.append(np.nanmean(arr, axis=0))
    return np.nanmean(np.array(per_seed), axis=0)


def probe_figures(df: pd.DataFrame, out: Path, pdf: bool = True) -> list[Path]:
    """Every probe figure the rows allow, PNG (and PDF) into ``out``: per (task, family,
    mods, modality), latent against step distance, the ROC curves and the trajectories."""
    from mmbench.report.plot import pyplot as _plt
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    fused = df[df["latent"] == FUSED]
    for key, g in fused.groupby(KEY, sort=True):
        task, variant, fam, mods, modality = key
        models = order_models(list(g["model"].unique()))
        levels = sorted(g["level"].unique())
        name = _stem(task, variant, fam, f"m{mods}", "" if modality == "any" else modality)
        where = (f"{task_display(task, variant)}, {family_display(fam)}"
                 + ("" if modality == "any" else f" on {modality}"))
        paths += _distances(plt, g, models, levels, out, name, where, pdf)
        paths += _rocs(plt, g, models, levels, out, name, where, pdf)
        paths += _trajectories(plt, g, models, levels, out, name, where, pdf)
    return paths


def _distances(plt, g: pd.DataFrame, models: list[str], levels: list[float], out: Path,
               name: str, where: str, pdf: bool) -> list[Path]:
    """Mean latent distance at each step distance, raw and relative to distance 1, clean
    (the lowest level) and corrupted (the highest), against the identity a metric gives."""
    from mmbench.report.plot import colour
    from mmbench.report.plot import save as _save
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.0))
    for m in models:
        for lv, style in ((levels[0], "-"), (levels[-1], "--")):
            curve = _gap_curve(g[(g["model"] == m) & (g["level"] == lv)])
            x = np.arange(1, len(curve) + 1)
            lab = f"{display(m)} level {lv:g}"
            axes[0].plot(x, curve, style, color=colour(m), marker="o", ms=2.5, label=lab)
            axes[1].plot(x, curve / curve[0], style, color=colour(m), marker="o", ms=2.5)
        if len(levels) == 1:
            break
    hmax = int(g["horizon"].max())
    axes[1].plot([1, hmax], [1, hmax], ":", color="#888", lw=1, label="|i - j|")
    axes[0].set_ylabel("mean ‖z_i − z_j‖")
    axes[1].set_ylabel("relative to step distance 1")
    for ax in axes:
        ax.set_xlabel("step distance |i − j|")
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[1].legend()
    fig.suptitle(f"Latent distance against step distance: {where} (mean over seeds)")
    paths = _save(fig, out, f"probe_distance_{name}", pdf)
    plt.close(fig)
    return paths


def _rocs(plt, g: pd.DataFrame, models: list[str], levels: list[float], out: Path,
          name: str, where: str, pdf: bool) -> list[Path]:
    """The anomaly score's ROC curve per model, one panel per corrupted level."""
    from mmbench.report.plot import colour
    from mmbench.report.plot import save as _save
    bad = [lv for lv in levels if lv > 0]
    if not bad:
        return []
    fig, axes = plt.subplots(1, len(bad), figsize=(max(4.2, 3.4 * len(bad)), 3.5),
                             squeeze=False)
    for ax, lv in zip(axes[0], bad, strict=True):
        for m in models:
            gm = g[(g["model"] == m) & (g["level"] == lv)]
            tprs = [t for t in (json.loads(x) for x in gm["roc_tpr"]) if t is not None]
            if not tprs:
                continue
            auc = np.nanmean(gm["auroc"].to_numpy(float))
            ax.plot(FPR_GRID, np.mean(tprs, axis=0), color=colour(m),
                    label=f"{display(m)} (AUROC {auc:.2f})")
        ax.plot([0, 1], [0, 1], ":", color="#888", lw=1)
        ax.set_title(f"level {lv:g}")
        ax.set_xlabel("false-positive rate")
        ax.set_ylabel("true-positive rate")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle(f"Corruption detection: anomaly score ROC (mean over seeds)\n{where}")
    paths = _save(fig, out, f"probe_roc_{name}", pdf)
    plt.close(fig)
    return paths


def _trajectories(plt, g: pd.DataFrame, models: list[str], levels: list[float], out: Path,
                  name: str, where: str, pdf: bool) -> list[Path]:
    """Episode 0 of the lowest seed per model on the PCA plane of its clean features,
    clean (the lowest level) beside corrupted (the highest)."""
    from mmbench.report.plot import save as _save
    shown = [levels[0]] + ([levels[-1]] if len(levels) > 1 else [])
    fig, axes = plt.subplots(len(models), len(shown), figsize=(3.3 * len(shown),
                             2.9 * len(models)), squeeze=False)
    drawn = False
    for i, m in enumerate(models):
        gm = g[g["model"] == m]
        seed = int(gm["seed"].min())
        for j, lv in enumerate(shown):
            ax = axes[i][j]
            rows = gm[(gm["seed"] == seed) & (gm["level"] == lv)]
            traj = json.loads(rows["trajectory"].iloc[0]) if len(rows) else None
            if not traj:
                ax.set_axis_off()
                continue
            xy, c = np.array(traj["xy"], float), np.array(traj["c"], float)
            ax.plot(xy[:, 0], xy[:, 1], color="#bbb", lw=0.6, zorder=1)
            cyclic = traj.get("colour") == "angle"
            sc = ax.scatter(xy[:, 0], xy[:, 1], c=c, s=7, zorder=2,
                            cmap="twilight" if cyclic else "viridis",
                            vmin=-np.pi if cyclic else None, vmax=np.pi if cyclic else None)
            ax.set_title(f"{display(m)} seed {seed}, {'clean' if lv == 0 else f'level {lv:g}'}")
            ax.set_xlabel("PC 1")
            ax.set_ylabel("PC 2")
            fig.colorbar(sc, ax=ax, label=traj.get("colour", ""))
            drawn = True
    paths: list[Path] = []
    if drawn:
        fig.suptitle(f"Fused latent of episode 0 on the clean features' PCA plane\n{where}")
        paths = _save(fig, out, f"probe_trajectory_{name}", pdf)
    plt.close(fig)
    return paths


# -- reading and the probe-only report -----------------------------------------------------

def _bundled_probe(path: Path) -> pd.DataFrame | None:
    """The probe cells a bundle packed (``probe/*.parquet``, verified), None without."""
    import io

    from mmbench.bundle import verified_members
    files = verified_members(path)
    frames = []
    for name, data in sorted(files.items()):
        if name.startswith("probe/") and name.endswith(".parquet"):
            try:
                frames.append(pd.read_parquet(io.BytesIO(data)))
            except Exception as e:  # pyarrow raises several types for a damaged file
                first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                raise ValueError(f"bundle '{path}': corrupt probe file '{name}': {first}"
                                 ) from None
    return pd.concat(frames, ignore_index=True) if frames else None


def load_probe(sources: list[Path]) -> pd.DataFrame | None:
    """The probe cells beside each results folder or packed in each bundle (none beside a
    file); from more than one source, each model named with its source, as
    ``load_sources`` does."""
    from mmbench.report.load import is_bundle, label_of
    frames = []
    for p in sources:
        if is_bundle(p) and Path(p).is_file():
            df = _bundled_probe(Path(p))
        elif Path(p).is_dir():
            df = read_probe(Path(p))
        else:
            continue
        if df is None:
            continue
        if len(sources) > 1:
            df = df.assign(model=df["model"].astype(str) + f" @ {label_of(Path(p))}")
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else None


def probe_section(probe: pd.DataFrame, fmt: str, figure_paths: list[Path] | None = None
                  ) -> str:
    """The probe's section of a report in ``fmt``."""
    tables = probe_tables(probe)
    if fmt == "markdown":
        return probe_markdown(tables)
    if fmt == "latex":
        return probe_latex(tables)
    return probe_html(tables, figure_paths or [])


def with_probe(text: str, probe: pd.DataFrame | None, fmt: str, figures_dir: Path | None = None
               ) -> str:
    """A rendered report (``report.render``) with the probe's section added: at the end of
    the Markdown, before ``\\end{document}`` of a standalone LaTeX document, before the
    end of the HTML page (with the probe figures, made in ``figures_dir`` or a temporary
    folder). Without probe rows the text is returned as it was."""
    if probe is None or probe.empty:
        return text
    if fmt == "markdown":
        return text + "\n" + probe_section(probe, fmt)
    if fmt == "latex":
        end = "\\end{document}\n"
        if text.endswith(end):
            return text[: -len(end)] + probe_section(probe, fmt) + end
        return text + "\n" + probe_section(probe, fmt)
    import tempfile
    end = "</body></html>\n"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(figures_dir) if figures_dir is not None else Path(tmp)
        section = probe_section(probe, "html", probe_figures(probe, folder,
                                                              pdf=figures_dir is not None))
    text = text.replace("</nav>", f'<a href="#probe">{PROBE_LINK}</a></nav>', 1)
    return (text[: -len(end)] + section + end) if text.endswith(end) else text + section


def probe_only(probe: pd.DataFrame, fmt: str, source: str, standalone: bool = False,
               figures_dir: Path | None = None) -> str:
    """The report of results that hold probe cells only."""
    import tempfile
    h = {"results": source, "runs": f"{probe['run_id'].nunique()} run(s)",
         "models": ", ".join(sorted(probe["model"].unique())),
         "seeds": ", ".join(str(s) for s in sorted(probe["seed"].unique())),
         "corruptions": ", ".join(sorted(probe["corruption"].unique()))}
    if fmt == "markdown":
        return ("# mmbench report\n\n" + "\n".join(f"- **{k}**: {v}" for k, v in h.items())
                + "\n\n" + probe_section(probe, fmt))
    if fmt == "latex":
        from mmbench.report import PREAMBLE
        body = ("\\section*{mmbench report}\n\\begin{itemize}\n"
                + "\n".join(f"\\item \\textbf{{{tex(k)}}}: {tex(v)}" for k, v in h.items())
                + "\n\\end{itemize}\n" + probe_section(probe, fmt))
        return PREAMBLE + body + "\\end{document}\n" if standalone else body
    from mmbench.report.html import CSS
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(figures_dir) if figures_dir is not None else Path(tmp)
        paths = probe_figures(probe, folder, pdf=figures_dir is not None)
        meta = "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>"
                       for k, v in h.items())
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<title>mmbench report</title><style>{CSS}</style></head><body>"
                f'<h1>mmbench report</h1><dl class="meta">{meta}</dl>'
                + probe_section(probe, "html", paths) + "</body></html>\n")


__all__ = ["ProbeTable", "load_probe", "probe_figures", "probe_latex", "probe_markdown",
           "probe_only", "probe_section", "probe_tables", "with_probe"]
