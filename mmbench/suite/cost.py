"""What a suite costs: per-step times measured on a machine, times the plan's step counts.

``costs.json`` (beside this file) holds, per measured machine (``cpu``: this project's
2-vCPU machine, one torch thread per worker; ``cuda``: a GPU, when one was measured), the
seconds of one environment step (physics + render) per (task, image size, render quality),
of one SAC update per (model, task family, image size, batch, critic input), and of one
batched acting forward pass (10 envs) per (model, task family, image size). ``python
bench/cost.py SUITE...`` measures the keys a suite needs on the machine it runs on and
merges them in. A key not measured is scaled from the nearest measured one of the same
model/task (by pixels x batch) and marked ``~``; with none, the estimate says unknown.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmbench.agent import batch_to_torch, obs_to_torch
from mmbench.config import Config
from mmbench.replay import FrameReplay
from mmbench.tasks import contract, make_env, task_parameters, task_suite

#: the cost table; ``MMBENCH_COSTS`` points at another (the device check writes a copy)
COSTS = Path(os.environ.get("MMBENCH_COSTS") or Path(__file__).with_name("costs.json"))
ACT_BATCH = 10  # the episode runner's envs per forward pass


def _params(cfg: Config) -> dict[str, Any]:
    """Every parameter of the run's task: the task's own defaults (its signature, so a
    Fetch run is priced at its 128-pixel images and 50-step episodes), the run's on top."""
    return {**task_parameters(cfg.task.name), **cfg.task.params}


def _size(cfg: Config) -> int:
    return int(_params(cfg).get("image_size") or 0)


def env_key(cfg: Config) -> str:
    return f"{cfg.task.name}|{_size(cfg)}|{_params(cfg).get('quality') or ''}"


def update_key(cfg: Config) -> str:
    return (f"{cfg.model.name}|{task_suite(cfg.task.name)}|{_size(cfg)}|"
            f"{cfg.sac.batch_size}|{cfg.sac.critic_input}")


def act_key(cfg: Config) -> str:
    return f"{cfg.model.name}|{task_suite(cfg.task.name)}|{_size(cfg)}"


def load_costs(path: Path = COSTS) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {"machines": {}}


def _lookup(table: dict[str, float], key: str, scale_fields: tuple[int, ...], sq: int
            ) -> tuple[float | None, bool]:
    """(seconds, exact): the key, or the nearest key equal outside ``scale_fields`` scaled
    by the ratio of the product of those fields (field ``sq``, the image size, squared)."""
    if key in table:
        return table[key], True
    parts = key.split("|")

    def work(p: list[str]) -> float:
        w = 1.0
        for i in scale_fields:
            v = float(p[i]) if p[i] else 1.0
            w *= v * v if i == sq else v
        return w

    best = None
    for k, sec in table.items():
        q = k.split("|")
        if len(q) != len(parts) or any(q[i] != parts[i] for i in range(len(parts))
                                       if i not in scale_fields):
            continue
        ratio = work(parts) / work(q)
        d = abs(ratio - 1)
        if best is None or d < best[0]:
            best = (d, sec * ratio)
    return (best[1], False) if best else (None, False)


def _ep_len(cfg: Config) -> int:
    return int(_params(cfg)["max_steps"])


def _adversary_passes(unit) -> int:
    """Forward passes per step of an adversary's cell, in units of the policy's own: one
    for ``random``; for a scoring adversary also the clean and every candidate observation
    (a batch 1 + candidates times larger, counted as that many passes)."""
    from mmbench.adversary import ADVERSARIES, candidate_sets
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.tasks import task_modalities
    if not ADVERSARIES.get(unit.adversary).scored:
        return 1
    kinds = task_modalities(unit.run.cfg.task.name)
    cands = CORRUPTIONS.get(unit.corruption).candidates(kinds)
    if unit.modality != "any":
        cands = [unit.modality]
    return 2 + len(candidate_sets(cands, unit.mods))


