"""Corruption parameters, one table per suite. Overridable with
``--set corruption.<family>.<key>=v`` and written with every result row.

Values follow the paper's appendix ("Noises") where it gives one, else the authors'
``configs/noises.yml``; where the two differ, the Corruptions table of docs/fidelity.md says
which one mmbench follows (salt-and-pepper on Fetch: the paper's 0.8, not the code's 0.9).
"""

from __future__ import annotations

import copy
from typing import Any

from mmbench.corruptions.textures import TEXTURE_KINDS
from mmbench.registry import UnknownName

DEFAULT_SUITE = "mujoco"

_MUJOCO: dict[str, dict[str, Any]] = {
    # sigma on a 0-255 scale (images, depth), in coordinate units (points), per task
    # (vectors: no vector modality in the MuJoCo and Fetch suites; 0.1 as the code's state)
    # mean_vector / clip: vectors only; the paper's zero-mean noise clipped to the range
    # (``preset = "authors-sound"`` gives the authors' code's noise on the sound instead)
    "gaussian": {"sigma": 25.0, "sigma_points": 0.03, "sigma_vector": 0.1,
                 "mean_vector": 0.0, "clip": True, "preset": "paper"},
    # per: "element" (each dimension, the paper) | "pixel" (all channels of a pixel)
    "salt_pepper": {"ratio": 0.3, "per": "element"},
    # rule: "area" (the paper: area fraction) | "side" (authors: square of side fraction)
    "patches": {"area": 0.3, "rule": "area", "aspect": [0.5, 2.0], "value": 0},
    "puzzle": {"grid": 3},
    "texture": {"kinds": list(TEXTURE_KINDS)},
    "failure": {},
    # source: "warmup" (paired stream, default) | "earlier" (earlier evaluation episodes);
    # the warm-up is seeded random actions, episodes cut at warmup_max_steps
    "hallucination": {"source": "warmup", "capacity": 2000, "warmup_episodes": 10,
                      "warmup_max_steps": 200},
}


def _derive(base: dict[str, dict[str, Any]],
            changes: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out = copy.deepcopy(base)
    for family, values in changes.items():
        out[family].update(values)
    return out


PARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "mujoco": copy.deepcopy(_MUJOCO),
    # the sound's per-dimension std (3 frequencies, 3 amplitudes), as the authors' code
    "pendulum": _derive(_MUJOCO, {
        "gaussian": {"sigma_vector": [0.18, 0.18, 0.18, 0.05, 0.05, 0.05]},
    }),
    # the paper's Fetch values: 0.8 salt-and-pepper, half the image masked
    "fetch": _derive(_MUJOCO, {
        "salt_pepper": {"ratio": 0.8},
        "patches": {"area": 0.5},
    }),
}


#: named parameter sets beside the paper's, chosen with ``corruption.<family>.preset``
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "gaussian": {
        "paper": {},
        # the authors' code on the pendulum's sound: per-dimension std as the pendulum
        # table, a mean of [1, 1, 1, .11, .11, .11] and no clipping
        "authors-sound": {"sigma_vector": [0.18, 0.18, 0.18, 0.05, 0.05, 0.05],
                          "mean_vector": [1.0, 1.0, 1.0, 0.11, 0.11, 0.11], "clip": False},
    },
}


def params_for(suite: str, family: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The suite's parameters of ``family`` with ``overrides[family]`` on top.

    Unknown suites fall back to the MuJoCo table; unknown families and misspelt override
    keys are refused (a typo would otherwise silently run the default)."""
    table = PARAMS.get(suite, PARAMS[DEFAULT_SUITE])
    if family not in table:
        raise UnknownName("corruption", family, sorted(table))
    out = copy.deepcopy(table[family])
    extra = (overrides or {}).get(family, {}) or {}
    unknown = sorted(set(extra) - set(out))
    if unknown:
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)} for corruption "
                         f"'{family}'; valid: {', '.join(sorted(out)) or 'none'}")
    preset = extra.get("preset", out.get("preset"))
    if preset is not None:
        sets = PRESETS.get(family, {})
        if preset not in sets:
            raise ValueError(f"corruption.{family}.preset: {preset!r} is not one of "
                             f"{', '.join(sets) or 'none'}")
        out.update(copy.deepcopy(sets[preset]))
    out.update(copy.deepcopy(extra))
    return out


def complete(family: str, params: dict[str, Any] | None) -> dict[str, Any]:
    """``params`` with any missing key filled from the default suite's table."""
    return params_for(DEFAULT_SUITE, family, {family: dict(params or {})})
