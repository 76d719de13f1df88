"""The cost table: what each model cost to train on each task of a suite, from the
``"cost"`` that training wrote into each run folder's ``config.json``, beside the
evaluation speed the result rows carry. Methods compare by price as well as by return
(parameters, hours, throughput, memory), so the table sits next to the return tables."""

from __future__ import annotations

import html
import math

import pandas as pd

from mmbench.report.load import Run
from mmbench.report.names import display
from mmbench.report.tables import md, tex

#: (column, heading) in table order
HEADINGS = (("task", "Task"), ("model", "Model"), ("seeds", "Seeds"),
            ("parameters", "Parameters"), ("steps", "Env steps"), ("updates", "Updates"),
            ("hours", "Training hours"),
            ("env_sps", "Env steps/s"), ("update_sps", "Updates/s"),
            ("rss_mb", "Peak RSS (MB)"), ("gpu_mb", "Peak GPU (MB)"),
            ("eval_sps", "Eval steps/s"))
COST_NOTE = ("Parameters: encoders, fusion, actor and critic (the critic's target copy not "
             "counted). Env steps and updates: those the hours were spent on (each run's "
             "last training attempt; a range where seeds differ). Hours and steps per "
             "second: mean over seeds of each run's last training attempt; peak memory: "
             "the highest over seeds; eval steps/s: the mean over the results' cells.")


def _run_row(ru: Run) -> dict[str, object] | None:
    c = ru.cost
    if not c or "train_seconds" not in c:
        return None
    gpu = c.get("peak_gpu_mb")
    return {"task": ru.task + (f" ({ru.variant})" if ru.variant else ""), "model": ru.model,
            "run_id": ru.run_id, "parameters": sum(c.get("parameters", {}).values()),
            "steps": c.get("env_steps"), "updates": c.get("updates"),
            "hours": c["train_seconds"] / 3600, "env_sps": c.get("env_steps_per_second"),
            "update_sps": c.get("updates_per_second"), "rss_mb": c.get("peak_rss_mb"),
            "gpu_mb": float("nan") if gpu is None else gpu}


def cost_frame(runs: list[Run], df: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per (task, model): runs without a cost record (trained before it) left out;
    empty when none has one."""
    rows = [r for r in (_run_row(ru) for ru in runs) if r is not None]
    if not rows:
        return pd.DataFrame(columns=[k for k, _ in HEADINGS])
    f = pd.DataFrame(rows)
    f["eval_sps"] = float("nan")
    if df is not None and "steps_per_second" in df.columns:
        f["eval_sps"] = f["run_id"].map(df.groupby("run_id")["steps_per_second"].mean())
    f = f.astype({k: float for k in ("hours", "env_sps", "update_sps", "rss_mb", "gpu_mb",
                                     "eval_sps")})
    g = f.groupby(["task", "model"], sort=True)
    out = g.agg(seeds=("run_id", "nunique"), parameters=("parameters", "max"),
                hours=("hours", "mean"), env_sps=("env_sps", "mean"),
                update_sps=("update_sps", "mean"), rss_mb=("rss_mb", "max"),
                gpu_mb=("gpu_mb", "max"), eval_sps=("eval_sps", "mean"),
                steps=("steps", _span), updates=("updates", _span)).reset_index()
    return out[[k for k, _ in HEADINGS]]


def _span(values: pd.Series) -> str:
    """A count over seeds as one number, or lowest-highest where seeds differ; – unknown."""
    v = sorted({int(x) for x in values.dropna()})
    if not v:
        return "–"
    return f"{v[0]:,}" if len(v) == 1 else f"{v[0]:,}-{v[-1]:,}"


def _cell(key: str, v: object) -> str:
    if key == "model":
        return display(str(v))
    if isinstance(v, float) and math.isnan(v):
        return "–"
    if key in ("parameters", "seeds"):
        return f"{int(v):,}"
    if key == "hours":
        return f"{float(v):.3g}"
    return f"{float(v):,.1f}" if isinstance(v, float) else str(v)


def _cells(cost: pd.DataFrame) -> list[list[str]]:
    return [[_cell(k, r[k]) for k, _ in HEADINGS] for _, r in cost.iterrows()]


def cost_markdown(cost: pd.DataFrame) -> str:
    if cost.empty:
        return ""
    lines = ["## Cost", "", "| " + " | ".join(h for _, h in HEADINGS) + " |",
             "| " + " | ".join("---" for _ in HEADINGS) + " |"]
    lines += ["| " + " | ".join(md(c) for c in r) + " |" for r in _cells(cost)]  # data: quoted
    return "\n".join(lines) + "\n\n" + COST_NOTE + "\n"


def cost_latex(cost: pd.DataFrame) -> str:
    if cost.empty:
        return ""
    spec = "ll" + "r" * (len(HEADINGS) - 2)
    lines = ["\\begin{table}[t]\\centering\\small", f"\\caption{{Cost. {tex(COST_NOTE)}}}",
             f"\\begin{{tabular}}{{{spec}}}", "\\toprule",
             " & ".join(tex(h) for _, h in HEADINGS) + " \\\\", "\\midrule"]
    lines += [" & ".join(tex(c) for c in r) + " \\\\" for r in _cells(cost)]
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def cost_html(cost: pd.DataFrame) -> str:
    if cost.empty:
        return ""
    e = html.escape
    out = ['<h2 id="cost">Cost</h2><table><thead><tr>']
    out += [f"<th>{e(h)}</th>" for _, h in HEADINGS] + ["</tr></thead><tbody>"]
    out += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in _cells(cost)]
    out.append(f'</tbody></table><p class="note">{e(COST_NOTE)}</p>')
    return "".join(out)


__all__ = ["COST_NOTE", "HEADINGS", "cost_frame", "cost_html", "cost_latex", "cost_markdown"]
