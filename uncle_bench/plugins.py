"""Plugin loading and the registry of models, strategies, datasets and sequences.

Loading order: the entry points of the ``uncle-bench`` distribution itself (the built-ins), then
every other distribution's entry points in the group ``uncle_bench``, one at a time, sorted by
distribution and entry-point name. A plugin that fails to import or whose ``register`` hook raises
is recorded in :attr:`Registry.failures` with its distribution name and skipped; with
``strict=True`` it raises :class:`PluginLoadError` instead.
"""

from __future__ import annotations

import difflib
import importlib.metadata as importlib_metadata
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable

import pluggy

from uncle_bench import hookspecs

PROJECT = "uncle_bench"
ENTRY_POINT_GROUP = "uncle_bench"
HARNESS_DISTRIBUTION = "uncle-bench"

hookimpl = pluggy.HookimplMarker(PROJECT)

KINDS = ("models", "strategies", "datasets", "sequences", "commands")


class PluginError(Exception):
    """Base class of plugin errors."""


class PluginLoadError(PluginError):
    """A plugin could not be imported or its registration hook failed."""


class DuplicateNameError(PluginError):
    """Two plugins registered the same name of the same kind."""


class UnknownNameError(PluginError, KeyError):
    """A name that no plugin registered; the message suggests close matches."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


@dataclass(frozen=True)
class PluginSource:
    """Where a registration came from: distribution, its version, and the entry point."""

    distribution: str
    version: str
    entry_point: str

    def __str__(self) -> str:
        return f"{self.distribution} {self.version} (entry point {self.entry_point!r})"


@dataclass
class Entry:
    kind: str
    name: str
    obj: Any
    description: str
    source: PluginSource


@dataclass
class Failure:
    source: PluginSource
    error: BaseException

    def __str__(self) -> str:
        return f"plugin {self.source} failed: {type(self.error).__name__}: {self.error}"


@dataclass
class Registry:
    """Everything the loaded plugins registered, by kind and name."""

    entries: dict[str, dict[str, Entry]] = field(default_factory=lambda: {k: {} for k in KINDS})
    plugins: list[PluginSource] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)

    # -- lookup -------------------------------------------------------------------------------

    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def entry(self, kind: str, name: str) -> Entry:
        table = self.entries[kind]
        if name in table:
            return table[name]
        singular = kind[:-1] if kind != "strategies" else "strategy"  # noqa: E501
        close = difflib.get_close_matches(name, list(table), n=3, cutoff=0.5)
        hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        known = ", ".join(sorted(table)) or "(none registered)"
        raise UnknownNameError(f"unknown {singular} {name!r}.{hint} Known: {known}")

    def get(self, kind: str, name: str) -> Any:
        return self.entry(kind, name).obj

    def model(self, name: str):
        return self.get("models", name)

    def strategy(self, name: str):
        return self.get("strategies", name)

    def dataset(self, name: str):
        return self.get("datasets", name)

    def sequence(self, name: str) -> list[str]:
        return list(self.get("sequences", name))

    def registered_by(self, source: PluginSource) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for kind in KINDS:
            names = sorted(n for n, e in self.entries[kind].items() if e.source == source)
            if names:
                out[kind] = names
        return out

    # -- registration -------------------------------------------------------------------------

    def _add(self, kind: str, name: str, obj: Any, description: str, source: PluginSource) -> None:
        if not isinstance(name, str) or not name:
            raise PluginError(f"{source}: registered a {kind} entry with an invalid name {name!r}")
        existing = self.entries[kind].get(name)
        if existing is not None:
            raise DuplicateNameError(
                f"{kind[:-1] if kind != 'strategies' else 'strategy'} name {name!r} is registered "
                f"twice: by {existing.source} and by {source}"
            )
        self.entries[kind][name] = Entry(kind, name, obj, description, source)


def _source_of(ep: importlib_metadata.EntryPoint) -> PluginSource:
    dist = getattr(ep, "dist", None)
    name = dist.metadata["Name"] if dist is not None else "<unknown distribution>"
    version = dist.version if dist is not None else "?"
    return PluginSource(name, version, ep.name)


def _validate(kind: str, name: str, obj: Any, source: PluginSource) -> None:
    from uncle_bench.interfaces import CLStrategy, DatasetAdapter

    if kind in ("models", "commands") and not callable(obj):
        raise PluginError(f"{source}: {kind[:-1]} {name!r} must be registered with a callable")
    if kind == "strategies" and not (isinstance(obj, type) and issubclass(obj, CLStrategy)):
        raise PluginError(f"{source}: strategy {name!r} must be a CLStrategy subclass, got {obj!r}")
    if kind == "datasets" and not (isinstance(obj, type) and issubclass(obj, DatasetAdapter)):
        raise PluginError(
            f"{source}: dataset {name!r} must be a DatasetAdapter subclass, got {obj!r}"
        )
    if kind == "sequences":
        if isinstance(obj, str) or not all(isinstance(d, str) for d in obj) or len(list(obj)) < 2:
            raise PluginError(
                f"{source}: sequence {name!r} must be a list of at least two dataset names"
            )


def _register_plugin(registry: Registry, plugin: Any, source: PluginSource) -> None:
    """Call one plugin's registration hooks into a staging registry, then merge atomically."""
    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(plugin, name=f"{source.distribution}:{source.entry_point}")
    staged: list[tuple[str, str, Any, str]] = []
    for kind in KINDS:
        hook = getattr(pm.hook, f"uncle_bench_register_{kind}")

        def register(name, obj, description="", _kind=kind):
            _validate(_kind, name, obj, source)
            staged.append((_kind, name, list(obj) if _kind == "sequences" else obj, description))

        hook(register=register)
    # merge: check every name first so a failing plugin leaves no partial registrations
    seen: set[tuple[str, str]] = set()
    for kind, name, _obj, _d in staged:
        if (kind, name) in seen:
            raise DuplicateNameError(f"{source} registered {kind} name {name!r} twice")
        seen.add((kind, name))
        existing = registry.entries[kind].get(name)
        if existing is not None:
            registry._add(kind, name, None, "", source)  # raises DuplicateNameError
    for kind, name, obj, desc in staged:
        registry._add(kind, name, obj, desc, source)
    registry.plugins.append(source)


