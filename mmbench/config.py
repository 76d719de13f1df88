"""Configs are data, and this schema is their documentation.

A run config is a nested dict (defaults below, overridden by suite TOML tables, ``--config``
files and ``--set key=value``). ``resolve`` merges the layers and checks every key and
value against the typed sections here before any work starts: a bad value names the key,
the value and what is expected; an unknown key suggests the nearest valid one. The
free-form tables are checked against what the named task, model or family declares.
Code reads the typed view (``Config.sac.batch_size``); the dict is what is hashed and
written to ``config.json``, so a run folder records exactly what was asked for.

``mmbench config`` prints every key with its default and its line below.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field
from typing import Any

from mmbench.protocol import FRAME_STACK

SEED_MAX = 2**32 - 1  # numpy's SeedSequence and torch.manual_seed both take [0, 2**32)
#: upper bounds where a value would run until killed or exhaust the machine: a run of 10**9
#: environment steps is years of CPU; 10**30 (a typo) is refused before any step
STEPS_MAX = 10**9
EPISODES_MAX = 10**6
PERSIST_MAX = 10**6
#: the bound of an integer key that declares none (no count of ours exceeds it)
INT_MAX = 2**31 - 1


class ConfigError(ValueError):
    """A config key or value that is not valid; the message is one line for the user."""


def opt(default: Any, doc: str, *, ge: float | None = None, gt: float | None = None,
        le: float | None = None, choices: tuple[str, ...] | None = None) -> Any:
    """A config field: its default, its one-line documentation and its valid range. Every
    number is finite (NaN and infinity are refused: no key takes them) and every integer
    is at most ``le`` (``INT_MAX`` when it declares none)."""
    meta = {"doc": doc, "ge": ge, "gt": gt, "le": le, "choices": choices}
    if isinstance(default, dict):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class TaskConfig:
    name: str = opt("pendulum-av", "registered task (`mmbench list`)")
    params: dict = opt({}, "keyword arguments of the task, checked against its signature")
    frame_stack: int = opt(FRAME_STACK, "frames stacked per modality", ge=1, le=64)


@dataclass(frozen=True)
class ModelConfig:
    name: str = opt("metricmm", "registered fusion model (`mmbench list`)")
    latent_dim: int = opt(64, "size of every modality latent and of the fused features", ge=1,
                          le=2**16)
    lr: float = opt(3e-4, "Adam learning rate of the encoders and the fusion", gt=0)
    #: model-specific tables, ``model.<model name>.<key>`` (checked against its defaults)
    tables: dict = field(default_factory=dict, metadata={"doc": "", "internal": True})


@dataclass(frozen=True)
class SACConfig:
    gamma: float = opt(0.99, "discount factor", ge=0, le=1)
    tau: float = opt(0.005, "Polyak rate of the target critics", gt=0, le=1)
    lr_actor: float = opt(3e-4, "Adam learning rate of the actor (paper: 3e-4)", gt=0)
    lr_critic: float = opt(1e-3, "Adam learning rate of the critics (paper: 1e-3)", gt=0)
    lr_alpha: float = opt(3e-4, "Adam learning rate of the temperature", gt=0)
    alpha_init: float = opt(0.1, "initial entropy temperature (paper: 0.1)", gt=0)
    hidden: int = opt(256, "width of the actor and critic MLPs", ge=1, le=2**16)
    layers: int = opt(3, "hidden layers of the actor and critic MLPs", ge=1, le=64)
    critic_input: str = opt("state", "critic sees the true state (authors' protocol) or the "
                            "fused latent (trains the encoders through the TD loss)",
                            choices=("state", "latent"))
    batch_size: int = opt(256, "transitions per update", ge=1, le=2**20)


@dataclass(frozen=True)
class TrainConfig:
    steps: int = opt(200_000, "environment steps of the run", ge=1, le=STEPS_MAX)
    buffer_size: int = opt(100_000, "replay capacity in transitions (checked against the "
                            "memory available before it is allocated)", ge=1, le=STEPS_MAX)
    learning_starts: int = opt(1000, "uniform random actions before the first update", ge=0,
                               le=STEPS_MAX)
    envs: int = opt(1, "copies of the task collecting side by side (paper: 2 workers)", ge=1,
                    le=256)
    update_every: int = opt(1, "environment steps between update rounds", ge=1, le=STEPS_MAX)
    updates_per_round: int = opt(1, "SAC updates per round", ge=0, le=10_000)
    eval_every: int = opt(10_000, "environment steps between clean validations", ge=1,
                          le=STEPS_MAX)
    eval_episodes: int = opt(5, "clean validation episodes (best checkpoint)", ge=1,
                             le=EPISODES_MAX)
    device: str = opt("auto", "where networks run", choices=("auto", "cpu", "cuda"))
    channels_last: bool = opt(True, "NHWC convolutions (faster on CPU)")
    bf16: bool = opt(False, "bf16 autocast in the update (AMX on CPU, tensor cores on GPU)")
    adam: str = opt("fused", "Adam's kernels: fused (~2x faster optimiser steps) or foreach "
                    "(runs before 2026-12-17; equal to rounding)", choices=("foreach", "fused"))
    next_no_grad: bool = opt(True, "models without a representation loss encode next_obs "
                             "without autograd (half the encoder backward; equal to rounding; "
                             "false: runs before 2026-12-17)")
    compile: bool = opt(False, "torch.compile the networks of the update (compiles for "
                        "10-60 s at the first update; equal to rounding)")
    threads: int = opt(0, "torch CPU threads, 0 = torch's default (not hashed)", ge=0, le=4096)
    keep_memory: bool = opt(True, "keep freed memory in the process, not handed back to the "
                            "OS each update (glibc; fewer page faults; not hashed)")
    corruption: dict = opt({}, "corruption while collecting: family, level, mods, persist, "
                           "replay (clean|corrupted); off when no family (not hashed then)")


@dataclass(frozen=True)
class Config:
    seed: int = opt(0, "seed of every generator of the run", ge=0, le=SEED_MAX)
    variant: str = opt("", "a suite's name for a task variant; part of the run id")
    task: TaskConfig = field(default_factory=TaskConfig, metadata={"doc": ""})
    model: ModelConfig = field(default_factory=ModelConfig, metadata={"doc": ""})
    sac: SACConfig = field(default_factory=SACConfig, metadata={"doc": ""})
    train: TrainConfig = field(default_factory=TrainConfig, metadata={"doc": ""})
    corruption: dict = opt({}, "per-family overrides of the task's corruption parameters")
    #: the validated dict this view was made from (hashed, written to config.json)
    raw: dict = field(default_factory=dict, compare=False, repr=False,
                      metadata={"doc": "", "internal": True})

    @property
    def model_options(self) -> dict[str, Any]:
        """The table of the configured model (``model.<name>``), empty when absent."""
        return dict(self.model.tables.get(self.model.name, {}))


SECTIONS: dict[str, type] = {"task": TaskConfig, "model": ModelConfig, "sac": SACConfig,
                             "train": TrainConfig}


def _public_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if not f.metadata.get("internal")]


def _defaults(cls: type) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in _public_fields(cls):
        if f.name in SECTIONS:
            out[f.name] = _defaults(SECTIONS[f.name])
        elif f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        else:
            out[f.name] = f.default_factory()  # type: ignore[misc]
    return out


#: the defaults as the nested dict that overrides are merged onto
DEFAULTS: dict[str, Any] = _defaults(Config)


# -- merging and parsing ---------------------------------------------------------------
def deep_update(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_update(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_value(text: str) -> Any:
    """A TOML literal (``3``, ``1e-3``, ``true``, ``"x"``, ``[1, 2]``); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``["sac.batch_size=128", "task.params.image_size=32"]`` -> nested dict."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set '{item}' is not key=value")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"--set '{item}': '{key.strip()}' is not a dotted key")
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set '{item}': '{p}' is set to a value and a table")
            node = nxt
        node[parts[-1]] = parse_value(value.strip())
    return out


