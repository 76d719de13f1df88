"""What every mmbench task is: a Gymnasium env with one ``Dict`` key per modality.

The contract, written down in ``TaskContract``:

* each modality has a *kind* (``rgb``, ``depth``, ``vector``, ``points``) so corruption
  families can say which modalities they apply to without knowing the task;
* the true low-dimensional state is in ``info["state"]`` (``state_dim`` numbers: the
  asymmetric critic and state-supervised models read it);
* a task that can segment its RGB images puts a boolean background mask in
  ``info["background"][key]`` (``texture`` needs it) and can be told to skip that work
  (``set_background(False)``) when nothing will read it;
* ``task_params`` are the parameters that define the task, written with every result row.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym

KINDS = ("rgb", "depth", "vector", "points")


@dataclass(frozen=True)
class TaskContract:
    """What the trainer, models and corruptions may rely on, read from one place."""

    modalities: dict[str, str]  # observation key -> kind
    state_dim: int
    background: bool  # gives info["background"] masks for its RGB modalities

    def keys_of(self, kinds: frozenset[str] | set[str]) -> list[str]:
        """The modality keys whose kind is in ``kinds``, in the task's order."""
        return [k for k, kind in self.modalities.items() if kind in kinds]


class MultiModalEnv(gym.Env):
    """Base class: subclasses set ``modality_kinds``, ``state_dim``, the spaces and, when
    they can segment their images, ``has_background = True`` and ``set_background``."""

    modality_kinds: dict[str, str] = {}
    state_dim: int = 0
    has_background: ClassVar[bool] = False
    #: parameters that define the task, written with every result row
    task_params: dict[str, Any] = {}

    @property
    def contract(self) -> TaskContract:
        return TaskContract(dict(self.modality_kinds), int(self.state_dim), self.has_background)

    def set_background(self, on: bool) -> None:
        """Compute background masks or not (a no-op for tasks that draw them for free)."""


class RenderedTask(MultiModalEnv):
    """A task observed through mmbench's own renderer (``self._renderer``) over a wrapped
    Gymnasium env (``self._env``); the last observation (``self._last_obs``) is what
    ``render`` shows, and ``segmentation`` is whether the background mask is rendered."""

    has_background = True
    render_mode: str | None = None
    segmentation: bool = True
    _last_obs: dict[str, Any] | None = None

    def set_background(self, on: bool) -> None:
        """The mask is a second render (40-110% of the fast one): only ``texture`` reads it."""
        self.segmentation = bool(on)

    def render(self) -> Any:
        if self.render_mode != "rgb_array" or self._last_obs is None:
            return None
        return self._last_obs["rgb"].transpose(1, 2, 0).copy()

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None
        if getattr(self, "_env", None) is not None:
            self._env.close()
        super().close()


def contract(env: gym.Env) -> TaskContract:
    """The contract of a task, through any stack of wrappers."""
    inner = env.unwrapped
    if not isinstance(inner, MultiModalEnv):
        raise TypeError(f"{type(inner).__name__} is not an mmbench task (MultiModalEnv)")
    return inner.contract
