"""Plugin loading: entry points -> pluggy hooks -> :class:`~uncle_bench.core.registry.Registries`.

Loading order: the entry points of the ``uncle-bench`` distribution itself (the built-ins), then
every other distribution's entry points in the group ``uncle_bench``, one at a time, sorted by
distribution and entry-point name. Each plugin registers into a staging area first and is merged
only when all of its registrations are valid, so a plugin is kept whole or not at all:

* a plugin that fails to import, or whose hook raises, is recorded in ``failures`` with its
  distribution name and skipped;
* a plugin that registers a name another plugin already has is skipped the same way, and the name
  is marked as a *clash*: using it fails with one line naming both sources, every other name
  keeps working, and a third-party plugin never replaces a built-in;
* with ``strict=True`` the first of these raises :class:`PluginLoadError` (or
  :class:`DuplicateNameError`) instead.
"""

from __future__ import annotations

import importlib.metadata as importlib_metadata
import warnings
from typing import Any, Iterable

import pluggy

from uncle_bench.core import hookspecs
from uncle_bench.core.registry import (
    KINDS,
    DuplicateNameError,
    Failure,
    PluginError,
    PluginLoadError,
    PluginSource,
    Registries,
)

__all__ = [
    "PROJECT",
    "ENTRY_POINT_GROUP",
    "HARNESS_DISTRIBUTION",
    "hookimpl",
    "load_registry",
    "get_registry",
    "register_plugin",
]

PROJECT = "uncle_bench"
ENTRY_POINT_GROUP = "uncle_bench"
HARNESS_DISTRIBUTION = "uncle-bench"

hookimpl = pluggy.HookimplMarker(PROJECT)


def _source_of(ep: importlib_metadata.EntryPoint) -> PluginSource:
    dist = getattr(ep, "dist", None)
    name = dist.metadata["Name"] if dist is not None else "<unknown distribution>"
    version = dist.version if dist is not None else "?"
    return PluginSource(name, version, ep.name)


def _staged_registrations(plugin: Any, source: PluginSource, registry: Registries) -> list:
    """Call ``plugin``'s registration hooks; return its validated ``(kind, name, obj, desc)``."""
    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(plugin, name=f"{source.distribution}:{source.entry_point}")
    staged: list[tuple[str, str, Any, str]] = []
    for kind in KINDS:
        hook = getattr(pm.hook, f"uncle_bench_register_{kind}")

        def register(name, obj, description="", _kind=kind):
            registry[_kind].validate(name, obj, source)
            staged.append((_kind, name, list(obj) if _kind == "sequences" else obj, description))

        hook(register=register)
    seen: set[tuple[str, str]] = set()
    for kind, name, _obj, _desc in staged:
        if (kind, name) in seen:
            raise PluginError(f"{source} registered {kind} name {name!r} twice")
        seen.add((kind, name))
    return staged


def register_plugin(registry: Registries, plugin: Any, source: PluginSource) -> None:
    """Register one plugin object (a module or any object with hook implementations) into
    ``registry``, whole or not at all.

    :raises DuplicateNameError: it registers a name already taken (the clash is recorded first).
    :raises PluginError: a registration is invalid.
    """
    staged = _staged_registrations(plugin, source, registry)
    taken = [(kind, name) for kind, name, _o, _d in staged if name in registry[kind]]
    if taken:
        for kind, name in taken:
            registry[kind].mark_clash(name, source)
        kind, name = taken[0]
        first = registry[kind].entries[name].source
        raise DuplicateNameError(
            f"{registry[kind].singular} name {name!r} is registered twice: by {first} and by "
            f"{source}"
        )
    for kind, name, obj, desc in staged:
        registry[kind].add(name, obj, desc, source)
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


def _skip(registry: Registries, source: PluginSource, exc: BaseException) -> None:
    registry.failures.append(Failure(source, exc))
    warnings.warn(str(registry.failures[-1]), stacklevel=3)


def load_registry(
    *, strict: bool = False, extra_plugins: Iterable[tuple[Any, PluginSource]] = ()
) -> Registries:
    """Load the built-ins and every installed ``uncle_bench`` entry point into new registries.

    :param strict: raise on the first broken or clashing plugin instead of skipping it
        (:class:`PluginLoadError`, :class:`DuplicateNameError`).
    :param extra_plugins: ``(plugin_object, PluginSource)`` pairs registered after the entry
        points, for tests and programmatic use.
    :return: the :class:`~uncle_bench.core.registry.Registries`.
    """
    registry = Registries()
    candidates: list[tuple[Any, PluginSource]] = []
    for ep in _entry_points():
        source = _source_of(ep)
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken third-party plugin must not take the others down
            if strict:
                raise PluginLoadError(f"plugin {source} failed to import: {exc}") from exc
            _skip(registry, source, exc)
            continue
        candidates.append((plugin, source))
    candidates.extend(extra_plugins)
    for plugin, source in candidates:
        try:
            register_plugin(registry, plugin, source)
        except DuplicateNameError as exc:
            if strict:
                raise
            _skip(registry, source, exc)
        except Exception as exc:
            if strict:
                raise PluginLoadError(f"plugin {source} failed to register: {exc}") from exc
            _skip(registry, source, exc)
    return registry


_DEFAULT: Registries | None = None


def get_registry(refresh: bool = False) -> Registries:
    """The process-wide registries (loaded once; ``refresh=True`` reloads)."""
    global _DEFAULT
    if _DEFAULT is None or refresh:
        _DEFAULT = load_registry()
    return _DEFAULT
