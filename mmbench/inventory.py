"""What this installation can run and be configured with, as plain data: the registries'
entries (``mmbench list``), every config key (``mmbench config``) and the versions that
matter to a result (``mmbench --version``). The command line prints these as text or JSON;
a notebook can read them directly.
"""

from __future__ import annotations

from typing import Any

#: the packages whose versions change results, in the order ``--version`` prints them
VERSIONED = ("torch", "gymnasium", "mujoco", "gymnasium-robotics", "numpy")


def versions() -> dict[str, str]:
    """mmbench's version and those of the packages a result depends on (read from the
    installed metadata: nothing heavy is imported)."""
    from importlib import metadata

    from mmbench.version import __version__
    out = {"mmbench": __version__}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _entry(e: Any, kind: str) -> dict[str, Any]:
    row: dict[str, Any] = {"name": e.name, "description": e.description,
                           "source": e.source or {"package": "mmbench", "version": ""}}
    row["plugin"] = e.source is not None
    if kind == "corruptions":
        row["kinds"] = sorted(e.obj.kinds)
    if kind == "models":
        row["paper"] = getattr(e.obj, "paper", "") or ""
    if kind == "tasks":
        row["suite"] = e.meta.get("suite", e.name)
    return row


def listing() -> dict[str, Any]:
    """Every registered task, corruption family and model (plugins marked with their
    package and version), and the plugins that failed to load."""
    from mmbench import plugins
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS
    from mmbench.version import __version__
    out: dict[str, Any] = {}
    for title, reg in (("tasks", TASKS), ("corruptions", CORRUPTIONS), ("models", MODELS)):
        out[title] = [_entry(e, title) for e in reg]
        for row in out[title]:
            if not row["plugin"]:
                row["source"]["version"] = __version__
    out["plugin_failures"] = plugins.failures()
    return out


def _key(key: str, default: Any, doc: str = "") -> dict[str, Any]:
    return {"key": key, "default": default, "doc": doc}


def config_listing(task: str | None = None, model: str | None = None) -> dict[str, Any]:
    """Every config key with its default and meaning: the run config, each model's table,
    each task's parameters and each corruption family's parameters (``task`` / ``model``:
    that one only)."""
    from mmbench.config import describe
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.corruptions.params import DEFAULT_SUITE, params_for
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS, task_parameters
    tasks = [TASKS.entry(task).name] if task else TASKS.names()
    models = [MODELS.entry(model).name] if model else MODELS.names()
    out: dict[str, Any] = {"run": [_key(*row) for row in describe()], "models": {},
                           "tasks": {}, "corruptions": {}}
    for name in models:
        entry = MODELS.entry(name)
        docs = ({k: d for k, _, d in describe(entry.obj.options_type)}
                if entry.obj.options_type else {})
        out["models"][name] = [_key(f"model.{name}.{k}", v, docs.get(k, ""))
                               for k, v in {**entry.obj.defaults,
                                            **entry.meta.get("defaults", {})}.items()]
    for name in tasks:
        out["tasks"][name] = [_key(k, v) for k, v in task_parameters(name).items()]
    for name in CORRUPTIONS.names():
        out["corruptions"][name] = [_key(f"corruption.{name}.{k}", v)
                                    for k, v in params_for(DEFAULT_SUITE, name).items()]
    return out


__all__ = ["VERSIONED", "config_listing", "listing", "versions"]
