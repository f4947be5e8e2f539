"""Every public name of the plugin API (``uncle_bench.api.__all__`` and
``uncle_bench.api.testing.__all__``) and every public method of the three interfaces has a
docstring that says something: plugin authors read them with ``help()`` and in their editors.

A class or function needs its own ``__doc__`` (a dataclass's generated ``Name(field, ...)`` does
not count); a constant or type alias needs a ``#:`` comment above its assignment (what Sphinx's
autodoc reads) in the module that defines it."""

from __future__ import annotations

import ast
import importlib
import inspect
from functools import lru_cache
from types import ModuleType

import pytest

import uncle_bench.api
import uncle_bench.api.testing
from uncle_bench.api import CLStrategy, DatasetAdapter, DepthModel

MODULES = (uncle_bench.api, uncle_bench.api.testing)
INTERFACES = (DepthModel, CLStrategy, DatasetAdapter)
MIN_WORDS = 3


def _says_something(doc: str | None, name: str) -> bool:
    text = (doc or "").strip()
    return len(text.split()) >= MIN_WORDS and not text.startswith(f"{name}(")


def _own_doc(obj) -> str | None:
    if inspect.isclass(obj):
        return obj.__dict__.get("__doc__")
    return getattr(obj, "__doc__", None)


@lru_cache(maxsize=None)
def _tree(module_name: str) -> tuple[ast.Module, tuple[str, ...]]:
    source = inspect.getsource(importlib.import_module(module_name))
    return ast.parse(source), tuple(source.splitlines())


def _defining_module(module: ModuleType, name: str) -> str:
    """The module ``module`` imports ``name`` from (``from X import name``), or ``module``."""
    tree, _ = _tree(module.__name__)
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and any(a.name == name for a in node.names):
            return _defining_module(importlib.import_module(node.module), name)
    return module.__name__


def _comment_doc(module_name: str, name: str) -> str | None:
    """The ``#:`` lines right above the top-level assignment of ``name``, or the string
    statement right after it; None when there is neither (or no such assignment)."""
    tree, lines = _tree(module_name)
    for i, node in enumerate(tree.body):
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, ast.AnnAssign) else []
        if not any(isinstance(t, ast.Name) and t.id == name for t in targets):
            continue
        comment, row = [], node.lineno - 2
        while row >= 0 and lines[row].lstrip().startswith("#:"):
            comment.insert(0, lines[row].lstrip()[2:].strip())
            row -= 1
        if comment:
            return " ".join(comment)
        after = tree.body[i + 1] if i + 1 < len(tree.body) else None
        if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) \
                and isinstance(after.value.value, str):
            return after.value.value
        return None
    return None


PUBLIC = [(m, name) for m in MODULES for name in m.__all__]


@pytest.mark.parametrize("module,name", PUBLIC, ids=[f"{m.__name__}.{n}" for m, n in PUBLIC])
def test_every_public_name_of_the_api_has_a_docstring(module, name):
    obj = getattr(module, name)
    if inspect.isclass(obj) or inspect.isroutine(obj):
        doc, where = _own_doc(obj), f"the docstring of {obj.__module__}.{obj.__qualname__}"
    else:
        home = _defining_module(module, name)
        doc, where = _comment_doc(home, name), f"a '#:' comment above {name} = ... in {home}"
    assert _says_something(doc, name), (
        f"{module.__name__}.{name} needs {where} (at least {MIN_WORDS} words), got {doc!r}")


def _public_methods(cls: type) -> list[tuple[str, object]]:
    """Methods and properties ``cls`` itself defines (not those of ``nn.Module`` or ``object``)."""
    found = []
    for name, value in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(value, property):
            found.append((name, value.fget))
        elif isinstance(value, (classmethod, staticmethod)):
            found.append((name, value.__func__))
        elif inspect.isfunction(value):
            found.append((name, value))
    return found


METHODS = [(cls, name, f) for cls in INTERFACES for name, f in _public_methods(cls)]


@pytest.mark.parametrize("cls,name,function", METHODS,
                         ids=[f"{c.__name__}.{n}" for c, n, _ in METHODS])
def test_every_public_method_of_the_interfaces_has_a_docstring(cls, name, function):
    assert _says_something(function.__doc__, name), (
        f"{cls.__name__}.{name} needs a docstring of at least {MIN_WORDS} words, got "
        f"{function.__doc__!r}")


def test_the_checks_find_the_docs_where_they_are_written():
    assert {"depth_parameters", "pose_parameters", "forward", "prediction_range"} <= {
        n for n, _ in _public_methods(DepthModel)}
    assert {"state_dict", "load_state_dict", "loss_terms"} <= {
        n for n, _ in _public_methods(CLStrategy)}
    assert _defining_module(uncle_bench.api, "FisherMode") == "uncle_bench.ops.importance"
    assert _defining_module(uncle_bench.api, "hookimpl") == "uncle_bench.core.loader"
    assert _comment_doc("uncle_bench.api", "API_VERSION").startswith("the version of this API")
    assert _comment_doc("uncle_bench.core.loader", "hookimpl") == (
        "the decorator of a plugin's registration hooks (``@hookimpl`` over ``def "
        "uncle_bench_register_strategies(register)``)")
    assert _comment_doc("uncle_bench.engine.config", "no_such_name") is None
    assert not _says_something("Registries(source, entries)", "Registries")
    assert not _says_something("Number.", "num_train")
