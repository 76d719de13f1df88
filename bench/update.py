"""Time one SAC update (encoders + fusion + SAC) per configuration, as ratios in one run.

    python bench/update.py [--task pendulum-av] [--size 84] [--batch 256] [--model metricmm]
        [--device cpu|cuda] [--repeats 5] [--points 1024] [--configs fp32 ...]

With a point-cloud task (``--task fetch/Slide-v4``) it also times the SetTransformer alone,
forward + backward on a batch of stacked clouds (``--points`` each, 3 frames), the part
that dominates the Fetch update on a CPU (~26 s at 1000 points, batch 256, idle 2 cores).

    python bench/update.py --levers [--size 32 --batch 64 --model concat --critic latent]
        [--threads 2] [--levers-only compile,bf16]

``--levers`` times each throughput lever of the update alone and together, one agent per
row, the rows interleaved update by update (same batches, same machine load); the
speed-ups are against the first row, the update before the levers (foreach Adam, next_obs
through autograd), and the second row is the default; the first update's time
(compilation) is shown apart.
``--input-prep`` times the CNN's input preparation as written in ``encoders.py`` (uint8 ->
float, then NCHW -> NHWC) against the same values with the layout changed on the uint8
tensor first (4x fewer bytes moved by the transpose), a change measured here only.

    python bench/update.py --memory [--size 32 --batch 64 --model concat --critic latent]
        [--threads 1] [--set train.adam=foreach ...]

``--memory`` times ``train.keep_memory`` (glibc keeps freed blocks instead of returning
them to the OS), a setting of the whole process: two worker processes, one with it and
one without, take turns update by update (same batches, same machine load), and each
reports its page faults and system time per update beside its time.

    python bench/update.py --adam [--size 32 --batch 64 --model metricmm --critic state]

``--adam`` times ``mmbench.sac.Adam`` (torch's Adam without the guards that import
``torch._dynamo``) against ``torch.optim.Adam``: in fresh processes, alternately, the
seconds from ``import torch`` to a first optimiser step (what every training process
pays once); then in this process one agent with each, updates interleaved on the same
batches and generators, ms an update, and whether their weights end bit for bit equal.

The paper's pixel update on 2 CPU cores costs 0.3-1.3 s; compare the rows
of one run, never figures across runs (shared machines vary by 2x).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from mmbench.agent import batch_to_torch, build_agent
from mmbench.config import ConfigError, parse_sets
from mmbench.replay import FrameReplay
from mmbench.resolve import resolve
from mmbench.tasks import make_env


def encoder_time(shape: tuple[int, ...], batch: int, device: str, repeats: int) -> float:
    """Median seconds of one SetTransformer forward + backward on (batch, *shape) clouds
    whose points fill the crop (no padding: the worst case)."""
    from mmbench.models.encoders import SetTransformerEncoder

    enc = SetTransformerEncoder(shape, 64).to(device)
    x = (torch.rand(batch, *shape, device=device) + 0.1)
    times = []
    for i in range(repeats + 1):
        if device == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        enc(x).square().mean().backward()
        if device == "cuda":
            torch.cuda.synchronize()
        if i:  # the first call warms up
            times.append(time.perf_counter() - t)
    return float(np.median(times))


def fill(cfg, n: int = 600) -> tuple:
    env = make_env(cfg.task)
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


#: the levers of ``--levers``: name -> --set overrides on top of the row's base config.
#: The first row is the update as it ran before the levers (the speed-ups are against it);
#: ``default`` is today's (fused Adam, next_obs without autograd).
BEFORE = "levers off"
LEVERS: dict[str, list[str]] = {
    BEFORE: ["train.adam=foreach", "train.next_no_grad=false"],
    "default": [],
    "adam foreach": ["train.adam=foreach"],
    "next_obs with autograd": ["train.next_no_grad=false"],
    "channels_last off": ["train.channels_last=false"],
    "compile": ["train.compile=true"],
    "bf16": ["train.bf16=true"],
}


def _base_config(args: argparse.Namespace) -> dict:
    """The config of ``--levers``' and ``--memory``'s agents before their overrides."""
    return {"task": {"name": args.task, "params": {"image_size": args.size}},
            "model": {"name": args.model},
            "sac": {"batch_size": args.batch, "critic_input": args.critic},
            "train": {"device": args.device}}


def lever_table(args: argparse.Namespace) -> None:
    """Each lever alone and the kept ones together, interleaved update by update."""
    names = (list(LEVERS) if not args.levers_only
             else [BEFORE, "default", *args.levers_only.split(",")])
    unknown = [n for n in names if n not in LEVERS]
    if unknown:
        raise SystemExit(f"error: lever {unknown[0]!r}; valid choices: {', '.join(LEVERS)}")
    base = _base_config(args)
    env, rb = fill(resolve(base), 300)
    agents = {}
    for name in names:
        cfg = resolve(base, parse_sets(LEVERS[name]))
        torch.manual_seed(0)
        agent = build_agent(cfg, env, torch.device(args.device))
        agents[name] = agent
    batches = [batch_to_torch(rb.sample(args.batch), torch.device(args.device))
               for _ in range(4)]
    first: dict[str, float] = {}
    times: dict[str, list[float]] = {n: [] for n in names}
    cuda = args.device == "cuda"
    for i in range(args.repeats + 2):
        for name, agent in agents.items():
            if cuda:
                torch.cuda.synchronize()
            t = time.perf_counter()
            float(agent.update(batches[i % len(batches)])["critic_loss"])
            dt = time.perf_counter() - t
            if i == 0:
                first[name] = dt  # compilation lands here
            elif i >= 2:
                times[name].append(dt)
    med = {n: float(np.median(times[n])) for n in names}
    print(f"SAC update levers, {args.model} (critic_input={args.critic}) on {args.task} "
          f"{args.size}x{args.size}, batch {args.batch}, {args.device}, torch "
          f"{torch.__version__}, {torch.get_num_threads()} threads, median of {args.repeats}")
    print(f"{'lever':<22}{'ms/update':>11}{'speed-up':>10}{'first update s':>16}")
    for n in names:
        print(f"{n:<22}{1e3 * med[n]:>11.1f}{med[BEFORE] / med[n]:>9.2f}x"
              f"{first[n]:>16.1f}")


FIRST_STEP = """
import sys, time
t = time.perf_counter()
import torch
import mmbench.sac
t0 = time.perf_counter()
net = torch.nn.Linear(8, 8)
opt = (mmbench.sac.Adam if sys.argv[1] == "ours" else torch.optim.Adam)(net.parameters())
net(torch.ones(2, 8)).sum().backward()
opt.step()
print(time.perf_counter() - t0, "torch._dynamo" in sys.modules)
"""


def adam_table(args: argparse.Namespace) -> None:
    """``mmbench.sac.Adam`` against torch's: the first step in a fresh process, then
    updates interleaved in this one (same batches and generators, weights compared)."""
    import subprocess
    first: dict[str, list[float]] = {"torch.optim.Adam": [], "mmbench.sac.Adam": []}
    dynamo = {}
    for _ in range(args.repeats):
        for name, arg in (("torch.optim.Adam", "torch"), ("mmbench.sac.Adam", "ours")):
            out = subprocess.run([sys.executable, "-c", FIRST_STEP, arg], check=True,
                                 capture_output=True, text=True).stdout.split()
            first[name].append(float(out[0]))
            dynamo[name] = out[1]
    cfg = resolve(_base_config(args))
    env, rb = fill(cfg, 300)
    import mmbench.sac as sac
    ours, agents = sac.Adam, {}
    for name in first:  # the agent is built with the class ``mmbench.sac.Adam`` names
        sac.Adam = torch.optim.Adam if name.startswith("torch") else ours
        try:
            torch.manual_seed(0)
            agent = build_agent(cfg, env, torch.device(args.device))
        finally:
            sac.Adam = ours
        agent.set_rng(torch.Generator(device=args.device).manual_seed(0))
        agents[name] = agent
    batches = [batch_to_torch(rb.sample(args.batch), torch.device(args.device))
               for _ in range(4)]
    times: dict[str, list[float]] = {n: [] for n in agents}
    for i in range(args.repeats * 10 + 2):
        for name, agent in agents.items():
            t = time.perf_counter()
            float(agent.update(batches[i % len(batches)])["critic_loss"])
            if i >= 2:
                times[name].append(time.perf_counter() - t)
    a, b = agents.values()
    n_up = len(times[next(iter(times))])
    same = all(torch.equal(x, y) for x, y in zip(a.state_dict().values(),
                                                b.state_dict().values(), strict=True))
    print(f"Adam with and without torch's dynamo guards, {args.model} "
          f"(critic_input={args.critic}) on {args.task} {args.size}x{args.size}, batch "
          f"{args.batch}, {torch.get_num_threads()} threads; first step: median of "
          f"{args.repeats} fresh processes; updates: median of {n_up}")
    print(f"{'optimiser':<18}{'first step s':>13}{'imports dynamo':>16}{'ms/update':>11}")
    for n in agents:
        print(f"{n:<18}{np.median(first[n]):>13.2f}{dynamo[n]:>16}"
              f"{1e3 * np.median(times[n]):>11.1f}")
    print(f"weights after {n_up + 2} updates each: "
          f"{'bit for bit the same' if same else 'DIFFERENT'}")


def _memory_worker(conn, args: argparse.Namespace, keep: bool) -> None:
    """One side of ``--memory``: builds the agent, then one update per message."""
    import resource

    from mmbench.memory import keep_freed_memory

    if keep:
        keep_freed_memory()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = resolve(_base_config(args), parse_sets(args.set))
    env, rb = fill(cfg, 300)
    torch.manual_seed(0)
    agent = build_agent(cfg, env, torch.device(args.device))
    batches = [batch_to_torch(rb.sample(args.batch), agent.device) for _ in range(4)]
    conn.send("ready")
    i = 0
    while conn.recv():
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t = time.perf_counter()
        float(agent.update(batches[i % len(batches)])["critic_loss"])
        dt = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        conn.send((dt, r1.ru_minflt - r0.ru_minflt, r1.ru_utime - r0.ru_utime,
                   r1.ru_stime - r0.ru_stime))
        i += 1


def memory_table(args: argparse.Namespace) -> None:
    """``train.keep_memory`` on and off, in two processes taking turns."""
    import multiprocessing as mp

    try:  # a bad --set: one line here, not a traceback from each worker
        resolve(_base_config(args), parse_sets(args.set))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    ctx = mp.get_context("spawn")
    sides = {"keep_memory on": True, "keep_memory off": False}
    pipes = {}
    for name, keep in sides.items():
        parent, child = ctx.Pipe()
        ctx.Process(target=_memory_worker, args=(child, args, keep), daemon=True).start()
        pipes[name] = parent
    for conn in pipes.values():
        assert conn.recv() == "ready"
    rows: dict[str, list[tuple[float, int, float, float]]] = {n: [] for n in sides}
    for i in range(args.repeats + 2):
        for name, conn in pipes.items():
            conn.send(True)
            got = conn.recv()
            if i >= 2:
                rows[name].append(got)
    for conn in pipes.values():
        conn.send(False)
    print(f"train.keep_memory, {args.model} (critic_input={args.critic}) on {args.task} "
          f"{args.size}x{args.size}, batch {args.batch}, {args.device}"
          f"{', ' + ' '.join(args.set) if args.set else ''}; two processes taking turns, "
          f"median of {args.repeats}")
    print(f"{'setting':<18}{'ms/update':>11}{'speed-up':>10}{'page faults':>13}{'user ms':>9}"
          f"{'sys ms':>8}")
    base = float(np.median([r[0] for r in rows["keep_memory off"]]))
    for name, r in rows.items():
        t, faults, user, sys_s = (float(np.median(c)) for c in zip(*r, strict=True))
        print(f"{name:<18}{1e3 * t:>11.1f}{base / t:>9.2f}x{faults:>13.0f}{1e3 * user:>9.1f}"
              f"{1e3 * sys_s:>8.1f}")


def _prep_float_first(x: torch.Tensor) -> torch.Tensor:
    b, k, c, h, w = x.shape  # as CNNEncoder.forward does it today
    y = x.reshape(b, k * c, h, w).float().div_(255.0)
    return y.contiguous(memory_format=torch.channels_last)


def _prep_layout_first(x: torch.Tensor) -> torch.Tensor:
    b, k, c, h, w = x.shape  # .float() keeps the channels_last strides
    y = x.reshape(b, k * c, h, w).contiguous(memory_format=torch.channels_last)
    return y.float().div_(255.0)


def input_prep_table(args: argparse.Namespace) -> None:
    """Milliseconds of the CNN's input preparation for obs + next_obs (2 x batch)."""
    x = torch.randint(0, 256, (2 * args.batch, 3, 3, args.size, args.size), dtype=torch.uint8,
                      generator=torch.Generator().manual_seed(0)).to(args.device)
    assert torch.equal(_prep_float_first(x), _prep_layout_first(x))  # the same values
    times: dict[str, list[float]] = {"float first": [], "layout first": []}
    for i in range(args.repeats + 2):
        for name, f in (("float first", _prep_float_first),
                        ("layout first", _prep_layout_first)):
            t = time.perf_counter()
            f(x)
            if args.device == "cuda":
                torch.cuda.synchronize()
            if i >= 2:
                times[name].append(time.perf_counter() - t)
    med = {n: float(np.median(v)) for n, v in times.items()}
    print(f"CNN input preparation, 9x{args.size}x{args.size} uint8, {2 * args.batch} images, "
          f"{args.device}, {torch.get_num_threads()} threads, median of {args.repeats}")
    for n, t in med.items():
        print(f"{n:<14}{1e3 * t:>9.2f} ms{med['float first'] / t:>8.2f}x")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="pendulum-av")
    p.add_argument("--size", type=int, default=84)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--model", default="metricmm")
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--points", type=int, default=1024, help="points per cloud (Fetch)")
    p.add_argument("--configs", nargs="+", default=None,
                   help="subset of: fp32, fp32_channels_last, bf16_channels_last")
    p.add_argument("--levers", action="store_true", help="the lever table (see above)")
    p.add_argument("--input-prep", action="store_true", help="the CNN input preparation")
    p.add_argument("--levers-only", default="", help="comma-separated levers to time")
    p.add_argument("--critic", default="latent", choices=("state", "latent"))
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--memory", action="store_true", help="train.keep_memory on and off")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override of --memory's agents (e.g. train.adam=foreach)")
    p.add_argument("--adam", action="store_true", help="Adam with and without dynamo guards")
    args = p.parse_args()
    if args.memory:
        memory_table(args)
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.adam:
        adam_table(args)
        return
    if args.levers:
        lever_table(args)
        return
    if args.input_prep:
        input_prep_table(args)
        return
    configs = [("fp32", False, False), ("fp32 channels_last", True, False),
               ("bf16 channels_last", True, True)]
    if args.configs:
        configs = [c for c in configs if c[0].replace(" ", "_") in args.configs]
    params = {"image_size": args.size}
    if args.task.startswith("fetch/"):
        params.update(points=args.points, quality="fast")  # the preset only changes filling
    rows = []
    for name, cl, bf16 in configs:
        cfg = resolve({"task": {"name": args.task, "params": params},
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
    kinds = env.get_wrapper_attr("modality_kinds")
    for key, kind in kinds.items():
        if kind == "points":
            shape = tuple(env.observation_space[key].shape)
            t = encoder_time(shape, args.batch, args.device, max(1, args.repeats))
            print(f"SetTransformer alone ({key}: {shape[0]} frames x {shape[1]} points, "
                  f"batch {args.batch}, forward + backward): {t:.3f} s")


if __name__ == "__main__":
    main()
