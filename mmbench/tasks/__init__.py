"""The task registry: one line per task, ``make_task`` builds it with its frame stack.

A task entry's ``meta`` says which corruption-parameter table it uses (``suite``) and the
default parameters of its factory.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym

from mmbench.registry import Registry
from mmbench.tasks.base import MultiModalEnv
from mmbench.tasks.fetch import register_fetch
from mmbench.tasks.mujoco import register_mujoco
from mmbench.tasks.pendulum import PendulumAV
from mmbench.wrappers import FrameStack

TASKS: Registry[Callable[..., MultiModalEnv]] = Registry("task")

TASKS.register("pendulum-av", PendulumAV,
               "Pendulum swing-up seen by an RGB camera and heard by 3 microphones "
               "(sigma > 0: stochastic dynamics)", suite="pendulum")

FRAME_STACK = 3


def make_task(name: str, params: dict[str, Any] | None = None,
              frame_stack: int = FRAME_STACK) -> gym.Env:
    """The registered task ``name`` wrapped in its frame stack."""
    factory = TASKS.get(name)
    env = factory(**(params or {}))
    return FrameStack(env, frame_stack)


def task_suite(name: str) -> str:
    return TASKS.entry(name).meta.get("suite", name)


register_mujoco(TASKS)
register_fetch(TASKS)


def gymnasium_id(name: str) -> str:
    """``mujoco/Hopper-v5`` -> ``mmbench/mujoco-Hopper-v5``, ``fetch/Slide-v4`` ->
    ``mmbench/fetch-Slide-v4`` (one namespace level only)."""
    return "mmbench/" + name.replace("/", "-")


def _register_with_gymnasium() -> None:
    for entry in TASKS:
        gid = gymnasium_id(entry.name)
        if gid not in gym.registry:
            gym.register(gid, entry_point=entry.obj)


_register_with_gymnasium()
