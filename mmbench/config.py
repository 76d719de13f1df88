"""Configs are data, and this schema is their documentation.

A run config is a nested dict (defaults below, overridden by suite TOML tables, ``--config``
files and ``--set key=value``); ``mmbench.resolve`` merges the layers, checks every key and
value against the typed sections here and against what the named task, model and family
declare, and returns a ``Config``: the typed view every function reads
(``cfg.sac.batch_size``), holding the validated dict (``cfg.raw``) that is hashed and written
to ``config.json``, so a run folder records exactly what was asked for.

This module is the floor below everything: it imports no registry. A field's range, its
documentation and how it enters the run's hash are declared once, on the field (``opt``).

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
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


@dataclass(frozen=True)
class HashRule:
    """How a key enters the run's config hash. ``omit(value)``: the key is left out of the
    hash (a value that changes how fast a run goes, not what it computes, or a key's
    ``neutral`` value: what every run made before the key existed computed, so those run
    folders keep their hash)."""

    omit: Callable[[Any], bool]
    neutral: Any = None
    has_neutral: bool = False


ALWAYS = HashRule(lambda v: False)
NEVER = HashRule(lambda v: True)


def unless(neutral: Any) -> HashRule:
    """Hashed only when set away from ``neutral``."""
    return HashRule(lambda v: v == neutral, neutral, True)


def opt(default: Any, doc: str, *, ge: float | None = None, gt: float | None = None,
        le: float | None = None, choices: tuple[str, ...] | None = None,
        hash: HashRule = ALWAYS) -> Any:
    """A config field: its default, its one-line documentation, its valid range and its
    hash rule. Every number is finite (NaN and infinity are refused: no key takes them)
    and every integer is at most ``le`` (``INT_MAX`` when it declares none)."""
    meta = {"doc": doc, "ge": ge, "gt": gt, "le": le, "choices": choices, "hash": hash}
    if isinstance(default, dict):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def section(cls: type, *, sparse: bool = False, hash: HashRule = ALWAYS) -> Any:
    """A typed sub-table. ``sparse``: its dict keeps only the keys a user set (the typed
    view fills the defaults), so adding a key to it leaves every hash as it was."""
    return field(default_factory=cls, metadata={"doc": "", "section": cls, "sparse": sparse,
                                                "hash": hash})


@dataclass(frozen=True)
class TaskConfig:
    name: str = opt("pendulum-av", "registered task (`mmbench list`)")
    params: Mapping[str, Any] = opt({}, "keyword arguments of the task, checked against its "
                                    "signature")
    frame_stack: int = opt(FRAME_STACK, "frames stacked per modality", ge=1, le=64)


@dataclass(frozen=True)
class ModelConfig:
    name: str = opt("metricmm", "registered fusion model (`mmbench list`)")
    latent_dim: int = opt(64, "size of every modality latent and of the fused features", ge=1,
                          le=2**16)
    lr: float = opt(3e-4, "Adam learning rate of the encoders and the fusion", gt=0)
    #: model-specific tables, ``model.<model name>.<key>`` (checked against the model's
    #: declared options: ``mmbench config --model NAME``)
    tables: Mapping[str, Any] = field(default_factory=dict,
                                      metadata={"doc": "", "internal": True})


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


#: what the replay of a corrupted-collection run stores
REPLAY = ("clean", "corrupted")


@dataclass(frozen=True)
class TrainCorruptionConfig:
    """Corruption while collecting (the paper's Hopper study), with the evaluation's
    semantics; the family's parameters come from the run's ``corruption`` table."""

    family: str = opt("", "corruption family applied while collecting; empty: off")
    level: float = opt(0.0, "per-step probability of a corruption event", ge=0, le=1)
    mods: int = opt(1, "modalities corrupted at once", ge=1, le=64)
    persist: int = opt(1, "an event holds this many consecutive steps", ge=1, le=PERSIST_MAX)
    replay: str = opt("clean", "what the replay stores: the clean frames or what the agent "
                      "saw", choices=REPLAY)


@dataclass(frozen=True)
class TrainConfig:
    steps: int = opt(200_000, "environment steps of the run", ge=1, le=STEPS_MAX)
    buffer_size: int = opt(100_000, "replay capacity in transitions (checked against the "
                            "memory available before it is allocated)", ge=1, le=STEPS_MAX)
    learning_starts: int = opt(1000, "uniform random actions before the first update", ge=0,
                               le=STEPS_MAX)
    envs: int = opt(1, "copies of the task collecting side by side (paper: 2 workers)", ge=1,
                    le=256, hash=unless(1))
    update_every: int = opt(1, "environment steps between update rounds", ge=1, le=STEPS_MAX)
    updates_per_round: int = opt(1, "SAC updates per round", ge=0, le=10_000)
    eval_every: int = opt(10_000, "environment steps between clean validations", ge=1,
                          le=STEPS_MAX)
    eval_episodes: int = opt(5, "clean validation episodes (best checkpoint)", ge=1,
                             le=EPISODES_MAX)
    device: str = opt("auto", "where networks run", choices=("auto", "cpu", "cuda"))
    channels_last: bool = opt(True, "NHWC convolutions (faster on CPU)")
    bf16: bool = opt(False, "bf16 autocast in the update (AMX on CPU, tensor cores on GPU)")
    adam: str = opt("fused", "Adam's kernels: fused (fewer, larger optimiser kernels) or "
                    "foreach (the kernels of older runs; equal to rounding)",
                    choices=("foreach", "fused"), hash=unless("foreach"))
    next_no_grad: bool = opt(True, "models without a representation loss encode next_obs "
                             "without autograd (half the encoder backward; equal to rounding; "
                             "false: the older runs' way)", hash=unless(False))
    compile: bool = opt(False, "torch.compile the networks of the update (compiles at the "
                        "first update; equal to rounding)", hash=unless(False))
    threads: int = opt(0, "torch CPU threads, 0 = torch's default (not hashed)", ge=0, le=4096,
                       hash=NEVER)
    keep_memory: bool = opt(True, "keep freed memory in the process, not handed back to the "
                            "OS each update (glibc; fewer page faults; not hashed)", hash=NEVER)
    corruption: TrainCorruptionConfig = section(
        TrainCorruptionConfig, sparse=True, hash=HashRule(lambda v: not v.get("family")))


@dataclass(frozen=True)
class Config:
    """The typed view of one validated run config. Frozen all the way down: the tables
    are read-only mappings and ``raw`` hands out a fresh copy of the dict it was made
    from (hashed, written to ``config.json``)."""

    seed: int = opt(0, "seed of every generator of the run", ge=0, le=SEED_MAX)
    variant: str = opt("", "a suite's name for a task variant; part of the run id")
    task: TaskConfig = section(TaskConfig)
    model: ModelConfig = section(ModelConfig)
    sac: SACConfig = section(SACConfig)
    train: TrainConfig = section(TrainConfig)
    corruption: Mapping[str, Any] = opt({}, "per-family overrides of the task's corruption "
                                        "parameters")
    #: the validated dict as canonical JSON (``raw``)
    frozen_raw: str = field(default="{}", compare=False, repr=False,
                            metadata={"doc": "", "internal": True})

    @property
    def raw(self) -> dict[str, Any]:
        return json.loads(self.frozen_raw)

    @property
    def model_options(self) -> dict[str, Any]:
        """The table of the configured model (``model.<name>``), empty when absent."""
        return copy.deepcopy(dict(self.model.tables.get(self.model.name, {})))

    def __reduce__(self) -> tuple[Any, ...]:  # read-only mappings do not pickle; the dict does
        return typed, (self.raw,)

    def with_seed(self, seed: int) -> Config:
        """This config for another seed (seeds change nothing a resolver checks)."""
        check_value("seed", seed, int, {"ge": 0, "le": SEED_MAX})
        return typed({**self.raw, "seed": int(seed)})


def _section(f: dataclasses.Field) -> type | None:
    return f.metadata.get("section")


def _public_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if not f.metadata.get("internal")]


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]


def _defaults(cls: type) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in _public_fields(cls):
        sub = _section(f)
        if sub is not None:
            out[f.name] = {} if f.metadata["sparse"] else _defaults(sub)
        else:
            out[f.name] = _default(f)
    return out


def option_defaults(cls: type) -> dict[str, Any]:
    """The defaults of a typed options section (a model's ``Options``) as a flat dict."""
    return {f.name: _default(f) for f in dataclasses.fields(cls)}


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


def check_section(cls: type, values: Any, path: str = "", what: str = "config key") -> None:
    """``values`` against the typed section ``cls``: known keys, each of its field's type
    and range. Model tables (``model.<name>``) are left to the resolver, which knows the
    models."""
    if not isinstance(values, dict):
        raise ConfigError(f"{path.rstrip('.') or 'config'}: {values!r} is not a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in _public_fields(cls)}
    for k, v in values.items():
        key = f"{path}{k}"
        if k not in fields:
            if cls is ModelConfig and isinstance(v, dict):
                continue
            raise _unknown(key, list(fields), what)
        sub = _section(fields[k])
        if sub is not None:
            check_section(sub, v, f"{key}.")
            continue
        t = dict if hints[k] == Mapping[str, Any] else hints[k]
        check_value(key, v, t, dict(fields[k].metadata))


def _freeze(v: Any) -> Any:
    return MappingProxyType(copy.deepcopy(v)) if isinstance(v, dict) else v


def _build(cls: type, values: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kw: dict[str, Any] = {}
    for f in _public_fields(cls):
        if f.name not in values:
            continue
        v, sub = values[f.name], _section(f)
        kw[f.name] = _build(sub, v) if sub is not None else (
            float(v) if hints[f.name] is float else _freeze(v))
    if cls is ModelConfig:
        kw["tables"] = MappingProxyType({k: copy.deepcopy(v) for k, v in values.items()
                                         if isinstance(v, dict)})
    return cls(**kw)


def typed(raw: dict[str, Any]) -> Config:
    """The typed view of an already validated config dict (a run folder's ``config.json``,
    or what ``mmbench.resolve.resolve`` checked)."""
    out = _build(Config, {k: v for k, v in raw.items()})
    return dataclasses.replace(out, frozen_raw=json.dumps(raw, sort_keys=True))


def describe(cls: type | None = None, prefix: str = "") -> list[tuple[str, Any, str]]:
    """(dotted key, default, documentation) of every fixed key of the typed section
    ``cls`` (the whole run config when None), its sub-sections included."""
    rows: list[tuple[str, Any, str]] = []
    for f in _public_fields(cls or Config):
        sub = _section(f)
        if sub is not None:
            rows += describe(sub, f"{prefix}{f.name}.")
        else:
            rows.append((f"{prefix}{f.name}", _default(f), f.metadata["doc"]))
    return rows


def _hash_rules(cls: type, prefix: str = "") -> dict[str, HashRule]:
    """Every key's hash rule, by dotted key (declared on the fields with ``opt``)."""
    out: dict[str, HashRule] = {}
    for f in _public_fields(cls):
        rule = f.metadata.get("hash", ALWAYS)
        if rule is not ALWAYS:
            out[f"{prefix}{f.name}"] = rule
        if _section(f) is not None:
            out.update(_hash_rules(_section(f), f"{prefix}{f.name}."))
    return out


HASH_RULES: dict[str, HashRule] = _hash_rules(Config)


def _hashed_view(raw: dict[str, Any]) -> dict[str, Any]:
    """The part of a config dict that its hash covers (each key's ``HashRule``)."""
    raw = copy.deepcopy(raw)
    for key, rule in HASH_RULES.items():
        *path, name = key.split(".")
        node: Any = raw
        for p in path:
            node = node.get(p) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        if name in node and rule.omit(node[name]):
            del node[name]
    return raw


def config_hash(cfg: Config) -> str:
    """A short stable hash of what defines a trained run (not where or how fast)."""
    blob = json.dumps(_hashed_view(cfg.raw), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _dotted(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_difference(recorded: dict[str, Any], cfg: Config, limit: int = 3) -> str:
    """Why two configs hash apart, for a refusal: ``key A there, B here`` for the first
    ``limit`` hashed keys where a run folder's ``recorded`` config and ``cfg`` differ."""
    there, here = _dotted(_hashed_view(recorded)), _dotted(_hashed_view(cfg.raw))
    neutral = {k: r.neutral for k, r in HASH_RULES.items() if r.has_neutral}

    def show(d: dict[str, Any], key: str) -> str:
        return repr(d[key]) if key in d else repr(neutral[key]) if key in neutral else "unset"

    keys = sorted(k for k in there.keys() | here.keys()
                  if show(there, k) != show(here, k))
    parts = [f"{k} {show(there, k)} there, {show(here, k)} here" for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"{len(keys) - limit} more")
    return "; ".join(parts)


def refusal_of_another_config(run_dir: Any, meta: dict[str, Any], cfg: Config) -> str:
    """The one line that refuses a run folder holding another config, with what differs."""
    diff = config_difference(meta["config"], cfg) if isinstance(meta.get("config"), dict) else ""
    return (f"run folder {run_dir} holds a run with another config (hash "
            f"{meta.get('config_hash')} != {config_hash(cfg)}{': ' + diff if diff else ''})")
