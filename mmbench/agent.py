"""The agent: a fusion model under a SAC, built from a resolved config, and the episode
runner shared by training (clean evaluation) and ``mmbench evaluate``.

One step of data: env (Dict of uint8 / float32 stacks) -> [corruption wrapper] ->
``obs_to_torch`` -> ``model.step`` (encoders + fusion, recurrent state per episode) ->
``actor.deterministic`` (evaluation) or ``actor.sample`` (collection) -> env.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mmbench.config import Config
from mmbench.corruptions.canary import differed_keys
from mmbench.models import Batch, build_model
from mmbench.protocol import EVAL_TAG
from mmbench.sac import SAC
from mmbench.tasks import contract
from mmbench.wrappers import CorruptionWrapper


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda"):
        raise ValueError(f"train.device '{name}'; valid choices: auto, cpu, cuda")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("train.device 'cuda' but no CUDA device is available")
    return torch.device(name)


def build_agent(c: Config, env: gym.Env, device: torch.device, *, train: bool = True) -> SAC:
    """The run's model under its SAC, shaped by the task's spaces and contract."""
    spec = contract(env)
    model = build_model(c, env.observation_space, spec.modalities,
                        int(env.action_space.shape[0]), spec.state_dim)
    return SAC(model, env.action_space, c.sac, c.model.lr, device, bf16=c.train.bf16,
               adam=c.train.adam, compile=c.train.compile, train=train)


def obs_to_torch(obs: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    """A batch of observations (leading batch axis) onto the device, uint8 kept uint8."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device, non_blocking=True)
            for k, v in obs.items()}


def batch_to_torch(b: dict[str, Any], device: torch.device) -> Batch:
    t = {k: torch.from_numpy(b[k]).to(device, non_blocking=True)
         for k in ("action", "reward", "done", "state", "next_state")}
    return Batch(obs=obs_to_torch(b["obs"], device), next_obs=obs_to_torch(b["next_obs"], device),
                 **t)


def episode_seed(eval_seed: int, episode: int) -> int:
    """The start-state seed of evaluation episode ``episode``: the same for every model."""
    return int(np.random.SeedSequence([EVAL_TAG, eval_seed, episode]).generate_state(1)[0])


def corrupted_counts(env: gym.Env) -> dict[str, int]:
    """Corrupted steps per modality in the env's last episode ({} for a clean env)."""
    return dict(env.counts) if isinstance(env, CorruptionWrapper) else {}


#: called at every step of ``run_episodes`` (the reset observation is step 0): episode index,
#: step, the observation the policy receives, the env's info, the step's reward and the
#: return so far
StepHook = Callable[[int, int, dict[str, np.ndarray], dict[str, Any], float, float], None]


def differed_counts(env: gym.Env, differed: dict[str, int]) -> dict[str, int]:
    """The canary's count per modality, keyed as ``corrupted_counts`` ({} for a clean env)."""
    if not isinstance(env, CorruptionWrapper):
        return {}
    return {k: int(differed.get(k, 0)) for k in env.kinds}


def _count_differed(counts: dict[str, int], obs: dict[str, np.ndarray],
                    info: dict[str, Any]) -> None:
    for k in differed_keys(obs, info):
        counts[k] = counts.get(k, 0) + 1


def run_episodes(agent: SAC, envs: list[gym.Env], episodes: int, eval_seed: int,
                 first_episode: int = 0, on_episode: Callable[[], None] | None = None,
                 on_step: StepHook | None = None) -> list[dict[str, Any]]:
    """Roll out ``episodes`` deterministic-policy episodes, the given envs side by side
    (one batched forward pass per step). Episode ``i`` starts from ``episode_seed`` and is
    told its index, so corruption streams are paired across models. The envs are reused
    (building a MuJoCo env and its GL context costs far more than resetting it); the
    caller closes them. Each result counts, per modality, the steps corrupted and the steps
    whose observation differed from the clean one (the canary, ``differed``)."""
    out: list[dict[str, Any]] = []
    agent.eval()
    try:
        for start in range(first_episode, first_episode + episodes, len(envs)):
            ids = list(range(start, min(start + len(envs), first_episode + episodes)))
            for result in _run_batch(agent, envs[: len(ids)], ids, eval_seed, on_step):
                out.append(result)
                if on_episode is not None:
                    on_episode()
    finally:
        agent.train()
    return out


def run_groups(agent: SAC, groups: list[list[gym.Env]], eval_seed: int,
               on_episode: Callable[[], None] | None = None) -> list[list[dict[str, Any]]]:
    """Episodes 0 .. ``len(g)`` - 1 on every group ``g`` of envs, one env an episode (a
    group per corruption level), all groups side by side: one batched forward per step for
    all of them, where level after level would make one per group. Each episode starts from
    its seed and is told its index as in ``run_episodes``, so a group's results are those
    ``run_episodes`` gives on it alone, up to the batched forward's rounding."""
    envs = [e for g in groups for e in g]
    ids = [i for g in groups for i in range(len(g))]
    agent.eval()
    try:
        results = _run_batch(agent, envs, ids, eval_seed, None)
    finally:
        agent.train()
    if on_episode is not None:
        for _ in results:
            on_episode()
    out, start = [], 0
    for g in groups:
        out.append(results[start:start + len(g)])
        start += len(g)
    return out