# -- checking ----------------------------------------------------------------------------
def _unknown(key: str, valid: list[str], what: str = "config key") -> ConfigError:
    name = key.rsplit(".", 1)[-1]
    near = difflib.get_close_matches(name, valid, n=1)
    hint = f"did you mean '{near[0]}'? " if near else ""
    return ConfigError(f"unknown {what} '{key}'; {hint}valid: {', '.join(sorted(valid))}")


def _type_name(t: Any) -> str:
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false",
            dict: "a table"}.get(t, str(t))


def _bound(b: float) -> str:
    return str(b) if isinstance(b, int) else f"{b:g}"


def check_value(key: str, value: Any, t: Any, meta: dict[str, Any] | None = None) -> None:
    """Raise ``ConfigError`` unless ``value`` is of type ``t`` and within ``meta``'s range.

    Numbers are finite (NaN and infinity pass every comparison or none, and would reach a
    network or a loop bound), integers at most ``meta["le"]`` or ``INT_MAX``."""
    meta = meta or {}
    ok = {int: isinstance(value, int) and not isinstance(value, bool),
          float: isinstance(value, (int, float)) and not isinstance(value, bool),
          bool: isinstance(value, bool), str: isinstance(value, str),
          dict: isinstance(value, dict)}.get(t, True)
    if not ok:
        what = "a list" if isinstance(value, list) else "a table" if isinstance(value, dict) \
            else ""
        raise ConfigError(f"{key}: {value!r} is not {_type_name(t)}"
                          + (f" (it is {what}; give one value)" if what and t is not dict
                             else ""))
    if t is float and isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key}: {value!r} is not a finite number")
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(meta['choices'])}")
    for bound, test, word in (("ge", lambda v, b: v >= b, ">="), ("gt", lambda v, b: v > b, ">"),
                              ("le", lambda v, b: v <= b, "<=")):
        b = meta.get(bound)
        if bound == "le" and b is None and t is int:
            b = INT_MAX
        if b is not None and not test(value, b):
            raise ConfigError(f"{key}: {value!r} must be {word} {_bound(b)}")


