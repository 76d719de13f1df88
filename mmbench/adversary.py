"""Budgeted adversaries: the worst case beside the random corruption schedule.

An adversary corrupts at most ``budget`` steps of each evaluation episode, each spending on
``mods`` modalities (one by default) with the cell's own family and parameters, through the
same family call and bounds as the random schedule (``CorruptionWrapper.apply``). It
chooses *when* and *which modality*; which modality it picks is a measurement of what the
policy relies on (the report's reliance fingerprint).

The chances: the observations the policy acts on, steps ``t = 1 .. H - 1`` of an episode
of at most ``H`` steps (``max_steps`` of the task). The reset observation is never
corrupted (as in the random schedule) and the last observation of an episode is never
acted on, so neither is spent on. An episode that ends early (a MuJoCo fall) may leave
budget unspent; one that lasts ``H`` steps spends all of it (``min(budget, H - 1)``). The
random schedule at probability ``p`` corrupts ``p H`` steps per episode on average, of
which ``p (H - 1)`` are acted on: budget ``B`` matches ``p = B / (H - 1)``.

Adversaries (``ADVERSARIES``; each deterministic given the evaluation seed):

* ``random`` — ``budget`` distinct steps and their modalities drawn uniformly from a
  generator seeded by (evaluation seed, episode) alone: model-independent, so paired
  across models and seeds. The matched baseline.
* ``action`` (black box) — at each step every candidate (the family applied to that
  modality, with noise from a generator of (evaluation seed, episode, step, candidate),
  so the candidates are the same for every model) is scored by how far the policy's
  deterministic action moves, ``||pi(o_corrupted) - pi(o)||``; the best candidate is
  spent on when its score beats the online threshold (Lin et al. 2017's "strategically
  timed" attack).
* ``critic`` (white box) — the same, scored by the drop of the agent's own critic,
  ``Q(s, pi(o)) - Q(s, pi(o_corrupted))`` (the minimum of the twin critics; ``s`` is the
  true state where the critic was trained on it, ``sac.critic_input = "state"``, else the
  fused features of the clean observation).

The online threshold (``action``, ``critic``): with ``b`` budget left and ``L`` chances
left (this one included), spend when ``L <= b`` (force-spend: the budget is always spent
when the episode is long enough), else when the best candidate's score is at least the
``1 - b / L`` quantile of the best scores seen so far this episode (strictly above that
fraction of them). It never spends more than the budget.

Scoring never leaks into the environment nor into the model: candidates are scored with
the model's recurrent state as it was before the step (the state ``act`` returns for a
candidate is dropped; MetricMM's inverse-distance weighting keeps the fused latent as its
state), then the chosen observation goes through one ``act`` that advances it, and the
env steps once with that action.
"""

from __future__ import annotations

import itertools
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mmbench.agent import episode_seed, obs_to_torch
from mmbench.corruptions.canary import differed_keys
from mmbench.corruptions.families import gaussian_sigma
from mmbench.registry import Registry
from mmbench.wrappers import CorruptionWrapper

ADV_TAG = 0xAD5E  # separates the adversaries' streams from the schedule's and the bank's
#: the gradient attack's steps, and its step size as a fraction of its radius (Madry et
#: al.'s 2.5 / steps: the radius can be crossed from the start, and back)
PGD_STEPS, PGD_STEP_SIZE = 5, 2.5 / 5
#: the kinds the gradient attack perturbs; a points modality gets the family's own draw
PGD_KINDS = frozenset({"rgb", "depth", "vector"})
#: the ``adversary`` value of result rows of the random schedule (no adversary)
NONE = "none"


def candidate_rng(seed: int, episode: int, step: int, cand: int) -> np.random.Generator:
    """The noise of candidate ``cand`` at ``step`` of ``episode``: model-independent."""
    return np.random.default_rng([ADV_TAG, 1, int(seed), int(episode), int(step), int(cand)])


