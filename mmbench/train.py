"""``mmbench train``: SAC end to end with a fusion model, into a self-describing run folder.

A run folder holds ``config.json`` (the resolved config, package version, config hash),
``checkpoint_final.pt``, ``checkpoint_best.pt`` (best clean validation return),
``log.csv`` and TensorBoard events under ``tb/``. ``resume.pt`` (networks, optimisers,
replay, generator states) is written at validation points, always at an episode boundary,
so an interrupted run continues where it stopped; it is removed when the run finishes.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from mmbench import __version__
from mmbench.agent import batch_to_torch, build_agent, obs_to_torch, pick_device, run_episodes
from mmbench.config import config_hash
from mmbench.replay import FrameReplay
from mmbench.tasks import make_task

VALIDATION_SEED_OFFSET = 1_000_003  # validation episodes never coincide with test episodes


def run_id(cfg: dict[str, Any]) -> str:
    task = cfg["task"]["name"].replace("/", "-")
    if cfg.get("variant"):
        task = f"{task}[{cfg['variant']}]"
    return f"{task}__{cfg['model']['name']}__seed{cfg['seed']}"


def is_finished(run_dir: Path) -> bool:
    return (run_dir / "checkpoint_final.pt").exists() and (run_dir / "config.json").exists()


def run_status(run_dir: Path, cfg: dict[str, Any]) -> str:
    """``new``, ``resume`` or ``finished``; a folder holding another config is an error."""
    path = run_dir / "config.json"
    if not path.exists():
        return "new"
    old = json.loads(path.read_text()).get("config_hash")
    if old != config_hash(cfg):
        raise ValueError(f"run folder {run_dir} holds a run with another config "
                         f"(hash {old} != {config_hash(cfg)}); use another --out")
    return "finished" if is_finished(run_dir) else "resume"


def make_env(cfg: dict[str, Any], masks: bool = True):
    """The run's task; ``masks=False`` skips the background segmentation render of tasks
    that make one (MuJoCo: 40-110% of the fast render), which only ``texture`` needs."""
    env = make_task(cfg["task"]["name"], cfg["task"]["params"], cfg["task"]["frame_stack"])
    if not masks and hasattr(env.unwrapped, "segmentation"):
        env.unwrapped.segmentation = False
    return env


def _save_checkpoint(path: Path, agent, step: int, clean_return: float) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"agent": agent.state_dict(), "step": step, "clean_return": clean_return}, tmp)
    os.replace(tmp, path)


def _progress(enabled: bool):
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[speed]:.0f} steps/s"),
                    TextColumn("return {task.fields[ret]}"), TimeElapsedColumn(),
                    TimeRemainingColumn(), disable=not enabled, transient=False)


def train(cfg: dict[str, Any], out_dir: Path, progress: bool = True) -> Path:
    """Train one (task, model, seed) run into ``out_dir/<run id>``; resume or skip if present."""
    out_dir = Path(out_dir)
    run_dir = out_dir / run_id(cfg)
    chash = config_hash(cfg)
    if run_status(run_dir, cfg) == "finished":
        return run_dir
    tcfg = cfg["train"]
    device = pick_device(tcfg["device"])
    if tcfg.get("threads"):
        torch.set_num_threads(int(tcfg["threads"]))
    seed = int(cfg["seed"])
    torch.manual_seed(seed)
    ss = np.random.SeedSequence(seed)
    env_ss, replay_ss, act_ss = ss.spawn(3)
    env_rng = np.random.default_rng(env_ss)  # episode start seeds
    act_rng = np.random.default_rng(act_ss)  # warm-up random actions

    env = make_env(cfg, masks=False)
    val_envs = [make_env(cfg, masks=False) for _ in range(min(10, int(tcfg["eval_episodes"])))]
    agent = build_agent(cfg, env, device)
    kinds = env.get_wrapper_attr("modality_kinds")
    replay = FrameReplay(int(tcfg["buffer_size"]), env.observation_space,
                         int(env.action_space.shape[0]), int(env.unwrapped.state_dim),
                         np.random.default_rng(replay_ss))

    run_dir.mkdir(parents=True, exist_ok=True)
    meta = {"config": cfg, "config_hash": chash, "version": __version__,
            "run_id": run_id(cfg), "modalities": kinds, "torch": torch.__version__,
            "device": str(device)}
    (run_dir / "config.json").write_text(json.dumps(meta, indent=2, default=str))

    step, episode, best = 0, 0, -math.inf
    rows: list[dict[str, Any]] = []
    resume = run_dir / "resume.pt"
    if resume.exists():
        r = torch.load(resume, weights_only=False)
        agent.load_state_dict(r["agent"])
        for name, opt in agent.optimizers().items():
            opt.load_state_dict(r["optim"][name])
        replay.load_state_dict(r["replay"])
        env_rng.bit_generator.state = r["env_rng"]
        act_rng.bit_generator.state = r["act_rng"]
        replay.rng.bit_generator.state = r["replay_rng"]
        torch.set_rng_state(r["torch_rng"])
        step, episode, best = r["step"], r["episode"], r["best"]
        rows = r["rows"]

    from torch.utils.tensorboard import SummaryWriter
    writer = SummaryWriter(str(run_dir / "tb"), purge_step=step or None)

    total = int(tcfg["steps"])
    starts, every = int(tcfg["learning_starts"]), int(tcfg["update_every"])
    n_updates, bs = int(tcfg["updates_per_round"]), int(cfg["sac"]["batch_size"])
    eval_every, next_eval = int(tcfg["eval_every"]), 0
    next_eval = (step // eval_every + 1) * eval_every
    low, high = env.action_space.low, env.action_space.high
    sums: dict[str, torch.Tensor] = {}
    n_logged = 0

    obs, info = env.reset(seed=int(env_rng.integers(2**31)))
    replay.start_episode(obs, info["state"])
    ep_ret, ep_len = 0.0, 0
    act_state = agent.model.initial_state()
    last_ret = rows[-1]["episode_return"] if rows else float("nan")
    t0, s0 = time.perf_counter(), step
    with _progress(progress) as bar:
        task = bar.add_task(run_id(cfg), total=total, completed=step, speed=0.0,
                            ret=f"{last_ret:.1f}")
        while step < total:
            if step < starts:
                action = act_rng.uniform(low, high).astype(np.float32)
            else:  # recurrent models carry their state through the episode while collecting
                with torch.no_grad():
                    o = obs_to_torch({k: v[None] for k, v in obs.items()}, device)
                    prev = None if ep_len == 0 else torch.as_tensor(action[None], device=device)
                    feats, act_state = agent.model.act(o, prev, act_state, False)
                    action = agent.actor.sample(feats)[0][0].cpu().numpy()
            obs, reward, term, trunc, info = env.step(action)
            replay.add(action, reward, term, obs, info["state"])
            ep_ret += float(reward)
            ep_len += 1
            step += 1
            if step >= starts and step % every == 0:
                for _ in range(n_updates):
                    logs = agent.update(batch_to_torch(replay.sample(bs), device))
                    for k, v in logs.items():
                        sums[k] = sums[k] + v.float() if k in sums else v.float().clone()
                    n_logged += 1
            if not (term or trunc):
                continue
            # -- episode boundary: log, validate, checkpoint ---------------------------------
            row: dict[str, Any] = {"step": step, "episode": episode, "episode_return": ep_ret,
                                   "episode_length": ep_len, "eval_return": float("nan")}
            if n_logged:
                row.update({k: float(v) / n_logged for k, v in sums.items()})
                sums, n_logged = {}, 0
            episode += 1
            if step >= next_eval or step >= total:
                next_eval = (step // eval_every + 1) * eval_every
                res = run_episodes(agent, val_envs, int(tcfg["eval_episodes"]),
                                   VALIDATION_SEED_OFFSET + seed)
                row["eval_return"] = float(np.mean([r["return"] for r in res]))
                if row["eval_return"] > best:
                    best = row["eval_return"]
                    _save_checkpoint(run_dir / "checkpoint_best.pt", agent, step, best)
            rows.append(row)
            for k, v in row.items():
                if k not in ("step", "episode") and isinstance(v, float) and not math.isnan(v):
                    writer.add_scalar(k, v, step)
            pd.DataFrame(rows).to_csv(run_dir / "log.csv", index=False)
            if not math.isnan(row["eval_return"]) and step < total:
                _save_resume(resume, agent, replay, env_rng, act_rng, step, episode, best, rows)
            speed = (step - s0) / max(time.perf_counter() - t0, 1e-9)
            bar.update(task, completed=step, speed=speed, ret=f"{ep_ret:.1f}")
            obs, info = env.reset(seed=int(env_rng.integers(2**31)))
            replay.start_episode(obs, info["state"])
            ep_ret, ep_len = 0.0, 0
            act_state = agent.model.initial_state()
    writer.close()
    final_ret = rows[-1]["eval_return"] if rows else float("nan")
    if not (run_dir / "checkpoint_best.pt").exists():
        _save_checkpoint(run_dir / "checkpoint_best.pt", agent, step, final_ret)
    _save_checkpoint(run_dir / "checkpoint_final.pt", agent, step, final_ret)
    resume.unlink(missing_ok=True)
    for e in (env, *val_envs):
        e.close()
    return run_dir


def _save_resume(path: Path, agent, replay, env_rng, act_rng, step, episode, best, rows) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"agent": agent.state_dict(),
                "optim": {k: o.state_dict() for k, o in agent.optimizers().items()},
                "replay": replay.state_dict(), "env_rng": env_rng.bit_generator.state,
                "act_rng": act_rng.bit_generator.state,
                "replay_rng": replay.rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "step": step, "episode": episode,
                "best": best, "rows": rows}, tmp)
    os.replace(tmp, path)
