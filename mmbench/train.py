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
import platform
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from time import sleep
from time import time as wall_clock
from typing import Any

import numpy as np
import pandas as pd
import torch

from mmbench.agent import batch_to_torch, build_agent, obs_to_torch, pick_device, run_episodes
from mmbench.config import Config, config_hash, describe, refusal_of_another_config
from mmbench.corruptions.training import needs_background, replay_obs, wrap_for_training
from mmbench.io import (
    atomic_write,
    atomic_write_text,
    available_memory,
    file_digest,
    folder_lock,
    load_json,
    load_torch,
    remove_dead_temporaries,
    save_torch,
)
from mmbench.memory import keep_freed_memory
from mmbench.progress import progress_bar
from mmbench.protocol import VALIDATION_SEED_OFFSET, checkpoint_file
from mmbench.replay import FrameReplay
from mmbench.tasks import contract, make_env
from mmbench.version import __version__

__all__ = ["VALIDATION_SEED_OFFSET", "Every", "Trainer", "is_finished", "run_id", "run_status",
           "train"]


def run_id(c: Config) -> str:
    task = c.task.name.replace("/", "-")
    if c.variant:
        task = f"{task}[{c.variant}]"
    return f"{task}__{c.model.name}__seed{c.seed}"


FINAL, BEST = checkpoint_file("final"), checkpoint_file("best")
#: the checkpoint files of a finished run, in the order they are checked
CHECKPOINT_FILES = (FINAL, BEST)


def damage(run_dir: Path, full: bool = False) -> str | None:
    """What is wrong with a finished run's checkpoints, None when they are whole. Each is
    checked against the size and sha256 that ``config.json`` recorded when the run finished
    (``full``: the digest too; else the size and the archive's directory, which a
    truncation removes); runs finished before checksums are checked as torch archives."""
    import zipfile
    try:
        sums = load_json(run_dir / "config.json").get("checksums", {})
    except (OSError, ValueError):
        sums = {}
    for name in CHECKPOINT_FILES:
        p = run_dir / name
        if not p.exists():
            return f"{p} is missing"
        rec = sums.get(name)
        if rec is not None and p.stat().st_size != rec.get("size"):
            return f"{p} is {p.stat().st_size} bytes, {rec.get('size')} when the run finished"
        if not zipfile.is_zipfile(p):
            return f"{p} is truncated or corrupt (not a complete torch archive)"
        if full and rec is not None and file_digest(p) != rec.get("sha256"):
            return f"{p} differs from the checksum recorded when the run finished"
    return None


def is_finished(run_dir: Path) -> bool:
    """A run is finished when its final checkpoint and config exist and its checkpoints
    are whole (``damage``): a damaged run is not done, and training it refuses by name."""
    if not ((run_dir / FINAL).exists() and (run_dir / "config.json").exists()):
        return False
    return damage(run_dir) is None


def run_status(run_dir: Path, cfg: Config, verify: bool = False) -> str:
    """``new``, ``resume`` or ``finished``; a folder holding another config, or a finished
    run whose checkpoints are damaged (``verify``: checked against their sha256), is an
    error naming the file."""
    path = run_dir / "config.json"
    if not path.exists():
        return "new"
    meta = load_json(path)
    if meta.get("config_hash") != config_hash(cfg):
        raise ValueError(f"{refusal_of_another_config(run_dir, meta, cfg)}; use another --out")
    if not (run_dir / FINAL).exists():
        return "resume"
    bad = damage(run_dir, full=verify)
    if bad is not None:
        raise ValueError(f"finished run {run_dir} is damaged: {bad}; delete the folder to "
                         "train it again")
    return "finished"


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


def cpu_kind() -> dict[str, str]:
    """The CPU a run's numbers come from: its model and the instruction set torch's kernels
    dispatch to. A seed's results are exact per CPU kind, not across kinds (AVX2 and
    AVX-512 round differently), so ``config.json`` keeps this beside the torch version."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"model": model or platform.processor() or platform.machine(),
            "isa": torch.backends.cpu.get_cpu_capability()}


def _commits(before: dict[str, Any]) -> dict[str, Any]:
    """``config.json``'s ``"git_commit"``: the commit of the checkout that trained the run
    (absent off a checkout: ``inventory.checkout_commit``), the first attempt's; where a
    resumed attempt ran another commit, every one under ``"git_commits"``."""
    from mmbench.inventory import checkout_commit
    commits = list(before.get("git_commits") or
                   ([before["git_commit"]] if before.get("git_commit") else []))
    now = checkout_commit()
    if now is not None and now not in commits:
        commits.append(now)
    if not commits:
        return {}
    return {"git_commit": commits[0], **({"git_commits": commits} if len(commits) > 1 else {})}


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def peak_rss_mb() -> float:
    """The process's peak resident memory so far (Linux reports KiB, macOS bytes)."""
    import resource
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