def unit_seconds(unit, machine: dict[str, Any]) -> tuple[float | None, bool]:
    """Estimated seconds of one unit on one measured machine, and whether every term was
    measured for exactly this configuration."""
    cfg = unit.cfg if unit.kind == "train" else unit.run.cfg
    env, e1 = _lookup(machine.get("env", {}), env_key(cfg), (1,), 1)
    act, e2 = _lookup(machine.get("act", {}), act_key(cfg), (2,), 2)
    if env is None or act is None:
        return None, False
    ep = _ep_len(cfg)
    if unit.kind == "eval":
        if getattr(unit, "adversary", "none") != "none":  # one budget: one pass of episodes
            steps = unit.episodes * ep
            return steps * (env + act * _adversary_passes(unit) / ACT_BATCH), e1 and e2
        steps = len(unit.levels) * unit.episodes * ep
        return steps * (env + act / ACT_BATCH), e1 and e2
    t = cfg.train
    upd, e3 = _lookup(machine.get("update", {}), update_key(cfg), (2, 3), 2)
    if upd is None:
        return None, False
    n_upd = max(0, t.steps - t.learning_starts) // t.update_every * t.updates_per_round
    n_val = max(1, t.steps // t.eval_every) * t.eval_episodes * ep
    collect = t.steps * (env + act)  # one forward pass per collected step
    return collect + n_upd * upd + n_val * (env + act / ACT_BATCH), e1 and e2 and e3


@dataclass
class Estimate:
    hours: dict[str, float | None] = field(default_factory=dict)
    exact: dict[str, bool] = field(default_factory=dict)
    labels: dict[str, str] = field(default_factory=dict)
    units: int = 0

    loads: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        out = []
        for m, title in (("cpu", "CPU"), ("cuda", "GPU")):
            h = self.hours.get(m)
            if m not in self.labels:
                out.append(f"estimated {title}-hours: not measured (no per-step cost for a "
                           f"{title} in {COSTS.name}; `python bench/cost.py SUITE` on one "
                           "adds it)")
            elif h is None:
                out.append(f"estimated {title}-hours: unknown (a task or model of this suite "
                           f"was never measured on {self.labels[m]})")
            else:
                mark = "" if self.exact.get(m) else " (~: some terms scaled from the nearest "\
                    "measured configuration)"
                out.append(f"estimated {title}-hours of what is left: {h:,.1f} on "
                           f"{self.labels[m]}{self.loads.get(m, '')}{mark}")
        return out


def estimate_plan(units: list, costs: dict[str, Any] | None = None) -> Estimate:
    costs = costs or load_costs()
    est = Estimate(units=len(units))
    for m, machine in costs.get("machines", {}).items():
        est.labels[m] = machine.get("label", m)
        if machine.get("load_average"):
            est.loads[m] = (f" (measured at load average {machine['load_average']:g} on "
                            f"{machine.get('cores', '?')} cores: slower than a quiet one)")
        total, exact = 0.0, True
        for u in units:
            sec, ex = unit_seconds(u, machine)
            if sec is None:
                total = None
                break
            total += sec
            exact = exact and ex
        est.hours[m] = None if total is None else total / 3600
        est.exact[m] = exact
    return est


# -- measuring (bench/cost.py) -------------------------------------------------------------

def measure_env(cfg: Config, steps: int = 30) -> float:
    """Seconds of one env step (physics + render, random actions), the median of
    ``steps``."""

    env = make_env(cfg.task, background=False)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    times = []
    while len(times) < steps:
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        times.append(time.perf_counter() - t0)
        if term or trunc:
            env.reset(seed=len(times))
    env.close()
    return float(np.median(times))  # the median: steps differ (contacts, resets)


def measure_agent(cfg: Config, device: str = "cpu", updates: int = 3,
                  acts: int = 10) -> dict[str, float]:
    """Seconds of one SAC update and of one batched acting pass for ``cfg``: the fastest
    of a few after one warm-up (paper-scale CPU updates are slow: few repeats; on a
    shared machine the fastest is the one least slowed by the other jobs). The replay is
    filled from the task's ``fast`` render preset where it has one: same shapes, and an
    update does not depend on how its frames were rendered."""
    from mmbench.agent import build_agent, pick_device
    from mmbench.resolve import override

    if "quality" in task_parameters(cfg.task.name):
        cfg = override(cfg, {"task": {"params": {"quality": "fast"}}})
    dev = pick_device(device)
    env = make_env(cfg.task, background=False)
    try:
        replay, obs = _filled_replay(env, cfg.sac.batch_size)
        agent = build_agent(cfg, env, dev)
        t_upd = _fastest(lambda: agent.update(batch_to_torch(replay.sample(
            cfg.sac.batch_size), dev)), updates, dev)
        o = {k: np.repeat(v[None], ACT_BATCH, 0) for k, v in obs.items()}
        with torch.no_grad():
            state = agent.model.initial_state()

            def act() -> None:
                feats, _ = agent.model.act(obs_to_torch(o, dev), None, state, evaluate=True)
                agent.actor.deterministic(feats).cpu()
            t_act = _fastest(act, acts, dev)
    finally:
        env.close()
    return {"update": t_upd, "act": t_act}


def _filled_replay(env: Any, batch: int) -> tuple[FrameReplay, dict[str, np.ndarray]]:
    """A replay holding a batch and a little more of random-action steps of ``env``, and
    the last observation."""
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    replay = FrameReplay(2 * batch + 16, env.observation_space, int(env.action_space.shape[0]),
                         contract(env).state_dim, rng)
    replay.start_episode(obs, info["state"])
    for n in range(batch + 16):
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        replay.add(a, r, term, obs, info["state"])
        if term or trunc:
            obs, info = env.reset(seed=n + 1)
            replay.start_episode(obs, info["state"])
    return replay, obs


def _fastest(fn: Any, repeats: int, dev: torch.device) -> float:
    """The fastest of ``repeats`` timed calls of ``fn`` after one warm-up call."""
    def once() -> float:
        t0 = time.perf_counter()
        fn()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - t0
    once()
    return min(once() for _ in range(repeats))
