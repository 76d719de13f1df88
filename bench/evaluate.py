"""Evaluation throughput against raw env stepping, per task, as ratios in one run.

    python bench/evaluate.py [--tasks pendulum-av mujoco/Hopper-v5 fetch/Slide-v4]
        [--size 32] [--points 256] [--model metricmm] [--episodes 10] [--batch 10] [--repeats 3]
        [--level 0.5] [--threads 1] [--runs /tmp/mmbench-bench-evaluate] [--baseline]
        [--breakdown [--whatif-batch 25 --whatif-episodes 50]] [--before REF]
        [--no-evaluator]

For each task, in one process and interleaved repeat by repeat (same machine load), it
times, in environment steps per second:

- ``raw``: the task as the evaluator builds it (``make_env``, frame stack, no background
  mask for ``gaussian``), one env, uniform random actions from a seeded generator,
  ``episodes`` episodes (reset with each episode's seed); env construction not included;
- ``run_episodes clean`` / ``run_episodes gX``: ``mmbench.agent.run_episodes`` of a
  freshly built agent (``build_agent(..., train=False)``, untrained) on ``batch``
  ``CorruptionWrapper`` envs side by side, ``episodes`` episodes, gaussian at level 0 and
  at ``--level``; envs built before the clock starts;
- ``evaluate``: ``mmbench.evaluate.Evaluator`` on one cell (the whole of ``mmbench
  evaluate`` for one run: env and agent construction, checkpoint loading, both levels,
  the Parquet cell)
  on a tiny trained run (300 steps, trained once into ``--runs`` and reused), the steps
  counted from the returned lengths; ``evaluate, pooled``: the same with an ``EnvPool``
  kept across repeats (what a caller evaluating several cells of one task gets);
  ``evaluate, default``: the Evaluator given no batch (``mmbench evaluate``'s own);
  ``evaluate, pooled, a level at a time``: pooled, with a batch of one level's episodes,
  so the two levels play one after the other (the Evaluator's path before levels shared
  a lockstep; ``evaluate, pooled`` plays both side by side where ``--batch`` holds them);
  ``evaluate, pooled, overlapped``: pooled with ``overlap=True`` (each level a lockstep
  of its own, one level's forward on a second thread while the other's envs step; the
  results of a level at a time);
- ``default clean`` / ``default gX``: ``run_episodes`` with as many envs side by side as the
  Evaluator steps when given no batch (``EVAL_BATCH`` of the task's suite, at most
  ``episodes``): the path ``mmbench evaluate`` takes (the same envs as the rows above
  where that is ``batch``);
- with ``--before REF``: the same task and loop as they were at git ``REF``, so that one
  run times the code before and after a change: ``raw @REF`` (the task module at REF, the
  pendulum's, under today's frame stack; other tasks are today's) and ``before clean`` /
  ``before gX`` (``run_episodes`` and its helpers at REF, on those envs, ``batch`` side by
  side), and a ``vs before`` column (each row over ``before clean``). The first round
  also checks that REF's loop on REF's envs and today's on today's, ``batch`` side by side,
  give the same results (returns, lengths, corrupted and differed counts) and says so;
- with ``--no-evaluator``: no ``evaluate`` rows (and no tiny run to train);
- with ``--baseline``: the two ``run_episodes`` loops timed a second time (``again``), an
  A/A pair that shows the noise floor of the machine (up to 8% on the shared 2-vCPU box);
- with ``--breakdown``, where the time goes: ``wrapper clean`` / ``wrapper gX`` (one env
  under the ``CorruptionWrapper``, random actions: raw + the wrapper), ``forward only``
  (the model's batched ``act`` + the actor on one fixed batch of ``batch`` observations,
  counted as ``batch`` steps per forward; ``forward only bN``: the same at the default
  batch), ``run_episodes bare`` (the loop on envs
  without the wrapper), and a what-if that changes code this bench does not own:
  ``what-if batch N`` (``run_episodes`` clean with ``--whatif-batch`` envs side by side:
  fewer forwards per step, but batch-size-dependent float rounding changes the returns),
  and ``build N envs (s)``: seconds to construct the ``batch`` envs the Evaluator
  builds per cell (a GL context each on MuJoCo and Fetch).

Ratios are against ``raw`` of the same repeat set (medians of ``--repeats``); the first
repeat of every variant is a warm-up and is dropped. Compare the rows of one run, never
figures across runs: the 2-vCPU machine this project uses is shared and varies by 2x.
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
import tempfile
import time
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import mmbench.agent
from mmbench.agent import build_agent, episode_seed, obs_to_torch, run_episodes
from mmbench.config import Config
from mmbench.corruptions import CORRUPTIONS, params_for
from mmbench.evaluate import EVAL_BATCH, EVAL_BATCH_DEFAULT, Cell, EnvPool, Evaluator
from mmbench.resolve import resolve
from mmbench.tasks import make_env, task_suite
from mmbench.wrappers import CorruptionWrapper, FrameStack

FAMILY = "gaussian"
ROOT = Path(__file__).resolve().parents[1]

#: the module of each task whose code ``--before`` takes from the git ref
TASK_MODULES = {"pendulum-av": ("mmbench/tasks/pendulum.py", "PendulumAV")}
#: the functions of ``mmbench/agent.py`` that make the evaluation loop
LOOP_FUNCTIONS = ("run_episodes", "_run_batch", "_count_differed")


def source_at(ref: str, path: str) -> str:
    return subprocess.run(["git", "show", f"{ref}:{path}"], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout


def task_at(ref: str, task: str):
    """The task's class as it was at ``ref`` (None for a task ``TASK_MODULES`` lacks)."""
    if task not in TASK_MODULES:
        return None
    path, name = TASK_MODULES[task]
    mod = types.ModuleType(f"bench_before_{name}")
    sys.modules[mod.__name__] = mod  # dataclasses and pickling look modules up by name
    exec(compile(source_at(ref, path), f"{ref}:{path}", "exec"), mod.__dict__)
    return getattr(mod, name)


