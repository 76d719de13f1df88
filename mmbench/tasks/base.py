"""What every mmbench task is: a Gymnasium env with one ``Dict`` key per modality.

Each modality has a *kind* (``rgb``, ``depth``, ``vector``, ``points``) so corruption
families can say which modalities they apply to without knowing the task. Tasks put the
true low-dimensional state in ``info["state"]`` (for the asymmetric critic) and, for RGB
modalities, a boolean background mask in ``info["background"][key]`` (for ``texture``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

KINDS = ("rgb", "depth", "vector", "points")


class MultiModalEnv(gym.Env):
    """Base class: subclasses set ``modality_kinds``, ``observation_space``, ``action_space``."""

    modality_kinds: dict[str, str] = {}
    state_dim: int = 0
    #: parameters that define the task, written with every result row
    task_params: dict[str, Any] = {}
