"""mmbench: a benchmark suite for robust multimodal state estimation in RL.

Importing the package registers every task with Gymnasium (``gym.make("mmbench/pendulum-av")``)
and makes Gymnasium-Robotics usable on the pinned mujoco: its envs are registered and its
joint-type helpers patched (``tasks/fetch_compat.py``), so ``gym.make("FetchSlide-v4")``,
HandManipulateBlock and FrankaKitchen work after ``import mmbench``, not only once an
mmbench Fetch task has been built.

The Python API (``mmbench/api.py``), what the command line does as functions::

    import mmbench
    run = mmbench.train("pendulum-av", "concat", steps=2000)
    mmbench.evaluate(run, "gaussian", levels=[0, 0.5, 0.99], episodes=10)
    df = mmbench.load_results("results")
    print(mmbench.report("results"))
    env = mmbench.CorruptionWrapper(my_dict_env, family="failure", level=0.3, seed=0)

Nothing of it is imported until it is used. ``train``, ``evaluate`` and ``report`` are also
the names of submodules (``mmbench.train`` the trainer, ...), which Python binds on this
package when they are imported; so that ``mmbench.train(...)`` works whichever was imported
first, those submodules are made callable (``_Callable``): calling one calls the API
function, and everything else they hold stays where it was (``mmbench.train.Trainer``).
"""

import sys as _sys
import types as _types
from typing import Any as _Any

from mmbench.registry import PluginLoader as _PluginLoader
from mmbench.registry import Registry as _Registry
from mmbench.version import __version__ as __version__


class _Plugins(_PluginLoader):
    """The registries' plugin machinery: ``mmbench.plugins``, imported on first use (it
    sits above the registries it fills, so they cannot import it themselves)."""

    def load_group(self, registry: _Any) -> None:
        from mmbench import plugins
        plugins.load_group(registry)

    def failure_message(self, kind: str, name: str) -> str | None:
        from mmbench import plugins
        return plugins.failure_message(kind, name)


_Registry.plugins = _Plugins()

#: API names that are also submodules: the submodule, made callable, is the API function
_CALLABLE_SUBMODULES = ("train", "evaluate", "report")
#: the rest of the API, read from ``mmbench.api`` on first use
_API = ("load_results", "CorruptionWrapper", "modality_kinds", "run_config")


class _Callable(_types.ModuleType):
    """A submodule that, called, runs the API function of its name (``mmbench.api``)."""

    def __call__(self, *args: _Any, **kwargs: _Any) -> _Any:
        from mmbench import api
        return getattr(api, self.__name__.rpartition(".")[2])(*args, **kwargs)


class _Package(_types.ModuleType):
    """This package: a submodule bound under an API name is made callable as it is bound."""

    def __setattr__(self, name: str, value: _Any) -> None:
        if name in _CALLABLE_SUBMODULES and isinstance(value, _types.ModuleType) \
                and not isinstance(value, _Callable):
            value.__class__ = _Callable
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> _Any:
    if name in _CALLABLE_SUBMODULES:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")  # bound (callable) on import
    if name in _API:
        from mmbench import api
        return getattr(api, name)
    raise AttributeError(f"module 'mmbench' has no attribute '{name}'")


from mmbench import tasks as _tasks  # noqa: E402,F401  (registers the Gymnasium ids)
from mmbench.tasks import fetch_compat as _fetch_compat  # noqa: E402

_fetch_compat.install()
