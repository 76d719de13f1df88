"""One small registry type shared by tasks, corruptions and models.

Unknown names raise ``UnknownName`` listing the known ones, which the CLI turns into a
one-line error with exit code 2.

The three registries of what can be run also hold third-party entries (``mmbench.plugins``):
the first question asked of one (a name, the list, membership) loads the plugins of its
entry-point group, once, so ``import mmbench`` reads no package metadata and a broken
plugin never stops a built-in from registering. Registering never loads plugins.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

T = TypeVar("T")

#: the entry-point group a registry's plugins are declared in, by the registry's kind
PLUGIN_GROUPS = {"task": "mmbench.tasks", "model": "mmbench.models",
                 "corruption": "mmbench.corruptions"}


class UnknownName(KeyError):
    """A name that is not in a registry; the message lists the valid choices (or, for a
    plugin that failed to load, names the plugin and its error)."""

    def __init__(self, kind: str, name: str, known: list[str], message: str | None = None):
        self.kind, self.name, self.known = kind, name, known
        super().__init__(message or f"unknown {kind} '{name}'; valid choices: "
                         f"{', '.join(known)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


@dataclass
class Entry(Generic[T]):
    name: str
    obj: T
    description: str
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def source(self) -> dict[str, str] | None:
        """Where a plugin entry came from (``{"package", "version"}``); None: built in."""
        return self.meta.get("source")


class PluginLoader:
    """What a registry asks of the plugin machinery, installed from above
    (``mmbench/__init__.py`` installs ``mmbench.plugins``), so that this module, which the
    registries of models, tasks and families import, imports none of them."""

    def load_group(self, registry: Registry) -> None:  # noqa: B027 - none installed: no plugins
        pass

    def failure_message(self, kind: str, name: str) -> str | None:
        return None


class Registry(Generic[T]):
    #: the plugin machinery (``PluginLoader``); the package installs the real one
    plugins: PluginLoader = PluginLoader()

    def __init__(self, kind: str):
        self.kind = kind
        self.group = PLUGIN_GROUPS.get(kind)
        self._entries: dict[str, Entry[T]] = {}
        self._plugins_loaded = self.group is None

    def _load_plugins(self) -> None:
        if not self._plugins_loaded:
            self._plugins_loaded = True  # first: a plugin may ask this registry while loading
            Registry.plugins.load_group(self)

    def register(self, name: str, obj: T, description: str, **meta: Any) -> T:
        if name in self._entries:
            raise ValueError(f"{self.kind} '{name}' registered twice")
        self._entries[name] = Entry(name, obj, description, meta)
        return obj

    def add(self, name: str, description: str, **meta: Any) -> Callable[[T], T]:
        """Decorator form of ``register``."""

        def deco(obj: T) -> T:
            return self.register(name, obj, description, **meta)

        return deco

    def entry(self, name: str) -> Entry[T]:
        self._load_plugins()
        if name not in self._entries:
            raise UnknownName(self.kind, name, self.names(),
                              Registry.plugins.failure_message(self.kind, name))
        return self._entries[name]

    def peek(self, name: str) -> Entry[T] | None:
        """The entry ``name`` if registered so far, without loading plugins."""
        return self._entries.get(name)

    def get(self, name: str) -> T:
        return self.entry(name).obj

    def names(self) -> list[str]:
        self._load_plugins()
        return sorted(self._entries)

    def builtin(self) -> Iterator[Entry[T]]:
        """The entries registered so far, without loading plugins (what importing the
        package registers, e.g. its Gymnasium ids)."""
        return iter(list(self._entries.values()))

    def __contains__(self, name: object) -> bool:
        self._load_plugins()
        return name in self._entries

    def __iter__(self) -> Iterator[Entry[T]]:
        return iter(self._entries[n] for n in self.names())
