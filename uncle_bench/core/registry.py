"""Typed registries: one :class:`Registry` per kind of plugin, collected in :class:`Registries`.

A :class:`Registry` ``[T]`` knows its kind's name, checks what is registered (a base class, a
callable, a list of names), answers an unknown name with close matches ("did you mean") and
records a name that two third-party plugins register as a *clash*: the name then fails on use
with one line naming both sources, while every other name keeps working. A registration that is
not used (a third-party name a built-in already has) is recorded as :class:`Dropped`. A new kind
of plugin is one entry in :data:`KIND_SPECS`.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Generic, Iterator, TypeVar

from uncle_bench.core.interfaces import CLStrategy, DatasetAdapter

__all__ = [
    "PluginError",
    "PluginLoadError",
    "PluginWarning",
    "DuplicateNameError",
    "UnknownNameError",
    "PluginSource",
    "Entry",
    "Failure",
    "Dropped",
    "Registry",
    "Registries",
    "KIND_SPECS",
    "KINDS",
    "did_you_mean",
]

T = TypeVar("T")


class PluginError(Exception):
    """Base class of plugin errors."""


class PluginLoadError(PluginError):
    """A plugin could not be imported or its registration hook failed."""


class PluginWarning(UserWarning):
    """A plugin was skipped, or one of its names dropped or left unusable; the message names the
    distribution (the command line prints it as one ``warning:`` line)."""


class DuplicateNameError(PluginError):
    """Two plugins registered the same name of the same kind."""


class UnknownNameError(PluginError, KeyError):
    """A name that no plugin registered; the message suggests close matches."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


