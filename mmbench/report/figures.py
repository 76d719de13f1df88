"""The paper's figures with matplotlib, each as PNG and PDF.

* ``<label>.png`` — one severity curve per table: mean over seeds, a ± std band, one line
  per model (the same colour for a model in every figure);
* ``mujoco_grid`` — the paper's MuJoCo figure: rows = corruption families, one panel per
  task (one modality corrupted at a time);
* ``persistence_<task>_<family>_<mods>mods`` — persistent faults, one panel per K (3, 10);
* ``pendulum_ablation_<family>`` — MetricMM against its two loss ablations;
* ``pendulum_stochastic_<family>`` — one panel per dynamics-noise variant (sigma);
* ``learning_<task>`` — clean validation return vs environment steps from each run's
  ``log.csv``, mean and ± std band over seeds (needs the run folders: ``runs``);
* ``cost_<task>`` — each run's evaluated return against what it cost to train (training
  hours from its ``config.json`` cost record), clean and corrupted (needs the runs).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from mmbench.report.adversary import fingerprint_figures, split
from mmbench.report.load import Run, find_runs
from mmbench.report.names import (
    MUJOCO_ORDER,
    OURS_ORDER,
    display,
    family_display,
    order_models,
    task_display,
)
from mmbench.report.plot import colour
from mmbench.report.plot import pyplot as _plt
from mmbench.report.plot import save as _save
from mmbench.report.tables import Table, build_tables


def _curve(ax, t: Table, models: list[str] | None = None, style: str = "-",
           label_suffix: str = "") -> None:
    for m in models or t.models:
        if m not in t.mean.index or t.mean.loc[m].isna().all():
            continue
        mu = t.mean.loc[m].to_numpy(float)
        sd = np.nan_to_num(t.std.loc[m].to_numpy(float))
        x = np.array(t.columns, float)
        ok = ~np.isnan(mu)
        ax.plot(x[ok], mu[ok], style, marker="o", ms=3, color=colour(m), lw=1.6 if
                m == "metricmm" else 1.1, label=display(m) + label_suffix)
        ax.fill_between(x[ok], (mu - sd)[ok], (mu + sd)[ok], color=colour(m), alpha=0.15,
                        lw=0)
    ax.grid(alpha=0.3)


def _legend(fig, axes) -> None:
    handles, labels = {}, []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    if labels:
        fig.legend([handles[lab] for lab in labels], labels, loc="lower center",
                   ncol=min(len(labels), 7), frameon=False, bbox_to_anchor=(0.5, 0.0))


def severity_figures(tables: list[Table], out: Path, pdf: bool = True) -> list[Path]:
    plt = _plt()
    paths = []
    for t in tables:
        if t.kind != "severity" or int(t.mean.notna().any(axis=0).sum()) < 2:
            continue  # a curve needs two levels with data
        fig, ax = plt.subplots(figsize=(4.8, 3.3))
        _curve(ax, t)
        ax.set_xlabel("corruption probability per step")
        ax.set_ylabel("return")
        k = t.key
        ax.set_title(f"{task_display(str(k['task']), str(k['variant']))}: "
                     f"{family_display(str(k['corruption']))}, {k['mods']} mod."
                     + (f", K={k['persist']}" if k["persist"] != 1 else ""))
        ax.legend(ncol=2)
        fig.text(0.01, 0.01, t.band_text, fontsize=5.5, color="#444", wrap=True)
        paths += _save(fig, out, t.label, pdf, rect=(0, 0.05, 1, 1))
        plt.close(fig)
    return paths


def _pick(tables: list[Table], **key) -> Table | None:
    for t in tables:
        if t.kind == "severity" and all(t.key[k] == v for k, v in key.items()):
            return t
    return None


def mujoco_grid(tables: list[Table], out: Path, pdf: bool = True) -> list[Path]:
    sev = [t for t in tables if t.kind == "severity" and str(t.key["task"]).startswith(
        "mujoco/") and t.key["mods"] == 1 and t.key["persist"] == 1
        and t.key["checkpoint"] == "best" and not t.key["variant"]]
    if not sev:
        return []
    tasks = sorted({t.key["task"] for t in sev}, key=lambda x: (
        MUJOCO_ORDER.index(x) if x in MUJOCO_ORDER else 99, x))
    fams = sorted({t.key["corruption"] for t in sev})
    plt = _plt()
    fig, axes = plt.subplots(len(fams), len(tasks), squeeze=False,
                             figsize=(2.6 * len(tasks), 2.1 * len(fams) + 0.6))
    for i, f in enumerate(fams):
        for j, task in enumerate(tasks):
            ax = axes[i, j]
            t = _pick(sev, task=task, corruption=f)
            if t is None:
                ax.set_axis_off()
                continue
            _curve(ax, t)
            if i == 0:
                ax.set_title(task_display(task))
            if j == 0:
                ax.set_ylabel(f"{family_display(f)}\nreturn")
            if i == len(fams) - 1:
                ax.set_xlabel("corruption probability")
    _legend(fig, axes)
    paths = _save(fig, out, "mujoco_grid", pdf, rect=(0, 0.06, 1, 1), dpi=110)
    plt.close(fig)
    return paths


def persistence(tables: list[Table], out: Path, pdf: bool = True) -> list[Path]:
    groups: dict[tuple, list[Table]] = {}
    for t in tables:
        if t.kind == "severity" and t.key["persist"] != 1 and t.key["checkpoint"] == "best":
            k = (t.key["task"], t.key["variant"], t.key["corruption"], t.key["mods"])
            groups.setdefault(k, []).append(t)
    plt = _plt()
    paths = []
    for (task, variant, fam, mods), ts in sorted(groups.items(), key=str):
        ts.sort(key=lambda t: t.key["persist"])
        fig, axes = plt.subplots(1, len(ts), squeeze=False, sharey=True,
                                 figsize=(3.4 * len(ts), 3.0))
        for ax, t in zip(axes[0], ts, strict=True):
            _curve(ax, t)
            ax.set_title(f"{task_display(str(task), str(variant))}, "
                         f"{family_display(str(fam))}: K = {t.key['persist']}")
            ax.set_xlabel("corruption probability")
        axes[0, 0].set_ylabel("return")
        _legend(fig, axes)
        name = "_".join(["persistence", str(task).replace("/", "_"), str(variant), str(fam),
                         f"{mods}mods"]).replace("__", "_").lower()
        paths += _save(fig, out, name, pdf, rect=(0, 0.1, 1, 1))
        plt.close(fig)
    return paths


def pendulum_panels(tables: list[Table], out: Path, pdf: bool = True) -> list[Path]:
    plt = _plt()
    paths = []
    pend = [t for t in tables if t.kind == "severity" and t.key["task"] == "pendulum-av"
            and t.key["persist"] == 1 and t.key["checkpoint"] == "best"]
    ablations = {"metricmm-noinv", "metricmm-nometric"}
    for t in pend:  # the loss ablation: MetricMM and its ablations only
        ms = [m for m in OURS_ORDER if m in t.models]
        if not ablations & set(ms) or "metricmm" not in ms:
            continue
        fig, ax = plt.subplots(figsize=(4.0, 3.0))
        _curve(ax, t, ms)
        ax.set_title(f"Pendulum loss ablation: {family_display(str(t.key['corruption']))}"
                     + (f" ({t.key['variant']})" if t.key["variant"] else ""))
        ax.set_xlabel("corruption probability")
        ax.set_ylabel("return")
        ax.legend()
        name = "_".join(p for p in ("pendulum_ablation", str(t.key["variant"]),
                                    str(t.key["corruption"]), f"{t.key['mods']}mods") if p)
        paths += _save(fig, out, name.lower(), pdf)
        plt.close(fig)
    by: dict[tuple, list[Table]] = {}
    for t in pend:  # the stochastic pendulum: one panel per dynamics variant
        by.setdefault((t.key["corruption"], t.key["mods"]), []).append(t)
    for (fam, mods), ts in sorted(by.items(), key=str):
        if len({t.key["variant"] for t in ts}) < 2:
            continue
        from mmbench.report.tables import _natural
        ts.sort(key=lambda t: _natural((t.key["variant"],)))
        fig, axes = plt.subplots(1, len(ts), squeeze=False, sharey=True,
                                 figsize=(3.0 * len(ts), 3.0))
        for ax, t in zip(axes[0], ts, strict=True):
            _curve(ax, t)
            ax.set_title(f"{t.key['variant'] or 'default'}: {family_display(str(fam))}")
            ax.set_xlabel("corruption probability")
        axes[0, 0].set_ylabel("return")
        _legend(fig, axes)
        name = f"pendulum_stochastic_{fam}_{mods}mods".lower()
        paths += _save(fig, out, name, pdf, rect=(0, 0.1, 1, 1))
        plt.close(fig)
    return paths


def learning_curves(runs: list[Run], out: Path, pdf: bool = True) -> list[Path]:
    """Clean validation return vs steps per (task, variant): mean and band over seeds."""
    if not runs:
        return []
    plt = _plt()
    paths = []
    tasks = sorted({(r.task, r.variant) for r in runs})
    for task, variant in tasks:
        mine = [r for r in runs if (r.task, r.variant) == (task, variant)]
        fig, ax = plt.subplots(figsize=(4.8, 3.2))
        for m in order_models(list({r.model for r in mine})):
            curves = []
            for r in mine:
                if r.model != m:
                    continue
                ev = r.log.dropna(subset=["eval_return"])
                curves.append(ev.groupby("step")["eval_return"].mean().rename(r.seed))
            if not curves:
                continue
            mat = pd.concat(curves, axis=1).sort_index()
            mu = mat.mean(axis=1)
            sd = mat.std(axis=1, ddof=1).fillna(0.0)
            x = mat.index.to_numpy(float)
            ax.plot(x, mu, color=colour(m), marker="o", ms=2.5,
                    label=f"{display(m)} ({mat.shape[1]} seed{'s' if mat.shape[1] > 1 else ''})")
            ax.fill_between(x, mu - sd, mu + sd, color=colour(m), alpha=0.15, lw=0)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("clean validation return")
        ax.set_title(f"Learning curves: {task_display(task, variant)}")
        ax.grid(alpha=0.3)
        ax.legend()
        name = "_".join(p for p in ("learning", task.replace("/", "_"), variant) if p).lower()
        paths += _save(fig, out, name, pdf)
        plt.close(fig)
    return paths


def _run_returns(df: pd.DataFrame) -> pd.DataFrame:
    """Per run id: mean return of its clean episodes (level 0) and of its corrupted ones
    (every family and level above 0 together)."""
    clean = df["level"].astype(float) == 0.0
    out = pd.DataFrame({"clean": df[clean].groupby("run_id")["return"].mean(),
                        "corrupted": df[~clean].groupby("run_id")["return"].mean()})
    return out


def cost_figures(runs: list[Run], df: pd.DataFrame, out: Path, pdf: bool = True) -> list[Path]:
    """Return against training cost per (task, variant): one point per run (seed), filled
    for its clean return and hollow for its mean corrupted return, the model's colour;
    methods to the upper left buy robustness cheaply. Runs without a cost record (trained
    before it was written) or without result rows are left out."""
    returns = _run_returns(df) if {"run_id", "level", "return"} <= set(df.columns) else None
    priced = [r for r in runs if r.cost.get("train_seconds") and returns is not None
              and r.run_id in returns.index]
    if not priced:
        return []
    plt = _plt()
    paths = []
    for task, variant in sorted({(r.task, r.variant) for r in priced}):
        mine = [r for r in priced if (r.task, r.variant) == (task, variant)]
        fig, ax = plt.subplots(figsize=(4.8, 3.2))
        for m in order_models(list({r.model for r in mine})):
            pts = [(r.cost["train_seconds"] / 3600, returns.loc[r.run_id]) for r in mine
                   if r.model == m]
            x = np.array([h for h, _ in pts])
            n = len(pts)
            ax.scatter(x, [v["clean"] for _, v in pts], color=colour(m), s=18,
                       label=f"{display(m)} clean ({n} seed{'s' if n > 1 else ''})")
            ax.scatter(x, [v["corrupted"] for _, v in pts], facecolors="none",
                       edgecolors=colour(m), s=18, label=f"{display(m)} corrupted")
        ax.set_xlabel("training hours (wall clock, per run)")
        ax.set_ylabel("mean evaluation return")
        ax.set_title(f"Return against training cost: {task_display(task, variant)}")
        ax.grid(alpha=0.3)
        ax.legend()
        name = "_".join(p for p in ("cost", task.replace("/", "_"), variant) if p).lower()
        paths += _save(fig, out, name, pdf)
        plt.close(fig)
    return paths


def figures(df: pd.DataFrame, out_dir: Path, runs: Path | list[Run] | None = None,
            tables: list[Table] | None = None, pdf: bool = True,
            cost_runs: list[Run] | None = None) -> list[Path]:
    """Every figure the results (and run folders) allow, PNG and PDF, into ``out_dir``.

    ``runs``: a folder searched for run folders (their ``log.csv``), restricted to the runs
    the results came from, or a list of already-found runs. ``cost_runs``: more runs that
    carry only a cost record (a bundle's configs), for the cost figure. An adversary's rows
    give the reliance fingerprint. ``pdf=False``: PNG only.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    df, adv = split(df)  # an adversary's rows: the reliance fingerprint only
    if df.empty:
        return fingerprint_figures(adv, out_dir, pdf)
    tables = build_tables(df) if tables is None else tables
    paths = severity_figures(tables, out_dir, pdf)
    paths += mujoco_grid(tables, out_dir, pdf)
    paths += persistence(tables, out_dir, pdf)
    paths += pendulum_panels(tables, out_dir, pdf)
    if isinstance(runs, (str, Path)):
        ids = set(df["run_id"].astype(str)) if "run_id" in df.columns else None
        ids = ids if ids and ids != {""} else None
        runs = find_runs(Path(runs), ids)
    paths += learning_curves(list(runs or []), out_dir, pdf)
    paths += cost_figures(list(runs or []) + list(cost_runs or []), df, out_dir, pdf)
    paths += fingerprint_figures(adv, out_dir, pdf)
    return paths
