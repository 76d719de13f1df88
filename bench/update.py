"""Time one SAC update (encoders + fusion + SAC) per configuration, as ratios in one run.

    python bench/update.py [--task pendulum-av] [--size 84] [--batch 256] [--model metricmm]
        [--device cpu|cuda] [--repeats 5]

The paper's pixel update on 2 CPU cores costs 0.3-1.3 s (MEASURED.md); compare the rows
of one run, never figures across runs (shared machines vary by 2x).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from mmbench.agent import batch_to_torch, build_agent
from mmbench.config import resolve
from mmbench.replay import FrameReplay
from mmbench.tasks import make_env


def fill(cfg, n: int = 600) -> tuple:
    env = make_env(cfg["task"])
    rb = FrameReplay(n + 10, env.observation_space, env.action_space.shape[0],
                     env.unwrapped.state_dim, np.random.default_rng(0))
    obs, info = env.reset(seed=0)
    rb.start_episode(obs, info["state"])
    for _ in range(n):
        a = env.action_space.sample()
        obs, r, term, trunc, info = env.step(a)
        rb.add(a, r, term, obs, info["state"])
        if term or trunc:
            obs, info = env.reset()
            rb.start_episode(obs, info["state"])
    return env, rb


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="pendulum-av")
    p.add_argument("--size", type=int, default=84)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--model", default="metricmm")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    configs = [("fp32", False, False), ("fp32 channels_last", True, False),
               ("bf16 channels_last", True, True)]
    rows = []
    for name, cl, bf16 in configs:
        cfg = resolve({"task": {"name": args.task, "params": {"image_size": args.size}},
                       "model": {"name": args.model}, "sac": {"batch_size": args.batch},
                       "train": {"device": args.device, "channels_last": cl, "bf16": bf16}})
        env, rb = fill(cfg)
        agent = build_agent(cfg, env, torch.device(args.device))
        batch = batch_to_torch(rb.sample(args.batch), agent.device)
        agent.update(batch)  # warm-up
        times = []
        for _ in range(args.repeats):
            if args.device == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            agent.update(batch_to_torch(rb.sample(args.batch), agent.device))
            if args.device == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
        rows.append((name, float(np.median(times))))
    base = rows[0][1]
    print(f"SAC update, {args.model} on {args.task} {args.size}x{args.size}, batch "
          f"{args.batch}, {args.device}, torch threads {torch.get_num_threads()}")
    print(f"{'configuration':<22}{'s/update':>10}{'ratio vs fp32':>16}")
    for name, t in rows:
        print(f"{name:<22}{t:>10.3f}{base / t:>16.2f}x")


if __name__ == "__main__":
    main()
