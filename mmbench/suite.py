"""``mmbench run SUITE.toml``: train every (variant, task, model, seed), evaluate every
(corruption, mods, persist) cell, write the report. Cells whose results exist are skipped,
finished runs are not retrained, and interrupted runs resume, so a suite can be rerun.

Suite files are data (see ``suites/quickstart.toml``)::

    [suite]      name, tasks, models, seeds, jobs (parallel workers), out, results, report
    [task.params] [train] [sac] [model] [corruption]   overrides of mmbench/config.py
    [[variants]] name = "...", plus overrides (e.g. task.params.sigma = 0.5)
    [evaluate]   corruptions (list or "all"), mods, persist, levels, episodes, checkpoint,
                 eval_seed, modality (list of modality names or "any", default ["any"])
    [[evaluate]] several blocks instead of one: the cells are their union
"""

from __future__ import annotations

import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from mmbench.config import deep_update, resolve
from mmbench.corruptions import CORRUPTIONS
from mmbench.models import MODELS
from mmbench.progress import progress_bar
from mmbench.protocol import PAPER_LEVELS
from mmbench.tasks import TASKS

OVERRIDE_SECTIONS = ("task", "train", "sac", "model", "corruption")


@dataclass
class Suite:
    name: str
    path: Path
    runs: list[dict[str, Any]]
    evaluate: dict[str, Any]  # the first [evaluate] block
    out: Path
    results: Path
    report: Path
    jobs: int = 1
    cells: list[tuple[dict[str, Any], str, int, int]] = field(default_factory=list)
    evaluations: list[dict[str, Any]] = field(default_factory=list)  # every block


def load_suite(path: Path) -> Suite:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"suite file '{path}' not found")
    spec = tomllib.loads(path.read_text())
    s = spec.get("suite", {})
    name = s.get("name", path.stem)
    for t in s.get("tasks", []):
        TASKS.entry(t)
    for m in s.get("models", []):
        MODELS.entry(m)
    base = {k: spec[k] for k in OVERRIDE_SECTIONS if k in spec}
    variants = spec.get("variants", [{"name": ""}])
    runs = []
    for var in variants:
        over = {k: v for k, v in var.items() if k != "name"}
        for task in s["tasks"]:
            for model in s["models"]:
                for seed in s.get("seeds", [0]):
                    o = deep_update(base, over)
                    o = deep_update(o, {"task": {"name": task}, "model": {"name": model},
                                        "seed": int(seed), "variant": var.get("name", "")})
                    runs.append(resolve(o))
    blocks = spec.get("evaluate", {})
    evs = []
    for block in (blocks if isinstance(blocks, list) else [blocks]):
        ev = {"corruptions": ["gaussian"], "mods": [1], "persist": [1], "episodes": 50,
              "levels": list(PAPER_LEVELS), "checkpoint": "best",
              "eval_seed": 0, "modality": ["any"], **block}
        if isinstance(ev["modality"], str):
            ev["modality"] = [ev["modality"]]
        if ev["corruptions"] != "all":
            for c in ev["corruptions"]:
                CORRUPTIONS.entry(c)
        evs.append(ev)
    return Suite(name, path, runs, evs[0], Path(s.get("out", f"runs/{name}")),
                 Path(s.get("results", f"results/{name}")),
                 Path(s.get("report", f"reports/{name}.md")), int(s.get("jobs", 1)),
                 evaluations=evs)


def _train_job(cfg: dict[str, Any], out: str) -> str:
    from mmbench.train import train
    return str(train(cfg, Path(out), progress=False))


def _eval_job(run_dir: str, corruption: str, mods: int, persist: int, ev: dict[str, Any],
              results: str, threads: int = 0, modality: str = "any") -> str:
    import torch

    from mmbench.evaluate import evaluate_run
    if threads:  # one thread per worker: two 2-thread workers on 2 cores run 3-5x slower
        torch.set_num_threads(threads)
    evaluate_run(Path(run_dir), corruption, mods, ev["levels"], int(ev["episodes"]), persist,
                 ev["checkpoint"], Path(results), int(ev["eval_seed"]), modality=modality)
    return run_dir


def _pool_map(jobs: int, fn, arglist: list[tuple], label: str, console) -> list[Any]:
    out = []
    with progress_bar(console=console) as bar:
        task = bar.add_task(label, total=len(arglist))
        if jobs <= 1:
            for args in arglist:
                out.append(fn(*args))
                bar.advance(task)
            return out
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            futs = [pool.submit(fn, *args) for args in arglist]
            for f in as_completed(futs):
                out.append(f.result())
                bar.advance(task)
    return out


def _cells(evaluations: list[dict[str, Any]], meta: dict[str, Any], families_for):
    """(block, mods, family, persist, modality) of every cell of a run, each once."""
    seen = set()
    for ev in evaluations:
        for m in ev["mods"]:
            fams = families_for(meta, m) if ev["corruptions"] == "all" else ev["corruptions"]
            for c in fams:
                for k in ev["persist"]:
                    for mod in ev["modality"]:
                        key = (int(m), c, int(k), mod, ev["checkpoint"], int(ev["eval_seed"]))
                        if key not in seen:
                            seen.add(key)
                            yield ev, int(m), c, int(k), mod


def run_suite(path: Path, jobs: int | None = None, console=None) -> Path:
    from rich.console import Console

    from mmbench.evaluate import families_for, load_run
    from mmbench.report import figures, render
    from mmbench.store import cell_name, read_results
    from mmbench.train import run_id, run_status

    console = console or Console()
    suite = load_suite(path)
    jobs = int(jobs or suite.jobs)
    if jobs > 1:
        for cfg in suite.runs:  # one torch thread per worker process
            cfg["train"]["threads"] = cfg["train"]["threads"] or 1
    todo = [(cfg, str(suite.out / (cfg["variant"] or ""))) for cfg in suite.runs
            if run_status(suite.out / (cfg["variant"] or "") / run_id(cfg), cfg) != "finished"]
    console.print(f"suite [bold]{suite.name}[/]: {len(suite.runs)} runs "
                  f"({len(suite.runs) - len(todo)} already trained), {jobs} worker(s)")
    _pool_map(jobs, _train_job, todo, "train", console)

    cells = []
    for cfg in suite.runs:
        run_dir = suite.out / (cfg["variant"] or "") / run_id(cfg)
        meta = load_run(run_dir)
        for ev, m, c, k, mod in _cells(suite.evaluations, meta, families_for):
            name = cell_name(meta["run_id"], c, m, k, ev["checkpoint"], int(ev["eval_seed"]),
                             mod)
            if not (suite.results / name).exists():
                cells.append((str(run_dir), c, int(m), int(k), ev, str(suite.results),
                              1 if jobs > 1 else 0, mod))
    console.print(f"evaluating {len(cells)} cell(s)")
    _pool_map(jobs, _eval_job, cells, "evaluate", console)

    df = read_results(suite.results)
    df = df[df["run_id"].isin([load_run(suite.out / (c["variant"] or "") / run_id(c))["run_id"]
                               for c in suite.runs])]
    suite.report.parent.mkdir(parents=True, exist_ok=True)
    suite.report.write_text(render(df, "markdown"))
    suite.report.with_suffix(".tex").write_text(render(df, "latex"))
    figures(df, suite.report.with_suffix(""))
    return suite.report