def loop_at(ref: str):
    """``run_episodes`` as it was at ``ref``: its functions (``LOOP_FUNCTIONS``) from the
    file at that commit, on today's module globals, so that moved imports do not matter."""
    tree = ast.parse(source_at(ref, "mmbench/agent.py"))
    tree.body = [n for n in tree.body
                 if isinstance(n, ast.FunctionDef) and n.name in LOOP_FUNCTIONS]
    ns = dict(vars(mmbench.agent))
    exec(compile(tree, f"{ref}:mmbench/agent.py", "exec"), ns)
    return ns["run_episodes"]


def task_params(task: str, size: int, points: int = 256) -> dict[str, Any]:
    params: dict[str, Any] = {"image_size": size}
    if task.startswith(("mujoco/", "fetch/")):
        params["quality"] = "fast"
    if task.startswith("fetch/"):
        params["points"] = points
    return params


def config(task: str, size: int, model: str, points: int = 256) -> Config:
    return resolve({"task": {"name": task, "params": task_params(task, size, points)},
                    "model": {"name": model}, "sac": {"batch_size": 16},
                    "train": {"device": "cpu", "steps": 300, "learning_starts": 100,
                              "eval_every": 300, "eval_episodes": 1, "threads": 1}})


def raw_steps(env, episodes: int, seed: int = 0) -> int:
    """Uniform random actions, one env, ``episodes`` episodes: the steps taken. Each
    reset passes the episode index, as the evaluator does (a ``CorruptionWrapper`` keys
    its stream on it; a bare task ignores it)."""
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    steps = 0
    for i in range(episodes):
        env.reset(seed=episode_seed(seed, i), options={"episode": i})
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(rng.uniform(low, high).astype(np.float32))
            steps += 1
            done = term or trunc
    return steps