def _entry_points() -> list[importlib_metadata.EntryPoint]:
    eps = list(importlib_metadata.entry_points(group=ENTRY_POINT_GROUP))
    unique: dict[tuple[str, str, str], importlib_metadata.EntryPoint] = {}
    for ep in eps:  # the same distribution can be visible twice on sys.path
        src = _source_of(ep)
        unique.setdefault((src.distribution, ep.name, ep.value), ep)

    def order(ep):
        src = _source_of(ep)
        return (src.distribution != HARNESS_DISTRIBUTION, src.distribution, ep.name)

    return sorted(unique.values(), key=order)


def load_registry(
    *, strict: bool = False, extra_plugins: Iterable[tuple[Any, PluginSource]] = ()
) -> Registry:
    """Load the built-ins and every installed ``uncle_bench`` entry point into a new Registry.

    :param strict: raise on the first broken plugin or duplicate name instead of skipping it.
    :param extra_plugins: ``(plugin_object, PluginSource)`` pairs registered after the entry
        points (for tests and for programmatic use).
    """
    registry = Registry()
    candidates: list[tuple[Any, PluginSource]] = []
    for ep in _entry_points():
        source = _source_of(ep)
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken third-party plugin must not take the others down
            if strict:
                raise PluginLoadError(f"plugin {source} failed to import: {exc}") from exc
            registry.failures.append(Failure(source, exc))
            warnings.warn(str(registry.failures[-1]), stacklevel=2)
            continue
        candidates.append((plugin, source))
    candidates.extend(extra_plugins)
    for plugin, source in candidates:
        try:
            _register_plugin(registry, plugin, source)
        except DuplicateNameError:
            raise  # always an error: which of the two was meant cannot be guessed
        except Exception as exc:
            if strict:
                raise PluginLoadError(f"plugin {source} failed to register: {exc}") from exc
            registry.failures.append(Failure(source, exc))
            warnings.warn(str(registry.failures[-1]), stacklevel=2)
    return registry


_DEFAULT: Registry | None = None


def get_registry(refresh: bool = False) -> Registry:
    """The process-wide registry (loaded once; ``refresh=True`` reloads)."""
    global _DEFAULT
    if _DEFAULT is None or refresh:
        _DEFAULT = load_registry()
    return _DEFAULT