#: a test harness hook: a folder where a trainer that has just written its snapshot says so
#: (``held-<pid>``) and waits until ``release`` is there, so that a test kills a training
#: process at a known point (between its snapshot and its end) instead of racing a clock
HOLD_ENV = "MMBENCH_TEST_HOLD_AFTER_SNAPSHOT"


def hold_after_snapshot() -> None:
    """Wait at a snapshot while ``$MMBENCH_TEST_HOLD_AFTER_SNAPSHOT`` lacks ``release``
    (unset, as everywhere but in tests: nothing)."""
    import os

    hold = os.environ.get(HOLD_ENV)
    if not hold or (Path(hold) / "release").exists():
        return
    (Path(hold) / f"held-{os.getpid()}").touch()
    while not (Path(hold) / "release").exists():
        sleep(0.01)


class Trainer:
    """One (task, model, seed) run. Its whole mutable state is named in ``keys_to_save``
    and goes through ``snapshot`` / ``restore`` only.

    ``train.envs = N`` steps N copies of the task side by side (one batched forward pass
    to act) in lock-step episodes: a finished copy waits for the others, then all reset.
    Each copy has its own replay stream (stacks are rebuilt by index within a stream) and
    a batch draws evenly from all of them; update rounds follow the transitions collected,
    so N copies make the same number of updates per transition as one."""

    keys_to_save = ("agent", "optim", "replay", "env_rng", "act_rng", "replay_rng",
                    "torch_rng", "step", "episode", "best", "rows")

    def __init__(self, cfg: Config, out_dir: Path, progress: bool = True):
        self.cfg = cfg
        self.run_dir = Path(out_dir) / run_id(self.cfg)
        self.progress = progress
        c = self.cfg
        self.device = pick_device(c.train.device)
        if c.train.threads:
            torch.set_num_threads(c.train.threads)
        if c.train.keep_memory:
            keep_freed_memory()
        # every draw of the run comes from here: torch (network init, policy noise) and
        # three numpy streams (episode start seeds, warm-up actions, replay sampling)
        torch.manual_seed(c.seed)
        env_ss, replay_ss, act_ss = np.random.SeedSequence(c.seed).spawn(3)
        self.env_rng = np.random.default_rng(env_ss)
        self.act_rng = np.random.default_rng(act_ss)
        n = c.train.envs
        self.envs = [self.build_env() for _ in range(n)]
        self.val_envs = [make_env(c.task, background=False)
                         for _ in range(min(10, c.train.eval_episodes))]
        self.agent = build_agent(c, self.envs[0], self.device)
        self.agent.set_rng(continue_global_stream(self.device))
        streams = [replay_ss] if n == 1 else replay_ss.spawn(n)
        space = self.envs[0].observation_space
        a_dim = int(self.envs[0].action_space.shape[0])
        state_dim = contract(self.envs[0]).state_dim
        check_replay_memory(c.train.buffer_size, space, a_dim, state_dim)
        self.replays = [FrameReplay(-(-c.train.buffer_size // n), space, a_dim, state_dim,
                                    np.random.default_rng(ss)) for ss in streams]
        self.step, self.episode, self.best = 0, 0, -math.inf
        self.rows: list[dict[str, Any]] = []
        self._sums: dict[str, torch.Tensor] = {}
        self._n_logged = 0

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> Path:
        self.start()
        return self.loop()

    def loop(self) -> Path:
        """From where ``start`` left the run to its end."""
        c = self.cfg.train
        t0, s0 = time.perf_counter(), self.step
        with progress_bar("speed", "ret", enabled=self.progress) as bar:
            task = bar.add_task(run_id(self.cfg), total=c.steps, completed=self.step,
                                speed=0.0, ret=self.last_return())
            while self.step < c.steps:
                before = self.step
                all_done = self.collect_step()
                for _ in range(self.rounds_due(before, self.step)):
                    self.update_round()
                if not all_done:
                    continue
                self.end_of_episodes(self.validate_due(self.step) or self.step >= c.steps)
                speed = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                bar.update(task, completed=self.step, speed=speed, ret=self.last_return())
                self.begin_episodes()
        self.finish()
        return self.run_dir

    def start(self) -> None:
        """Continue from the snapshot if there is one, write the config, open the log and
        begin the first episodes. The snapshot is read first: one refused (corrupt, foreign,
        carrying code) leaves ``config.json`` and its cost and checksum records as they
        were."""
        if self.resume_path.exists():
            # onto this run's device: a snapshot written on a GPU continues on a CPU node
            self.restore(load_torch(self.resume_path, map_location=self.device))
        self.write_config()
        self._clock = (time.perf_counter(), self.step)  # what ``write_cost`` measures from
        from torch.utils.tensorboard import SummaryWriter
        # TensorBoard drops what an interrupted attempt logged after the point this run
        # continues from: after the snapshot's step (whose events the snapshot holds), or
        # everything when there was no snapshot yet
        _after_earlier_event_files(self.run_dir / "tb")
        self.writer = SummaryWriter(str(self.run_dir / "tb"),
                                    purge_step=self.step + 1 if self.step else 0)
        if not self.step:
            self.writer.add_text("hyperparameters", self.hyperparameter_table())
        self.validate_due = Every(self.cfg.train.eval_every, self.step)
        self.begin_episodes()

    def last_return(self) -> str:
        return f"{self.rows[-1]['episode_return']:.1f}" if self.rows else "nan"

    def build_env(self):
        """A collecting env: the task, under the run's ``train.corruption`` when it names
        a family (what the agent sees; the replay keeps the clean frames unless asked).
        Validation envs stay clean."""
        task = self.cfg.task
        env = make_env(task, background=needs_background(self.cfg))
        return wrap_for_training(env, self.cfg, lambda: make_env(task, background=False))

    def begin_episodes(self) -> None:
        self.obs = []
        for env, replay in zip(self.envs, self.replays, strict=True):
            obs, info = env.reset(seed=int(self.env_rng.integers(2**31)))
            replay.start_episode(replay_obs(obs, info), info["state"])
            self.obs.append(obs)
        n = len(self.envs)
        self.ep_ret, self.ep_len = [0.0] * n, [0] * n
        self.ep_done = [False] * n
        self.t = 0  # steps into the current (lock-step) episodes
        self.act_state = self.agent.model.initial_state()

    def warming_up(self) -> bool:
        return self.step < self.cfg.train.learning_starts

    def act(self) -> np.ndarray:
        """Uniform actions during the warm-up, then the stochastic policy; recurrent models
        carry their state through the episode while collecting."""
        if self.warming_up():
            space = self.envs[0].action_space
            return np.stack([self.act_rng.uniform(space.low, space.high).astype(np.float32)
                             if not done else np.zeros(space.shape, np.float32)
                             for done in self.ep_done])
        obs, prev, eps = self.policy_inputs()
        action, self.act_state = self.agent.explore(obs, prev, self.act_state, eps)
        return action.cpu().numpy()

    def policy_inputs(self) -> tuple[dict[str, torch.Tensor], torch.Tensor | None, torch.Tensor]:
        """The stacked observations of the copies, the previous actions (none at an
        episode's first step) and the policy noise, on the device."""
        obs = {k: np.stack([o[k] for o in self.obs]) for k in self.obs[0]}
        prev = None if self.t == 0 else torch.as_tensor(self.action, device=self.device)
        eps = self.agent.noise((len(self.envs), int(self.envs[0].action_space.shape[0])))
        return obs_to_torch(obs, self.device), prev, eps

    def collect_step(self, action: np.ndarray | None = None) -> bool:
        """One step of every copy still in its episode (with ``action``, else this run's
        own); True when all have finished."""
        self.action = self.act() if action is None else action
        for j, (env, replay) in enumerate(zip(self.envs, self.replays, strict=True)):
            if self.ep_done[j]:
                continue
            obs, reward, term, trunc, info = env.step(self.action[j])
            replay.add(self.action[j], reward, term, replay_obs(obs, info), info["state"])
            self.obs[j] = obs
            self.ep_ret[j] += float(reward)
            self.ep_len[j] += 1
            self.step += 1
            self.ep_done[j] = bool(term or trunc)
        self.t += 1
        return all(self.ep_done)

    def rounds_due(self, before: int, after: int) -> int:
        """Update rounds owed for the transitions ``before+1 .. after``: one at every
        multiple of ``update_every`` from ``learning_starts`` on."""
        c = self.cfg.train
        return sum(1 for s in range(before + 1, after + 1)
                   if s >= c.learning_starts and s % c.update_every == 0)

    def sample(self) -> dict[str, Any]:
        """A batch drawn evenly from the replay streams of all copies."""
        if len(self.replays) == 1:
            return self.replays[0].sample(self.cfg.sac.batch_size)
        n, bs = len(self.replays), self.cfg.sac.batch_size
        parts = [r.sample(bs // n + (j < bs % n)) for j, r in enumerate(self.replays)]
        return merge_batches(parts)

    def update_round(self) -> None:
        """``updates_per_round`` SAC updates; their logs are summed on the device."""
        for _ in range(self.cfg.train.updates_per_round):
            self.add_logs(self.agent.update(batch_to_torch(self.sample(), self.device)))

    def add_logs(self, logs: dict[str, torch.Tensor]) -> None:
        """One update's metrics, summed on the device until the next episode's log."""
        for k, v in logs.items():
            self._sums[k] = self._sums[k] + v.float() if k in self._sums else v.float().clone()
        self._n_logged += 1

    def end_of_episodes(self, validate: bool) -> dict[str, Any]:
        """Log each copy's episode (the mean update losses since the last log go on the
        first row), validate when due, and snapshot after a validation unless the run is
        over. Returns the last row."""
        rows = []
        for j in range(len(self.envs)):
            rows.append({"step": self.step, "episode": self.episode,
                         "episode_return": self.ep_ret[j], "episode_length": self.ep_len[j],
                         "eval_return": float("nan")})
            self.episode += 1
        if self._n_logged:
            rows[0].update({k: float(v) / self._n_logged for k, v in self._sums.items()})
            self._sums, self._n_logged = {}, 0
        if validate:
            rows[-1]["eval_return"] = self.validate()
        self.rows += rows
        self.write_log(rows)
        if validate and self.step < self.cfg.train.steps:
            atomic_write(self.resume_path, lambda p: save_torch(p, self.snapshot()))
            hold_after_snapshot()
        return rows[-1]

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
        # the final weights' clean return is known only if a validation fell on the last
        # step; otherwise the checkpoint records none (never a NaN or an older number)
        last = self.rows[-1] if self.rows else {}
        final = (float(last["eval_return"]) if last.get("step") == self.step
                 and math.isfinite(last.get("eval_return", math.nan)) else None)
        if not (self.run_dir / BEST).exists():
            self.save_checkpoint("best", final)
        self.save_checkpoint("final", final)
        self.write_cost()
        self.write_checksums()
        self.resume_path.unlink(missing_ok=True)
        self.close()

    def write_checksums(self) -> None:
        """Size and sha256 of each checkpoint into ``config.json`` (not hashed), so a
        finished run is verified, not assumed (``damage``)."""
        path = self.run_dir / "config.json"
        meta = load_json(path)
        meta["checksums"] = {name: {"size": (self.run_dir / name).stat().st_size,
                                    "sha256": file_digest(self.run_dir / name)}
                             for name in CHECKPOINT_FILES}
        atomic_write_text(path, json.dumps(meta, indent=2, default=str))

    def write_cost(self) -> None:
        """What the run cost into ``config.json`` under ``"cost"`` (not hashed), so results
        compare by price as well as return; timed from this attempt's ``start``
        (``from_step``: the step a resumed attempt began at)."""
        t0, s0 = getattr(self, "_clock", (time.perf_counter(), self.step))
        seconds = max(time.perf_counter() - t0, 1e-9)
        updates = self.rounds_due(s0, self.step) * self.cfg.train.updates_per_round
        model = self.agent.model
        n_enc = count_parameters(model.encoders)
        cuda = self.device.type == "cuda"
        path = self.run_dir / "config.json"
        meta = load_json(path)
        meta["cost"] = {
            "parameters": {"encoders": n_enc, "fusion": count_parameters(model) - n_enc,
                           "actor": count_parameters(self.agent.actor),
                           "critic": count_parameters(self.agent.critic)},
            "train_seconds": seconds, "from_step": s0, "env_steps": self.step - s0,
            "env_steps_per_second": (self.step - s0) / seconds,
            "updates": updates, "updates_per_second": updates / seconds,
            "peak_rss_mb": peak_rss_mb(),
            "peak_gpu_mb": (torch.cuda.max_memory_allocated(self.device) / 2**20
                            if cuda else None),
            "gpu": torch.cuda.get_device_name(self.device) if cuda else None,
            "cpu": cpu_kind(), "torch_threads": torch.get_num_threads()}
        atomic_write_text(path, json.dumps(meta, indent=2, default=str))

    def close(self) -> None:
        for e in (*self.envs, *self.val_envs):
            e.close()

    # -- files -----------------------------------------------------------------------------
    @property
    def resume_path(self) -> Path:
        return self.run_dir / "resume.pt"

    def write_config(self, stacked_with: list[int] | None = None) -> None:
        """``config.json``; ``stacked_with``: the seeds this attempt trains with as one
        vmapped stack (``mmbench.seedstack``), kept per attempt under ``"stacks"`` since a
        stack's float rounding is not a lone run's."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        path = self.run_dir / "config.json"
        before = load_json(path) if path.exists() else {}
        stacks = before.get("stacks", [])
        if stacked_with is not None:
            stacks.append({"from_step": self.step, "seeds": stacked_with})
        cpus = before.get("cpus", [])  # every CPU kind an attempt of the run trained on
        kind = cpu_kind()
        if kind not in cpus:
            cpus.append(kind)
        remove_dead_temporaries(self.run_dir)  # what killed attempts left
        meta = {"config": self.cfg.raw, "config_hash": config_hash(self.cfg),
                "version": __version__, "run_id": run_id(self.cfg),
                "modalities": contract(self.envs[0]).modalities, "torch": torch.__version__,
                "device": str(self.device), "cpus": cpus,
                **({"stacks": stacks} if stacks else {}), **_commits(before)}
        atomic_write_text(self.run_dir / "config.json", json.dumps(meta, indent=2, default=str))

    def write_log(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            for k, v in row.items():
                if k not in ("step", "episode") and isinstance(v, float) and not math.isnan(v):
                    self.writer.add_scalar(k, v, self.step)
        frame = pd.DataFrame(self.rows)
        atomic_write(self.run_dir / "log.csv", lambda p: frame.to_csv(p, index=False))

    def save_checkpoint(self, name: str, clean_return: float | None) -> None:
        """``clean_return``: the validation return of these weights, absent if unmeasured."""
        state = {"agent": self.agent.state_dict(), "step": self.step,
                 **({} if clean_return is None else {"clean_return": clean_return})}
        atomic_write(self.run_dir / checkpoint_file(name), lambda p: save_torch(p, state))

    def hyperparameter_table(self) -> str:
        """The resolved config as a Markdown table (TensorBoard's text tab)."""
        rows = [f"|{key}|{_lookup(self.cfg, key)}|" for key, _, _ in describe()]
        return "|key|value|\n|-|-|\n" + "\n".join(rows)

    # -- snapshot ------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything a continued run needs to match an uninterrupted one, bit for bit."""
        state = {"agent": self.agent.state_dict(),
                 "optim": {k: o.state_dict() for k, o in self.agent.optimizers().items()},
                 "replay": [r.state_dict() for r in self.replays],
                 "env_rng": self.env_rng.bit_generator.state,
                 "act_rng": self.act_rng.bit_generator.state,
                 "replay_rng": [r.rng.bit_generator.state for r in self.replays],
                 "torch_rng": self.agent.rng.get_state(), "step": self.step,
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
        if len(state["replay"]) != len(self.replays):
            raise ValueError(f"{self.resume_path}: snapshot of {len(state['replay'])} "
                             f"env copies, config asks {len(self.replays)}")
        for r, rs, gs in zip(self.replays, state["replay"], state["replay_rng"], strict=True):
            r.load_state_dict(rs)
            r.rng.bit_generator.state = gs
        self.env_rng.bit_generator.state = state["env_rng"]
        self.act_rng.bit_generator.state = state["act_rng"]
        self.agent.rng.set_state(generator_state_for(self.agent.rng, state["torch_rng"]))
        self.step, self.episode, self.best = state["step"], state["episode"], state["best"]
        self.rows = state["rows"]


def preflight(cfg: Config) -> None:
    """What a run needs that its config alone cannot show, checked before its folder is
    made: the task builds with these parameters, and its replay fits in memory."""
    env = make_env(cfg.task, background=False)
    try:
        check_replay_memory(cfg.train.buffer_size, env.observation_space,
                            int(env.action_space.shape[0]), contract(env).state_dim)
    finally:
        env.close()


def check_replay_memory(capacity: int, space: Any, action_dim: int, state_dim: int) -> None:
    """Refuse a replay that would not fit in the memory available, before allocating it
    (numpy's zeros would fail with petabytes, or the OS would kill the run mid-way)."""
    from mmbench.replay import storage_dtype
    per = sum(int(np.prod(sp.shape[1:])) * storage_dtype(sp).itemsize
              for sp in space.spaces.values())
    per += 4 * (action_dim + 2 + state_dim) + 8 + 1
    need = int(capacity) * per
    avail = available_memory()
    if avail is not None and need > avail:
        raise ValueError(f"train.buffer_size: {capacity} transitions need {need:,} bytes "
                         f"({per:,} each), more than the {avail:,} bytes of memory available")


def _after_earlier_event_files(tb: Path) -> None:
    """Wait, if need be, until a new TensorBoard event file sorts after the folder's
    earlier ones. TensorBoard reads them in name order, and a name is
    ``events.out.tfevents.<second>.<host>.<pid>.<counter>``: within one second a rerun's
    counter 10 would sort before the crashed attempt's 9, and the purge of the lost
    attempt's events would then run backwards (seen once in a full test run)."""
    stamps = []
    for p in tb.glob("events.out.tfevents.*"):
        try:
            stamps.append(int(p.name.split(".")[3]))
        except (IndexError, ValueError):
            continue
    while stamps and int(wall_clock()) <= max(stamps):
        sleep(0.05)


def generator_state_for(g: torch.Generator, state: torch.Tensor) -> torch.Tensor:
    """``state`` as ``g`` can take it. A snapshot's generator state is of the device it was
    written on: CUDA's Philox state (seed and offset, 16 bytes) cannot be loaded into the
    CPU's Mersenne Twister (5056 bytes), nor the reverse. Such a state seeds a fresh state
    of ``g``'s kind from its bytes (sha256): a resumed run's draws are then a function of
    its snapshot, the same at every resume on that kind of device, though not the draws the
    other device would have made (the two generators' streams differ at any seed)."""
    state = state.detach().to("cpu", torch.uint8).contiguous()
    mine = g.get_state()
    if state.numel() == mine.numel():
        return state
    import hashlib
    seed = int.from_bytes(hashlib.sha256(state.numpy().tobytes()).digest()[:8], "little")
    other = torch.Generator(device=g.device)
    other.manual_seed(seed & (2**63 - 1))
    return other.get_state()


def continue_global_stream(device: torch.device) -> torch.Generator:
    """A generator that continues the global torch stream of ``device`` from here: after
    ``torch.manual_seed(seed)`` and the network init, the same draws a run always made,
    but owned by the run (several runs share one process, ``mmbench.seedstack``)."""
    g = torch.Generator(device=device)
    g.set_state(torch.cuda.get_rng_state(device) if device.type == "cuda"
                else torch.get_rng_state())
    return g


def merge_batches(parts: list[dict[str, Any]], join: Any = np.concatenate) -> dict[str, Any]:
    """One batch from several (nested dicts of arrays): concatenated along the batch, or
    with ``join=np.stack`` stacked on a new leading axis (the seeds of a stack)."""
    return {k: (merge_batches([p[k] for p in parts], join) if isinstance(v, dict)
                else join([p[k] for p in parts])) for k, v in parts[0].items()}


def _lookup(cfg: Config, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    return dict(node) if isinstance(node, Mapping) else node


def train(cfg: Config, out_dir: Path, progress: bool = True, checked: bool = False) -> Path:
    """Train one (task, model, seed) run into ``out_dir/<run id>``; resume or skip if present.

    The run folder is locked while training: a second process on it waits, then finds the
    run finished. A run that fails before its first file leaves no folder behind.
    ``checked``: the caller ran ``preflight`` already."""
    run_dir = Path(out_dir) / run_id(cfg)
    if run_status(run_dir, cfg) == "finished":
        return run_dir
    if not checked:
        preflight(cfg)
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        with folder_lock(run_dir, run_id(cfg), echo=lambda m: print(m, file=sys.stderr)):
            if run_status(run_dir, cfg) == "finished":  # done by the process we waited for
                return run_dir
            return Trainer(cfg, out_dir, progress).run()
    except BaseException:
        if created and not (run_dir / "config.json").exists():
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