def forward_steps(agent, obs: dict[str, np.ndarray], forwards: int) -> int:
    """``forwards`` batched forwards of one fixed batch, each counted as a batch of steps."""
    model, state, prev = agent.model, agent.model.initial_state(), None
    agent.eval()
    for _ in range(forwards):
        with torch.no_grad():
            feats, state = model.act(obs_to_torch(obs, agent.device), prev, state,
                                     evaluate=True)
            prev = agent.actor.deterministic(feats)
        prev.cpu().numpy()
    agent.train()
    return forwards * len(next(iter(obs.values())))


def tiny_run(cfg: Config, runs: Path) -> Path:
    """A 300-step run of the task, trained once into ``runs`` (reused afterwards)."""
    from mmbench.train import train
    return train(cfg, runs, progress=False)


@dataclass
class Setup:
    """What the timed loops of one task share, built before any clock starts."""

    cfg: Config
    run_dir: Path
    n_envs: int
    params: dict[str, Any]
    masks: bool
    raw_env: Any = None
    clean: list = field(default_factory=list)
    noisy: list = field(default_factory=list)
    agent: Any = None
    extra: list = field(default_factory=list)  # envs only the breakdown uses
    pool: EnvPool = field(default_factory=EnvPool)
    before_task: Any = None  # ``--before``: the task's class at the ref
    results: dict = field(default_factory=dict)  # each loop's last results, by row

    def make(self):
        return make_env(self.cfg.task, self.masks)

    def make_before(self):
        if self.before_task is None:
            return self.make()
        env = FrameStack(self.before_task(**self.cfg.task.params), self.cfg.task.frame_stack)
        env.unwrapped.set_background(self.masks)
        return env

    def wrapped(self, level: float, n: int | None = None, make: Any = None) -> list:
        return [CorruptionWrapper((make or self.make)(), FAMILY, level, 1, 1, self.params,
                                  seed=0) for _ in range(n or self.n_envs)]

    def close(self) -> None:
        self.pool.close()
        for e in (self.raw_env, *self.clean, *self.noisy, *self.extra):
            e.close()


def setup(task: str, args: argparse.Namespace) -> Setup:
    cfg = config(task, args.size, args.model, args.points)
    name = task.replace("/", "-") + (f"-p{args.points}" if task.startswith("fetch/") else "")
    run = None if args.no_evaluator else tiny_run(cfg, Path(args.runs) / name)
    b = Setup(cfg, run, min(args.batch, args.episodes), params_for(task_suite(task), FAMILY, {}),
              CORRUPTIONS.get(FAMILY).needs_background)
    b.raw_env = make_env(cfg.task, b.masks)
    b.clean, b.noisy = b.wrapped(0.0), b.wrapped(args.level)
    torch.manual_seed(0)
    b.agent = build_agent(cfg, b.clean[0], torch.device("cpu"), train=False)
    return b


def loop(b: Setup, envs: list, episodes: int, name: str = "", fn: Any = run_episodes):
    def go() -> int:
        b.results[name] = fn(b.agent, envs, episodes, 0)
        return sum(r["length"] for r in b.results[name])
    return go


def default_batch(task: str, episodes: int) -> int:
    """The envs the Evaluator steps side by side when it is given no batch."""
    return min(EVAL_BATCH.get(task_suite(task), EVAL_BATCH_DEFAULT), episodes)


def full(b: Setup, args: argparse.Namespace, levels: list[float], pooled: bool = False,
         default: bool = False, one_level: bool = False, overlap: bool = False):
    """One whole cell through the Evaluator, into a results folder thrown away
    (``default``: with the batch it picks itself, else ``--batch``; ``one_level``: a batch
    of one level's episodes, so the levels are played one after another, as before they
    could share a lockstep)."""
    batch = None if default else min(args.batch, args.episodes) if one_level else args.batch

    def go() -> int:
        with tempfile.TemporaryDirectory() as tmp:
            ev = Evaluator(b.run_dir, device="cpu", batch=batch, overlap=overlap,
                           results=Path(tmp), pool=b.pool if pooled else None)
            df = ev.evaluate(Cell(FAMILY, 1, tuple(levels), args.episodes))
        return int(df["length"].sum())
    return go


