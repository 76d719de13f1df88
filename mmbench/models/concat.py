"""ConCat: modality latents concatenated, then one shared linear projection."""

from __future__ import annotations

import torch
from torch import nn

from mmbench.models.base import FusionModel


class ConCat(FusionModel):
    paper = "feature concatenation baseline (MetricMM paper, 'Baselines')"

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        self.proj = nn.Linear(len(self.keys) * self.latent_dim, self.latent_dim)

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.proj(torch.cat([z[k] for k in self.keys], -1))
