"""The model registry. A new model is one file plus one registration line here.

``meta["defaults"]`` holds the model-specific config a name implies (ablations are the
same class with other defaults); the run's ``model.<name>`` table overrides them.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces

from mmbench.config import Config
from mmbench.models.amdf import AMDF
from mmbench.models.base import Batch, FusionModel, ProbeStep, RepOut
from mmbench.models.concat import ConCat
from mmbench.models.coral import CORAL
from mmbench.models.curl import CURL
from mmbench.models.gmc import GMC
from mmbench.models.linearcomb import LinearComb
from mmbench.models.metricmm import MetricMM
from mmbench.registry import Registry

MODELS: Registry[type[FusionModel]] = Registry("model")

MODELS.register("metricmm", MetricMM, "MetricMM: latent metric space + transition model, "
                "inverse-distance-weighted fusion (this paper)")
MODELS.register("concat", ConCat, "ConCat: concatenated modality latents + shared linear "
                "projection")
MODELS.register("metricmm-noinv", MetricMM, "MetricMM ablation without the multimodal "
                "invariance loss (w_inv = 0)", defaults={"w_inv": 0.0})
MODELS.register("metricmm-nometric", MetricMM, "MetricMM ablation without the temporal "
                "distance losses L+ and L- (w_plus = w_minus = 0)",
                defaults={"w_plus": 0.0, "w_minus": 0.0})
MODELS.register("linearcomb", LinearComb, "LinearComb (MetricMM paper baseline): learned "
                "per-modality weights over the modality latents")
MODELS.register("curl", CURL, "CURL (Laskin et al. 2020): per-modality InfoNCE between "
                "augmented views, momentum key encoder, concatenated latents")
MODELS.register("gmc", GMC, "GMC (Poklukar et al. 2022): NT-Xent between each modality and "
                "a joint embedding in a shared space")
MODELS.register("amdf", AMDF, "alpha-MDF (Liu et al. 2023): recurrent latent filter, "
                "attention as the Kalman gain, state-supervised")
MODELS.register("coral", CORAL, "CoRAL (Becker et al. 2023): reconstruction for vectors, "
                "temporal InfoNCE for images, joint recurrent latent")


def model_config(c: Config) -> dict[str, Any]:
    """The flat config a model is built from: shared keys, the name's defaults (ablations),
    then the run's ``model.<name>`` table."""
    entry = MODELS.entry(c.model.name)
    shared = {"latent_dim": c.model.latent_dim, "lr": c.model.lr,
              "channels_last": c.train.channels_last, "next_no_grad": c.train.next_no_grad}
    return {**shared, **entry.meta.get("defaults", {}), **c.model_options}


def build_model(cfg: Config, obs_space: spaces.Dict, kinds: dict[str, str],
                action_dim: int, state_dim: int) -> FusionModel:
    cls = MODELS.get(cfg.model.name)
    return cls(obs_space, kinds, action_dim, state_dim, model_config(cfg))


__all__ = ["MODELS", "Batch", "FusionModel", "ProbeStep", "RepOut", "build_model",
           "model_config"]
