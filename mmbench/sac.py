"""Soft Actor-Critic on top of a fusion model, trained end to end (the paper's table).

One update (``sac_update``) is four steps: the critic step (TD loss), the actor step
(policy loss), the temperature step, and the Polyak update of the targets. The losses are
*stages*, methods that are pure functions of one agent's parameters, so the same code
updates one agent or, vmapped, a stack of seeds (``mmbench.seedstack``).
Where the encoders learn is chosen once, by ``sac.critic_input``:

* ``"state"`` (the authors' asymmetric protocol): critics see the true state; the
  encoders learn from the actor loss plus the model's representation loss.
* ``"latent"``: critics see the fused features and their TD loss plus the representation
  loss trains the encoders; the actor then sees detached features (as SAC-AE / CURL).

Logs stay on the device as tensors; the trainer reads them once per episode, so a GPU
update never waits on the host.
"""

from __future__ import annotations

import copy
import math
from contextlib import nullcontext
from functools import partial
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from mmbench.config import SACConfig
from mmbench.models.base import Batch, FusionModel, RepOut
from mmbench.models.encoders import mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0

#: ``train.adam``: how Adam's arithmetic runs. ``fused`` (the default) is one vectorised
#: kernel per tensor on CPU and one per step on CUDA, ~2x faster Adam than ``foreach``
#: (the runs before 2026-12-17 and the pinned tiny runs), which loops over the tensors on
#: CPU (torch has no multi-tensor CPU kernels); the two agree to float rounding, not bit
#: for bit.
ADAM_IMPLS: dict[str, dict[str, bool]] = {"foreach": {"foreach": True},
                                          "fused": {"foreach": False, "fused": True}}


