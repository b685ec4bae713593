"""Named things of one kind, looked up by name: methods, backbones, presets, datasets, weathers, sensors,
label maps, studies and tables each have one :class:`Registry` (timm's model registry and Pointcept's
registries are the models).

A registry is filled where its things are defined, by ``REGISTRY.register(thing)`` or as a class
decorator, and read by name with :meth:`Registry.get`, whose error names every valid choice. Iteration
follows registration order, which is the order tables and listings print.

Registries with :attr:`Registry.plugins` set also hold what plug-ins register: before the first look-up
they import every module of the ``stfbench.plugins`` entry-point group (the repository's ``methods/``
folder, installed as ``stfbench_methods``, is one) and every module named in ``$STFBENCH_PLUGINS``
(comma-separated module names or ``.py`` paths: a method in one file of a user's own). So the core never
imports a plug-in by name, and a plug-in imports only the core.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, Generic, TypeVar

from .errors import StfbenchError

T = TypeVar("T")
ENTRY_POINTS = "stfbench.plugins"
ENV = "STFBENCH_PLUGINS"
_REQUIRED = object()


class Registry(Generic[T]):
    """``kind`` names what it holds in messages ("method", "backbone"); ``key`` reads a thing's name (its
    ``name`` attribute by default)."""

    def __init__(
        self, kind: str, key: Callable[[T], str] = lambda thing: thing.name, plugins: bool = False,
        check: Callable[[T], None] | None = None,
    ):  # fmt: skip
        self.kind = kind
        self.key = key
        self.plugins = plugins
        self.check = check  # raises StfbenchError for a thing that cannot be registered
        self._things: dict[str, T] = {}

    @classmethod
    def of(cls, kind: str, things: Iterable[T], **options: Any) -> Registry[T]:
        """A registry holding ``things``, in their order (``options`` as for the constructor)."""
        registry = cls(kind, **options)
        for thing in things:
            registry.register(thing)
        return registry

    def register(self, thing: T, name: str | None = None) -> T:
        """Add ``thing`` under ``name`` (default: its key); a second thing of one name is an error. Returns
        ``thing``, so it works as a class decorator."""
        if self.check is not None:
            self.check(thing)
        name = self.key(thing) if name is None else name
        if name in self._things and self._things[name] is not thing:
            raise StfbenchError(
                f"{self.kind} {name!r} is registered twice ({_origin(self._things[name])}, {_origin(thing)})"
            )
        self._things[name] = thing
        return thing

    def get(self, name: str, default: Any = _REQUIRED) -> T:
        """The thing called ``name``; an unknown name is an error listing the valid ones (or ``default``,
        where one is given, as ``dict.get``)."""
        things = self._all()
        if name not in things:
            if default is not _REQUIRED:
                return default
            raise StfbenchError(f"unknown {self.kind} {name!r}; valid: {', '.join(things)}")
        return things[name]

    def __getitem__(self, name: str) -> T:
        return self.get(name)

    def __setitem__(self, name: str, thing: T) -> None:
        """Replace or add an entry under ``name`` (tests: ``monkeypatch.setitem``); use :meth:`register`."""
        self._all()[name] = thing

    def __delitem__(self, name: str) -> None:
        del self._all()[name]

    def names(self) -> list[str]:
        return list(self._all())

    def items(self) -> list[tuple[str, T]]:
        return list(self._all().items())

    def values(self) -> list[T]:
        return list(self._all().values())

    def __contains__(self, name: object) -> bool:
        return name in self._all()

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._all())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._things)})"

    def _all(self) -> dict[str, T]:
        if self.plugins:
            load_plugins()
        return self._things


def _origin(thing: Any) -> str:
    return getattr(thing, "__module__", None) or type(thing).__name__


_loaded: set[str] = set()


def load_plugins() -> None:
    """Import the plug-in modules (module docstring) once each; a broken plug-in is an error naming it."""
    names = [ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINTS)]
    names += [n.strip() for n in os.environ.get(ENV, "").split(",") if n.strip()]
    for name in names:
        if name in _loaded:
            continue
        _loaded.add(name)
        try:
            if name.endswith(".py"):
                _import_file(Path(name))
            elif "/" in name or os.sep in name:
                raise StfbenchError(f"{ENV}: {name} is a path but not a .py file; name a module (importable "
                                    "from PYTHONPATH) or a plug-in's .py file")  # fmt: skip
            else:
                importlib.import_module(name)
        except StfbenchError:
            _loaded.discard(name)
            raise
        except Exception as err:  # a plug-in's own bug: say which plug-in, not a bare traceback
            _loaded.discard(name)
            raise StfbenchError(f"plug-in {name} (from {ENV} or the {ENTRY_POINTS} entry points) failed to "
                                f"import: {type(err).__name__}: {err}") from err  # fmt: skip


def _import_file(path: Path) -> None:
    if not path.is_file():
        raise StfbenchError(f"{ENV}: {path} is not a file")
    module = f"stfbench_plugin_{path.stem}"
    spec = importlib.util.spec_from_file_location(module, path)
    assert spec is not None and spec.loader is not None
    sys.modules[module] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sys.modules[module])
