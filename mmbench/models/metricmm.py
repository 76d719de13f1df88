"""MetricMM (the paper's method): modality encoders into one latent metric space where
distances track the number of actions between states, a latent transition model, and
inverse-distance-weighted fusion against the transition prediction when acting.

Training fuses with the plain mean (the paper: without noise the mean equals the IDW
estimate; the authors' code does the same); IDW is used to act at evaluation time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from mmbench.config import opt, option_defaults
from mmbench.models.base import Batch, FusionModel, ProbeStep
from mmbench.models.encoders import mlp


@dataclass(frozen=True)
class Options:
    """``model.metricmm.<key>`` (its ablations are the same model with other defaults)."""

    w_T: float = opt(1.0, "weight of the transition loss L_T", ge=0)
    w_plus: float = opt(1.0, "weight of L+ (successive latents at unit distance)", ge=0)
    w_minus: float = opt(1.0, "weight of L- (latents of other states pushed apart)", ge=0)
    w_inv: float = opt(1.0, "weight of the multimodal invariance loss", ge=0)
    delta: float = opt(1e-5, "added to the distances of inverse-distance weighting", gt=0)
    norm: str = opt("squared", "error of L_T and L_inv: squared norms (paper) or unsquared "
                    "l2 norms (the authors' code)", choices=("squared", "l2"))
    transition_hidden: int = opt(256, "width of the latent transition model", ge=1, le=2**16)
    transition_layers: int = opt(3, "hidden layers of the latent transition model", ge=1,
                                 le=64)


DEFAULTS = option_defaults(Options)


def _err(d: torch.Tensor, norm: str) -> torch.Tensor:
    """Per-sample error of difference vectors d (..., D)."""
    sq = d.pow(2).sum(-1)
    return sq if norm == "squared" else torch.sqrt(sq + 1e-12)


def loss_T(pred: torch.Tensor, target: torch.Tensor, norm: str = "squared") -> torch.Tensor:
    return _err(pred - target, norm).mean()


def loss_plus(z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
    """Successive states at unit distance."""
    d = torch.sqrt((z_next - z).pow(2).sum(-1) + 1e-12)
    return (d - 1.0).pow(2).mean()


def loss_minus(z: torch.Tensor) -> torch.Tensor:
    """-log distance over all pairs of the batch, diagonal excluded (anti-collapse)."""
    b = z.shape[0]
    if b < 2:
        return z.sum() * 0.0
    sq = (z[:, None, :] - z[None, :, :]).pow(2).sum(-1)
    off = ~torch.eye(b, dtype=torch.bool, device=z.device)
    return -torch.log(torch.sqrt(sq[off] + 1e-12) + 1e-12).mean()


def loss_inv(z: dict[str, torch.Tensor], norm: str = "squared") -> torch.Tensor:
    """Alignment of every pair of modality latents of the same observation."""
    keys = list(z)
    terms = [_err(z[a] - z[b], norm).mean() for i, a in enumerate(keys) for b in keys[i + 1:]]
    if not terms:
        return next(iter(z.values())).sum() * 0.0
    return torch.stack(terms).mean()


def idw_weights(zs: torch.Tensor, z_hat: torch.Tensor, delta: float = 1e-5) -> torch.Tensor:
    """Inverse-distance weights (B, N) of modality latents zs (B, N, D) to z_hat (B, D)."""
    inv = 1.0 / (torch.linalg.vector_norm(zs - z_hat[:, None, :], dim=-1) + delta)
    return inv / inv.sum(-1, keepdim=True)


class MetricMM(FusionModel):
    defaults = DEFAULTS
    options_type = Options
    paper = "this paper (MetricMM)"

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg: dict[str, Any]):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        self.transition = mlp(self.latent_dim + action_dim, self.latent_dim,
                              int(self.p["transition_hidden"]), int(self.p["transition_layers"]))

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.stack(list(z.values())).mean(0)

    def predict(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.transition(torch.cat([z, a], -1))

    def loss(self, z, z_next, batch: Batch):
        p = self.p
        zb, zb_next = self.fuse(z), self.fuse(z_next)
        terms = {
            "L_T": loss_T(self.predict(zb, batch.action), zb_next, p["norm"]),
            "L_plus": loss_plus(zb, zb_next),
            "L_minus": loss_minus(zb),
            "L_inv": loss_inv(z, p["norm"]),
        }
        weights = {"L_T": p["w_T"], "L_plus": p["w_plus"], "L_minus": p["w_minus"],
                   "L_inv": p["w_inv"]}
        total = sum(float(weights[k]) * v for k, v in terms.items())
        return total, {k: v.detach() for k, v in terms.items()}

    def idw_step(self, z: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                 state: torch.Tensor | None) -> ProbeStep:
        """One evaluation step of inverse-distance weighting, shared by ``act`` and
        ``probe_step``: the modality latents, their fusion against the transition
        prediction from the previous fused latent (``state``) and action, the prediction
        and the weights."""
        zs = torch.stack([z[k] for k in self.keys], 1)  # (B, N, D)
        if state is None:  # first step of the episode: predict from the mean, null action
            prev_z = zs.mean(1)
            prev_action = torch.zeros(zs.shape[0], self.action_dim, device=zs.device)
        else:
            prev_z = state
        z_hat = self.predict(prev_z, prev_action)
        w = idw_weights(zs, z_hat, float(self.p["delta"]))
        fused = (w[..., None] * zs).sum(1)
        return ProbeStep(zs, fused, z_hat, w, fused)

    def step(self, obs, prev_action, state, *, evaluate):
        z = self.encoders(obs)
        if not evaluate:
            return self.fuse(z), None
        step = self.idw_step(z, prev_action, state)
        return step.features, step.state

    def probe_step(self, obs, prev_action, state):
        with torch.no_grad():
            return self.idw_step(self.encoders(obs), prev_action, state)
