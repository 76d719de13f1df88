"""Gated-attention fusion: each modality latent is gated by what all modalities see, then
the gated latents are pooled by attention weights.

The gate (a sigmoid per latent dimension, computed from the concatenated latents) lets a
modality be damped where the others disagree with it; the attention pool then weights the
modalities per sample, so a corrupted one can be down-weighted at test time without a
model of the dynamics (MetricMM's inverse-distance weighting needs its transition model).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from mmbench.config import opt, option_defaults
from mmbench.models.base import FusionModel


@dataclass(frozen=True)
class Options:
    """``model.gated-attention.<key>``: checked by the resolver, listed by ``mmbench config``."""

    gate_hidden: int = opt(64, "width of the gate network's hidden layer", ge=1, le=4096)
    temperature: float = opt(1.0, "softmax temperature of the modality weights", gt=0)


class GatedAttention(FusionModel):
    """Gated attention over the modality latents (example plugin, examples/my-fusion)."""

    description = "GatedAttention: sigmoid-gated modality latents pooled by attention"
    paper = "an example plugin (examples/my-fusion), no paper"
    options_type = Options
    defaults = option_defaults(Options)

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        n, d = len(self.keys), self.latent_dim
        self.gate = nn.Sequential(nn.Linear(n * d, self.p["gate_hidden"]), nn.ReLU(),
                                  nn.Linear(self.p["gate_hidden"], n * d))
        self.score = nn.Linear(d, 1)
        self.out = nn.Linear(d, d)

    def weights(self, z: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The gated latents (B, N, D) and each modality's attention weight (B, N)."""
        zs = torch.stack([z[k] for k in self.keys], 1)
        gated = torch.sigmoid(self.gate(zs.flatten(1))).view_as(zs) * zs
        a = torch.softmax(self.score(gated).squeeze(-1) / self.p["temperature"], -1)
        return gated, a

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        gated, a = self.weights(z)
        return self.out(torch.einsum("bn,bnd->bd", a, gated))
