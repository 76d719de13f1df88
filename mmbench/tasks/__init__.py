"""The task registry: one line per task; ``make_env`` builds a run's task with its frame
stack, ``contract`` says what it observes.

A task entry's ``meta`` says which corruption-parameter table it uses (``suite``); the
parameters a task takes are its factory's keyword arguments (``task_parameters``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from mmbench.config import TaskConfig
from mmbench.protocol import FRAME_STACK
from mmbench.registry import Registry
from mmbench.tasks import fetch, mujoco
from mmbench.tasks.base import MultiModalEnv, TaskContract, contract
from mmbench.tasks.pendulum import PendulumAV
from mmbench.wrappers import FrameStack

TASKS: Registry[Callable[..., MultiModalEnv]] = Registry("task")

TASKS.register("pendulum-av", PendulumAV,
               "Pendulum swing-up seen by an RGB camera and heard by 3 microphones "
               "(sigma > 0: stochastic dynamics)", suite="pendulum")


def make_task(name: str, params: dict[str, Any] | None = None,
              frame_stack: int = FRAME_STACK) -> gym.Env:
    """The registered task ``name`` wrapped in its frame stack."""
    factory = TASKS.get(name)
    env = factory(**(params or {}))
    return FrameStack(env, frame_stack)


def make_env(task: TaskConfig, background: bool = True) -> gym.Env:
    """A run's task from its config section (``Config.task``).

    ``background=False`` tells tasks that segment their images not to: only ``texture``
    reads the mask, and on MuJoCo it costs a second render."""
    env = make_task(task.name, dict(task.params), task.frame_stack)
    if not background:
        env.unwrapped.set_background(False)
    return env


#: factory arguments that are not task parameters
_NOT_PARAMS = ("self", "render_mode")


def task_parameters(name: str) -> dict[str, Any]:
    """The parameters task ``name`` takes, with their defaults (``task.params`` keys)."""
    sig = inspect.signature(TASKS.get(name))
    return {p.name: (None if p.default is inspect.Parameter.empty else p.default)
            for p in sig.parameters.values()
            if p.name not in _NOT_PARAMS and p.kind is p.POSITIONAL_OR_KEYWORD}


def task_modalities(name: str) -> dict[str, str]:
    """A task's ``{modality key: kind}``, from its class when it declares them (no env is
    built), else from one built env (a task whose keys depend on its parameters)."""
    kinds = getattr(TASKS.get(name), "modality_kinds", None)
    if isinstance(kinds, dict) and kinds:
        return dict(kinds)
    env = make_task(name)
    try:
        return dict(env.get_wrapper_attr("modality_kinds"))
    finally:
        env.close()


def task_suite(name: str) -> str:
    return TASKS.entry(name).meta.get("suite", name)


def _register_rendered(classes: dict[str, type[MultiModalEnv]], suite: str,
                       seen_through: str) -> None:
    """One entry per class of a rendered family (the MuJoCo and Fetch tasks)."""
    for name, cls in classes.items():
        spec = cls.spec_
        TASKS.register(name, cls, f"{spec.env_id} ({spec.description}) seen through "
                       f"{seen_through}", suite=suite)


_register_rendered(mujoco.TASK_CLASSES, "mujoco", "synchronized RGB and depth images")
_register_rendered(fetch.TASK_CLASSES, "fetch",
                   "RGB, depth and a point cloud from one camera")


def gymnasium_id(name: str) -> str:
    """``mujoco/Hopper-v5`` -> ``mmbench/mujoco-Hopper-v5``, ``fetch/Slide-v4`` ->
    ``mmbench/fetch-Slide-v4`` (one namespace level only)."""
    return "mmbench/" + name.replace("/", "-")


def _register_with_gymnasium() -> None:
    for entry in TASKS.builtin():  # plugin tasks register theirs when they load
        gid = gymnasium_id(entry.name)
        if gid not in gym.registry:
            gym.register(gid, entry_point=entry.obj)


_register_with_gymnasium()

__all__ = ["FRAME_STACK", "TASKS", "MultiModalEnv", "TaskContract", "contract", "gymnasium_id",
           "make_env", "make_task", "task_modalities", "task_parameters", "task_suite"]
