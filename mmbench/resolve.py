"""From the layers of a run config to its one typed ``Config``.

``resolve`` merges the defaults, suite tables, ``--config`` files and ``--set`` values and
checks them all before any work starts: the typed sections first (``mmbench.config``, the
schema), then the names and the free-form tables against what the registries declare: a
task's parameters against its signature, a model table against the model's options, the
corruption tables against each family's parameters, and the training corruption against
the task's modalities. A bad value names the key, the value and what is expected.

This module sits above the schema and the registries, so the schema imports none of them.
"""

from __future__ import annotations

import copy
import importlib
from typing import Any

from mmbench.config import (
    DEFAULTS,
    Config,
    ConfigError,
    ModelConfig,
    _public_fields,
    _unknown,
    check_numbers,
    check_section,
    check_value,
    deep_update,
    typed,
)
from mmbench.corruptions import CORRUPTIONS, PARAMS, params_for
from mmbench.models import MODELS
from mmbench.models.encoders import MIN_IMAGE
from mmbench.tasks import TASKS, task_modalities, task_parameters, task_suite
from mmbench.tasks.pointcloud import valid_box

#: ranges of task parameters (``task.params.<key>``), for whichever task takes the key;
#: ``choices`` names a module attribute (read when checking: the task modules are heavy)
TASK_PARAMS: dict[str, dict[str, Any]] = {
    "image_size": {"ge": MIN_IMAGE, "le": 1024},  # the paper's CNN needs MIN_IMAGE pixels
    "sigma": {"ge": 0},  # the pendulum's process noise (a standard deviation)
    "max_steps": {"ge": 1, "le": 10**6},
    "points": {"ge": 1, "le": 10**6},
    "d0_floor": {"gt": 0},
    "quality": {"choices": "mmbench.render:QUALITIES"},
    "reward": {"choices": "mmbench.tasks.fetch:REWARDS"},
    "points_select": {"choices": "mmbench.tasks.fetch:POINTS_SELECT"},
    "depth_range": {"ge": 0, "pair": True},  # [near, far], 0 <= near < far (metres)
    "crop": {"box": True},  # the point cloud's box (metres, world frame)
}

#: ranges of corruption parameters (``corruption.<family>.<key>``); ``list``: a number or
#: a list of numbers (per dimension)
CORRUPTION_PARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "gaussian": {"sigma": {"ge": 0}, "sigma_points": {"ge": 0},
                 "sigma_vector": {"ge": 0, "list": True}, "mean_vector": {"list": True}},
    "salt_pepper": {"ratio": {"ge": 0, "le": 1}},
    "patches": {"area": {"ge": 0, "le": 1}, "aspect": {"gt": 0, "list": True},
                "value": {"ge": 0, "le": 255}},
    "puzzle": {"grid": {"ge": 1, "le": 64}},
    "hallucination": {"capacity": {"ge": 1, "le": 10**7},
                      "warmup_episodes": {"ge": 1, "le": 10**5},
                      "warmup_max_steps": {"ge": 1, "le": 10**6}},
}


#: physical ranges of model-table keys (``model.<name>.<key>``), by the key's name, so a
#: model file declares only its defaults: loss weights ``w_*`` >= 0, temperatures and the
#: IDW ``delta`` > 0, a momentum in [0, 1], layer widths and counts >= 1, paddings and
#: noise scales >= 0. A plugin's key of another name gets finiteness and the integer bound.
MODEL_KEY_RANGES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("w_", {"ge": 0}), ("temperature", {"gt": 0}), ("delta", {"gt": 0}),
    ("momentum", {"ge": 0, "le": 1}), ("_hidden", {"ge": 1}), ("_layers", {"ge": 1}),
    ("pad", {"ge": 0}), ("_std", {"ge": 0}),
)


def model_ranges(defaults: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The ranges of a model's table keys, from their names (``MODEL_KEY_RANGES``)."""
    out = {}
    for k, d in defaults.items():
        if isinstance(d, bool) or not isinstance(d, (int, float)):
            continue
        for pat, r in MODEL_KEY_RANGES:
            if k.startswith(pat) if pat.endswith("_") else (k.endswith(pat) or k == pat):
                out[k] = r
                break
    return out


def _choices(spec: Any) -> tuple[str, ...]:
    if isinstance(spec, str) and ":" in spec:
        import importlib
        mod, name = spec.split(":")
        return tuple(getattr(importlib.import_module(mod), name))
    return tuple(spec)


def _choices(spec: Any) -> tuple[str, ...]:
    if isinstance(spec, str) and ":" in spec:
        mod, name = spec.split(":")
        return tuple(getattr(importlib.import_module(mod), name))
    return tuple(spec)


def _check_box(name: str, v: Any) -> None:
    """A crop box: [[xmin, ymin, zmin], [xmax, ymax, zmax]], finite, min < max, not
    around the origin (which marks padding)."""
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(c, list) and len(c) == 3
                                                         for c in v)):
        raise ConfigError(f"{name}: {v!r} is not [[xmin, ymin, zmin], [xmax, ymax, zmax]]")
    for i, corner in enumerate(v):
        check_numbers(f"{name}[{i}]", corner, {}, scalar=False)
    try:
        valid_box(v)
    except ValueError as e:
        raise ConfigError(f"{name}: {e}") from None


