"""How long a report takes to import and build, today against a git ref, in one run.

    python bench/report.py [--before REF] [--repeats 5] [--seeds 5]

Each repeat times, in a fresh process (so that imports count as a user's ``mmbench
report`` pays them), and interleaved with the same code at ``--before`` (a ``git
worktree`` of REF, imported through ``PYTHONPATH``):

- ``import mmbench.report``;
- ``build``: ``mmbench.report.build(df, "published")`` of results drawn around the paper's
  published cells (``mmbench.coverage.published_world``: every table but the ablation,
  ``--seeds`` seeds a model, one draw from seed 0): the 27 tables, their statistics, the
  claims and the published comparison (1092 compared cells at 5 seeds);
- ``markdown``: ``render(df, "markdown", compare_with="published")`` of the same results
  (its own build included).

Medians over the repeats; ``vs before`` is the ref's time over today's (above 1: today is
faster). Each child also checks that its Markdown is the same as the first child's of its
tree, and the run says whether today's and the ref's are the same text. Compare rows of
one run only: the 2-vCPU machine is shared and its speed varies by up to 2x.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import hashlib, json, sys, time
t0 = time.perf_counter()
import mmbench.report as R
t1 = time.perf_counter()
from mmbench.coverage import published_world
from mmbench.report.published import published
pub = published()
df = published_world(pub[pub["table"] != "ablation"], 0.0,
                     ("fetch_slide_failure_2mods", "metricmm"), SEEDS, 0)
t2 = time.perf_counter()
R.build(df, "published")
t3 = time.perf_counter()
text = R.render(df, "markdown", compare_with="published", made_on=False)
t4 = time.perf_counter()
print(json.dumps({"import mmbench.report": t1 - t0, "build": t3 - t2, "markdown": t4 - t3,
                  "digest": hashlib.sha256(text.encode()).hexdigest(),
                  "from": R.__file__}))
"""


def child(tree: Path, seeds: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", CHILD.replace("SEEDS", str(seeds))],
                         env=env, cwd=tree, capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if not str(res["from"]).startswith(str(tree)):
        raise SystemExit(f"the child imported mmbench from {res['from']}, not {tree}")
    return res


def refuse(why: str) -> None:
    """A bad option: one line, exit 2, before any work."""
    print(f"error: {why}", file=sys.stderr)
    raise SystemExit(2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", help="a git ref to time side by side (a worktree of it)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=5, help="seeds a model in the results")
    args = ap.parse_args()
    if args.repeats < 1 or args.seeds < 3:
        refuse(f"--repeats {args.repeats} / --seeds {args.seeds}: need >= 1 / >= 3")
    if args.before and subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--verify", "-q", f"{args.before}^{{commit}}"],
            capture_output=True).returncode:
        refuse(f"--before {args.before!r}: not a commit of this repository")
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"today": ROOT}
        if args.before:
            wt = Path(tmp) / "before"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q",
                            str(wt), args.before], check=True)
            trees[f"@{args.before}"] = wt
        try:
            times: dict[str, dict[str, list[float]]] = {v: {} for v in trees}
            digests: dict[str, set[str]] = {v: set() for v in trees}
            for _ in range(args.repeats + 1):  # the first round warms the file cache
                for name, tree in trees.items():
                    res = child(tree, args.seeds)
                    digests[name].add(res.pop("digest"))
                    res.pop("from")
                    for k, v in res.items():
                        times[name].setdefault(k, []).append(v)
        finally:
            if args.before:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                                str(wt)], check=False)
    for name, d in digests.items():
        if len(d) != 1:
            raise SystemExit(f"{name}: the Markdown differed between repeats")
    print(f"report build, {args.seeds} seeds a model, median of {args.repeats} (+1 warm-up), "
          f"python {sys.version.split()[0]}")
    if args.before:
        same = digests["today"] == digests[f"@{args.before}"]
        print(f"Markdown today and at {args.before}: {'the same' if same else 'DIFFERENT'}")
    print(f"\n{'step':<24}" + "".join(f"{n:>16}" for n in trees)
          + ("   vs before" if args.before else ""))
    for step in times["today"]:
        med = {n: statistics.median(times[n][step][1:]) for n in trees}
        row = f"{step:<24}" + "".join(f"{med[n]:>15.2f}s" for n in trees)
        if args.before:
            row += f"{med[f'@{args.before}'] / med['today']:>11.2f}x"
        print(row)


if __name__ == "__main__":
    main()
