"""Configs are data: nested dicts with the defaults below, overridden by suite TOML tables
and ``--set key=value`` (a dotted key, a TOML literal value)."""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from typing import Any

DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "variant": "",  # a suite's name for a task variant (e.g. "sigma0.5"); part of the run id
    "task": {"name": "pendulum-av", "params": {}, "frame_stack": 3},
    "model": {
        "name": "metricmm",
        "latent_dim": 64,
        "lr": 3e-4,
        # model-specific keys live in the model's own table, e.g. model.metricmm.w_inv
    },
    "sac": {
        "gamma": 0.99,
        "tau": 0.005,
        "lr_actor": 3e-4,
        "lr_critic": 1e-3,
        "lr_alpha": 3e-4,
        "alpha_init": 0.1,
        "hidden": 256,
        "layers": 3,
        "critic_input": "state",  # "state" (authors' protocol) | "latent"
        "batch_size": 256,
    },
    "train": {
        "steps": 200_000,
        "buffer_size": 100_000,
        "learning_starts": 1000,
        "update_every": 1,  # env steps between update rounds
        "updates_per_round": 1,
        "eval_every": 10_000,  # env steps between clean evaluations (best checkpoint)
        "eval_episodes": 5,
        "device": "auto",  # cpu | cuda | auto
        "channels_last": True,
        "bf16": False,  # bf16 autocast in the update (AMX on CPU, tensor cores on GPU)
        "threads": 0,  # torch CPU threads, 0 = torch's default
    },
    "corruption": {},  # per-family overrides of the suite's parameter table
}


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
            raise ValueError(f"--set '{item}' is not key=value")
        key, value = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = parse_value(value.strip())
    return out


def check_keys(cfg: dict[str, Any], ref: dict[str, Any] = DEFAULTS, path: str = "") -> None:
    """Refuse misspelt keys in the fixed sections (free-form tables are left alone)."""
    free = {"params", "corruption", "model"}
    for k, v in cfg.items():
        if k not in ref:
            if path.rstrip(".").split(".")[-1] in free or path == "model.":
                continue
            raise ValueError(f"unknown config key '{path}{k}'; "
                             f"valid keys: {', '.join(sorted(ref))}")
        if isinstance(v, dict) and isinstance(ref[k], dict) and k not in free:
            check_keys(v, ref[k], f"{path}{k}.")


def resolve(*overrides: dict[str, Any]) -> dict[str, Any]:
    cfg = copy.deepcopy(DEFAULTS)
    for o in overrides:
        check_keys(o)
        cfg = deep_update(cfg, o)
    return cfg


#: keys that change how fast a run goes, not what it computes: left out of the hash
NOT_HASHED = ("threads",)


def config_hash(cfg: dict[str, Any]) -> str:
    """A short stable hash of what defines a trained run (not where or how fast)."""
    cfg = copy.deepcopy(cfg)
    for k in NOT_HASHED:
        cfg.get("train", {}).pop(k, None)
    blob = json.dumps(cfg, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]
