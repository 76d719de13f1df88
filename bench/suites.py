"""Each shipped suite's size and estimated cost, from the plan and ``costs.json``.

    python bench/suites.py                  # docs/suites.md's table (Markdown), and the
                                            # paper grid's total (shared runs once)
    python bench/suites.py --write-headers  # refresh each suite file's "# Size:" and
                                            # "# Cost:" header lines (or its SIZE-COST mark)

The hours are ``mmbench run SUITE --dry-run``'s: per-step times measured by
``bench/cost.py`` times the plan's steps, updates and episodes, for the whole suite (as if
nothing were done). Suites sharing runs (same ``out``) each count those runs.
"""

from __future__ import annotations

import argparse
import re
import textwrap
from pathlib import Path

from mmbench.suite import load_suite, plan_suite
from mmbench.suite.cost import estimate_plan

ROOT = Path(__file__).resolve().parent.parent


def facts(path: Path) -> dict:
    s = load_suite(path)
    plan = plan_suite(s)
    tr, ev = estimate_plan(plan.train), estimate_plan(plan.cells)
    steps = {int(r.train.steps) for r in s.runs}
    return {
        "file": path.name, "runs": len(plan.train), "cells": len(plan.cells),
        # an adversary's cell is one budget: its episodes once (it has no levels)
        "episodes": sum((len(u.levels) or 1) * u.episodes for u in plan.cells),
        "steps": "/".join(f"{x:,}" for x in sorted(steps)),
        "cpu": (tr.hours.get("cpu"), ev.hours.get("cpu")),
        "gpu": (tr.hours.get("cuda"), ev.hours.get("cuda")), "out": str(s.out),
        "dims": (f"{len({r.task.name for r in s.runs})} task(s) x "
                 f"{len({r.model.name for r in s.runs})} model(s) x "
                 f"{len({r.seed for r in s.runs})} seed(s)"
                 + (f" x {len({r.variant for r in s.runs})} variants"
                    if len({r.variant for r in s.runs}) > 1 else "")),
    }


def hours(h: tuple[float | None, float | None]) -> str:
    """``train + evaluate`` hours."""
    if None in h:
        return "not measured"
    return " + ".join(f"{x:,.0f}" if x >= 10 else f"{x:.2f}" if x >= 0.01 else "<0.01"
                      for x in h)


def header(f: dict) -> list[str]:
    size = (f"{f['runs']} training runs ({f['dims']}) of {f['steps']} steps, "
            f"{f['cells']} evaluation cells, {f['episodes']:,} evaluation episodes.")
    cost = (f"(`mmbench run --dry-run`, per-step times of bench/cost.py): ~{hours(f['cpu'])} "
            f"CPU-hours (train + evaluate) on one core of this project's 2-vCPU machine; "
            f"GPU-hours: {hours(f['gpu'])}.")
    return [*textwrap.wrap(size, 90, initial_indent="# Size: ", subsequent_indent="#   ",
                          break_on_hyphens=False),
            *textwrap.wrap(cost, 90, initial_indent="# Cost ", subsequent_indent="#   ",
                          break_on_hyphens=False)]


def write_headers(paths: list[Path]) -> None:
    for p in paths:
        f = facts(p)
        text = p.read_text()
        lines, skip = [], False
        for x in text.splitlines():  # drop the old Size/Cost lines and their continuations
            skip = bool(re.match(r"# (Size|Cost)[: (]", x)) or (skip and x.startswith("#   "))
            if not skip:
                lines.append(x)
        text = "\n".join(lines) + "\n"
        new = "\n".join(header(f))
        if "SIZE-COST" in text:
            text = re.sub(r" ?SIZE-COST", "", text, count=1)
        # the header block ends at the first line that is not a comment
        body = text.splitlines()
        k = next(i for i, x in enumerate(body) if not x.startswith("#"))
        body[k:k] = new.splitlines()
        p.write_text("\n".join(body) + "\n")
        print(f"{p.name}: {' '.join(header(f))}")


#: the paper's experiments at its protocol (the CPU siblings are smoke runs of these)
PAPER_GRID = ["mujoco.toml", "mujoco-2mods.toml", "mujoco-persistent.toml",
              "noisy-training.toml", "fetch.toml", "pendulum-ablation-paper.toml",
              "pendulum-stochastic-paper.toml"]


def grid_total(paths: list[Path]) -> str:
    """Hours of the whole paper grid, each training run and each evaluation cell once
    (suites that share ``out`` share their runs)."""
    train, cells = {}, {}
    for p in paths:
        plan = plan_suite(load_suite(p))
        for u in plan.train:
            train[str(u.run_dir)] = u
        for c in plan.cells:
            cells[(str(c.run.run_dir), c.corruption, c.mods, c.persist, c.modality,
                   c.checkpoint, c.eval_seed, tuple(c.levels))] = c
    tr, ev = estimate_plan(list(train.values())), estimate_plan(list(cells.values()))
    return (f"| paper grid ({len(paths)} suites, shared runs once) | | {len(train)} | | "
            f"{len(cells)} | | {hours((tr.hours.get('cpu'), ev.hours.get('cpu')))} | "
            f"{hours((tr.hours.get('cuda'), ev.hours.get('cuda')))} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--write-headers", action="store_true")
    a = ap.parse_args()
    paths = sorted(ROOT.glob("suites/*.toml"))
    if a.write_headers:
        write_headers([p for p in paths if not p.name.startswith("fetch")])  # theirs
        return
    print("| suite | runs under | training runs | steps per run | cells | eval episodes | "
          "CPU-hours (train + evaluate) | GPU-hours |")
    print("|---|---|---|---|---|---|---|---|")
    for p in paths:
        f = facts(p)
        print(f"| `{f['file']}` | `{f['out']}` | {f['runs']} | {f['steps']} | {f['cells']} | "
              f"{f['episodes']:,} | {hours(f['cpu'])} | {hours(f['gpu'])} |")
    print(grid_total([ROOT / "suites" / n for n in PAPER_GRID]))


if __name__ == "__main__":
    main()