def check_numbers(key: str, value: Any, meta: dict[str, Any], scalar: bool = True,
                  t: type = float) -> None:
    """A number, or (``scalar=False``) a number or a non-empty list of them, each in
    ``meta``'s range."""
    if isinstance(value, list) and not scalar:
        if not value:
            raise ConfigError(f"{key}: empty list; give a number or a list of numbers")
        for i, v in enumerate(value):
            check_value(f"{key}[{i}]", v, t, meta)
        return
    check_value(key, value, t, meta)


def check_seeds(key: str, seeds: Any) -> list[int]:
    """Training seeds (``--seeds``, ``suite.seeds``): integers in [0, SEED_MAX], each once."""
    if not isinstance(seeds, list) or not seeds:
        raise ConfigError(f"{key}: {seeds!r} is not a non-empty list of seeds")
    for s in seeds:
        check_value(key, s, int, OPTIONS["--seed"])
    twice = sorted({s for s in seeds if seeds.count(s) > 1})
    if twice:
        raise ConfigError(f"{key}: {seeds!r} repeats {', '.join(map(str, twice))}; each seed "
                          "once")
    return list(seeds)


def check_levels(key: str, levels: Any) -> list[float]:
    """Corruption levels (``--levels``, ``evaluate.levels``): finite numbers in [0, 1], each
    once (a repeated level would be one cell's rows twice)."""
    if not isinstance(levels, list) or not levels:
        raise ConfigError(f"{key}: {levels!r} is not a non-empty list of numbers in [0, 1]")
    for x in levels:
        check_value(key, x, float, {"ge": 0, "le": 1})
    twice = sorted({float(x) for x in levels if levels.count(x) > 1})
    if twice:
        raise ConfigError(f"{key}: {levels!r} repeats {', '.join(f'{x:g}' for x in twice)}; "
                          "each level once")
    return [float(x) for x in levels]


