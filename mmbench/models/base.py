"""The interface between a fusion model and the trainer / evaluator.

Training: ``representation(batch)`` encodes obs and next_obs in one pass and returns the
policy features of both plus the model's own representation loss; SAC adds its actor
(and, with ``critic_input = "latent"``, critic) loss on top, end to end.
Acting: ``act(obs, prev_action, state, evaluate=...)`` fuses one step with a recurrent state
that the caller resets per episode (``initial_state()``); MetricMM uses it for
inverse-distance weighting against its transition prediction.
Probing (``mmbench probe``): ``probe_step(obs, prev_action, state)`` is the evaluation step
of ``act`` with what it computed on the way (``ProbeStep``): the modality latents, the
transition prediction and the fusion weights, where the model has them.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import torch
from gymnasium import spaces
from torch import nn

from mmbench.models.encoders import Encoders, make_encoder


class Batch(NamedTuple):
    """A replay batch (a pytree: ``torch.func.vmap`` maps it over a stack of seeds)."""

    obs: dict[str, torch.Tensor]
    next_obs: dict[str, torch.Tensor]
    action: torch.Tensor  # (B, A)
    reward: torch.Tensor  # (B,)
    done: torch.Tensor  # (B,) 1.0 where the episode terminated (not truncated)
    state: torch.Tensor  # (B, S) true state, for the asymmetric critic and supervision
    next_state: torch.Tensor


class RepOut(NamedTuple):
    features: torch.Tensor  # (B, feature_dim) policy input at t, with gradient
    next_features: torch.Tensor  # (B, feature_dim) at t+1
    loss: torch.Tensor  # scalar representation loss (0 for models without one)
    logs: dict[str, torch.Tensor]  # detached tensors: no .item(), no host sync per update


class ProbeStep(NamedTuple):
    """One evaluation step as ``FusionModel.probe_step`` returns it (a batch of envs).

    ``features`` and ``state`` are exactly what ``act(..., evaluate=True)`` returns for the
    same inputs, so a probe acts as ``evaluate`` does."""

    latents: torch.Tensor  # (B, N, D) the modality latents, in ``model.keys`` order
    features: torch.Tensor  # (B, F) the fused policy features
    #: (B, D) the transition prediction T(z_{t-1}, a_{t-1}) in the modality latents' space,
    #: or None for a model without one there
    prediction: torch.Tensor | None
    #: (B, N) the fusion weight on each modality latent, or None for a model without
    weights: torch.Tensor | None
    state: Any  # the next recurrent state, as ``act`` returns it


class FusionModel(nn.Module):
    """Per-modality encoders into ``latent_dim`` plus a fusion. Subclasses override
    ``fuse`` and, where they have one, ``loss``."""

    #: the paper the model follows, shown by ``mmbench list``
    paper: str = ""
    #: the name the report prints for the model ("GatedAttention"), shown by ``mmbench
    #: list`` too; empty: the registered name. A plugin sets its own here, never in
    #: ``mmbench/report/names.py``
    display_name: str = ""
    #: the model's own settings (``model.<name>.<key>``); a key not here is refused
    defaults: ClassVar[dict[str, Any]] = {}
    #: the typed section of the model's table (``config.opt`` fields: type, range, one doc
    #: line each), which ``defaults`` is made from; None: a plain ``defaults`` dict
    options_type: ClassVar[type | None] = None
    #: can several seeds train as one vmapped stack (``mmbench.seedstack``)? Not when the
    #: representation draws random numbers or an ``after_update`` hook edits parameters
    batchable: ClassVar[bool] = True
    #: the run's torch generator for the model's own random draws (set by ``SAC.set_rng``)
    rng: torch.Generator | None = None

    def __init__(self, obs_space: spaces.Dict, kinds: dict[str, str], action_dim: int,
                 state_dim: int, cfg: dict[str, Any]):
        super().__init__()
        self.keys = list(kinds)
        self.kinds = kinds
        self.action_dim = action_dim
        self.state_dim = state_dim
        self.latent_dim = int(cfg.get("latent_dim", 64))
        self.cfg = cfg
        #: the model's own settings, ``defaults`` overridden by the run's model table
        self.p = self.options()
        #: ``self.encoders(obs)``: the modality latents, keyed as ``obs``
        self.encoders = Encoders({
            k: make_encoder(kinds[k], obs_space[k].shape, self.latent_dim,
                            channels_last=bool(cfg.get("channels_last", False)))
            for k in self.keys
        })
        self.feature_dim = self.latent_dim
        #: ``train.next_no_grad``: with no representation loss nothing learns from the
        #: t+1 latents (SAC detaches them), so next_obs is encoded without autograd
        self.next_no_grad = (bool(cfg.get("next_no_grad", False))
                             and type(self).loss is FusionModel.loss)

    def options(self, defaults: dict[str, Any] | None = None) -> dict[str, Any]:
        """The model's own settings: its defaults, overridden by ``model.<name>.<key>``."""
        defaults = self.defaults if defaults is None else defaults
        return {**defaults, **{k: self.cfg[k] for k in defaults if k in self.cfg}}

    # -- training ---------------------------------------------------------------------
    def fuse(self, z: dict[str, torch.Tensor]) -> torch.Tensor:
        """Training-time fusion of the modality latents into the policy features."""
        raise NotImplementedError

    def features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.fuse(self.encoders(obs))

    def loss(self, z: dict[str, torch.Tensor], z_next: dict[str, torch.Tensor],
             batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The model's representation loss from the modality latents at t and t+1, and its
        terms as detached tensors for the log (never ``float()``: it would sync a GPU)."""
        return torch.zeros((), device=batch.action.device), {}

    def representation(self, batch: Batch) -> RepOut:
        if self.next_no_grad:  # two passes, the second without a graph to go back through
            z = self.encoders(batch.obs)
            with torch.no_grad():
                z_next = self.encoders(batch.next_obs)
            return RepOut(self.fuse(z), self.fuse(z_next), *self.loss(z, z_next, batch))
        both = {k: torch.cat([batch.obs[k], batch.next_obs[k]]) for k in self.keys}
        z_both = self.encoders(both)
        b = batch.action.shape[0]
        z = {k: v[:b] for k, v in z_both.items()}
        z_next = {k: v[b:] for k, v in z_both.items()}
        loss, logs = self.loss(z, z_next, batch)
        return RepOut(self.fuse(z), self.fuse(z_next), loss, logs)

    def after_update(self) -> None:
        """Hook after each optimiser step (e.g. momentum encoders)."""

    # -- acting -----------------------------------------------------------------------
    def initial_state(self) -> Any:
        return None

    def act(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None, state: Any,
            *, evaluate: bool) -> tuple[torch.Tensor, Any]:
        """Policy features for one step (batch of envs); ``state`` is per-episode memory.
        ``step`` without autograd: a model overrides ``step``, not this."""
        with torch.no_grad():
            return self.step(obs, prev_action, state, evaluate=evaluate)

    def step(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None, state: Any,
             *, evaluate: bool) -> tuple[torch.Tensor, Any]:
        """``act``'s computation with autograd as the caller has it: acting runs it without
        gradients (``act``); a white-box attack differentiates the critic through it with
        respect to the observation (``mmbench.adversary``'s ``pgd``)."""
        return self.features(obs), state

    @torch.no_grad()
    def probe_step(self, obs: dict[str, torch.Tensor], prev_action: torch.Tensor | None,
                   state: Any) -> ProbeStep:
        """``act(obs, prev_action, state, evaluate=True)`` and what it computed on the way,
        for ``mmbench probe``: the one method through which a model exposes its modality
        latents, transition prediction and fusion weights. The default has neither a
        prediction nor weights; a model that has them overrides this and shares the math
        with its ``act`` (MetricMM, alpha-MDF, LinearComb)."""
        z = self.encoders(obs)
        zs = torch.stack([z[k] for k in self.keys], 1)
        if type(self).step is FusionModel.step:  # act is fuse(encoders(obs)): encode once
            return ProbeStep(zs, self.fuse(z), None, None, state)
        feats, state = self.act(obs, prev_action, state, evaluate=True)
        return ProbeStep(zs, feats, None, None, state)