def candidate_sets(cands: list[str], mods: int) -> list[tuple[str, ...]]:
    """What one spending may corrupt: every ``mods``-subset of the family's candidates, in
    the candidates' order."""
    return list(itertools.combinations(cands, mods))


def horizon(env: gym.Env) -> int:
    """The task's step limit ``H`` (its ``max_steps``, else the env spec's)."""
    h = getattr(env.unwrapped, "max_steps", None) or getattr(
        getattr(env, "spec", None), "max_episode_steps", None)
    if not h:
        raise ValueError("an adversary needs the task's episode length (max_steps); this "
                         "task has none")
    return int(h)


class Plan(ABC):
    """One episode's spending: asked at each chance ``t`` (1 .. H - 1), in order."""

    def __init__(self, budget: int, horizon: int, n_sets: int):
        self.budget, self.horizon, self.n_sets = int(budget), int(horizon), int(n_sets)
        self.spent = 0

    @property
    def chances(self) -> int:
        return max(0, self.horizon - 1)

    @abstractmethod
    def choose(self, t: int, scores: np.ndarray | None) -> int | None:
        """The candidate set spent on at step ``t``, or None."""


class Adversary(ABC):
    """A registered adversary: ``plan`` makes an episode's ``Plan``; ``scored`` says
    whether it needs every candidate scored at every step (``score``: what it uses)."""

    scored: bool = False
    score: str = ""
    white_box: bool = False

    @abstractmethod
    def plan(self, budget: int, horizon: int, n_sets: int, seed: int, episode: int) -> Plan:
        ...


class _RandomPlan(Plan):
    def __init__(self, budget: int, horizon: int, n_sets: int, seed: int, episode: int):
        super().__init__(budget, horizon, n_sets)
        rng = np.random.default_rng([ADV_TAG, 0, int(seed), int(episode)])
        n = min(self.budget, self.chances)
        steps = rng.choice(self.chances, size=n, replace=False) + 1 if n else []
        which = rng.integers(n_sets, size=n) if n else []
        self.at = {int(t): int(c) for t, c in zip(steps, which, strict=True)}

    def choose(self, t: int, scores: np.ndarray | None) -> int | None:
        c = self.at.get(int(t))
        if c is not None and self.spent < self.budget:
            self.spent += 1
        return c


class RandomAdversary(Adversary):
    def plan(self, budget, horizon, n_sets, seed, episode):
        return _RandomPlan(budget, horizon, n_sets, seed, episode)


class _ThresholdPlan(Plan):
    def __init__(self, budget: int, horizon: int, n_sets: int):
        super().__init__(budget, horizon, n_sets)
        self.seen: list[float] = []

    def choose(self, t: int, scores: np.ndarray | None) -> int | None:
        assert scores is not None
        best = int(np.argmax(scores))
        s = float(scores[best])
        left = self.budget - self.spent
        chances_left = self.horizon - int(t)  # t .. H - 1
        spend = False
        if left > 0 and 1 <= t < self.horizon:
            if chances_left <= left:
                spend = True
            elif self.seen:
                below = float(np.mean(np.asarray(self.seen) < s))
                spend = below >= 1.0 - left / chances_left
        self.seen.append(s)
        if spend:
            self.spent += 1
            return best
        return None


class ScoredAdversary(Adversary):
    scored = True

    def __init__(self, score: str, white_box: bool, families: frozenset[str] | None = None):
        self.score, self.white_box, self.families = score, white_box, families

    def plan(self, budget, horizon, n_sets, seed, episode):
        return _ThresholdPlan(budget, horizon, n_sets)


ADVERSARIES: Registry[Adversary] = Registry("adversary")
ADVERSARIES.register("random", RandomAdversary(), "the budget spent on uniformly drawn "
                     "steps and modalities (model-independent: the matched baseline)")
ADVERSARIES.register("action", ScoredAdversary("action", False), "black box: the steps and "
                     "modality where the policy's action moves most under the corruption")
ADVERSARIES.register("critic", ScoredAdversary("critic", True), "white box: the steps and "
                     "modality where the agent's own critic drops most under the corruption")
