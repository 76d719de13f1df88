"""Several seeds of one config trained in one process, their networks batched.

``SeedStack`` holds N agents (one per seed, built as each would be alone) as one: every
parameter, buffer and Adam moment is stacked on a leading seed axis. It is a
``sac.SACLearner``: the update and its steps are the lone agent's (one copy of the update),
and each loss is ``SAC``'s own method run once for all seeds with ``torch.func.vmap`` over
``functional_call``. Each seed keeps its own generator (policy noise drawn outside the vmap
in the order a lone run draws it), so seed k in a stack follows the run it would be alone,
to float rounding of the batched kernels.

``train_seeds`` steps one ``Trainer`` per seed in lock-step (each its own env, replay,
generators, log, checkpoints and run folder, the files those of a lone run) and lets the
stack update and act for all. The stack writes a seed's weights and optimiser state back
into its agent before that seed validates, checkpoints or snapshots, so everything a lone
run saves is saved the same way, and a stacked run resumes alone or stacked.
"""

from __future__ import annotations

import copy
import shutil
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, vmap
from torch.utils._pytree import tree_flatten, tree_unflatten

from mmbench.agent import batch_to_torch
from mmbench.config import Config
from mmbench.io import folder_lock
from mmbench.models import MODELS
from mmbench.models.base import Batch, FusionModel, RepOut
from mmbench.models.encoders import CNNEncoder
from mmbench.progress import progress_bar
from mmbench.sac import SAC, SACLearner
from mmbench.train import Trainer, merge_batches, run_id, run_status

__all__ = ["SeedStack", "can_stack", "train_seeds"]

T = TypeVar("T")


def can_stack(cfg: Config) -> str | None:
    """Why runs of this config cannot share a stack (``None``: they can)."""
    model = MODELS.get(cfg.model.name)
    if not model.batchable:
        return f"model '{cfg.model.name}' draws random numbers inside its update"
    if model.after_update is not FusionModel.after_update:
        return f"model '{cfg.model.name}' edits its parameters after each update"
    if cfg.train.envs != 1:
        return "train.envs > 1 (copies step out of lock-step with the other seeds)"
    if cfg.train.compile:
        return "train.compile (torch.compile of vmapped losses is not supported)"
    return None


