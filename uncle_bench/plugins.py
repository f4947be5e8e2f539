"""Plugin loading under its original import path (kept for code written against it).

New code imports :func:`load_registry`, :func:`get_registry` and :data:`hookimpl` from
:mod:`uncle_bench.api`; the loader is :mod:`uncle_bench.core.loader`, the registries
:mod:`uncle_bench.core.registry`.
"""

from uncle_bench.core.loader import (  # noqa: F401
    ENTRY_POINT_GROUP,
    HARNESS_DISTRIBUTION,
    PROJECT,
    get_registry,
    hookimpl,
    load_registry,
    register_plugin,
)
from uncle_bench.core.registry import (  # noqa: F401
    KINDS,
    DuplicateNameError,
    Entry,
    Failure,
    PluginError,
    PluginLoadError,
    PluginSource,
    Registries,
    UnknownNameError,
)

#: the old name of :class:`~uncle_bench.core.registry.Registries` (all kinds together)
Registry = Registries
