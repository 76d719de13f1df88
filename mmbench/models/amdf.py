"""alpha-MDF, an attention-based multimodal differentiable filter (Liu et al. 2023).

A recurrent latent state is predicted by a learned transition, z_hat = z + f(z, a), and
then updated from the modality latents by attention that plays the Kalman gain: the
query comes from the prediction, the keys from the tokens [z_hat, z^1, ..., z^N] (layer
normalised, plus a learned type embedding per token), and the values are the tokens
themselves, so the update is a convex combination sum_s a_s token_s of prediction and
observations, with the weights a chosen per sample. As in the original, the filter is
supervised with the true state: one decoder reads the state from the updated latents,
the prediction and every modality latent (MSE).

Training on 1-step replay pairs: at t the prior is the mean of the modality latents (there
is no earlier estimate), at t+1 the prior is the prediction from the updated z_t and a_t.
Acting keeps the updated latent as the recurrent state (reset per episode).

Departures from the original: one deterministic estimate instead of an ensemble of
latent states, so the gain is one weight per token, not per latent dimension computed
from ensemble deviations; an MLP transition (widths matched to MetricMM's) instead of the
transformer process model over a window of past states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from mmbench.config import opt, option_defaults
from mmbench.models.base import Batch, FusionModel, ProbeStep, RepOut
from mmbench.models.encoders import mlp


@dataclass(frozen=True)
class Options:
    """``model.amdf.<key>``."""

    transition_hidden: int = opt(256, "width of the latent transition (prediction) model",
                                 ge=1, le=2**16)
    transition_layers: int = opt(3, "hidden layers of the latent transition model", ge=1,
                                 le=64)
    decoder_hidden: int = opt(256, "width of the latent-to-state decoder", ge=1, le=2**16)
    decoder_layers: int = opt(1, "hidden layers of the latent-to-state decoder", ge=1, le=64)
    w_pred: float = opt(1.0, "weight of the state loss of the predicted latent", ge=0)
    w_modality: float = opt(1.0, "weight of the state losses of each modality latent", ge=0)


DEFAULTS = option_defaults(Options)


def gain_weights(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Scaled dot-product attention weights (B, T) of one query (B, D) over keys (B, T, D)."""
    scores = torch.einsum("bd,btd->bt", q, k) / math.sqrt(q.shape[-1])
    return F.softmax(scores.float(), dim=-1).to(q.dtype)


class AttentionGain(nn.Module):
    """The measurement update: attention of the prediction over [prediction, observations]."""

    def __init__(self, dim: int, n_tokens: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.q = nn.Linear(dim, dim, bias=False)
        self.k = nn.Linear(dim, dim, bias=False)
        self.type_embedding = nn.Parameter(torch.zeros(n_tokens, dim))

    def weights(self, z_hat: torch.Tensor, zs: torch.Tensor) -> torch.Tensor:
        """Gain (B, 1 + N) over the tokens [z_hat, zs_1, ..., zs_N]."""
        tokens = torch.cat([z_hat[:, None], zs], 1)
        q = self.q(self.norm(z_hat))
        k = self.k(self.norm(tokens) + self.type_embedding)
        return gain_weights(q, k)

    def forward(self, z_hat: torch.Tensor, zs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = self.weights(z_hat, zs)
        tokens = torch.cat([z_hat[:, None], zs], 1)
        return (w[..., None] * tokens).sum(1), w


class AMDF(FusionModel):
    defaults = DEFAULTS
    options_type = Options
    paper = "Liu et al. 2023, alpha-MDF: An Attention-based Multimodal Differentiable Filter"

    def __init__(self, obs_space, kinds, action_dim, state_dim, cfg: dict[str, Any]):
        super().__init__(obs_space, kinds, action_dim, state_dim, cfg)
        d = self.latent_dim
        self.transition = mlp(d + action_dim, d, int(self.p["transition_hidden"]),
                              int(self.p["transition_layers"]))
        self.gain = AttentionGain(d, 1 + len(self.keys))
        self.decoder = mlp(d, state_dim, int(self.p["decoder_hidden"]),
                           int(self.p["decoder_layers"]))

    def stack(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.stack([z[k] for k in self.keys], 1)  # (B, N, D)

    def predict(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return z + self.transition(torch.cat([z, a], -1))

    def update(self, z_hat: torch.Tensor, z: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.gain(z_hat, self.stack(z))[0]

    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        """The update from the uninformed prior (the mean of the modality latents)."""
        return self.update(self.stack(z).mean(1), z)

    def representation(self, batch: Batch) -> RepOut:
        b = batch.action.shape[0]
        z_both = self.encoders({k: torch.cat([batch.obs[k], batch.next_obs[k]]) for k in self.keys})
        z = {k: v[:b] for k, v in z_both.items()}
        z_next = {k: v[b:] for k, v in z_both.items()}
        z_t = self.fuse(z)
        z_hat = self.predict(z_t, batch.action)
        z_t1 = self.update(z_hat, z_next)

        def mse(latent: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
            return F.mse_loss(self.decoder(latent).float(), state)

        terms = {
            "L_update": 0.5 * (mse(z_t, batch.state) + mse(z_t1, batch.next_state)),
            "L_pred": mse(z_hat, batch.next_state),
            "L_modality": torch.stack(
                [0.5 * (mse(z[k], batch.state) + mse(z_next[k], batch.next_state))
                 for k in self.keys]).mean(),
        }
        loss = (terms["L_update"] + float(self.p["w_pred"]) * terms["L_pred"]
                + float(self.p["w_modality"]) * terms["L_modality"])
        return RepOut(z_t, z_t1, loss, {k: v.detach() for k, v in terms.items()})

    def filter_step(self, z: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                    state: torch.Tensor | None) -> ProbeStep:
        """One step of the filter, shared by ``act`` and ``probe_step``: the prediction from
        the previous estimate (the uninformed prior, the mean of the modality latents, at
        an episode's first step), the attention update and its gain on each modality
        token (the rest of the gain is on the prediction token)."""
        zs = self.stack(z)
        if state is None:  # first step of the episode
            z_hat = zs.mean(1)
        else:
            a = prev_action if prev_action is not None else state.new_zeros(
                state.shape[0], self.action_dim)
            z_hat = self.predict(state, a)
        fused, w = self.gain(z_hat, zs)
        return ProbeStep(zs, fused, z_hat, w[:, 1:], fused)

    def step(self, obs, prev_action, state, *, evaluate):
        step = self.filter_step(self.encoders(obs), prev_action, state)
        return step.features, step.state

    @torch.no_grad()
    def probe_step(self, obs, prev_action, state):
        return self.filter_step(self.encoders(obs), prev_action, state)