class Actor(nn.Module):
    """Tanh-Gaussian policy, rescaled to the action bounds."""

    def __init__(self, feature_dim: int, action_low, action_high, hidden: int, layers: int):
        super().__init__()
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        self.net = mlp(feature_dim, 2 * low.numel(), hidden, layers)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("bias", (high + low) / 2)

    def forward(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(f).chunk(2, -1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return mean, log_std

    def sample(self, f: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample from standard normal noise ``eps`` (drawn by the caller
        from the run's generator), and its log-probability."""
        mean, log_std = self(f)
        std = log_std.exp()
        u = mean + std * eps
        y = torch.tanh(u)
        logp = (-0.5 * ((u - mean) / std).pow(2) - log_std - 0.5 * math.log(2 * math.pi))
        logp = logp - torch.log(self.scale * (1 - y.pow(2)) + 1e-6)
        return y * self.scale + self.bias, logp.sum(-1)

    def deterministic(self, f: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(f)[0]) * self.scale + self.bias


class TwinQ(nn.Module):
    def __init__(self, inp: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.q1 = mlp(inp + action_dim, 1, hidden, layers)
        self.q2 = mlp(inp + action_dim, 1, hidden, layers)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        xa = torch.cat([x, a], -1)
        return self.q1(xa).squeeze(-1), self.q2(xa).squeeze(-1)


class SAC(nn.Module):
    def __init__(self, model: FusionModel, action_space, cfg: SACConfig, model_lr: float,
                 device: torch.device, *, bf16: bool = False, adam: str = "fused",
                 compile: bool = False, train: bool = True):
        super().__init__()
        self.model = model
        self.cfg = cfg
        #: True: the encoders learn through the critic (TD loss + representation loss);
        #: False: the critic sees the true state and the encoders learn with the actor
        self.encoders_in_critic = cfg.critic_input == "latent"
        a_dim = int(action_space.shape[0])
        self.actor = Actor(model.feature_dim, action_space.low, action_space.high,
                           cfg.hidden, cfg.layers)
        critic_in = model.feature_dim if self.encoders_in_critic else model.state_dim
        self.critic = TwinQ(critic_in, a_dim, cfg.hidden, cfg.layers)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.alpha_init)))
        self.target_entropy = -float(a_dim)
        self.to(device)
        self.device = device
        self.rng: torch.Generator | None = None  # ``set_rng``: the run's generator
        self.autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if bf16
                         else nullcontext())
        if not train:  # evaluation: no optimisers (their first use imports torch._dynamo, ~6 s)
            return
        if compile:  # in place: the state_dict keys (checkpoints) stay as they are
            for m in (*model.encoders.values(), self.actor, self.critic, self.critic_target):
                m.compile()
        if adam not in ADAM_IMPLS:
            raise ValueError(f"train.adam '{adam}'; valid choices: {', '.join(ADAM_IMPLS)}")
        adam = partial(torch.optim.Adam, **ADAM_IMPLS[adam])
        self.opt_actor = adam(self.actor.parameters(), lr=cfg.lr_actor)
        self.opt_critic = adam(self.critic.parameters(), lr=cfg.lr_critic)
        self.opt_model = adam(model.parameters(), lr=model_lr)
        self.opt_alpha = adam([self.log_alpha], lr=cfg.lr_alpha)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One SAC update of the model, critics, actor and temperature."""
        return sac_update(self, batch)

    # -- what ``sac_update`` asks of its learner (one agent here; a ``SeedStack`` vmaps
    # -- the same stages over a stack of seeds) ---------------------------------------
    def stage(self, name: str, *args: Any) -> Any:
        """Runs one stage of the update (a method of this class) on this agent."""
        return getattr(self, name)(*args)

    def forward(self, name: str, *args: Any) -> Any:  # what ``functional_call`` calls
        return self.stage(name, *args)

    def noise(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Standard normal policy noise from the run's generator (the global one if unset)."""
        return torch.randn(shape, generator=self.rng, device=self.device)

    def set_rng(self, rng: torch.Generator | None) -> None:
        """The run's torch generator: policy noise, and the model's own draws (CURL)."""
        self.rng = self.model.rng = rng

    def group(self, name: str) -> list[torch.Tensor]:
        """The parameters of ``model``, ``actor``, ``critic``, ``critic_target`` or
        ``log_alpha``, in the order their optimiser holds them."""
        if name == "log_alpha":
            return [self.log_alpha]
        return list(getattr(self, name).parameters())

    def after_update(self) -> None:
        self.model.after_update()

    # -- the stages: pure functions of one agent's parameters and their inputs -------------
    def represent(self, batch: Batch) -> RepOut:
        with self.autocast:
            return self.model.representation(batch)

    def critic_inputs(self, batch: Batch, rep: RepOut) -> tuple[torch.Tensor, torch.Tensor]:
        """What the critics see at t and t+1: the fused latent or the true state."""
        if self.encoders_in_critic:
            return rep.features.float(), rep.next_features.float().detach()
        return batch.state, batch.next_state

    def critic_loss(self, batch: Batch, rep: RepOut,
                    eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The TD loss against the target critics (plus the representation loss where the
        encoders learn through the critic): what to minimise, and the TD loss to log."""
        x, x_next = self.critic_inputs(batch, rep)
        alpha = self.alpha.detach()
        with torch.no_grad():
            next_a, next_logp = self.actor.sample(rep.next_features.float().detach(), eps)
            tq1, tq2 = self.critic_target(x_next, next_a)
            target = batch.reward + self.cfg.gamma * (1 - batch.done) * (
                torch.min(tq1, tq2) - alpha * next_logp)
        q1, q2 = self.critic(x, batch.action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        total = critic_loss + rep.loss if self.encoders_in_critic else critic_loss
        return total, critic_loss.detach()

    def actor_loss(self, batch: Batch, rep: RepOut, eps: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The policy loss against the critics (plus the representation loss where the
        encoders learn here): what to minimise, the loss, log-probabilities and alpha."""
        feats = rep.features.float()
        alpha = self.alpha.detach()
        a_pi, logp = self.actor.sample(feats.detach() if self.encoders_in_critic else feats, eps)
        x_pi = feats.detach() if self.encoders_in_critic else batch.state
        pq1, pq2 = self.critic(x_pi, a_pi)
        actor_loss = (alpha * logp - torch.min(pq1, pq2)).mean()
        total = actor_loss if self.encoders_in_critic else actor_loss + rep.loss
        return total, actor_loss.detach(), logp.detach(), alpha

    def alpha_loss(self, logp: torch.Tensor) -> torch.Tensor:
        return -(self.log_alpha * (logp + self.target_entropy)).mean()

    @torch.no_grad()
    def explore(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                state: Any, eps: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """A collecting step: the stochastic policy's action and the model's next state."""
        feats, state = self.model.act(obs, prev_action, state, evaluate=False)
        return self.actor.sample(feats, eps)[0], state

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.opt_actor, "critic": self.opt_critic, "model": self.opt_model,
                "alpha": self.opt_alpha}


def sac_update(learner: Any, batch: Batch) -> dict[str, torch.Tensor]:
    """The update, written once for one agent (``SAC``) and for a stack of seeds
    (``mmbench.seedstack.SeedStack``): the critic step, the actor step against the updated
    (frozen) critics, the temperature step, then the Polyak update of the targets. Losses
    are per agent (a stack's have a leading seed axis) and summed before ``backward``, so
    each agent's gradient is its own loss's."""
    opt = learner.optimizers()
    rep = learner.stage("represent", batch)
    shape = tuple(batch.action.shape[-2:])
    eps_next, eps_pi = learner.noise(shape), learner.noise(shape)

    total, critic_loss = learner.stage("critic_loss", batch, rep, eps_next)
    opt["critic"].zero_grad(set_to_none=True)
    opt["model"].zero_grad(set_to_none=True)
    total.sum().backward()
    opt["critic"].step()
    if learner.encoders_in_critic:
        opt["model"].step()
        opt["model"].zero_grad(set_to_none=True)

    for p in learner.group("critic"):
        p.requires_grad_(False)
    total, actor_loss, logp, alpha = learner.stage("actor_loss", batch, rep, eps_pi)
    for p in learner.group("critic"):
        p.requires_grad_(True)
    opt["actor"].zero_grad(set_to_none=True)
    total.sum().backward()
    if not learner.encoders_in_critic:  # the encoders learn here: policy + representation
        opt["model"].step()
    opt["actor"].step()

    alpha_loss = learner.stage("alpha_loss", logp)
    opt["alpha"].zero_grad(set_to_none=True)
    alpha_loss.sum().backward()
    opt["alpha"].step()

    with torch.no_grad():
        for p, tp in zip(learner.group("critic"), learner.group("critic_target"), strict=True):
            tp.lerp_(p, learner.cfg.tau)
    learner.after_update()
    return {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha": alpha,
            "rep_loss": rep.loss.detach(), **{k: torch.as_tensor(v) for k, v in rep.logs.items()}}