def check_params(key: str, given: dict[str, Any], defaults: dict[str, Any],
                  ranges: dict[str, dict[str, Any]] | None = None) -> None:
    """Keys of a free-form table against the defaults its owner declares (types by default)
    and the ranges declared here (``TASK_PARAMS``, ``CORRUPTION_PARAMS``)."""
    if not isinstance(given, dict):
        raise ConfigError(f"{key}: {given!r} is not a table")
    ranges = ranges or {}
    for k, v in given.items():
        if k not in defaults:
            raise _unknown(f"{key}.{k}", list(defaults), "parameter")
        d, r, name = defaults[k], dict(ranges.get(k, {})), f"{key}.{k}"
        if "choices" in r:
            r["choices"] = _choices(r["choices"])
        if r.pop("box", False):
            _check_box(name, v)
        elif r.pop("pair", False):
            if not (isinstance(v, list) and len(v) == 2):
                raise ConfigError(f"{name}: {v!r} is not a list of two numbers [near, far]")
            check_numbers(name, v, r, scalar=False)
            if not v[0] < v[1]:
                raise ConfigError(f"{name}: {v!r}: near must be < far")
        elif r.pop("list", False):
            t = int if isinstance(d, int) and not isinstance(d, bool) else float
            check_numbers(name, v, r, scalar=False, t=t)
        elif d is not None and type(d) in (int, float, bool, str):
            check_value(name, v, type(d), r)
        elif isinstance(d, (list, tuple)) and not isinstance(v, (list, tuple)):
            raise ConfigError(f"{name}: {v!r} is not a list")
        elif isinstance(v, float):
            check_value(name, v, float, r)


def check_corruption_table(suite: str, table: Any) -> None:
    """``corruption.<family>.<key>`` overrides against the family's parameters (those of
    the task suite ``suite``) and their declared ranges."""
    if not isinstance(table, dict):
        raise ConfigError(f"corruption: {table!r} is not a table")
    for family, over in table.items():
        CORRUPTIONS.entry(family)
        if not isinstance(over, dict):
            raise ConfigError(f"corruption.{family}: {over!r} is not a table")
        defaults = PARAMS.get(suite, {}).get(family)
        if defaults is None:
            params_for(suite, family, {family: over})
        else:
            check_params(f"corruption.{family}", over, defaults,
                          CORRUPTION_PARAMS.get(family))


def check_task(cfg: dict[str, Any]) -> None:
    task = cfg["task"]["name"]
    TASKS.entry(task)
    check_params("task.params", cfg["task"]["params"], task_parameters(task), TASK_PARAMS)


def check_model_tables(model: dict[str, Any]) -> None:
    """The model's name, and each ``model.<name>`` table against that model's options."""
    MODELS.entry(model["name"])
    for name, table in model.items():
        if not isinstance(table, dict):
            continue
        if name not in MODELS:
            raise _unknown(f"model.{name}", [f.name for f in _public_fields(ModelConfig)]
                           + MODELS.names(), "config key")
        cls = MODELS.get(name)
        if cls.options_type is not None:  # typed: its types, ranges and choices
            check_section(cls.options_type, table, f"model.{name}.", "parameter")
        else:  # a plain defaults dict: types from the defaults, ranges from the key names
            check_params(f"model.{name}", table, cls.defaults, model_ranges(cls.defaults))


def check_training_corruption(cfg: Config) -> None:
    """``train.corruption``: a known family that can corrupt ``mods`` of the task's
    modalities (its types and ranges are the schema's)."""
    tc, key = cfg.train.corruption, "train.corruption"
    if not tc.family:
        return
    if tc.family not in CORRUPTIONS:
        raise ConfigError(f"{key}.family: unknown corruption '{tc.family}'; valid choices: "
                          f"{', '.join(CORRUPTIONS.names())}")
    kinds = task_modalities(cfg.task.name)
    cands = CORRUPTIONS.get(tc.family).candidates(kinds)
    if kinds and tc.mods > len(cands):
        raise ConfigError(f"{key}.mods: {tc.mods}: '{tc.family}' can corrupt {len(cands)} "
                          f"modalit{'y' if len(cands) == 1 else 'ies'} of {cfg.task.name} "
                          f"({', '.join(cands) or 'none'})")


def validate(raw: dict[str, Any]) -> Config:
    """Check a whole config dict; its typed view."""
    check_section(Config, raw)
    check_task(raw)
    check_model_tables(raw["model"])
    check_corruption_table(task_suite(raw["task"]["name"]), raw["corruption"])
    cfg = typed(raw)
    check_training_corruption(cfg)
    return cfg


def resolve(*overrides: dict[str, Any]) -> Config:
    """Defaults, then each override in turn, validated (``ConfigError``)."""
    raw = copy.deepcopy(DEFAULTS)
    for o in overrides:
        check_section(Config, o)
        raw = deep_update(raw, o)
    return validate(raw)


def override(cfg: Config, *overrides: dict[str, Any]) -> Config:
    """``cfg`` with more overrides on top, validated again."""
    return resolve(cfg.raw, *overrides)
