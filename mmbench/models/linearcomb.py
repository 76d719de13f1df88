"""LinearComb: a learned linear combination of the modality latents.

The MetricMM paper's simplest fusion baseline: the same per-modality encoders into one
latent size, fused by learned per-modality weights (z = sum_i w_i z_i), trained only by
the RL loss. The weights start at 1/N, i.e. at the plain mean (the authors' code keeps the
mean fixed; the paper's appendix says "learned linear fusion").
"""

from __future__ import annotations

import torch
from torch import nn

from mmbench.models.base import FusionModel


class LinearComb(FusionModel):
    paper = "linear-combination baseline (MetricMM paper, 'Baselines')"

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        n = len(self.keys)
        self.weights = nn.Parameter(torch.full((n,), 1.0 / n))

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        zs = torch.stack([z[k] for k in self.keys], 1)  # (B, N, D)
        return torch.einsum("n,bnd->bd", self.weights.to(zs.dtype), zs)

    @torch.no_grad()
    def probe_step(self, obs, prev_action, state):
        """The default step, with the learned weights (the same for every sample) exposed
        as its fusion weights."""
        step = super().probe_step(obs, prev_action, state)
        w = self.weights.to(step.latents.dtype).expand(step.latents.shape[0], -1)
        return step._replace(weights=w)
