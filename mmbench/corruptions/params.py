"""Corruption parameters, one table per suite. Overridable with ``--set corruption.<family>.<key>=v``
and written with every result row."""

from __future__ import annotations

import copy
from typing import Any

_COMMON: dict[str, dict[str, Any]] = {
    "gaussian": {"sigma": 25.0, "sigma_points": 0.03, "sigma_vector": 0.1},
    "failure": {},
}

PARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "pendulum": copy.deepcopy(_COMMON),
    "mujoco": copy.deepcopy(_COMMON),
    "fetch": copy.deepcopy(_COMMON),
}


def params_for(suite: str, family: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    table = PARAMS.get(suite, PARAMS["mujoco"])
    out = dict(table.get(family, {}))
    out.update((overrides or {}).get(family, {}))
    return out
