"""Hook specifications of uncle-bench (pluggy project name ``uncle_bench``).

A plugin is any module or object with functions decorated by ``uncle_bench.hookimpl`` whose names
match the specs below. Built-ins and third-party packages are found the same way: through the
entry-point group ``uncle_bench`` of their distribution::

    [project.entry-points.uncle_bench]
    mymethod = "mymethod.plugin"

Every hook is a *registration* hook: it receives a ``register`` callback and calls it once per
thing it provides. ``register(name, obj, description="")`` records ``obj`` under ``name`` with the
plugin's distribution as its source. A name a built-in already has stays the built-in's (the
plugin's registration of it is dropped with a warning naming the distribution); a name two
third-party plugins register is an error, naming both, where it is used.
"""

from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("uncle_bench")


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------


@hookspec
def uncle_bench_register_models(register):
    """Register depth-completion models.

    :param register: ``register(name: str, factory, description: str = "")``. ``factory`` is
        called as ``factory(setting, **options)`` with ``setting`` ``"indoor"`` or ``"outdoor"``
        (taken from the first dataset of the sequence) and the ``model.options`` mapping of the run
        configuration; it returns a :class:`uncle_bench.api.DepthModel` whose
        ``forward_depth`` maps images ``(N,3,H,W)`` in [0,1], sparse depth and validity
        ``(N,1,H,W)`` in metres, intrinsics ``(N,3,3)`` to depth ``(N,1,H,W)`` in metres.
    :return: ignored.
    """


# --------------------------------------------------------------------------------------------
# Continual-learning strategies
# --------------------------------------------------------------------------------------------


@hookspec
def uncle_bench_register_strategies(register):
    """Register continual-learning strategies.

    :param register: ``register(name: str, strategy_class, description: str = "")``.
        ``strategy_class`` is a subclass of :class:`uncle_bench.api.CLStrategy`; its
        ``Params`` pydantic model validates the ``strategy.params`` of the run configuration, and it
        is instantiated as ``strategy_class(params)``.
    :return: ignored.
    """


# --------------------------------------------------------------------------------------------
# Datasets and sequences
# --------------------------------------------------------------------------------------------


@hookspec
def uncle_bench_register_datasets(register):
    """Register dataset adapters.

    :param register: ``register(name: str, adapter_class, description: str = "")``.
        ``adapter_class`` is a subclass of :class:`uncle_bench.api.DatasetAdapter` with
        ``setting`` and ``protocol`` set; it is instantiated as ``adapter_class(root, options)``
        where ``root`` is the data root of the run configuration for that dataset (or ``None``) and
        ``options`` its options mapping.
    :return: ignored.
    """


@hookspec
def uncle_bench_register_sequences(register):
    """Register training sequences D_1 -> ... -> D_N.

    :param register: ``register(name: str, datasets: list[str], description: str = "")``, with
        ``datasets`` the registered dataset names in training order (at least two).
    :return: ignored.
    """


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


@hookspec
def uncle_bench_register_commands(register):
    """Register extra ``uncle-bench`` sub-commands (e.g. a model's checkpoint importer).

    :param register: ``register(name: str, function, description: str = "")``. ``function`` is a
        plain function whose parameters are typer arguments/options; it becomes
        ``uncle-bench <name>``. A name that is a harness command, or a function typer cannot
        build as a command, is refused with a warning naming the plugin.
    :return: ignored.
    """
