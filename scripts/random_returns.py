"""Measure a uniform-random policy's return on every task and store it as package data.

The report's normalised AUC puts a random policy's return at 0 and a model's own clean
return at 1 (``mmbench.stats.normalised_auc``), so each task needs that floor measured once.
Actions are drawn from the action space seeded per episode; the rendering is made as cheap
as each task allows (it does not change the return). Writes
``mmbench/data/random_returns.json`` with the command, date, episodes and each task's mean
and standard deviation.

    .venv/bin/python scripts/random_returns.py [--episodes 50] [--tasks a,b]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
from pathlib import Path

import numpy as np

from mmbench.io import atomic_write_text
from mmbench.tasks import TASKS, make_task, task_parameters

OUT = Path(__file__).resolve().parents[1] / "mmbench" / "data" / "random_returns.json"
CHEAP = {"image_size": 24, "quality": "fast", "points": 16, "segmentation": False}


def random_returns(task: str, episodes: int, seed: int = 0) -> list[float]:
    params = {k: v for k, v in CHEAP.items() if k in task_parameters(task)}
    env = make_task(task, params)
    out = []
    for ep in range(episodes):
        env.reset(seed=seed * 100_003 + ep)
        env.action_space.seed(seed * 100_003 + ep)
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            total += float(r)
            done = term or trunc
        out.append(total)
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--tasks", default="")
    a = ap.parse_args()
    tasks = a.tasks.split(",") if a.tasks else TASKS.names()
    old = json.loads(OUT.read_text())["tasks"] if OUT.exists() else {}
    for t in tasks:
        r = np.array(random_returns(t, a.episodes))
        old[t] = {"mean": round(float(r.mean()), 4), "std": round(float(r.std(ddof=1)), 4),
                  "episodes": a.episodes, "defaults": {k: v for k, v in
                                                       task_parameters(t).items()
                                                       if k in ("max_steps", "reward",
                                                                "sigma")}}
        print(f"{t}: {r.mean():.3f} ± {r.std(ddof=1):.3f} over {a.episodes} episodes",
              flush=True)
    doc = {"about": "uniform-random policy return per task (default task parameters), the "
                    "0 of the report's normalised AUC; made by scripts/random_returns.py",
           "made": f"{dt.date.today()} on {platform.machine()} {platform.processor() or ''}"
                   .strip(), "tasks": dict(sorted(old.items()))}
    atomic_write_text(OUT, json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
