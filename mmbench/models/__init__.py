"""The model registry. A new model is one file plus one registration line here.

``meta["defaults"]`` holds the model-specific config a name implies (ablations are the
same class with other defaults); ``cfg["model"][<name>]`` overrides them.
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces

from mmbench.models.base import Batch, FusionModel, RepOut
from mmbench.models.concat import ConCat
from mmbench.models.metricmm import MetricMM
from mmbench.registry import Registry

MODELS: Registry[type[FusionModel]] = Registry("model")

MODELS.register("metricmm", MetricMM, "MetricMM: latent metric space + transition model, "
                "inverse-distance-weighted fusion (this paper)")
MODELS.register("concat", ConCat, "ConCat: concatenated modality latents + shared linear "
                "projection")


def model_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The flat config a model is built from: shared keys, the name's defaults, overrides."""
    m = cfg["model"]
    name = m["name"]
    entry = MODELS.entry(name)
    shared = {k: v for k, v in m.items() if not isinstance(v, dict) and k != "name"}
    shared["channels_last"] = bool(cfg.get("train", {}).get("channels_last", False))
    return {**shared, **entry.meta.get("defaults", {}), **m.get(name, {})}


def build_model(cfg: dict[str, Any], obs_space: spaces.Dict, kinds: dict[str, str],
                action_dim: int, state_dim: int) -> FusionModel:
    cls = MODELS.get(cfg["model"]["name"])
    return cls(obs_space, kinds, action_dim, state_dim, model_config(cfg))


__all__ = ["MODELS", "Batch", "FusionModel", "RepOut", "build_model", "model_config"]