def canonical_distribution(name: str) -> str:
    """A distribution name as pip compares them (PEP 503: runs of ``-``, ``_``, ``.`` are one
    ``-``, case does not matter): ``Uncle_Bench.MAS`` -> ``uncle-bench-mas``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def did_you_mean(name: str, choices: Iterator[str] | list[str], n: int = 3) -> str:
    """``" Did you mean 'a', 'b'?"`` for the close matches of ``name`` in ``choices``, or ``""``.
    Case does not count against a match (``'SI'`` finds ``'si'``; an exact match of another case
    comes first)."""
    choices = list(choices)
    by_lower: dict[str, list[str]] = {}
    for choice in choices:
        by_lower.setdefault(choice.lower(), []).append(choice)
    same = by_lower.get(name.lower(), [])
    close = difflib.get_close_matches(name.lower(), list(by_lower), n=n, cutoff=0.5)
    ordered = same + [c for low in close for c in by_lower[low] if c not in same]
    ordered = ordered[:n]
    return f" Did you mean {', '.join(repr(c) for c in ordered)}?" if ordered else ""


@dataclass(frozen=True)
class PluginSource:
    """Where a registration came from: distribution, its version, and the entry point."""

    distribution: str
    version: str
    entry_point: str

    def __str__(self) -> str:
        return f"{self.distribution} {self.version} (entry point {self.entry_point!r})"


@dataclass
class Entry(Generic[T]):
    kind: str
    name: str
    obj: T
    description: str
    source: PluginSource


@dataclass
class Failure:
    """A plugin that was skipped: it failed to import or register, or clashed with another."""

    source: PluginSource
    error: BaseException

    def __str__(self) -> str:
        return f"plugin {self.source} failed: {type(self.error).__name__}: {self.error}"


@dataclass(frozen=True)
class Dropped:
    """A registration that is not used, while the rest of its plugin is: a third-party name a
    built-in already has, or a plugin command the command line refuses."""

    kind: str
    name: str
    source: PluginSource
    #: why, as the end of "plugin P registers strategy 'x', ..."
    reason: str

    def __str__(self) -> str:
        singular = KIND_SPECS[self.kind][0]
        return (f"plugin {self.source.distribution} {self.source.version} registers {singular} "
                f"{self.name!r}, {self.reason}")


@dataclass
class Registry(Generic[T]):
    """The registered objects of one kind, by name.

    :param kind: plural name (``"strategies"``), as in ``uncle-bench ls KIND``.
    :param singular: for messages (``"strategy"``).
    :param check: ``check(obj) -> None | str``; a string is the reason ``obj`` is refused.
    """

    kind: str
    singular: str
    check: Callable[[Any], str | None] = lambda obj: None
    entries: dict[str, Entry[T]] = field(default_factory=dict)
    #: name -> every source that registered it, when more than one did
    clashes: dict[str, list[PluginSource]] = field(default_factory=dict)

    def names(self) -> list[str]:
        return sorted(self.entries)

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.entries)

    def clash_message(self, name: str) -> str:
        """One line naming every source of the clashing ``name``."""
        sources = self.clashes[name]
        others = " and by ".join(str(s) for s in sources[1:])
        return (f"{self.singular} name {name!r} is registered twice: by {sources[0]} and by "
                f"{others}; uninstall one of them")

    def entry(self, name: str) -> Entry[T]:
        if name in self.clashes:
            raise DuplicateNameError(self.clash_message(name))
        if name in self.entries:
            return self.entries[name]
        known = ", ".join(self.names()) or "(none registered)"
        raise UnknownNameError(
            f"unknown {self.singular} {name!r}.{did_you_mean(name, self.entries)} Known: {known}"
        )

    def get(self, name: str) -> T:
        return self.entry(name).obj

    def validate(self, name: Any, obj: Any, source: PluginSource) -> None:
        if not isinstance(name, str) or not name:
            raise PluginError(f"{source}: registered a {self.singular} with an invalid name {name!r}")
        problem = self.check(obj)
        if problem:
            raise PluginError(f"{source}: {self.singular} {name!r} {problem}, got {obj!r}")

    def add(self, name: str, obj: T, description: str, source: PluginSource) -> None:
        """Add one entry; a name already taken raises :class:`DuplicateNameError`."""
        self.validate(name, obj, source)
        existing = self.entries.get(name)
        if existing is not None:
            raise DuplicateNameError(
                f"{self.singular} name {name!r} is registered twice: by {existing.source} and by "
                f"{source}"
            )
        self.entries[name] = Entry(self.kind, name, obj, description, source)

    def mark_clash(self, name: str, source: PluginSource) -> None:
        """Record that ``source`` also registers ``name``; the name then fails on use."""
        first = self.entries[name].source
        self.clashes.setdefault(name, [first]).append(source)

    def replace(self, name: str, obj: T, description: str, source: PluginSource) -> list[PluginSource]:
        """Put ``obj`` under ``name`` in place of what is there; return the sources it replaced
        (the entry's and those of a clash on the name, which is then usable again)."""
        self.validate(name, obj, source)
        replaced = self.clashes.pop(name, None) or [self.entries[name].source]
        self.entries[name] = Entry(self.kind, name, obj, description, source)
        return replaced


def _subclass_of(base: type) -> Callable[[Any], str | None]:
    def check(obj: Any) -> str | None:
        if isinstance(obj, type) and issubclass(obj, base):
            return None
        return f"must be a {base.__name__} subclass"

    return check


def _callable(obj: Any) -> str | None:
    return None if callable(obj) else "must be registered with a callable"


def _dataset_names(obj: Any) -> str | None:
    if isinstance(obj, str) or not isinstance(obj, (list, tuple)):
        return "must be a list of at least two dataset names"
    if len(obj) < 2 or not all(isinstance(d, str) for d in obj):
        return "must be a list of at least two dataset names"
    return None


#: kind -> (singular, check): every kind of plugin the hooks register
KIND_SPECS: dict[str, tuple[str, Callable[[Any], str | None]]] = {
    "models": ("model", _callable),
    "strategies": ("strategy", _subclass_of(CLStrategy)),
    "datasets": ("dataset", _subclass_of(DatasetAdapter)),
    "sequences": ("sequence", _dataset_names),
    "commands": ("command", _callable),
}
KINDS = tuple(KIND_SPECS)


@dataclass
class Registries:
    """Every kind's :class:`Registry`, the loaded plugins and the skipped ones.

    ``registries.strategies`` (or ``registries["strategies"]``) is one kind's registry;
    :meth:`model`, :meth:`strategy`, :meth:`dataset` and :meth:`sequence` look a name up.
    """

    kinds: dict[str, Registry] = field(
        default_factory=lambda: {k: Registry(k, s, c) for k, (s, c) in KIND_SPECS.items()}
    )
    plugins: list[PluginSource] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)
    #: registrations that are not used (their plugins' other names are)
    dropped: list[Dropped] = field(default_factory=list)

    def __getitem__(self, kind: str) -> Registry:
        if kind not in self.kinds:
            raise UnknownNameError(
                f"unknown kind {kind!r}.{did_you_mean(kind, self.kinds)} Known: {', '.join(self.kinds)}"
            )
        return self.kinds[kind]

    def __getattr__(self, kind: str) -> Registry:
        kinds = self.__dict__.get("kinds", {})
        if kind in kinds:
            return kinds[kind]
        raise AttributeError(kind)

    @property
    def entries(self) -> dict[str, dict[str, Entry]]:
        """kind -> name -> entry (read-only view)."""
        return {k: dict(r.entries) for k, r in self.kinds.items()}

    # -- lookup -------------------------------------------------------------------------------

    def names(self, kind: str) -> list[str]:
        return self[kind].names()

    def entry(self, kind: str, name: str) -> Entry:
        return self[kind].entry(name)

    def get(self, kind: str, name: str) -> Any:
        return self[kind].get(name)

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
        for kind, registry in self.kinds.items():
            names = sorted(n for n, e in registry.entries.items() if e.source == source)
            if names:
                out[kind] = names
        return out

    def drop(self, kind: str, name: str, source: PluginSource, reason: str) -> Dropped:
        """Record that ``source``'s registration of ``name`` is not used, removing its entry if
        it holds one; return the record (its ``str`` is the warning to give)."""
        entry = self[kind].entries.get(name)
        if entry is not None and entry.source == source:
            del self[kind].entries[name]
        self.dropped.append(Dropped(kind, name, source, reason))
        return self.dropped[-1]

    def clashes(self) -> list[tuple[str, str, list[PluginSource]]]:
        """``(kind, name, sources)`` for every name registered by more than one plugin."""
        return [
            (kind, name, sources)
            for kind, registry in self.kinds.items()
            for name, sources in sorted(registry.clashes.items())
        ]

    @classmethod
    def from_objects(
        cls, source: PluginSource | None = None, **kinds: dict[str, Any]
    ) -> "Registries":
        """A registry built in code, e.g. ``Registries.from_objects(strategies={"mine": Mine},
        datasets={...}, models={...}, sequences={...})`` (for tests and notebooks)."""
        source = source or PluginSource("<in code>", "0", "from_objects")
        out = cls()
        for kind, table in kinds.items():
            for name, obj in table.items():
                out[kind].add(name, list(obj) if kind == "sequences" else obj, "", source)
        out.plugins.append(source)
        return out
