"""Soft Actor-Critic on top of a fusion model, trained end to end (the paper's table).

``SACLearner.update`` is the update, written once: the representation, then
``critic_step`` (TD loss), ``actor_step`` (policy loss against the updated critics),
``temperature_step`` and ``soft_update_targets`` (Polyak), each returning its metrics. The
losses they minimise are methods of ``SAC`` that are pure functions of one agent's
parameters, so a stack of seeds (``mmbench.seedstack.SeedStack``) runs the same steps on
the same losses, vmapped over its seeds with ``torch.func``.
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
from abc import ABC, abstractmethod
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
#: kernel per tensor on CPU and one per step on CUDA; ``foreach`` (the older runs and the
#: pinned tiny runs) loops over the tensors on CPU (torch has no multi-tensor CPU
#: kernels). The two agree to float rounding, not bit for bit. The names are the schema's
#: ``train.adam`` choices, checked there once.
ADAM_IMPLS: dict[str, dict[str, bool]] = {"foreach": {"foreach": True},
                                          "fused": {"foreach": False, "fused": True}}


def _unguarded(fn):
    """The function a torch guard wraps (itself where a later torch stops wrapping it)."""
    return getattr(fn, "__wrapped__", fn)


_ADAM_STEP = _unguarded(torch.optim.Adam.step)


class Adam(torch.optim.Adam):
    """torch's Adam without the guards whose first call imports ``torch._dynamo``.

    torch wraps ``step``, ``zero_grad``, ``add_param_group`` and the state-dict methods in
    guards that keep ``torch.compile``'s tracer out of them; each imports ``torch._dynamo``
    on first use, 2-2.6 s of every training process on this project's CPU (each CLI run,
    suite unit, Ray worker and test that trains). Eager training is never traced, so the
    guards guard nothing here: these are torch's own methods, unwrapped, and
    ``tests/test_sac.py`` checks them bit for bit against ``torch.optim.Adam``. With
    ``train.compile`` the stock Adam is used.
    """

    add_param_group = _unguarded(torch.optim.Optimizer.add_param_group)
    zero_grad = _unguarded(torch.optim.Optimizer.zero_grad)
    state_dict = _unguarded(torch.optim.Optimizer.state_dict)
    load_state_dict = _unguarded(torch.optim.Optimizer.load_state_dict)

    def step(self, closure=None):  # as torch: no grad unless the optimiser is differentiable
        with torch.set_grad_enabled(self.defaults["differentiable"]):
            return _ADAM_STEP(self, closure)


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


#: one step's metrics: detached tensors, read by the trainer once per episode
Metrics = dict[str, torch.Tensor]


class SACLearner(ABC):
    """What the SAC update runs on: one agent (``SAC``) or a stack of seeds
    (``mmbench.seedstack.SeedStack``). The update and its four steps are written here once;
    a learner supplies the losses (a stack's have a leading seed axis, summed before
    ``backward`` so that each seed's gradient is its own loss's), its optimisers and its
    critic parameters."""

    cfg: SACConfig
    #: True: the encoders learn through the critic (TD loss + representation loss);
    #: False: the critic sees the true state and the encoders learn with the actor
    encoders_in_critic: bool
    opt_actor: torch.optim.Optimizer
    opt_critic: torch.optim.Optimizer
    opt_model: torch.optim.Optimizer
    opt_alpha: torch.optim.Optimizer

    def update(self, batch: Batch) -> Metrics:
        """One SAC update of the model, critics, actor and temperature. Both noises are
        drawn before any step, in the order a lone run draws them."""
        rep = self.represent(batch)
        shape = tuple(batch.action.shape[-2:])
        eps_next, eps_pi = self.noise(shape), self.noise(shape)
        critic = self.critic_step(batch, rep, eps_next)
        actor, logp = self.actor_step(batch, rep, eps_pi)
        temperature = self.temperature_step(logp)
        targets = self.soft_update_targets()
        self.after_update()
        return {**critic, **actor, **temperature, **representation_metrics(rep), **targets}

    def critic_step(self, batch: Batch, rep: RepOut, eps_next: torch.Tensor) -> Metrics:
        """The TD step of the critics, and of the encoders where they learn through it."""
        total, critic_loss = self.critic_loss(batch, rep, eps_next)
        self.opt_critic.zero_grad(set_to_none=True)
        self.opt_model.zero_grad(set_to_none=True)
        total.sum().backward()
        self.opt_critic.step()
        if self.encoders_in_critic:
            self.opt_model.step()
            self.opt_model.zero_grad(set_to_none=True)
        return {"critic_loss": critic_loss}

    def actor_step(self, batch: Batch, rep: RepOut,
                   eps_pi: torch.Tensor) -> tuple[Metrics, torch.Tensor]:
        """The policy step against the updated critics (frozen for it), and the encoders'
        step where they learn here; also the log-probabilities the temperature step needs."""
        critic = self.critic_parameters()
        for p in critic:
            p.requires_grad_(False)
        total, actor_loss, logp = self.actor_loss(batch, rep, eps_pi)
        for p in critic:
            p.requires_grad_(True)
        self.opt_actor.zero_grad(set_to_none=True)
        total.sum().backward()
        if not self.encoders_in_critic:  # the encoders learn here: policy + representation
            self.opt_model.step()
        self.opt_actor.step()
        return {"actor_loss": actor_loss}, logp

    def temperature_step(self, logp: torch.Tensor) -> Metrics:
        """The temperature's step towards the target entropy; logs the temperature that
        this update's losses used."""
        alpha_loss, alpha = self.alpha_loss(logp)
        self.opt_alpha.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.opt_alpha.step()
        return {"alpha": alpha}

    @torch.no_grad()
    def soft_update_targets(self) -> Metrics:
        """The Polyak step of the target critics towards the critics (no metrics)."""
        for p, tp in zip(self.critic_parameters(), self.target_parameters(), strict=True):
            tp.lerp_(p, self.cfg.tau)
        return {}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers by the names a checkpoint keeps them under."""
        return {"actor": self.opt_actor, "critic": self.opt_critic, "model": self.opt_model,
                "alpha": self.opt_alpha}

    # -- what a learner supplies: the losses, pure functions of one agent's parameters ----
    @abstractmethod
    def represent(self, batch: Batch) -> RepOut:
        """The model's features at t and t+1 and its representation loss."""

    @abstractmethod
    def noise(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Standard normal policy noise from the run's generator."""

    @abstractmethod
    def critic_loss(self, batch: Batch, rep: RepOut,
                    eps_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the critic step minimises, and the TD loss to log."""

    @abstractmethod
    def actor_loss(self, batch: Batch, rep: RepOut,
                   eps_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """What the actor step minimises, the policy loss to log, the log-probabilities."""

    @abstractmethod
    def alpha_loss(self, logp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the temperature step minimises, and the temperature before it."""

    @abstractmethod
    def after_update(self) -> None:
        """The model's hook after each update (e.g. momentum encoders)."""

    @abstractmethod
    def critic_parameters(self) -> list[torch.Tensor]:
        """The critics' parameters, in the order of ``target_parameters``."""

    @abstractmethod
    def target_parameters(self) -> list[torch.Tensor]:
        """The target critics' parameters."""


def representation_metrics(rep: RepOut) -> Metrics:
    """The model's representation loss and its own terms, for the log."""
    return {"rep_loss": rep.loss.detach(), **{k: torch.as_tensor(v) for k, v in rep.logs.items()}}


class SAC(SACLearner, nn.Module):
    """One agent: the fusion model, actor, twin critics, their targets and the temperature,
    each with its optimiser; ``update`` (``SACLearner``) trains them on one batch."""

    def __init__(self, model: FusionModel, action_space, cfg: SACConfig, model_lr: float,
                 device: torch.device, *, bf16: bool = False, adam: str = "fused",
                 compile: bool = False, train: bool = True):
        super().__init__()
        self.model = model
        self.cfg = cfg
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
        if not train:  # evaluation: no optimisers
            return
        if compile:  # in place: the state_dict keys (checkpoints) stay as they are
            for m in (*model.encoders.values(), self.actor, self.critic, self.critic_target):
                m.compile()
        adam = partial(torch.optim.Adam if compile else Adam, **ADAM_IMPLS[adam])
        self.opt_actor = adam(self.actor.parameters(), lr=cfg.lr_actor)
        self.opt_critic = adam(self.critic.parameters(), lr=cfg.lr_critic)
        self.opt_model = adam(model.parameters(), lr=model_lr)
        self.opt_alpha = adam([self.log_alpha], lr=cfg.lr_alpha)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def set_rng(self, rng: torch.Generator | None) -> None:
        """The run's torch generator: policy noise, and the model's own draws (CURL)."""
        self.rng = self.model.rng = rng

    def noise(self, shape: tuple[int, ...]) -> torch.Tensor:
        """Standard normal policy noise from the run's generator (the global one if unset)."""
        return torch.randn(shape, generator=self.rng, device=self.device)

    def critic_parameters(self) -> list[torch.Tensor]:
        return list(self.critic.parameters())

    def target_parameters(self) -> list[torch.Tensor]:
        return list(self.critic_target.parameters())

    def after_update(self) -> None:
        self.model.after_update()

    # -- the losses: pure functions of this agent's parameters (a stack vmaps them) ------
    def represent(self, batch: Batch) -> RepOut:
        with self.autocast:
            return self.model.representation(batch)

    def critic_inputs(self, batch: Batch, rep: RepOut) -> tuple[torch.Tensor, torch.Tensor]:
        """What the critics see at t and t+1: the fused latent or the true state."""
        if self.encoders_in_critic:
            return rep.features.float(), rep.next_features.float().detach()
        return batch.state, batch.next_state

    def critic_loss(self, batch: Batch, rep: RepOut,
                    eps_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The TD loss against the target critics, plus the representation loss where the
        encoders learn through the critic."""
        x, x_next = self.critic_inputs(batch, rep)
        alpha = self.alpha.detach()
        with torch.no_grad():
            next_a, next_logp = self.actor.sample(rep.next_features.float().detach(), eps_next)
            tq1, tq2 = self.critic_target(x_next, next_a)
            target = batch.reward + self.cfg.gamma * (1 - batch.done) * (
                torch.min(tq1, tq2) - alpha * next_logp)
        q1, q2 = self.critic(x, batch.action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        total = critic_loss + rep.loss if self.encoders_in_critic else critic_loss
        return total, critic_loss.detach()

    def actor_loss(self, batch: Batch, rep: RepOut,
                   eps_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The policy loss against the critics, plus the representation loss where the
        encoders learn here (the actor sees detached features where they learn in the
        critic)."""
        feats = rep.features.float()
        alpha = self.alpha.detach()
        a_pi, logp = self.actor.sample(feats.detach() if self.encoders_in_critic else feats,
                                       eps_pi)
        x_pi = feats.detach() if self.encoders_in_critic else batch.state
        pq1, pq2 = self.critic(x_pi, a_pi)
        actor_loss = (alpha * logp - torch.min(pq1, pq2)).mean()
        total = actor_loss if self.encoders_in_critic else actor_loss + rep.loss
        return total, actor_loss.detach(), logp.detach()

    def alpha_loss(self, logp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return -(self.log_alpha * (logp + self.target_entropy)).mean(), self.alpha.detach()

    # -- acting --------------------------------------------------------------------------
    @torch.no_grad()
    def explore(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                state: Any, eps: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """A collecting step: the stochastic policy's action and the model's next state."""
        feats, state = self.model.act(obs, prev_action, state, evaluate=False)
        return self.actor.sample(feats, eps)[0], state

