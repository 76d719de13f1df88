"""Soft Actor-Critic on top of a fusion model, trained end to end (the paper's table).

``critic_input = "state"`` is the authors' asymmetric protocol: critics see the true
state, the encoders learn from the actor loss plus the model's representation loss.
``"latent"``: critics see the fused features and their TD loss trains the encoders too
(the actor then sees detached features, as in SAC-AE / CURL).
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

from mmbench.models.base import Batch, FusionModel
from mmbench.models.encoders import mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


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

    def sample(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self(f)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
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
    def __init__(self, model: FusionModel, action_space, cfg: dict[str, Any], model_lr: float,
                 device: torch.device, bf16: bool = False, train: bool = True):
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.state_critic = cfg["critic_input"] == "state"
        if cfg["critic_input"] not in ("state", "latent"):
            raise ValueError(f"sac.critic_input '{cfg['critic_input']}'; valid: state, latent")
        a_dim = int(action_space.shape[0])
        h, n = int(cfg["hidden"]), int(cfg["layers"])
        self.actor = Actor(model.feature_dim, action_space.low, action_space.high, h, n)
        critic_in = model.state_dim if self.state_critic else model.feature_dim
        self.critic = TwinQ(critic_in, a_dim, h, n)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg["alpha_init"])))
        self.target_entropy = -float(a_dim)
        self.to(device)
        self.device = device
        self.autocast = (torch.autocast(device.type, dtype=torch.bfloat16) if bf16
                         else nullcontext())
        if not train:  # evaluation: no optimisers (their first use imports torch._dynamo, ~6 s)
            return
        adam = partial(torch.optim.Adam, foreach=True)  # one kernel per step, not per tensor
        self.opt_actor = adam(self.actor.parameters(), lr=cfg["lr_actor"])
        self.opt_critic = adam(self.critic.parameters(), lr=cfg["lr_critic"])
        self.opt_model = adam(model.parameters(), lr=model_lr)
        self.opt_alpha = adam([self.log_alpha], lr=cfg["lr_alpha"])

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        gamma, alpha = self.cfg["gamma"], self.alpha.detach()
        with self.autocast:
            rep = self.model.representation(batch)
        feats, next_feats = rep.features.float(), rep.next_features.float()
        x = batch.state if self.state_critic else feats
        x_next = batch.next_state if self.state_critic else next_feats.detach()

        with torch.no_grad():
            next_a, next_logp = self.actor.sample(next_feats.detach())
            tq1, tq2 = self.critic_target(x_next, next_a)
            target = batch.reward + gamma * (1 - batch.done) * (
                torch.min(tq1, tq2) - alpha * next_logp)
        q1, q2 = self.critic(x, batch.action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)

        self.opt_critic.zero_grad(set_to_none=True)
        self.opt_model.zero_grad(set_to_none=True)
        if self.state_critic:
            critic_loss.backward()
            self.opt_critic.step()
            actor_feats = feats
        else:  # the TD loss and the representation loss train the encoders
            (critic_loss + rep.loss).backward()
            self.opt_critic.step()
            self.opt_model.step()
            self.opt_model.zero_grad(set_to_none=True)
            actor_feats = feats.detach()

        a_pi, logp = self.actor.sample(actor_feats)
        x_pi = batch.state if self.state_critic else feats.detach()
        self.critic.requires_grad_(False)
        pq1, pq2 = self.critic(x_pi, a_pi)
        self.critic.requires_grad_(True)
        actor_loss = (alpha * logp - torch.min(pq1, pq2)).mean()
        self.opt_actor.zero_grad(set_to_none=True)
        if self.state_critic:
            (actor_loss + rep.loss).backward()
            self.opt_model.step()
        else:
            actor_loss.backward()
        self.opt_actor.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.opt_alpha.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.opt_alpha.step()

        with torch.no_grad():
            tau = self.cfg["tau"]
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters(),
                             strict=True):
                tp.lerp_(p, tau)
        self.model.after_update()
        logs = {"critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach(),
                "alpha": alpha, "rep_loss": rep.loss.detach()}
        logs.update({k: torch.as_tensor(v) for k, v in rep.logs.items()})
        return logs

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.opt_actor, "critic": self.opt_critic, "model": self.opt_model,
                "alpha": self.opt_alpha}