ADVERSARIES.register("pgd", ScoredAdversary("pgd", True, frozenset({"gaussian"})),
                     "white box, gaussian only: each candidate's noise replaced by a "
                     f"{PGD_STEPS}-step projected gradient descent on the agent's critic within "
                     "+-sigma per element, then spent as the critic adversary spends")


def check_family(adversary: str, family: str) -> None:
    """Refuse an adversary on a family it cannot attack: one line naming the valid ones."""
    fams = getattr(ADVERSARIES.get(adversary), "families", None)
    if fams is not None and family not in fams:
        raise ValueError(f"adversary '{adversary}' attacks {', '.join(sorted(fams))} only "
                         f"(a continuous parameter to descend on), not '{family}'")


def check_budgets(budgets: list[int]) -> list[int]:
    """Distinct integers >= 0, at least one; one line naming the bad value otherwise."""
    if not budgets:
        raise ValueError("--budget: give at least one budget (corrupted steps per episode)")
    for b in budgets:
        if isinstance(b, bool) or not isinstance(b, int | np.integer) or b < 0:
            raise ValueError(f"--budget {b}: budgets are integers >= 0 (corrupted steps "
                             "per episode)")
    if len(set(budgets)) != len(budgets):
        raise ValueError(f"--budget {budgets}: a budget appears twice")
    return [int(b) for b in budgets]


def parse_budgets(text: str) -> list[int]:
    """``--budget 5,20,50``."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            out.append(int(part))
        except ValueError:
            raise ValueError(f"--budget '{part}': budgets are integers >= 0 (corrupted "
                             "steps per episode), comma-separated") from None
    return check_budgets(out)


# -- the rollout -------------------------------------------------------------------------

def _rows(state: Any, idx: torch.Tensor, batch: int) -> Any:
    """The recurrent state's rows ``idx`` (None stays None): a copy, never advanced."""
    if isinstance(state, torch.Tensor):
        return state.index_select(0, idx) if state.dim() and state.shape[0] == batch else state
    if isinstance(state, tuple | list):
        return type(state)(_rows(s, idx, batch) for s in state)
    if isinstance(state, dict):
        return {k: _rows(v, idx, batch) for k, v in state.items()}
    return state


@dataclass
class _Episode:
    index: int
    plan: Plan
    ret: float = 0.0
    length: int = 0
    steps: dict[str, list[int]] = field(default_factory=dict)
    differed: dict[str, int] = field(default_factory=dict)


