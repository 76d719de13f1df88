"""What this installation can run and be configured with, as plain data: the registries'
entries (``mmbench list``), every config key (``mmbench config``) and the versions that
matter to a result (``mmbench --version``). The command line prints these as text or JSON;
a notebook can read them directly.
"""

from __future__ import annotations

from typing import Any

#: the packages whose versions change results, in the order ``--version`` prints them
VERSIONED = ("torch", "gymnasium", "mujoco", "gymnasium-robotics", "numpy")


def package_version(name: str) -> str:
    """The version of an installed package as it reports itself: torch's own
    ``torch.__version__`` (``2.14.1+cu130``: the build's local tag, which its wheel's
    metadata may lack, and which tells a CPU build from a CUDA one), the installed
    metadata for the rest (nothing heavy imported); "not installed" where it is not."""
    from importlib import metadata

    if name == "torch":
        try:
            import torch
        except ImportError:
            return "not installed"
        return str(torch.__version__)
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def versions() -> dict[str, str]:
    """mmbench's version and those of the packages a result depends on
    (``package_version``)."""
    from mmbench.version import __version__
    return {"mmbench": __version__} | {name: package_version(name) for name in VERSIONED}


def checkout_commit() -> str | None:
    """The commit of the git checkout this mmbench runs from, or None where it runs from
    an installed package (a wheel in site-packages: no ``.git`` beside the package, so an
    enclosing repository of someone else's is never taken for ours) or git is missing.
    A run's ``config.json`` records it, and a bundle's manifest gives it per run."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if len(commit) == 40 else None


def _entry(e: Any, kind: str) -> dict[str, Any]:
    row: dict[str, Any] = {"name": e.name, "description": e.description,
                           "source": e.source or {"package": "mmbench", "version": ""}}
    row["plugin"] = e.source is not None
    if kind == "corruptions":
        row["kinds"] = sorted(e.obj.kinds)
    if kind == "models":
        from mmbench.report.names import display
        row["paper"] = getattr(e.obj, "paper", "") or ""
        row["display"] = display(e.name)  # what the report prints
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


__all__ = ["VERSIONED", "checkout_commit", "config_listing", "listing", "package_version",
           "versions"]
