"""Writes the bytecode of the modules a run imports, and of nothing else, for the set-up.

Why: where ``PYTHONDONTWRITEBYTECODE`` is set (this project's machines) or the venv is
read-only, every new Python process (each suite worker, each CLI call) compiles again
whatever has no ``.pyc``: torch alone is ~2,400 modules, ~7 s a process. ``uv pip install
--compile-bytecode`` compiles all of site-packages (~20 s on 2 cores, most of it modules
no run imports); importing what a run imports, with bytecode writing on, compiles exactly
those, in two processes side by side (~10 s). A module outside these lists still works: it
compiles on its first import, as it would without this script.

    python scripts/warm_bytecode.py            # called by scripts/setup.sh
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

#: what a run imports (its processes checked for modules without bytecode after a tiny
#: quickstart), in two groups, one process each: the CLI, training and evaluation (torch,
#: Gymnasium, MuJoCo, the optimisers' torch._dynamo, TensorBoard's writer); the results,
#: the report and its figures, the statistics (sympy first: torch._dynamo imports it)
GROUPS = (
    ["mmbench.cli", "mmbench.train", "mmbench.evaluate", "mmbench.suite.runner",
     "mmbench.suite.backends", "mmbench.tasks.fetch", "mmbench.tasks.mujoco", "mujoco.egl",
     "torch._dynamo", "torch.utils.tensorboard", "torch.optim", "torch.utils.serialization",
     "filelock"],
    ["sympy", "pandas", "pyarrow.parquet", "matplotlib.pyplot", "matplotlib.backends.backend_agg",
     "matplotlib.backends.backend_pdf", "scipy.stats", "mmbench.report", "mmbench.results",
     "mmbench.probe", "pyarrow.dataset", "PIL.PngImagePlugin", "rich.progress", "typer"],
)


def main() -> int:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.setdefault("MPLBACKEND", "Agg")
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", "; ".join(f"import {m}" for m in g)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True) for g in GROUPS]
    failed = 0
    for p, group in zip(procs, GROUPS, strict=True):
        _, err = p.communicate()
        if p.returncode:
            failed += 1
            last = (err.strip().splitlines() or ["?"])[-1]
            print(f"setup: warning: importing {', '.join(group)} failed ({last})",
                  file=sys.stderr)
    print(f"setup: bytecode of what a run imports written in "
          f"{time.perf_counter() - t0:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
