"""CURL (Laskin et al. 2020), applied per modality.

Two augmented views of the same observation are pulled together by InfoNCE: the query
view goes through the online encoder, the key view through a momentum (EMA) copy that
gets no gradient, scored with a learned bilinear matrix W (logits = q W k^T / tau).
Images are augmented by random translation (pad 4 with edge replication, crop back to
size, one offset per sample), vectors and points by Gaussian jitter (std 0.1, the MetricMM
authors' value). The policy sees the query encoders' latents of the *un-augmented*
observation, concatenated: no cross-modal fusion beyond the SAC input.

Departures from the original: one contrastive head (and W) per modality instead of one
per pixel encoder; the random crop of the original (84 from 100) becomes pad-and-crop,
which keeps the image size the shared encoder was built for; temperature 0.2 and EMA
0.99 as the MetricMM paper's appendix lists them (the CURL code uses tau 1, EMA 0.95).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from mmbench.config import opt, option_defaults
from mmbench.models.base import Batch, FusionModel, RepOut
from mmbench.models.losses import bilinear_logits, info_nce


@dataclass(frozen=True)
class Options:
    """``model.curl.<key>``."""

    temperature: float = opt(0.2, "InfoNCE temperature", gt=0)
    momentum: float = opt(0.99, "momentum of the key encoders' moving average", ge=0, le=1)
    pad: int = opt(4, "random-shift padding of image augmentations, in pixels", ge=0, le=256)
    jitter_std: float = opt(0.1, "Gaussian jitter of vector augmentations (std)", ge=0)


DEFAULTS = option_defaults(Options)

IMAGE_KINDS = ("rgb", "depth")


def random_shift(x: torch.Tensor, pad: int, rng: torch.Generator | None = None) -> torch.Tensor:
    """Pad-``pad``-replicate then random crop back to size, one offset per sample.

    x: (B, K, C, H, W), any dtype; all frames of a stack share the offset. Cropping a
    replicate-padded image equals indexing the original with clamped indices, so no
    padded copy is built and uint8 stays uint8."""
    b, _, _, h, w = x.shape
    dev = x.device
    oy = torch.randint(0, 2 * pad + 1, (b, 1), generator=rng, device=dev)
    ox = torch.randint(0, 2 * pad + 1, (b, 1), generator=rng, device=dev)
    rows = (oy + torch.arange(h, device=dev) - pad).clamp_(0, h - 1)  # (B, H)
    cols = (ox + torch.arange(w, device=dev) - pad).clamp_(0, w - 1)  # (B, W)
    bi = torch.arange(b, device=dev)[:, None, None]
    out = x[bi, :, :, rows[:, :, None], cols[:, None, :]]  # (B, H, W, K, C)
    return out.permute(0, 3, 4, 1, 2).contiguous()


def jitter(x: torch.Tensor, std: float, rng: torch.Generator | None = None) -> torch.Tensor:
    return x + std * torch.randn(x.shape, generator=rng, dtype=x.dtype, device=x.device)


class CURL(FusionModel):
    defaults = DEFAULTS
    options_type = Options
    paper = "Laskin, Srinivas & Abbeel 2020, CURL: Contrastive Unsupervised Representations"
    batchable = False  # random augmentation inside the update, a momentum encoder after it

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg: dict[str, Any]):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        self.key_encoders = copy.deepcopy(self.encoders).requires_grad_(False)
        d = self.latent_dim
        self.W = nn.ParameterDict({k: nn.Parameter(torch.rand(d, d)) for k in self.keys})
        self.feature_dim = len(self.keys) * d

    def augment(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: random_shift(v, int(self.p["pad"]), self.rng) if self.kinds[k] in IMAGE_KINDS
                else jitter(v, float(self.p["jitter_std"]), self.rng) for k, v in obs.items()}

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([z[k] for k in self.keys], -1)

    def contrastive(self, z_q: dict[str, torch.Tensor],
                    z_k: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """InfoNCE per modality between query latents and (detached) key latents."""
        tau = float(self.p["temperature"])
        return {k: info_nce(bilinear_logits(z_q[k], z_k[k].detach(), self.W[k], tau))
                for k in self.keys}

    def representation(self, batch: Batch) -> RepOut:
        b = batch.action.shape[0]
        query_view = self.augment(batch.obs)
        # one online pass over [obs, next_obs, augmented obs]
        z_all = self.encoders({k: torch.cat([batch.obs[k], batch.next_obs[k], query_view[k]])
                             for k in self.keys})
        z = {k: v[:b] for k, v in z_all.items()}
        z_next = {k: v[b:2 * b] for k, v in z_all.items()}
        z_q = {k: v[2 * b:] for k, v in z_all.items()}
        with torch.no_grad():
            key_view = self.augment(batch.obs)
            z_k = {k: self.key_encoders[k](key_view[k]) for k in self.keys}
        terms = self.contrastive(z_q, z_k)
        loss = torch.stack(list(terms.values())).mean()
        logs = {f"nce_{k}": v.detach() for k, v in terms.items()}
        return RepOut(self.fuse(z), self.fuse(z_next), loss, logs)

    @torch.no_grad()
    def after_update(self) -> None:
        """Key encoder <- m * key + (1 - m) * query (MoCo's momentum update)."""
        m = float(self.p["momentum"])
        for pk, pq in zip(self.key_encoders.parameters(), self.encoders.parameters(),
                          strict=True):
            pk.lerp_(pq.detach(), 1.0 - m)