class SeedStack(SACLearner):
    """N agents of one config as one ``SACLearner`` (see the module doc): its losses are
    ``SAC``'s, vmapped over the seeds, so a batch and the metrics of ``update`` have a
    leading seed axis."""

    def __init__(self, agents: list[SAC]):
        self.agents = agents
        first = agents[0]
        self.cfg, self.device = first.cfg, first.device
        self.encoders_in_critic = first.encoders_in_critic
        # the agent whose methods run on each seed's tensors; its own are never read
        template = copy.deepcopy(first)
        for name in ("opt_actor", "opt_critic", "opt_model", "opt_alpha"):
            template.__dict__.pop(name, None)
        for m in template.modules():
            if isinstance(m, CNNEncoder):  # vmap cannot ask for a memory format
                m.channels_last = False
        self.template = _Method(template)
        self.params = {n: torch.stack([dict(a.named_parameters())[n].detach()
                                       for a in agents]).requires_grad_(p.requires_grad)
                       for n, p in first.named_parameters()}
        self.buffers = {n: torch.stack([dict(a.named_buffers())[n] for a in agents])
                        for n, _ in first.named_buffers()}
        self._names = {id(p): n for n, p in first.named_parameters()}
        # the same optimisers, on the stacks
        self.opt_actor = self._stacked_optimizer([a.opt_actor for a in agents])
        self.opt_critic = self._stacked_optimizer([a.opt_critic for a in agents])
        self.opt_model = self._stacked_optimizer([a.opt_model for a in agents])
        self.opt_alpha = self._stacked_optimizer([a.opt_alpha for a in agents])

    def _stacked_optimizer(self, opts: list[torch.optim.Optimizer]) -> torch.optim.Optimizer:
        """One optimiser of the agents' same parameters, on their stacks, its state theirs."""
        stacked = [self.params[self._names[id(p)]] for p in opts[0].param_groups[0]["params"]]
        opt = type(opts[0])(stacked, **opts[0].defaults)
        opt.load_state_dict(_stack_states([o.state_dict() for o in opts]))
        return opt

    # -- the losses: one agent's, for every seed at once ----------------------------------
    def represent(self, batch: Batch) -> RepOut:
        return self.for_each_seed(SAC.represent, batch)

    def critic_loss(self, batch: Batch, rep: RepOut,
                    eps_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.for_each_seed(SAC.critic_loss, batch, rep, eps_next)

    def actor_loss(self, batch: Batch, rep: RepOut,
                   eps_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.for_each_seed(SAC.actor_loss, batch, rep, eps_pi)

    def alpha_loss(self, logp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.for_each_seed(SAC.alpha_loss, logp)

    def noise(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Each seed's policy noise from its own generator, stacked."""
        return torch.stack([a.noise(shape) for a in self.agents])

    def critic_parameters(self) -> list[torch.Tensor]:
        return [v for n, v in self.params.items() if n.startswith("critic.")]

    def target_parameters(self) -> list[torch.Tensor]:
        return [v for n, v in self.params.items() if n.startswith("critic_target.")]

    def after_update(self) -> None:
        """Batchable models have no hook (``can_stack``)."""

    @torch.no_grad()
    def explore(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                state: Any, eps: torch.Tensor,
                seeds: list[int] | None = None) -> tuple[torch.Tensor, Any]:
        """``SAC.explore`` for every seed (or those in ``seeds``) at once."""
        return self.for_each_seed(SAC.explore, obs, prev_action, state, eps, seeds=seeds)

    def for_each_seed(self, method: Callable[..., T], *args: Any,
                      seeds: list[int] | None = None) -> T:
        """``method(agent, *args)`` of one agent for every seed (or those in ``seeds``) at
        once: ``functional_call`` runs it on a seed's slice of the stacked tensors, ``vmap``
        on all slices. ``None`` arguments (no previous action yet) are not mapped."""
        tensors = {f"agent.{n}": v if seeds is None else v[seeds]
                   for n, v in (*self.params.items(), *self.buffers.items())}
        tree: dict[str, Any] = {}

        def one_seed(t: dict[str, torch.Tensor], *a: Any) -> tuple[torch.Tensor, ...]:
            # vmap returns tensors only: the outputs' Nones (no recurrent state) go around it
            leaves, tree["spec"] = tree_flatten(functional_call(self.template, t,
                                                                (method, *a)))
            tree["none"] = [x is None for x in leaves]
            return tuple(x for x in leaves if x is not None)

        in_dims = (0, *[None if a is None else 0 for a in args])
        out = iter(vmap(one_seed, in_dims=in_dims)(tensors, *args))
        return tree_unflatten([None if n else next(out) for n in tree["none"]], tree["spec"])

    # -- back to the agents ------------------------------------------------------------
    @torch.no_grad()
    def write_back(self, k: int) -> None:
        """Seed k's weights, buffers and optimiser state into its own agent."""
        agent = self.agents[k]
        for n, p in agent.named_parameters():
            p.copy_(self.params[n][k])
        for n, b in agent.named_buffers():
            b.copy_(self.buffers[n][k])
        mine = self.optimizers()
        for key, opt in agent.optimizers().items():
            opt.load_state_dict(_slice_state(mine[key].state_dict(), k))


class _Method(nn.Module):
    """What ``functional_call`` calls: ``method(agent, *args)`` as a forward, so that one
    agent's method runs on the tensors it is handed (under the names ``agent.<name>``)."""

    def __init__(self, agent: SAC):
        super().__init__()
        self.agent = agent

    def forward(self, method: Callable[..., Any], *args: Any) -> Any:
        return method(self.agent, *args)


def _stack_states(states: list[dict[str, Any]]) -> dict[str, Any]:
    """One optimiser state from the same optimiser of N agents (moments stacked; the
    step counts agree: the seeds update in lock-step)."""
    out: dict[str, Any] = {"param_groups": states[0]["param_groups"], "state": {}}
    for i, first in states[0]["state"].items():
        out["state"][i] = {k: (v.clone() if k == "step" else torch.stack([s["state"][i][k]
                                                                          for s in states]))
                           for k, v in first.items()}
    return out


def _slice_state(state: dict[str, Any], k: int) -> dict[str, Any]:
    return {"param_groups": state["param_groups"],
            "state": {i: {n: (v.clone() if n == "step" else v[k].clone())
                          for n, v in st.items()} for i, st in state["state"].items()}}


class StackedTrainers:
    """One ``Trainer`` per seed stepped in lock-step, the stack acting and updating."""

    def __init__(self, trainers: list[Trainer], progress: bool = True):
        self.trainers = trainers
        self.progress = progress
        self.stack = SeedStack([t.agent for t in trainers])

    def act(self) -> list[np.ndarray]:
        """Warm-up actions from each run's own generator, then the stacked policy; seeds at
        an episode's first step (no previous action) act apart from the others."""
        if self.trainers[0].warming_up():
            return [t.act() for t in self.trainers]
        actions: list[np.ndarray] = [np.empty(0)] * len(self.trainers)
        for seeds in _by_episode_start(self.trainers):
            ins = [self.trainers[k].policy_inputs() for k in seeds]
            obs = {key: torch.stack([i[0][key] for i in ins]) for key in ins[0][0]}
            prev = None if ins[0][1] is None else torch.stack([i[1] for i in ins])
            states = [self.trainers[k].act_state for k in seeds]
            state = None if states[0] is None else torch.stack(states)
            eps = torch.stack([i[2] for i in ins])
            sub = None if len(seeds) == len(self.trainers) else seeds
            with torch.no_grad():
                a, state = self.stack.explore(obs, prev, state, eps, seeds=sub)
            a = a.cpu().numpy()
            for j, k in enumerate(seeds):
                actions[k] = a[j]
                self.trainers[k].act_state = None if state is None else state[j]
        return actions

    def update_round(self) -> None:
        first = self.trainers[0]
        for _ in range(first.cfg.train.updates_per_round):
            parts = [t.sample() for t in self.trainers]  # each seed from its own replay
            batch = batch_to_torch(merge_batches(parts, np.stack), first.device)
            logs = self.stack.update(batch)
            for k, t in enumerate(self.trainers):
                t.add_logs({n: v[k] for n, v in logs.items()})

    def run(self) -> list[Path]:
        ts = self.trainers  # started (``Trainer.start``), all at the same step
        steps = ts[0].cfg.train.steps
        t0, s0 = time.perf_counter(), ts[0].step
        label = f"{run_id(ts[0].cfg).rsplit('__seed', 1)[0]} x{len(ts)} seeds"
        with progress_bar("speed", "ret", enabled=self.progress) as bar:
            task = bar.add_task(label, total=steps, completed=ts[0].step, speed=0.0,
                                ret=ts[0].last_return())
            while ts[0].step < steps:
                before = ts[0].step
                done = [t.collect_step(a) for t, a in zip(ts, self.act(), strict=True)]
                for _ in range(ts[0].rounds_due(before, ts[0].step)):
                    self.update_round()
                for k, t in enumerate(ts):
                    if not done[k]:
                        continue
                    validate = t.validate_due(t.step) or t.step >= steps
                    if validate:  # the seed validates, checkpoints, snapshots as it would alone
                        self.stack.write_back(k)
                    t.end_of_episodes(validate)
                    t.begin_episodes()
                speed = len(ts) * (ts[0].step - s0) / max(time.perf_counter() - t0, 1e-9)
                bar.update(task, completed=ts[0].step, speed=speed, ret=ts[0].last_return())
        for k, t in enumerate(ts):
            self.stack.write_back(k)
            t.finish()
        return [t.run_dir for t in ts]


def collect_and_update(trainers: list[Trainer], stack: StackedTrainers | None,
                       steps: int) -> None:
    """``steps`` lock-step collection steps of one trainer (``stack`` None) or of a
    stack's, each with its update rounds; a finished episode begins the next, with no
    log or validation. The bare loop, for ``bench/seeds.py`` and the equivalence tests."""
    for _ in range(steps):
        before = trainers[0].step
        actions = stack.act() if stack else [trainers[0].act()]
        done = [t.collect_step(a) for t, a in zip(trainers, actions, strict=True)]
        for _ in range(trainers[0].rounds_due(before, trainers[0].step)):
            stack.update_round() if stack else trainers[0].update_round()
        for t, d in zip(trainers, done, strict=True):
            if d:
                t.begin_episodes()


def _by_episode_start(trainers: list[Trainer]) -> list[list[int]]:
    """Seeds grouped by whether they are at their episode's first step."""
    first = [k for k, t in enumerate(trainers) if t.t == 0]
    rest = [k for k, t in enumerate(trainers) if t.t != 0]
    return [g for g in (first, rest) if g]


def train_seeds(cfg: Config, seeds: list[int], out_dir: Path,
                progress: bool = True, stack: bool | None = None) -> list[Path]:
    """Train ``cfg`` at each of ``seeds`` in this process, into the run folders that N
    separate ``train`` calls would fill; finished runs are skipped.

    ``stack``: train them as one vmapped stack (True), one after another (False: the
    results of N separate runs, bit for bit), or ``None``: stacked on CUDA, one after
    another on a CPU, where grouped convolutions under vmap lose to the plain ones
    (``bench/seeds.py``). A stack needs a batchable model and runs at one step (fresh, or
    snapshots taken together); otherwise the seeds go one after another."""
    from mmbench.agent import pick_device
    from mmbench.train import train

    cfgs = [cfg.with_seed(int(s)) for s in seeds]
    dirs = [Path(out_dir) / run_id(c) for c in cfgs]
    todo = [c for c, d in zip(cfgs, dirs, strict=True) if run_status(d, c) != "finished"]
    if stack is None:
        stack = pick_device(cfgs[0].train.device).type == "cuda"
    why = can_stack(cfgs[0]) if stack and len(todo) > 1 else None
    if stack and len(todo) > 1 and why is None:
        why = _train_stacked(todo, Path(out_dir), progress)
        if why is None:
            return dirs
    if why is not None:
        print(f"training seeds {', '.join(str(c.seed) for c in todo)} one after another: "
              f"{why}", file=sys.stderr)
    for c in todo:  # one at a time: one replay buffer in memory at once
        train(c, out_dir, progress)
    return dirs


def _train_stacked(todo: list[Config], out_dir: Path, progress: bool) -> str | None:
    """Lock, build and start every run, then train them as one stack; returns why not
    (the runs left for one after another) when their snapshots are at different steps."""
    dirs = [out_dir / run_id(c) for c in todo]
    created = [not d.exists() for d in dirs]
    try:
        with ExitStack() as locks:
            for c, d in zip(todo, dirs, strict=True):
                d.mkdir(parents=True, exist_ok=True)
                locks.enter_context(folder_lock(d, run_id(c),
                                                echo=lambda m: print(m, file=sys.stderr)))
            todo = [c for c, d in zip(todo, dirs, strict=True) if run_status(d, c) != "finished"]
            trainers = [Trainer(c, out_dir, progress=progress) for c in todo]
            for t in trainers:
                t.start()
            if len(trainers) < 2:  # the others were finished by the process we waited for
                for t in trainers:
                    t.loop()
                return None
            if len({t.step for t in trainers}) > 1:
                for t in trainers:
                    t.writer.close()
                    t.close()
                return "their snapshots are at different steps"
            for t in trainers:
                t.write_config(stacked_with=[c.seed for c in todo])
            StackedTrainers(trainers, progress).run()
            return None
    except BaseException:
        for d, new in zip(dirs, created, strict=True):
            if new and not (d / "config.json").exists():
                shutil.rmtree(d, ignore_errors=True)
        raise
