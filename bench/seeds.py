"""Several seeds in one process: total env steps per second of N seeds trained as one
vmapped stack (``mmbench.seedstack``) against the same N seeds trained one after another
in the same process, steady state (after the warm-up, every step an update).

    python bench/seeds.py [--task pendulum-av] [--size 32] [--batch 64] [--model concat]
        [--seeds 1,2,5] [--steps 40] [--repeats 3] [--threads 1] [--device cpu|cuda]

Every trainer is built and warmed up first (``--warmup`` random steps and one update
round), then the variants take turns, ``--steps`` collected steps (each with its update)
per turn, ``--repeats`` turns each: ``alone`` is one trainer (N = 1, the baseline), ``stack
N`` is N trainers as one stack. A lone run's throughput times N is what N runs one after
another give; the ratio column compares each stack with that. Compare rows of one run
only (the machine is shared). Each turn's row prints as it is measured (a time limit that
stops the run keeps what it measured), the medians at the end.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mmbench.resolve import resolve
from mmbench.seedstack import StackedTrainers, collect_and_update
from mmbench.train import Trainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="pendulum-av")
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--model", default="concat")
    ap.add_argument("--critic", default="state", choices=["state", "latent"])
    ap.add_argument("--seeds", default="1,2,5", help="stack sizes N to time")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    sizes = [int(x) for x in args.seeds.split(",")]
    cfg = resolve({"task": {"name": args.task, "params": {"image_size": args.size}},
                   "model": {"name": args.model},
                   "sac": {"batch_size": args.batch, "critic_input": args.critic},
                   "train": {"device": args.device, "threads": args.threads,
                             "learning_starts": args.warmup, "buffer_size": 5000}})
    tmp = Path(tempfile.mkdtemp())
    variants: dict[str, tuple[list[Trainer], StackedTrainers | None]] = {}
    for n in sizes:
        ts = [Trainer(cfg.with_seed(s), tmp / f"n{n}", progress=False) for s in range(n)]
        for t in ts:
            t.begin_episodes()
        stack = StackedTrainers(ts, progress=False) if n > 1 else None
        variants["alone" if n == 1 else f"stack {n}"] = (ts, stack)
        collect_and_update(ts, stack, args.warmup + 1)  # the warm-up, then a first update round
    times: dict[str, list[float]] = {k: [] for k in variants}
    cuda = args.device == "cuda"
    print(f"{args.model} (critic_input={args.critic}) on {args.task} {args.size}x{args.size}, "
          f"batch {args.batch}, {args.device}, {args.threads} thread(s), torch "
          f"{torch.__version__}; {args.steps} steps per turn, median of {args.repeats}",
          flush=True)
    print(f"{'turn':<6}{'variant':<10}{'seeds':>6}{'env steps/s':>13}", flush=True)
    for turn in range(args.repeats):
        for name, (ts, stack) in variants.items():
            if cuda:
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            collect_and_update(ts, stack, args.steps)
            if cuda:
                torch.cuda.synchronize()
            times[name].append(time.perf_counter() - t0)
            print(f"{turn + 1:<6}{name:<10}{len(ts):>6}"
                  f"{len(ts) * args.steps / times[name][-1]:>13.1f}", flush=True)
    rate = {k: len(variants[k][0]) * args.steps / float(np.median(v)) for k, v in times.items()}
    base = rate.get("alone")
    print(f"{'variant':<10}{'seeds':>6}{'env steps/s':>13}{'vs N alone, one after another':>31}")
    for name, r in rate.items():
        n = len(variants[name][0])
        ratio = f"{r / base:.2f}x" if base else "n/a"
        print(f"{name:<10}{n:>6}{r:>13.1f}{ratio:>31}")


if __name__ == "__main__":
    main()