#: every integer option of the command line, with its range (``check_option``)
OPTIONS: dict[str, dict[str, Any]] = {
    "--seed": {"ge": 0, "le": SEED_MAX},
    "--seeds": {"ge": 0, "le": SEED_MAX},
    "--eval-seed": {"ge": 0, "le": SEED_MAX},
    "--steps": {"ge": 1, "le": STEPS_MAX},
    "--episodes": {"ge": 1, "le": EPISODES_MAX},
    "--persist": {"ge": 1, "le": PERSIST_MAX},
    "--mods": {"ge": 1, "le": 64},
    "--jobs": {"ge": 1, "le": 1024},
}


def check_option(name: str, value: int) -> int:
    """A command-line integer in its declared range (``OPTIONS``)."""
    check_value(name, value, int, OPTIONS[name])
    return value


#: ranges of task parameters (``task.params.<key>``), for whichever task takes the key;
#: ``choices`` names a module attribute (read when checking: the task modules are heavy)
TASK_PARAMS: dict[str, dict[str, Any]] = {
    "image_size": {"ge": 16, "le": 1024},
    "sigma": {"ge": 0},  # the pendulum's process noise (a standard deviation)
    "max_steps": {"ge": 1, "le": 10**6},
    "points": {"ge": 1, "le": 10**6},
    "d0_floor": {"gt": 0},
    "quality": {"choices": "mmbench.render:QUALITIES"},
    "reward": {"choices": "mmbench.tasks.fetch:REWARDS"},
    "points_select": {"choices": "mmbench.tasks.fetch:POINTS_SELECT"},
    "depth_range": {"ge": 0, "pair": True},  # [near, far], 0 <= near < far (metres)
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


def _check_section(cls: type, values: dict[str, Any], path: str) -> None:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in _public_fields(cls)}
    for k, v in values.items():
        key = f"{path}{k}"
        if k not in fields:
            if cls is ModelConfig and isinstance(v, dict):
                continue  # a model-specific table, checked against the model's defaults
            raise _unknown(key, list(fields))
        if k in SECTIONS and cls is Config:
            if not isinstance(v, dict):
                raise ConfigError(f"{key}: {v!r} is not a table")
            _check_section(SECTIONS[k], v, f"{key}.")
            continue
        check_value(key, v, hints[k], dict(fields[k].metadata))


