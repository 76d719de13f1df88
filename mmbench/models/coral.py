"""CoRAL, Contrastive Reconstructive Aggregated representation Learning (Becker et al. 2023).

CoRAL's point is that each modality gets the objective that suits it: reconstruction for
low-dimensional ones (vectors), contrastive learning for images, where pixel
reconstruction wastes capacity on task-irrelevant detail. A joint latent
z_t = g(z^1_t, ..., z^N_t, z_{t-1}, a_{t-1}) aggregates the modality latents and the
previous estimate (the recurrent posterior of CoRAL's state-space model); an MLP decoder
reconstructs the newest frame of each vector modality from it (MSE), and a latent
transition T makes the model predictive: InfoNCE (temperature 0.1, in-batch negatives)
between the projected prediction T(z_t, a_t) and each image (or point) modality's
projected latent at t+1.

Training on 1-step replay pairs: at t the previous estimate is the mean of the modality
latents and the previous action zero (as when an episode starts), at t+1 it is z_t, a_t.

Departures from the original: deterministic latents with no KL between prior and
posterior (the transition is trained only through the contrastive term); plain dot
product scores after linear projections, as in the MetricMM authors' implementation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from mmbench.config import opt, option_defaults
from mmbench.models.base import Batch, FusionModel, RepOut
from mmbench.models.encoders import mlp
from mmbench.models.losses import dot_logits, info_nce


@dataclass(frozen=True)
class Options:
    """``model.coral.<key>``."""

    temperature: float = opt(0.1, "InfoNCE temperature of the image modalities", gt=0)
    joint_hidden: int = opt(256, "width of the joint recurrent latent's network", ge=1, le=2**16)
    joint_layers: int = opt(1, "hidden layers of the joint latent's network", ge=1, le=64)
    transition_hidden: int = opt(256, "width of the latent transition model", ge=1, le=2**16)
    transition_layers: int = opt(3, "hidden layers of the latent transition model", ge=1,
                                 le=64)
    decoder_hidden: int = opt(256, "width of the vector modalities' decoders", ge=1, le=2**16)
    decoder_layers: int = opt(1, "hidden layers of the vector modalities' decoders", ge=1,
                              le=64)
    w_recon: float = opt(1.0, "weight of the reconstruction loss (vector modalities)", ge=0)
    w_contrastive: float = opt(1.0, "weight of the temporal InfoNCE loss (images)", ge=0)


DEFAULTS = option_defaults(Options)

CONTRASTIVE_KINDS = ("rgb", "depth", "points")


class CORAL(FusionModel):
    defaults = DEFAULTS
    options_type = Options
    paper = ("Becker et al. 2023, Combining Reconstruction and Contrastive Methods for "
             "Multimodal Representations in RL (CoRAL)")

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg: dict[str, Any]):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        d = self.latent_dim
        self.contrastive_keys = [k for k in self.keys if kinds[k] in CONTRASTIVE_KINDS]
        self.recon_keys = [k for k in self.keys if k not in self.contrastive_keys]
        self.joint = mlp((len(self.keys) + 1) * d + action_dim, d, int(self.p["joint_hidden"]),
                         int(self.p["joint_layers"]))
        self.transition = mlp(d + action_dim, d, int(self.p["transition_hidden"]),
                              int(self.p["transition_layers"]))
        self.decoders = nn.ModuleDict({
            k: mlp(d, int(obs_space[k].shape[-1]), int(self.p["decoder_hidden"]),
                   int(self.p["decoder_layers"]))
            for k in self.recon_keys
        })
        self.pred_proj = nn.Linear(d, d, bias=False)
        self.obs_proj = nn.ModuleDict({k: nn.Linear(d, d, bias=False)
                                       for k in self.contrastive_keys})

    def aggregate(self, z: dict[str, torch.Tensor], z_prev: torch.Tensor | None,
                  a_prev: torch.Tensor | None) -> torch.Tensor:
        zs = [z[k] for k in self.keys]
        if z_prev is None:  # no earlier estimate: the mean, and a null action
            z_prev = torch.stack(zs).mean(0)
        if a_prev is None:
            a_prev = zs[0].new_zeros(zs[0].shape[0], self.action_dim)
        return self.joint(torch.cat([*zs, z_prev, a_prev.to(zs[0].dtype)], -1))

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.aggregate(z, None, None)

    def predict(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.transition(torch.cat([z, a], -1))

    def recon_loss(self, z_joint: torch.Tensor, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """MSE reconstruction of the newest frame of every vector modality."""
        if not self.recon_keys:
            return z_joint.sum() * 0.0
        return torch.stack([F.mse_loss(self.decoders[k](z_joint).float(), obs[k][:, -1].float())
                            for k in self.recon_keys]).sum()

    def contrastive_loss(self, z_pred: torch.Tensor,
                         z_next: dict[str, torch.Tensor]) -> torch.Tensor:
        """InfoNCE between predicted latents and each image modality's next latent."""
        if not self.contrastive_keys:
            return z_pred.sum() * 0.0
        tau = float(self.p["temperature"])
        q = self.pred_proj(z_pred)
        return torch.stack([info_nce(dot_logits(q, self.obs_proj[k](z_next[k]), tau))
                            for k in self.contrastive_keys]).sum()

    def representation(self, batch: Batch) -> RepOut:
        b = batch.action.shape[0]
        z_both = self.encoders({k: torch.cat([batch.obs[k], batch.next_obs[k]]) for k in self.keys})
        z = {k: v[:b] for k, v in z_both.items()}
        z_next = {k: v[b:] for k, v in z_both.items()}
        z_t = self.aggregate(z, None, None)
        z_t1 = self.aggregate(z_next, z_t, batch.action)
        terms = {
            "L_recon": 0.5 * (self.recon_loss(z_t, batch.obs)
                              + self.recon_loss(z_t1, batch.next_obs)),
            "L_nce": self.contrastive_loss(self.predict(z_t, batch.action), z_next),
        }
        loss = (float(self.p["w_recon"]) * terms["L_recon"]
                + float(self.p["w_contrastive"]) * terms["L_nce"])
        return RepOut(z_t, z_t1, loss, {k: v.detach() for k, v in terms.items()})

    def step(self, obs, prev_action, state, *, evaluate):
        z = self.encoders(obs)
        fused = self.aggregate(z, state, prev_action if state is not None else None)
        return fused, fused
