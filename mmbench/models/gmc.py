"""GMC, Geometric Multimodal Contrastive learning (Poklukar et al. 2022).

Per-modality encoders h_i and a joint encoder h_1:N map into an intermediate space; one
shared projection head g maps every h into a unit-norm embedding, and NT-Xent
(temperature 0.3, each sample's 2B - 2 in-batch negatives) aligns each modality's
embedding g(h_i) with the joint embedding g(h_1:N) of the same observation. The policy
sees the joint embedding while training and collecting. When evaluating it sees the mean
of the modality embeddings, GMC's rule for a missing modality applied to every step:
the benchmark never tells a model which input is corrupted.

Departures from the original: the joint encoder is an MLP over the concatenated modality
latents, not a second set of raw-input encoders (capacity matched to the other models,
as the MetricMM authors do by reusing the image encoder); ReLU instead of Swish in g.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from mmbench.config import opt, option_defaults
from mmbench.models.base import FusionModel
from mmbench.models.encoders import mlp
from mmbench.models.losses import nt_xent


@dataclass(frozen=True)
class Options:
    """``model.gmc.<key>``."""

    temperature: float = opt(0.3, "NT-Xent temperature", gt=0)
    joint_hidden: int = opt(256, "width of the joint encoder", ge=1, le=2**16)
    joint_layers: int = opt(1, "hidden layers of the joint encoder", ge=1, le=64)
    proj_hidden: int = opt(128, "width of the shared projection head", ge=1, le=2**16)
    eval_fusion: str = opt("joint", "what the policy sees at evaluation: the joint embedding "
                           "(what it learned on, as the authors' code) or the mean of the "
                           "unit-norm modality embeddings (reproduces older mmbench results)",
                           choices=("joint", "modality_mean"))


DEFAULTS = option_defaults(Options)


class GMC(FusionModel):
    defaults = DEFAULTS
    options_type = Options
    paper = "Poklukar et al. 2022, Geometric Multimodal Contrastive Representation Learning"

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg: dict[str, Any]):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        if self.p["eval_fusion"] not in ("joint", "modality_mean"):
            raise ValueError(f"model.gmc.eval_fusion: {self.p['eval_fusion']!r} is not one of "
                             "joint, modality_mean")
        d = self.latent_dim
        self.joint = mlp(len(self.keys) * d, d, int(self.p["joint_hidden"]),
                         int(self.p["joint_layers"]))
        self.proj = mlp(d, d, int(self.p["proj_hidden"]), 1)  # the shared head g

    def project(self, h: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.proj(h), dim=-1)

    def joint_embedding(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.project(self.joint(torch.cat([z[k] for k in self.keys], -1)))

    def modality_embeddings(self, z: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.project(z[k]) for k in self.keys}

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.joint_embedding(z)

    def gmc_loss(self, z: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, Any]]:
        joint = self.joint_embedding(z)
        tau = float(self.p["temperature"])
        terms = {k: nt_xent(e, joint, tau) for k, e in self.modality_embeddings(z).items()}
        return torch.stack(list(terms.values())).sum(), terms

    def loss(self, z, z_next, batch):
        total, terms = self.gmc_loss(z)
        return total, {f"ntxent_{k}": v.detach() for k, v in terms.items()}

    def step(self, obs, prev_action, state, *, evaluate):
        """The training fusion in training and evaluation alike, unless asked otherwise."""
        z = self.encoders(obs)
        if evaluate and self.p["eval_fusion"] == "modality_mean":
            return torch.stack(list(self.modality_embeddings(z).values())).mean(0), state
        return self.fuse(z), state