def breakdown(b: Setup, args: argparse.Namespace, g: str) -> dict[str, Any]:
    """The ``--breakdown`` rows: where the time of a step goes."""
    one_clean, one_noisy = b.wrapped(0.0, 1)[0], b.wrapped(args.level, 1)[0]
    bare = [make_env(b.cfg.task, b.masks) for _ in range(b.n_envs)]
    b.extra += [one_clean, one_noisy, *bare]
    first = [e.reset(seed=episode_seed(0, i))[0] for i, e in enumerate(b.clean)]
    batch_obs = {k: np.stack([o[k] for o in first]) for k in first[0]}
    # as many forwards as run_episodes makes: one per step of each batch of episodes
    forwards = raw_steps(b.raw_env, 1) * -(-args.episodes // b.n_envs)
    rows = {"wrapper clean": lambda: raw_steps(one_clean, args.episodes),
            f"wrapper {g}": lambda: raw_steps(one_noisy, args.episodes),
            "forward only": lambda: forward_steps(b.agent, batch_obs, forwards),
            "run_episodes bare": loop(b, bare, args.episodes)}
    n = default_batch(b.cfg.task.name, args.episodes)
    if n != b.n_envs:  # the default batch's forward: fewer, wider passes
        wide = {k: np.concatenate([v] * -(-n // b.n_envs))[:n] for k, v in batch_obs.items()}
        per = raw_steps(b.raw_env, 1) * -(-args.episodes // n)
        rows[f"forward only b{n}"] = lambda: forward_steps(b.agent, wide, per)
    if args.whatif_batch:
        wide = b.wrapped(0.0, args.whatif_batch)
        b.extra += wide
        rows[f"what-if batch {args.whatif_batch}"] = loop(b, wide, args.whatif_episodes)
    return rows


def before(b: Setup, args: argparse.Namespace, g: str) -> dict[str, Any]:
    """The ``--before`` rows: the task and the loop at the ref."""
    b.before_task = task_at(args.before, b.cfg.task.name)
    raw = b.make_before()
    clean, noisy = b.wrapped(0.0, make=b.make_before), b.wrapped(args.level, make=b.make_before)
    b.extra += [raw, *clean, *noisy]
    old = loop_at(args.before)
    return {f"raw @{args.before}": lambda: raw_steps(raw, args.episodes),
            "before clean": loop(b, clean, args.episodes, "before clean", old),
            f"before {g}": loop(b, noisy, args.episodes, f"before {g}", old)}


def variants(b: Setup, args: argparse.Namespace) -> dict[str, Any]:
    g = f"g{args.level:g}"
    out = {"raw": lambda: raw_steps(b.raw_env, args.episodes)}
    if args.before:
        out.update(before(b, args, g))
    out.update({"run_episodes clean": loop(b, b.clean, args.episodes, "run_episodes clean"),
                f"run_episodes {g}": loop(b, b.noisy, args.episodes, f"run_episodes {g}")})
    n = default_batch(b.cfg.task.name, args.episodes)
    wide_clean, wide_noisy = b.clean, b.noisy
    if n != b.n_envs:
        wide_clean, wide_noisy = b.wrapped(0.0, n), b.wrapped(args.level, n)
        b.extra += [*wide_clean, *wide_noisy]
    out.update({"default clean": loop(b, wide_clean, args.episodes),
                f"default {g}": loop(b, wide_noisy, args.episodes)})
    if args.baseline:
        out["again clean"] = loop(b, b.clean, args.episodes)
        out[f"again {g}"] = loop(b, b.noisy, args.episodes)
    if args.breakdown:
        out.update(breakdown(b, args, g))
    if not args.no_evaluator:
        out[f"evaluate 0+{args.level:g}"] = full(b, args, [0.0, args.level])
        out["evaluate, pooled"] = full(b, args, [0.0, args.level], pooled=True)
        out["evaluate, pooled, a level at a time"] = full(b, args, [0.0, args.level],
                                                          pooled=True, one_level=True)
        out["evaluate, default"] = full(b, args, [0.0, args.level], default=True)
        out["evaluate, pooled, overlapped"] = full(b, args, [0.0, args.level], pooled=True,
                                                   overlap=True)
    return out


def same_results(b: Setup, g: str) -> bool:
    """REF's loop on REF's envs gave what today's gives on today's, at one batch size."""
    return all(b.results[f"before {x}"] == b.results[f"run_episodes {x}"] for x in ("clean", g))


def time_build(b: Setup) -> float:
    """Seconds to build the envs the Evaluator builds before its first step."""
    t = time.perf_counter()
    built = [make_env(b.cfg.task, b.masks) for _ in range(b.n_envs)]
    dt = time.perf_counter() - t
    for e in built:
        e.close()
    return dt


def bench_task(task: str, args: argparse.Namespace) -> dict[str, float]:
    b = setup(task, args)
    timed = variants(b, args)
    rates: dict[str, list[float]] = {n: [] for n in timed}
    build: list[float] = []
    for i in range(args.repeats + 1):
        for name, fn in timed.items():
            t = time.perf_counter()
            steps = fn()
            dt = time.perf_counter() - t
            if i:  # the first round warms up (allocator, lazy imports, GL contexts)
                rates[name].append(steps / dt)
        if args.before and not i:
            print(f"{task:<20}before @{args.before} and today, {b.n_envs} side by side: "
                  f"{'the same' if same_results(b, f'g{args.level:g}') else 'DIFFERENT'} "
                  "results", flush=True)
        if args.breakdown:
            dt = time_build(b)
            if i:
                build.append(dt)
    b.close()
    out = {n: float(np.median(v)) for n, v in rates.items()}
    if build:
        out[f"build {b.n_envs} envs (s)"] = float(np.median(build))
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--tasks", nargs="+", default=["pendulum-av"])
    p.add_argument("--size", type=int, default=32, help="image size of every task")
    p.add_argument("--points", type=int, default=256,
                   help="Fetch's point cloud (suites/fetch-smoke.toml: 64)")
    p.add_argument("--model", default="metricmm")
    p.add_argument("--episodes", type=int, default=10, help="episodes per timed loop")
    p.add_argument("--batch", type=int, default=10, help="envs side by side (evaluate's)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--level", type=float, default=0.5, help="gaussian level of the noisy rows")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--runs", default=str(Path(tempfile.gettempdir()) / "mmbench-bench-evaluate"),
                   help="where the tiny trained runs are kept")
    p.add_argument("--baseline", action="store_true",
                   help="time the run_episodes loops twice (A/A: the noise floor)")
    p.add_argument("--breakdown", action="store_true", help="where the time goes (see above)")
    p.add_argument("--whatif-batch", type=int, default=0,
                   help="with --breakdown: run_episodes clean with this many envs side by side")
    p.add_argument("--whatif-episodes", type=int, default=50,
                   help="episodes of the what-if batch row")
    p.add_argument("--before", metavar="REF", default="",
                   help="also time the task and loop as they were at this git ref")
    p.add_argument("--no-evaluator", action="store_true", help="leave out the evaluate rows")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"evaluation vs raw stepping, {args.model} (untrained for run_episodes, 300-step "
          f"run for evaluate), image {args.size}, {args.episodes} episodes, {args.batch} envs "
          f"side by side, torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
          f"median of {args.repeats} (+1 warm-up)")
    print(f"{'task':<20}{'variant':<38}{'steps/s':>10}{'vs raw':>9}"
          f"{'vs before':>11}" * bool(args.before))
    for task in args.tasks:
        res = bench_task(task, args)
        for name, rate in res.items():
            if name.startswith("build "):
                print(f"{task:<20}{name:<38}{rate:>10.2f}", flush=True)
                continue
            vs = f"{rate / res['before clean']:>10.2f}x" if args.before else ""
            print(f"{task:<20}{name:<38}{rate:>10.0f}{rate / res['raw']:>8.2f}x{vs}", flush=True)


if __name__ == "__main__":
    main()
