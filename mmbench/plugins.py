"""Third-party tasks, fusion models and corruption families, registered beside the built-ins.

Two ways in, one registration:

* **an installed package** declares entry points in the groups ``mmbench.tasks``,
  ``mmbench.models`` and ``mmbench.corruptions`` (the entry point's name is the registered
  name, its object a ``MultiModalEnv`` factory, a ``FusionModel`` subclass or a
  ``Corruption``). A registry loads its group the first time it is asked a question
  (``mmbench.registry``), once; a plugin that fails to load is logged as one warning line
  naming it and its error, and only asking for it by name fails (exit 2 on the command
  line): a broken package never takes the built-ins down with it;
* **a file or module not installed as a package** is loaded by ``--plugin PATH_OR_MODULE``
  (any command) or a suite's ``plugins = [...]``; it calls ``register`` at import. Its
  failure to load is an error (it was asked for). Loaded specs are kept in the
  ``MMBENCH_PLUGINS`` environment variable, so the suite's spawned workers load them too.

Every plugin entry records where it came from (``Entry.source``: the distribution and its
version, or the file and a digest of its text), which ``mmbench list`` shows and result rows
keep (``provenance``).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import logging
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from mmbench.registry import PLUGIN_GROUPS, Registry

log = logging.getLogger("mmbench.plugins")

#: loaded ``--plugin`` / suite specs, inherited by child processes (the suite's workers)
ENV_VAR = "MMBENCH_PLUGINS"


class PluginError(ValueError):
    """A plugin that was asked for (by ``--plugin``, a suite or its name) and cannot load."""


@dataclass(frozen=True)
class Corruption:
    """A plugin's corruption family: the function (``mmbench/corruptions/base.py``'s
    ``FamilyFn``), the modality kinds it applies to, and its parameters.

    ``params`` are the defaults on every task suite's table (``suite_params`` changes them
    for one suite, e.g. ``{"fetch": {"length": 9}}``); ``ranges`` bound them as the
    resolver's ``CORRUPTION_PARAMS`` do (``{"length": {"ge": 1}}``), so a bad
    ``--set corruption.<name>.<key>`` is refused before any work."""

    fn: Callable[..., Any]
    kinds: frozenset[str] | set[str] | tuple[str, ...]
    description: str
    params: dict[str, Any] = field(default_factory=dict)
    suite_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    ranges: dict[str, dict[str, Any]] = field(default_factory=dict)
    needs_background: bool = False
    needs_bank: bool = False


_failures: dict[tuple[str, str], str] = {}  # (kind, name) -> the one line
_loaded: list[str] = []  # file / module specs, in load order
_current: dict[str, str] | None = None  # the source of the spec being imported


def _registry(kind: str) -> Registry[Any]:
    """The registry of ``kind`` (imported here: the registries sit above this module)."""
    from mmbench.corruptions import CORRUPTIONS
    from mmbench.models import MODELS
    from mmbench.tasks import TASKS
    return {"task": TASKS, "model": MODELS, "corruption": CORRUPTIONS}[kind]


def _first_line(text: str) -> str:
    return (text or "").strip().splitlines()[0].strip() if (text or "").strip() else ""


def _description(obj: Any) -> str:
    return str(getattr(obj, "description", "") or _first_line(obj.__doc__ or "")
               or getattr(obj, "__name__", type(obj).__name__))


def _adopt_model(name: str, obj: Any, source: dict[str, str]) -> None:
    from mmbench.models.base import FusionModel
    if not (isinstance(obj, type) and issubclass(obj, FusionModel)):
        raise TypeError(f"{obj!r} is not a FusionModel subclass")
    _registry("model").register(name, obj, _description(obj), source=source)


def _adopt_task(name: str, obj: Any, source: dict[str, str]) -> None:
    import gymnasium as gym

    from mmbench.tasks import gymnasium_id
    if not callable(obj):
        raise TypeError(f"{obj!r} is not a task factory (a MultiModalEnv subclass)")
    meta: dict[str, Any] = {"source": source}
    if getattr(obj, "corruption_suite", None):  # the params.py table its families use
        meta["suite"] = obj.corruption_suite
    _registry("task").register(name, obj, _description(obj), **meta)
    if gymnasium_id(name) not in gym.registry:
        gym.register(gymnasium_id(name), entry_point=obj)


def _adopt_family(name: str, obj: Any, source: dict[str, str]) -> None:
    """The family, its parameters on every task suite's table and their ranges: the two
    tables a built-in family is written into by hand."""
    import copy

    from mmbench.corruptions import Family
    from mmbench.corruptions.params import PARAMS
    from mmbench.resolve import CORRUPTION_PARAMS
    from mmbench.tasks.base import KINDS
    if not isinstance(obj, Corruption):
        raise TypeError(f"{obj!r} is not an mmbench.plugins.Corruption")
    kinds = frozenset(obj.kinds)
    if not kinds or not kinds <= set(KINDS):
        raise ValueError(f"kinds {sorted(kinds)}: valid kinds are {', '.join(KINDS)}")
    family = Family(name, kinds, obj.fn, obj.needs_background, obj.needs_bank)
    _registry("corruption").register(name, family, obj.description, kinds=sorted(kinds),
                                     source=source)
    for suite, table in PARAMS.items():
        table[name] = copy.deepcopy({**obj.params, **obj.suite_params.get(suite, {})})
    if obj.ranges:
        CORRUPTION_PARAMS[name] = copy.deepcopy(obj.ranges)


ADOPT: dict[str, Callable[[str, Any, dict[str, str]], None]] = {
    "model": _adopt_model, "task": _adopt_task, "corruption": _adopt_family}


def register(kind: str, name: str, obj: Any, source: dict[str, str] | None = None) -> Any:
    """Register ``obj`` as the plugin ``kind`` (``task``, ``model``, ``corruption``) named
    ``name``: what a ``--plugin`` file calls at import. The same object registered twice
    under one name is registered once (a module that is both an entry point and a file)."""
    if kind not in ADOPT:
        raise ValueError(f"plugin kind '{kind}'; valid choices: {', '.join(ADOPT)}")
    old = _registry(kind).peek(name)
    if old is not None:
        if old.obj is obj or (kind == "corruption" and getattr(old.obj, "fn", None)
                              is getattr(obj, "fn", 0)):
            return obj
        by = old.source["package"] if old.source else "mmbench"
        raise ValueError(f"{kind} '{name}' is already registered (by {by})")
    ADOPT[kind](name, obj, source or _current or _module_source(_object_module(obj)))
    return obj


def _module_source(module: str) -> dict[str, str]:
    """The distribution (and its version) module ``module`` belongs to, else the module."""
    top = module.split(".")[0]
    for dist in metadata.packages_distributions().get(top, []):
        return {"package": dist, "version": metadata.version(dist)}
    return {"package": module or "?", "version": ""}


def _object_module(obj: Any) -> str:
    return str(getattr(obj, "__module__", None) or getattr(getattr(obj, "fn", None),
                                                           "__module__", "") or "")


def load_group(registry: Registry[Any]) -> None:
    """Every entry point of ``registry``'s group, registered; one warning line per plugin
    that fails (the registry stays whole). Called once per registry, by the registry."""
    kind = registry.kind
    load_env()
    for ep in metadata.entry_points(group=PLUGIN_GROUPS[kind]):
        dist = ep.dist
        source = ({"package": dist.name, "version": dist.version} if dist is not None
                  else {"package": ep.module, "version": ""})
        try:
            register(kind, ep.name, ep.load(), source)
            log.debug(f"plugin {kind} '{ep.name}' loaded from {source_text(source)}")
        except Exception as e:  # noqa: BLE001 - any failure of third-party code
            line = (f"plugin {kind} '{ep.name}' ({source['package']} {source['version']}, "
                    f"entry point {ep.value}) failed to load: {_error(e)}")
            _failures[(kind, ep.name)] = line
            log.warning(line)


def _error(e: BaseException) -> str:
    return f"{type(e).__name__}: {_first_line(str(e)) or 'no message'}"


def failure_message(kind: str, name: str) -> str | None:
    """The one line of a plugin ``name`` that failed to load, if one did."""
    return _failures.get((kind, name))


def failures() -> list[str]:
    return list(_failures.values())


def _file_source(path: Path) -> dict[str, str]:
    return {"package": str(path),
            "version": "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()[:12]}


def load(spec: str, base: Path | None = None) -> None:
    """Import a plugin file (a path ending in ``.py``, relative to ``base`` when given) or
    module (a dotted name on ``sys.path``), once; ``PluginError`` names it and its error."""
    global _current
    path = Path(spec) if base is None else base / spec
    is_file = spec.endswith(".py") or os.sep in spec
    key = str(path.resolve()) if is_file else spec
    if key in _loaded:
        return
    try:
        if is_file:
            if path.is_dir():
                raise IsADirectoryError(f"'{path}' is a folder; give a plugin file (.py) or "
                                        "a module name")
            if not path.is_file():
                raise FileNotFoundError(f"no such file '{path}'")
            _current = _file_source(path.resolve())
            _import_file(path.resolve())
        else:
            mod = importlib.util.find_spec(spec)
            if mod is None:
                raise ModuleNotFoundError(f"no module named '{spec}'")
            _current = _module_source(spec)
            importlib.import_module(spec)
    except Exception as e:  # noqa: BLE001 - a plugin's own failure, named
        raise PluginError(f"plugin '{spec}' failed to load: {_error(e)}") from None
    finally:
        _current = None
    _loaded.append(key)
    os.environ[ENV_VAR] = os.pathsep.join(_loaded)
    log.debug(f"plugin '{spec}' loaded")


def _import_file(path: Path) -> None:
    name = f"mmbench_plugin_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise


def load_env() -> None:
    """The specs a parent process loaded (``MMBENCH_PLUGINS``), in this process too."""
    for spec in filter(None, os.environ.get(ENV_VAR, "").split(os.pathsep)):
        load(spec)


def source_text(source: dict[str, str] | None) -> str:
    """``my-fusion 0.1.0``; empty for a built-in."""
    if not source:
        return ""
    return f"{source['package']} {source['version']}".strip()


def provenance(**names: str) -> dict[str, str]:
    """``{what: "package version"}`` for the names that are plugins, e.g.
    ``provenance(task="pendulum-av", model="gated")`` -> ``{"model": "my-fusion 0.1.0"}``."""
    out = {}
    for kind, name in names.items():
        reg = _registry(kind)
        if name in reg and reg.entry(name).source:
            out[kind] = source_text(reg.entry(name).source)
    return out


def not_found(name: str) -> str:
    """The one line for a name no registry holds: its plugin's failure, else the names."""
    failed = [m for kind in ADOPT if (m := failure_message(kind, name))]
    if failed:
        return failed[0]
    names = sorted({n for kind in ADOPT for n in _registry(kind).names()})
    return (f"'{name}' is not a registered task, model or corruption family; valid choices: "
            f"{', '.join(names)}")


def find(name: str) -> list[tuple[str, Any]]:
    """``(kind, entry)`` of every registry holding ``name``."""
    return [(kind, _registry(kind).entry(name)) for kind in ADOPT if name in _registry(kind)]


__all__ = ["ENV_VAR", "Corruption", "PluginError", "failure_message", "failures", "find",
           "load", "load_env", "load_group", "not_found", "provenance", "register", "source_text"]