def run_adversary(agent: Any, envs: list[CorruptionWrapper], episodes: int, eval_seed: int,
                  adversary: str, budget: int, mods: int = 1,
                  on_episode: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Roll out ``episodes`` deterministic-policy episodes against ``adversary`` at
    ``budget``, the envs side by side as in ``agent.run_episodes`` (whose results these
    match, plus ``adversary_steps``: the steps spent on, per modality). The envs are
    ``CorruptionWrapper``s at level 0: they give the clean observation, the family, its
    parameters and bounds (and feed a bank its clean observations); nothing else
    corrupts."""
    adv = ADVERSARIES.get(adversary)
    out: list[dict[str, Any]] = []
    agent.eval()
    try:
        for start in range(0, episodes, len(envs)):
            ids = list(range(start, min(start + len(envs), episodes)))
            for r in _run_batch(agent, envs[: len(ids)], ids, eval_seed, adv, budget, mods):
                out.append(r)
                if on_episode is not None:
                    on_episode()
    finally:
        agent.train()
    return out


def _forward(agent: Any, obs_list: list[dict[str, np.ndarray]], prev_a: torch.Tensor | None,
             state: Any) -> tuple[torch.Tensor, torch.Tensor, Any]:
    obs = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    with torch.no_grad():
        feats, state = agent.model.act(obs_to_torch(obs, agent.device), prev_a, state,
                                       evaluate=True)
        return feats, agent.actor.deterministic(feats), state


def _scores(agent: Any, adv: Adversary, envs: list[CorruptionWrapper], live: list[int],
            clean: list[dict[str, np.ndarray]], infos: list[dict[str, Any]],
            sets: list[tuple[str, ...]], eval_seed: int, episodes: list[_Episode],
            prev_a: torch.Tensor | None, state: Any, batch: int
            ) -> tuple[np.ndarray, list[list[dict[str, np.ndarray]]]]:
    """(live envs x candidate sets) scores, and the candidate observations: one batched
    forward of the clean and every candidate observation on a copy of the state."""
    cand_obs = [[envs[j].apply(clean[j], infos[j], list(s),
                               candidate_rng(eval_seed, episodes[j].index,
                                             episodes[j].length, c))
                 for c, s in enumerate(sets)] for j in live]
    if adv.score == "pgd":  # the family's draws are where the descent starts
        cand_obs = pgd(agent, envs, live, clean, infos, sets, cand_obs, prev_a, state, batch)
    n = len(sets)
    rows = live + [j for j in live for _ in range(n)]
    idx = torch.as_tensor(rows, device=agent.device)
    flat = [clean[j] for j in live] + [o for per in cand_obs for o in per]
    pa = None if prev_a is None else prev_a.index_select(0, idx)
    feats, acts, _ = _forward(agent, flat, pa, _rows(state, idx, batch))
    m = len(live)
    a0, ac = acts[:m], acts[m:].reshape(m, n, -1)
    with torch.no_grad():
        if adv.score == "action":
            sc = (ac - a0[:, None]).norm(dim=-1)
        else:
            x = _critic_input(agent, feats[:m], infos, live)
            q0 = torch.min(*agent.critic(x, a0))
            xr = x[:, None].expand(m, n, x.shape[-1]).reshape(m * n, -1)
            qc = torch.min(*agent.critic(xr, ac.reshape(m * n, -1))).reshape(m, n)
            sc = q0[:, None] - qc
    return sc.float().cpu().numpy(), cand_obs


def _critic_input(agent: Any, clean_feats: torch.Tensor, infos: list[dict[str, Any]],
                  live: list[int]) -> torch.Tensor:
    """What the critic judges an action in: the true state where it was trained on it,
    else the fused features of the clean observation."""
    if agent.encoders_in_critic:
        return clean_feats.detach().float()
    return torch.as_tensor(np.stack([np.asarray(infos[j]["state"], np.float32)
                                     for j in live]), device=agent.device)


def pgd(agent: Any, envs: list[CorruptionWrapper], live: list[int],
        clean: list[dict[str, np.ndarray]], infos: list[dict[str, Any]],
        sets: list[tuple[str, ...]], start: list[list[dict[str, np.ndarray]]],
        prev_a: torch.Tensor | None, state: Any, batch: int
        ) -> list[list[dict[str, np.ndarray]]]:
    """Each (live env, candidate set)'s observation after ``PGD_STEPS`` of projected
    gradient descent on ``min(Q1, Q2)(s, pi(o + delta))``, from the family's own draw
    (``start``), with every element of ``delta`` within +-sigma of the gaussian family on
    that modality (so its RMS never exceeds the random noise's) and ``o + delta`` within
    the modality's range; the model steps through ``FusionModel.step`` on a copy of its
    recurrent state. Cast back as the family casts (uint8 images rounded)."""
    dev, m, n = agent.device, len(live), len(sets)
    rows = [j for j in live for _ in range(n)]
    idx = torch.as_tensor(rows, device=dev)
    keys = list(clean[live[0]])
    x0 = {k: torch.from_numpy(np.stack([clean[j][k] for j in rows])).to(dev).float()
          for k in keys}
    pa = None if prev_a is None else prev_a.index_select(0, idx)
    st = _rows(state, idx, batch)
    with torch.no_grad():
        # copies: an encoder scales its float input in place
        feats, _ = agent.model.act({k: v.clone() for k, v in x0.items()}, pa, st,
                                   evaluate=True)
    x_crit = _critic_input(agent, feats, infos, rows)
    box, delta = _pgd_start(envs[live[0]], infos[live[0]], x0, sets, start, m, dev)
    for _ in range(PGD_STEPS if delta else 0):
        with torch.enable_grad():
            obs = {k: x0[k] + delta[k] if k in delta else x0[k] for k in keys}
            f, _ = agent.model.step(obs, pa, st, evaluate=True)
            q = torch.min(*agent.critic(x_crit, agent.actor.deterministic(f))).sum()
            if not q.requires_grad:
                raise ValueError(f"adversary 'pgd': model '{type(agent.model).__name__}' "
                                 "computes its features without autograd (its `step`)")
            grads = torch.autograd.grad(q, list(delta.values()))
        with torch.no_grad():
            for k, g in zip(list(delta), grads, strict=True):
                eps, low, high, on = box[k]
                d = delta[k] - PGD_STEP_SIZE * eps * g.sign() * on
                d = torch.maximum(torch.minimum(d, eps), -eps)
                delta[k] = (torch.minimum(torch.maximum(x0[k] + d, low), high)
                            - x0[k]).requires_grad_(True)
    return _pgd_cast(x0, delta, clean[live[0]], sets, start, m)


def _pgd_start(e0: CorruptionWrapper, info: dict[str, Any], x0: dict[str, torch.Tensor],
               sets: list[tuple[str, ...]], start: list[list[dict[str, np.ndarray]]], m: int,
               dev: torch.device) -> tuple[dict[str, tuple[torch.Tensor, ...]],
                                           dict[str, torch.Tensor]]:
    """Per attacked modality (in the observation's key order): its box (sigma, range, the
    rows whose candidate set holds it) and the starting perturbation, the family's own draw
    clipped into the box."""
    n = len(sets)
    box: dict[str, tuple[torch.Tensor, ...]] = {}
    delta: dict[str, torch.Tensor] = {}
    for k in x0:
        if e0.kinds[k] not in PGD_KINDS or not any(k in s for s in sets):
            continue
        ctx = e0.context(k, info)
        eps = torch.as_tensor(np.asarray(gaussian_sigma(e0.params, ctx), np.float32), device=dev)
        low = torch.as_tensor(np.asarray(ctx.low, np.float32), device=dev)
        high = torch.as_tensor(np.asarray(ctx.high, np.float32), device=dev)
        on = torch.tensor([k in sets[c] for _ in range(m) for c in range(n)], device=dev)
        on = on.reshape(-1, *([1] * (x0[k].dim() - 1))).float()
        s0 = torch.from_numpy(np.stack([start[a][c][k] for a in range(m) for c in range(n)]))
        d = torch.maximum(torch.minimum(s0.to(dev).float() - x0[k], eps), -eps) * on
        box[k], delta[k] = (eps, low, high, on), d.requires_grad_(True)
    return box, delta


def _pgd_cast(x0: dict[str, torch.Tensor], delta: dict[str, torch.Tensor],
              clean: dict[str, np.ndarray], sets: list[tuple[str, ...]],
              start: list[list[dict[str, np.ndarray]]], m: int
              ) -> list[list[dict[str, np.ndarray]]]:
    """The attacked observations, cast back as the family casts (integers rounded); the
    modalities not attacked keep the family's draw."""
    n = len(sets)
    out = [[dict(start[a][c]) for c in range(n)] for a in range(m)]
    for k in delta:
        x = (x0[k] + delta[k].detach()).cpu().numpy()
        dtype = clean[k].dtype
        if np.issubdtype(dtype, np.integer):
            x = np.rint(x)
        for a in range(m):
            for c in range(n):
                if k in sets[c]:
                    out[a][c][k] = x[a * n + c].astype(dtype)
    return out


def _step_envs(active: list[CorruptionWrapper], actions: np.ndarray, done: np.ndarray,
               eps: list[_Episode], obs_list: list[dict[str, np.ndarray]]
               ) -> tuple[list[Any], list[dict[str, Any]], list[int]]:
    """Every live env steps once with its action: the clean observations, their infos and
    the envs whose new observation will be acted on (the episode's last is never)."""
    clean: list[Any] = list(obs_list)
    infos: list[dict[str, Any]] = [{} for _ in active]
    live = []
    for j, e in enumerate(active):
        if done[j]:
            continue
        o, r, term, trunc, info = e.step(actions[j])
        clean[j], infos[j] = o, info
        eps[j].ret += float(r)
        eps[j].length += 1
        done[j] = term or trunc
        if not done[j]:  # the last observation is never acted on: never spent on
            live.append(j)
    return clean, infos, live


def _spend(ep: _Episode, env: CorruptionWrapper, clean: dict[str, np.ndarray],
           info: dict[str, Any], keys: tuple[str, ...], c: int,
           scored: dict[str, np.ndarray] | None, eval_seed: int) -> dict[str, np.ndarray]:
    """Candidate set ``c`` spent on at this step: the corrupted observation (the one
    scored, else made now with the candidate's own noise), counted for the rows and the
    canary."""
    o = scored if scored is not None else env.apply(
        clean, info, list(keys), candidate_rng(eval_seed, ep.index, ep.length, c))
    for k in keys:
        ep.steps.setdefault(k, []).append(ep.length)
    for k in differed_keys(o, info):
        ep.differed[k] = ep.differed.get(k, 0) + 1
    return o


def _run_batch(agent: Any, active: list[CorruptionWrapper], ids: list[int], eval_seed: int,
               adv: Adversary, budget: int, mods: int) -> list[dict[str, Any]]:
    e0 = active[0]
    sets = candidate_sets(e0.schedule.candidates, mods)
    if not sets:
        raise ValueError(f"--mods {mods}: more than the {len(e0.schedule.candidates)} "
                         f"modalities '{e0.family.name}' can corrupt")
    h = horizon(e0)
    eps = [_Episode(i, adv.plan(budget, h, len(sets), eval_seed, i)) for i in ids]
    obs_list = []
    for e, i in zip(active, ids, strict=True):
        o, _ = e.reset(seed=episode_seed(eval_seed, i), options={"episode": i})
        obs_list.append(o)  # the reset observation: never corrupted
    done = np.zeros(len(ids), bool)
    state = agent.model.initial_state()
    prev_a: torch.Tensor | None = None
    while not done.all():
        _, act_t, state = _forward(agent, obs_list, prev_a, state)
        actions = act_t.cpu().numpy()
        prev_a = act_t
        clean, infos, live = _step_envs(active, actions, done, eps, obs_list)
        scores, cand_obs = None, None
        ask = [j for j in live if eps[j].plan.spent < eps[j].plan.budget]
        if adv.scored and ask:
            scores, cand_obs = _scores(agent, adv, active, ask, clean, infos, sets, eval_seed,
                                       eps, prev_a, state, len(ids))
        for j in live:
            obs_list[j] = clean[j]
        for n, j in enumerate(ask):
            c = eps[j].plan.choose(eps[j].length, None if scores is None else scores[n])
            if c is not None:
                obs_list[j] = _spend(eps[j], active[j], clean[j], infos[j], sets[c], c,
                                     None if cand_obs is None else cand_obs[n][c], eval_seed)
    kinds = e0.kinds
    return [{"episode": ep.index, "return": ep.ret, "length": ep.length,
             "corrupted": {k: len(ep.steps.get(k, [])) for k in kinds},
             "differed": {k: int(ep.differed.get(k, 0)) for k in kinds},
             "adversary_steps": {k: ep.steps.get(k, []) for k in kinds}} for ep in eps]


__all__ = ["ADVERSARIES", "NONE", "PGD_STEPS", "Adversary", "Plan", "candidate_rng",
           "candidate_sets", "check_budgets", "check_family", "horizon", "parse_budgets",
           "pgd", "run_adversary"]