def _check_params(key: str, given: dict[str, Any], defaults: dict[str, Any],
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
        if r.pop("pair", False):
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
    from mmbench.corruptions import CORRUPTIONS, PARAMS, params_for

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
            _check_params(f"corruption.{family}", over, defaults,
                          CORRUPTION_PARAMS.get(family))


def check_names(cfg: dict[str, Any]) -> None:
    """The registered names and the free-form tables they own."""
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS, task_parameters, task_suite

    task = cfg["task"]["name"]
    TASKS.entry(task)
    _check_params("task.params", cfg["task"]["params"], task_parameters(task), TASK_PARAMS)
    MODELS.entry(cfg["model"]["name"])
    for name, table in cfg["model"].items():
        if isinstance(table, dict):
            if name not in MODELS:
                raise _unknown(f"model.{name}", [f.name for f in _public_fields(ModelConfig)]
                               + MODELS.names(), "config key")
            defaults = MODELS.get(name).defaults
            _check_params(f"model.{name}", table, defaults, model_ranges(defaults))
    from mmbench.corruptions.training import settings
    settings(cfg)  # train.corruption
    check_corruption_table(task_suite(task), cfg["corruption"])


def validate(cfg: dict[str, Any]) -> Config:
    """Check a full config dict and return its typed view."""
    _check_section(Config, cfg, "")
    check_names(cfg)
    return typed(cfg)


def typed(cfg: dict[str, Any]) -> Config:
    """The typed view of an already validated config dict (numbers as their field type)."""
    def build(cls: type, values: dict[str, Any]) -> Any:
        hints = typing.get_type_hints(cls)
        kw = {}
        for f in _public_fields(cls):
            if f.name not in values:
                continue
            v = values[f.name]
            if f.name in SECTIONS and cls is Config:
                v = build(SECTIONS[f.name], v)
            elif hints[f.name] is float:
                v = float(v)
            kw[f.name] = v
        if cls is ModelConfig:
            kw["tables"] = {k: v for k, v in values.items() if isinstance(v, dict)}
        return cls(**kw)

    out = build(Config, cfg)
    object.__setattr__(out, "raw", cfg)
    return out


def as_config(cfg: dict[str, Any] | Config) -> Config:
    return cfg if isinstance(cfg, Config) else typed(cfg)


def resolve(*overrides: dict[str, Any]) -> dict[str, Any]:
    """Defaults, then each override in turn; the result is validated (``ConfigError``)."""
    cfg = copy.deepcopy(DEFAULTS)
    for o in overrides:
        _check_section(Config, o, "")
        cfg = deep_update(cfg, o)
    validate(cfg)
    return cfg


def describe() -> list[tuple[str, Any, str]]:
    """(dotted key, default, documentation) of every fixed config key."""
    rows = []
    for f in _public_fields(Config):
        if f.name in SECTIONS:
            for g in _public_fields(SECTIONS[f.name]):
                rows.append((f"{f.name}.{g.name}", DEFAULTS[f.name][g.name], g.metadata["doc"]))
        else:
            rows.append((f.name, DEFAULTS[f.name], f.metadata["doc"]))
    return rows


#: keys that change how fast a run goes, not what it computes: left out of the hash
NOT_HASHED = ("threads", "keep_memory")
#: keys added after runs were made: hashed only when set away from this value (what every
#: run before the key computed), so the run folders made before them keep their hash. The
#: defaults of ``adam`` and ``next_no_grad`` moved off it (2026-12-17): a default run now
#: hashes them, as it computes otherwise (to rounding) than a run made before
HASHED_IF_NOT = {"envs": 1, "adam": "foreach", "compile": False, "next_no_grad": False}


def _hashed_view(cfg: dict[str, Any] | Config) -> dict[str, Any]:
    """The part of a config that its hash covers."""
    raw = cfg.raw if isinstance(cfg, Config) else cfg
    raw = copy.deepcopy(raw)
    train = raw.get("train", {})
    for k in NOT_HASHED:
        train.pop(k, None)
    for k, neutral in HASHED_IF_NOT.items():
        if train.get(k, neutral) == neutral:
            train.pop(k, None)
    if not train.get("corruption", {}).get("family"):  # training noise off: as before it
        train.pop("corruption", None)
    return raw


def config_hash(cfg: dict[str, Any] | Config) -> str:
    """A short stable hash of what defines a trained run (not where or how fast)."""
    blob = json.dumps(_hashed_view(cfg), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _dotted(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_difference(recorded: dict[str, Any], cfg: dict[str, Any] | Config,
                      limit: int = 3) -> str:
    """Why two configs hash apart, for a refusal: ``key A there, B here`` for the first
    ``limit`` hashed keys where a run folder's ``recorded`` config and ``cfg`` differ."""
    there, here = _dotted(_hashed_view(recorded)), _dotted(_hashed_view(cfg))
    neutral = {f"train.{k}": v for k, v in HASHED_IF_NOT.items()}

    def show(d: dict[str, Any], key: str) -> str:
        return repr(d[key]) if key in d else repr(neutral[key]) if key in neutral else "unset"

    keys = sorted(k for k in there.keys() | here.keys()
                  if show(there, k) != show(here, k))
    parts = [f"{k} {show(there, k)} there, {show(here, k)} here" for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"{len(keys) - limit} more")
    return "; ".join(parts)


def refusal_of_another_config(run_dir: Any, meta: dict[str, Any],
                              cfg: dict[str, Any] | Config) -> str:
    """The one line that refuses a run folder holding another config, with what differs."""
    diff = config_difference(meta["config"], cfg) if isinstance(meta.get("config"), dict) else ""
    return (f"run folder {run_dir} holds a run with another config (hash "
            f"{meta.get('config_hash')} != {config_hash(cfg)}{': ' + diff if diff else ''})")
