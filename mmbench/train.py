"""``mmbench train``: SAC end to end with a fusion model, into a self-describing run folder.

A run folder holds ``config.json`` (the resolved config, package version, config hash),
``checkpoint_final.pt``, ``checkpoint_best.pt`` (best clean validation return),
``log.csv`` and TensorBoard events under ``tb/``. ``resume.pt`` is the trainer's snapshot
(every name in ``Trainer.keys_to_save``), written at validation points, always at an
episode boundary, so an interrupted run continues exactly where it stopped; it is
removed when the run finishes.

The loop reads top to bottom in ``Trainer.run``: collect one step, maybe run an update
round, and at each episode boundary log, validate, checkpoint and snapshot.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from mmbench import __version__
from mmbench.agent import batch_to_torch, build_agent, obs_to_torch, pick_device, run_episodes
from mmbench.config import Config, as_config, config_hash, describe
from mmbench.io import atomic_write, atomic_write_text
from mmbench.progress import progress_bar
from mmbench.protocol import VALIDATION_SEED_OFFSET
from mmbench.replay import FrameReplay
from mmbench.tasks import contract, make_env

__all__ = ["VALIDATION_SEED_OFFSET", "Every", "Trainer", "is_finished", "run_id", "run_status",
           "train"]


def run_id(cfg: dict[str, Any] | Config) -> str:
    c = as_config(cfg)
    task = c.task.name.replace("/", "-")
    if c.variant:
        task = f"{task}[{c.variant}]"
    return f"{task}__{c.model.name}__seed{c.seed}"


def is_finished(run_dir: Path) -> bool:
    return (run_dir / "checkpoint_final.pt").exists() and (run_dir / "config.json").exists()


def run_status(run_dir: Path, cfg: dict[str, Any] | Config) -> str:
    """``new``, ``resume`` or ``finished``; a folder holding another config is an error."""
    path = run_dir / "config.json"
    if not path.exists():
        return "new"
    old = json.loads(path.read_text()).get("config_hash")
    if old != config_hash(cfg):
        raise ValueError(f"run folder {run_dir} holds a run with another config "
                         f"(hash {old} != {config_hash(cfg)}); use another --out")
    return "finished" if is_finished(run_dir) else "resume"


class Every:
    """Fires at the first check at or after each multiple of ``every`` (episode boundaries,
    where validation happens, rarely fall on the multiple itself)."""

    def __init__(self, every: int, step: int = 0):
        self.every = int(every)
        self.next = (step // self.every + 1) * self.every

    def __call__(self, step: int) -> bool:
        if step < self.next:
            return False
        self.next = (step // self.every + 1) * self.every
        return True


class Trainer:
    """One (task, model, seed) run. Its whole mutable state is named in ``keys_to_save``
    and goes through ``snapshot`` / ``restore`` only."""

    keys_to_save = ("agent", "optim", "replay", "env_rng", "act_rng", "replay_rng",
                    "torch_rng", "step", "episode", "best", "rows")

    def __init__(self, cfg: dict[str, Any] | Config, out_dir: Path, progress: bool = True):
        self.cfg = as_config(cfg)
        self.run_dir = Path(out_dir) / run_id(self.cfg)
        self.progress = progress
        c = self.cfg
        self.device = pick_device(c.train.device)
        if c.train.threads:
            torch.set_num_threads(c.train.threads)
        # every draw of the run comes from here: torch (network init, policy noise) and
        # three numpy streams (episode start seeds, warm-up actions, replay sampling)
        torch.manual_seed(c.seed)
        env_ss, replay_ss, act_ss = np.random.SeedSequence(c.seed).spawn(3)
        self.env_rng = np.random.default_rng(env_ss)
        self.act_rng = np.random.default_rng(act_ss)
        self.env = make_env(c.task, background=False)
        self.val_envs = [make_env(c.task, background=False)
                         for _ in range(min(10, c.train.eval_episodes))]
        self.agent = build_agent(c, self.env, self.device)
        self.replay = FrameReplay(c.train.buffer_size, self.env.observation_space,
                                  int(self.env.action_space.shape[0]),
                                  contract(self.env).state_dim, np.random.default_rng(replay_ss))
        self.step, self.episode, self.best = 0, 0, -math.inf
        self.rows: list[dict[str, Any]] = []
        self._sums: dict[str, torch.Tensor] = {}
        self._n_logged = 0

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> Path:
        c = self.cfg.train
        self.write_config()
        if self.resume_path.exists():
            self.restore(torch.load(self.resume_path, weights_only=False))
        from torch.utils.tensorboard import SummaryWriter
        # TensorBoard drops what an interrupted attempt logged after the point this run
        # continues from: after the snapshot's step (whose events the snapshot holds), or
        # everything when there was no snapshot yet
        self.writer = SummaryWriter(str(self.run_dir / "tb"),
                                    purge_step=self.step + 1 if self.step else 0)
        if not self.step:
            self.writer.add_text("hyperparameters", self.hyperparameter_table())
        validate_due = Every(c.eval_every, self.step)
        self.begin_episode()
        t0, s0 = time.perf_counter(), self.step
        with progress_bar("speed", "ret", enabled=self.progress) as bar:
            last = f"{self.rows[-1]['episode_return']:.1f}" if self.rows else "nan"
            task = bar.add_task(run_id(self.cfg), total=c.steps, completed=self.step,
                                speed=0.0, ret=last)
            while self.step < c.steps:
                done = self.collect_step()
                if self.step >= c.learning_starts and self.step % c.update_every == 0:
                    self.update_round()
                if not done:
                    continue
                row = self.end_of_episode(validate_due(self.step) or self.step >= c.steps)
                speed = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                bar.update(task, completed=self.step, speed=speed,
                           ret=f"{row['episode_return']:.1f}")
                self.begin_episode()
        self.finish()
        return self.run_dir

    def begin_episode(self) -> None:
        self.obs, info = self.env.reset(seed=int(self.env_rng.integers(2**31)))
        self.replay.start_episode(self.obs, info["state"])
        self.ep_ret, self.ep_len = 0.0, 0
        self.act_state = self.agent.model.initial_state()

    def act(self) -> np.ndarray:
        """Uniform actions during the warm-up, then the stochastic policy; recurrent models
        carry their state through the episode while collecting."""
        if self.step < self.cfg.train.learning_starts:
            space = self.env.action_space
            return self.act_rng.uniform(space.low, space.high).astype(np.float32)
        with torch.no_grad():
            o = obs_to_torch({k: v[None] for k, v in self.obs.items()}, self.device)
            prev = (None if self.ep_len == 0
                    else torch.as_tensor(self.action[None], device=self.device))
            feats, self.act_state = self.agent.model.act(o, prev, self.act_state,
                                                         evaluate=False)
            return self.agent.actor.sample(feats)[0][0].cpu().numpy()

    def collect_step(self) -> bool:
        """One env step into the replay; True at the end of an episode."""
        self.action = self.act()
        self.obs, reward, term, trunc, info = self.env.step(self.action)
        self.replay.add(self.action, reward, term, self.obs, info["state"])
        self.ep_ret += float(reward)
        self.ep_len += 1
        self.step += 1
        return bool(term or trunc)

    def update_round(self) -> None:
        """``updates_per_round`` SAC updates; their logs are summed on the device."""
        for _ in range(self.cfg.train.updates_per_round):
            batch = batch_to_torch(self.replay.sample(self.cfg.sac.batch_size), self.device)
            for k, v in self.agent.update(batch).items():
                self._sums[k] = self._sums[k] + v.float() if k in self._sums else v.float().clone()
            self._n_logged += 1

    def end_of_episode(self, validate: bool) -> dict[str, Any]:
        """Log the episode (mean update losses since the last one), validate when due,
        and snapshot after a validation unless the run is over."""
        row: dict[str, Any] = {"step": self.step, "episode": self.episode,
                               "episode_return": self.ep_ret, "episode_length": self.ep_len,
                               "eval_return": float("nan")}
        if self._n_logged:
            row.update({k: float(v) / self._n_logged for k, v in self._sums.items()})
            self._sums, self._n_logged = {}, 0
        self.episode += 1
        if validate:
            row["eval_return"] = self.validate()
        self.rows.append(row)
        self.write_log(row)
        if validate and self.step < self.cfg.train.steps:
            atomic_write(self.resume_path, lambda p: torch.save(self.snapshot(), p))
        return row

    def validate(self) -> float:
        """Mean clean return on validation episodes; keeps the best checkpoint."""
        res = run_episodes(self.agent, self.val_envs, self.cfg.train.eval_episodes,
                           VALIDATION_SEED_OFFSET + self.cfg.seed)
        ret = float(np.mean([r["return"] for r in res]))
        if ret > self.best:
            self.best = ret
            self.save_checkpoint("best", ret)
        return ret

    def finish(self) -> None:
        self.writer.close()
        final = self.rows[-1]["eval_return"] if self.rows else float("nan")
        if not (self.run_dir / "checkpoint_best.pt").exists():
            self.save_checkpoint("best", final)
        self.save_checkpoint("final", final)
        self.resume_path.unlink(missing_ok=True)
        for e in (self.env, *self.val_envs):
            e.close()

    # -- files -----------------------------------------------------------------------------
    @property
    def resume_path(self) -> Path:
        return self.run_dir / "resume.pt"

    def write_config(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        meta = {"config": self.cfg.raw, "config_hash": config_hash(self.cfg),
                "version": __version__, "run_id": run_id(self.cfg),
                "modalities": contract(self.env).modalities, "torch": torch.__version__,
                "device": str(self.device)}
        atomic_write_text(self.run_dir / "config.json", json.dumps(meta, indent=2, default=str))

    def write_log(self, row: dict[str, Any]) -> None:
        for k, v in row.items():
            if k not in ("step", "episode") and isinstance(v, float) and not math.isnan(v):
                self.writer.add_scalar(k, v, self.step)
        frame = pd.DataFrame(self.rows)
        atomic_write(self.run_dir / "log.csv", lambda p: frame.to_csv(p, index=False))

    def save_checkpoint(self, name: str, clean_return: float) -> None:
        state = {"agent": self.agent.state_dict(), "step": self.step,
                 "clean_return": clean_return}
        atomic_write(self.run_dir / f"checkpoint_{name}.pt", lambda p: torch.save(state, p))

    def hyperparameter_table(self) -> str:
        """The resolved config as a Markdown table (TensorBoard's text tab)."""
        raw = self.cfg.raw
        rows = [f"|{key}|{_lookup(raw, key)}|" for key, _, _ in describe()]
        return "|key|value|\n|-|-|\n" + "\n".join(rows)

    # -- snapshot ------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything a continued run needs to match an uninterrupted one, bit for bit."""
        state = {"agent": self.agent.state_dict(),
                 "optim": {k: o.state_dict() for k, o in self.agent.optimizers().items()},
                 "replay": self.replay.state_dict(),
                 "env_rng": self.env_rng.bit_generator.state,
                 "act_rng": self.act_rng.bit_generator.state,
                 "replay_rng": self.replay.rng.bit_generator.state,
                 "torch_rng": torch.get_rng_state(), "step": self.step,
                 "episode": self.episode, "best": self.best, "rows": self.rows}
        assert tuple(state) == self.keys_to_save
        return state

    def restore(self, state: dict[str, Any]) -> None:
        missing = set(self.keys_to_save) - set(state)
        if missing:
            raise ValueError(f"{self.resume_path}: snapshot lacks {', '.join(sorted(missing))}")
        self.agent.load_state_dict(state["agent"])
        for name, opt in self.agent.optimizers().items():
            opt.load_state_dict(state["optim"][name])
        self.replay.load_state_dict(state["replay"])
        self.env_rng.bit_generator.state = state["env_rng"]
        self.act_rng.bit_generator.state = state["act_rng"]
        self.replay.rng.bit_generator.state = state["replay_rng"]
        torch.set_rng_state(state["torch_rng"])
        self.step, self.episode, self.best = state["step"], state["episode"], state["best"]
        self.rows = state["rows"]


def _lookup(d: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        d = d[part]
    return d


def train(cfg: dict[str, Any] | Config, out_dir: Path, progress: bool = True) -> Path:
    """Train one (task, model, seed) run into ``out_dir/<run id>``; resume or skip if present."""
    run_dir = Path(out_dir) / run_id(cfg)
    if run_status(run_dir, cfg) == "finished":
        return run_dir
    return Trainer(cfg, out_dir, progress).run()
