"""Named registries: the one place each pluggable concept is listed.

A :class:`Registry` maps names to entries (task kinds, policy classes, environments, experts,
cotraining strategies). An entry is registered once, either as an object or as a lazy
``"module:attribute"`` path, so that listing the names (``validate``, ``--help``, recipe
checks) never imports torch or Drake. Third-party packages add entries through the entry-point
group of the registry, e.g. in their ``pyproject.toml``::

    [project.entry-points."cotrainctl.policies"]
    my_policy = "my_package.policy:MyPolicy"

An unknown name is answered with the list of known ones.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from importlib import metadata
from typing import Generic, TypeVar

from cotrainctl.errors import UsageError

T = TypeVar("T")


def load_path(path: str) -> object:
    """The attribute a ``"module:attribute"`` path names (``module.sub:Class.attr`` allowed)."""
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"expected 'module:attribute', got {path!r}")
    target: object = importlib.import_module(module_name)
    for part in attr.split("."):
        target = getattr(target, part)
    return target


class Registry(Generic[T]):
    """Names → entries of one concept (``what``), extensible through an entry-point ``group``.

    ``adapt`` turns a loaded object into the entry (e.g. a class into an instance); it runs
    once per name.
    """

    def __init__(self, what: str, group: str, builtins: dict[str, str | T] | None = None,
                 adapt: Callable[[object], T] | None = None) -> None:
        self.what = what
        self.group = group
        self._sources: dict[str, str | T] = dict(builtins or {})
        self._loaded: dict[str, T] = {}
        self._adapt = adapt
        self._entry_points: dict[str, metadata.EntryPoint] | None = None

    # -- registration ------------------------------------------------------------------------
    def register(self, name: str, entry: str | T, *, replace: bool = False) -> None:
        """Add ``entry`` (an object or a ``"module:attribute"`` path) under ``name``."""
        if not replace and name in self._sources:
            raise ValueError(f"{self.what} '{name}' is already registered")
        self._sources[name] = entry
        self._loaded.pop(name, None)

    def source(self, name: str) -> str | T | None:
        """What ``name`` was registered as (an object or a ``"module:attribute"`` path); None
        for an entry point or an unknown name."""
        return self._sources.get(name)

    def unregister(self, name: str) -> None:
        self._sources.pop(name, None)
        self._loaded.pop(name, None)

    def _plugins(self) -> dict[str, metadata.EntryPoint]:
        if self._entry_points is None:
            self._entry_points = {ep.name: ep for ep in metadata.entry_points(group=self.group)}
        return self._entry_points

    def refresh(self) -> None:
        """Forget the cached entry points (after installing a package at run time)."""
        self._entry_points = None

    # -- look-up -----------------------------------------------------------------------------
    def names(self) -> list[str]:
        """Every known name, without importing any entry."""
        return sorted({*self._sources, *self._plugins()})

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._sources or name in self._plugins())

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def unknown(self, name: object) -> str:
        """The message for an unknown ``name``: what it is and the known names."""
        return f"unknown {self.what} {name!r}; known: {', '.join(self.names()) or '(none)'}"

    def check(self, name: str) -> str:
        """``name`` if known, else ``ValueError`` listing the known names (for validators)."""
        if name not in self:
            raise ValueError(self.unknown(name))
        return name

    def get(self, name: str) -> T:
        """The entry ``name``; :class:`UsageError` listing the known names when it is unknown."""
        if name in self._loaded:
            return self._loaded[name]
        if name in self._sources:
            source = self._sources[name]
            obj: object = load_path(source) if isinstance(source, str) else source
        elif name in self._plugins():
            try:
                obj = self._plugins()[name].load()
            except Exception as exc:  # a broken third-party package: say which, do not crash
                raise UsageError(f"{self.what} '{name}' (entry point of group '{self.group}') "
                                 f"cannot be loaded: {type(exc).__name__}: {exc}") from None
        else:
            raise UsageError(self.unknown(name))
        entry = self._adapt(obj) if self._adapt is not None else obj
        self._loaded[name] = entry  # type: ignore[assignment]
        return entry  # type: ignore[return-value]