def _run_batch(agent: SAC, active: list[gym.Env], ids: list[int], eval_seed: int,
               on_step: StepHook | None) -> list[dict[str, Any]]:
    """Episodes ``ids``, one per env, side by side until all are done (one lockstep)."""
    lock = Lockstep(agent, active, ids, eval_seed, on_step)
    while lock.live:
        lock.step(lock.act())
    return lock.results()


class Lockstep:
    """Episodes ``ids``, one per env, in lockstep: ``act`` is one batched forward of every
    env, ``step`` steps the live ones. Every forward takes all the envs, finished ones on
    their last observation: the batch, and with it the forward's rounding, stays the same
    to the end. ``act`` and ``step`` alternate, so two locksteps can take turns on two
    threads (``run_overlapped``)."""

    def __init__(self, agent: SAC, envs: list[gym.Env], ids: list[int], eval_seed: int,
                 on_step: StepHook | None = None):
        self.agent, self.envs, self.ids, self.on_step = agent, envs, ids, on_step
        self.differed: list[dict[str, int]] = [{} for _ in ids]
        self.obs: list[dict[str, np.ndarray]] = []
        for j, (e, i) in enumerate(zip(envs, ids, strict=True)):
            o, info = e.reset(seed=episode_seed(eval_seed, i), options={"episode": i})
            self.obs.append(o)
            _count_differed(self.differed[j], o, info)
            if on_step is not None:
                on_step(i, 0, o, info, 0.0, 0.0)
        self.keys = list(self.obs[0])
        # per-env bookkeeping in Python floats and ints: numpy scalars cost more than the
        # step of a cheap task; ``float(r)`` keeps a float32 reward's sum in double
        self.ret = [0.0] * len(ids)
        self.length = [0] * len(ids)
        self.live = list(range(len(ids)))
        self.state = agent.model.initial_state()
        self.prev_a: torch.Tensor | None = None

    def act(self) -> np.ndarray:
        """The deterministic actions of every env (one batched forward)."""
        # arrays of one shape: ``np.array`` stacks them as ``np.stack`` does, with less
        # dispatch per array
        obs = {k: np.array([o[k] for o in self.obs]) for k in self.keys}
        # per thread (``run_overlapped`` calls this on a worker); inference mode rather
        # than no_grad: the same kernels, less bookkeeping per op (a Hopper forward of 10
        # envs 3.46 -> 3.31 ms); what it makes never enters autograd (state, actions)
        with torch.inference_mode():
            feats, self.state = self.agent.model.step(obs_to_torch(obs, self.agent.device),
                                                      self.prev_a, self.state, evaluate=True)
            act_t = self.agent.actor.deterministic(feats)
        self.prev_a = act_t
        return act_t.cpu().numpy()

    def step(self, actions: np.ndarray) -> None:
        still = []
        for j in self.live:
            o, r, term, trunc, info = self.envs[j].step(actions[j])
            self.obs[j] = o
            self.ret[j] += float(r)
            self.length[j] += 1
            if not (term or trunc):
                still.append(j)
            _count_differed(self.differed[j], o, info)
            if self.on_step is not None:
                self.on_step(self.ids[j], self.length[j], o, info, float(r), self.ret[j])
        self.live = still

    def results(self) -> list[dict[str, Any]]:
        return [{"episode": i, "return": self.ret[j], "length": self.length[j],
                 "corrupted": corrupted_counts(self.envs[j]),
                 "differed": differed_counts(self.envs[j], self.differed[j])}
                for j, i in enumerate(self.ids)]


def run_overlapped(agent: SAC, groups: list[list[gym.Env]], eval_seed: int,
                   ids: list[list[int]] | None = None,
                   on_episode: Callable[[], None] | None = None) -> list[list[dict[str, Any]]]:
    """``run_groups``' episodes (``ids``: each group's episode indices, else 0 .. its size
    - 1) with each group in a lockstep of its own (one forward per group and step, as
    ``run_episodes`` on the group alone gives, bit for bit), the groups in two halves that
    take turns: one half's forwards run on a worker thread while the other half's envs
    step on this one. Why: torch and a MuJoCo render each leave a core idle; on two cores
    the forward hides behind the env steps, where one lockstep of all the envs waits for
    it at every step. Needs two groups or more to overlap anything. ``on_episode``: as
    ``run_groups``'."""
    ids = ids or [list(range(len(g))) for g in groups]
    agent.eval()
    try:
        locks = [Lockstep(agent, g, i, eval_seed) for g, i in zip(groups, ids, strict=True)]
        halves = (locks[0::2], locks[1::2])
        actions = {id(x): x.act() for x in halves[1]}
        with ThreadPoolExecutor(1, thread_name_prefix="forward") as pool:
            while any(x.live for x in locks):
                for fwd, env in ((halves[0], halves[1]), (halves[1], halves[0])):
                    future = pool.submit(lambda fwd=fwd: {id(x): x.act() for x in fwd
                                                          if x.live})
                    for x in env:
                        if x.live:
                            x.step(actions[id(x)])
                    actions.update(future.result())
    finally:
        agent.train()
    if on_episode is not None:
        for _ in range(sum(len(i) for i in ids)):
            on_episode()
    return [x.results() for x in locks]
