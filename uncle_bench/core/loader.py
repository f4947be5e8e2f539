"""Plugin loading: entry points -> pluggy hooks -> :class:`~uncle_bench.core.registry.Registries`.

Loading order: the entry points of the ``uncle-bench`` distribution itself (the built-ins), then
every other distribution's entry points in the group ``uncle_bench``, one at a time, sorted by
distribution and entry-point name. Each plugin registers into a staging area first and is merged
only when all of its registrations are valid, so a broken plugin leaves nothing behind:

* a plugin that fails to import, or whose hook raises or registers something invalid, is
  recorded in ``failures`` with its distribution name and skipped;
* a name a built-in already has stays the built-in's: the third-party registration of it is
  dropped (recorded in ``dropped``) and the rest of that plugin is kept;
* a name two third-party plugins register is a *clash*: using it fails with one line naming
  both sources, while every other name of both plugins keeps working;
* each of these is reported as one :class:`~uncle_bench.core.registry.PluginWarning` naming the
  distribution; with ``strict=True`` the first of them raises :class:`PluginLoadError` (or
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
    PluginWarning,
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
    "is_builtin",
]

PROJECT = "uncle_bench"
#: the entry-point group a plugin distribution registers in
#: (``[project.entry-points.uncle_bench]`` of its pyproject.toml)
ENTRY_POINT_GROUP = "uncle_bench"
HARNESS_DISTRIBUTION = "uncle-bench"

#: the decorator of a plugin's registration hooks
#: (``@hookimpl`` over ``def uncle_bench_register_strategies(register)``)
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
            if not isinstance(description, str):
                raise PluginError(f"{source}: the description of {registry[_kind].singular} "
                                  f"{name!r} must be a string, got {description!r}")
            staged.append((_kind, name, list(obj) if _kind == "sequences" else obj, description))

        hook(register=register)
    seen: set[tuple[str, str]] = set()
    for kind, name, _obj, _desc in staged:
        if (kind, name) in seen:
            raise PluginError(f"{source} registered {kind} name {name!r} twice")
        seen.add((kind, name))
    return staged


def is_builtin(source: PluginSource) -> bool:
    """Whether ``source`` is one of the harness's own entry points."""
    return source.distribution == HARNESS_DISTRIBUTION


#: why a third-party name a built-in has is dropped (formatted with the built-in's source)
_SHADOWED = "which {0.distribution}'s built-in already has; the built-in is used"


def register_plugin(registry: Registries, plugin: Any, source: PluginSource, *,
                    strict: bool = False) -> list[str]:
    """Register one plugin object (a module or any object with hook implementations) into
    ``registry``. A name a built-in has stays the built-in's; a name another third-party plugin
    has becomes a clash (see the module docstring).

    :return: one message per dropped or clashing name, naming the distributions.
    :raises DuplicateNameError: with ``strict``, a name is already taken (nothing is merged).
    :raises PluginError: a registration is invalid (nothing is merged).
    """
    staged = _staged_registrations(plugin, source, registry)
    if strict:
        for kind, name, _obj, _desc in staged:
            if name in registry[kind]:
                first = registry[kind].entries[name].source
                raise DuplicateNameError(f"{registry[kind].singular} name {name!r} is registered "
                                         f"twice: by {first} and by {source}")
    notes: list[str] = []
    for kind, name, obj, desc in staged:
        kind_registry = registry[kind]
        existing = kind_registry.entries.get(name)
        if existing is None:
            kind_registry.add(name, obj, desc, source)
        elif is_builtin(existing.source) and not is_builtin(source):
            notes.append(str(registry.drop(kind, name, source, _SHADOWED.format(existing.source))))
        elif is_builtin(source) and not is_builtin(existing.source):
            for dropped in kind_registry.replace(name, obj, desc, source):
                notes.append(str(registry.drop(kind, name, dropped, _SHADOWED.format(source))))
        else:
            kind_registry.mark_clash(name, source)
            notes.append(kind_registry.clash_message(name))
    registry.plugins.append(source)
    return notes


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


def _warn(message: str) -> None:
    warnings.warn(message, PluginWarning, stacklevel=3)


def _skip(registry: Registries, source: PluginSource, exc: BaseException) -> None:
    registry.failures.append(Failure(source, exc))
    _warn(str(registry.failures[-1]))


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
        except (Exception, SystemExit) as exc:  # a broken plugin must not take the others down
            if strict:
                raise PluginLoadError(f"plugin {source} failed to import: {exc}") from exc
            _skip(registry, source, exc)
            continue
        candidates.append((plugin, source))
    candidates.extend(extra_plugins)
    for plugin, source in candidates:
        try:
            notes = register_plugin(registry, plugin, source, strict=strict)
        except (Exception, SystemExit) as exc:
            if strict and isinstance(exc, DuplicateNameError):
                raise
            if strict:
                raise PluginLoadError(f"plugin {source} failed to register: {exc}") from exc
            _skip(registry, source, exc)
            continue
        for note in notes:
            _warn(note)
    return registry


_DEFAULT: Registries | None = None


def get_registry(refresh: bool = False) -> Registries:
    """The process-wide registries (loaded once; ``refresh=True`` reloads)."""
    global _DEFAULT
    if _DEFAULT is None or refresh:
        _DEFAULT = load_registry()
    return _DEFAULT
