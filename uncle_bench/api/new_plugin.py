"""``uncle-bench new-plugin``: write a complete, installable plugin package that passes its tests
as generated.

:func:`new_plugin` renders the Jinja2 templates in ``plugin_templates/`` (package data) into a new
folder ``OUT/NAME``::

    NAME/pyproject.toml              build system, src layout, entry point, a test extra
    NAME/README.md                   install uncle-bench, install this, test, use
    NAME/src/uncle_bench_NAME/__init__.py   the plugin (imports uncle_bench.api only)
    NAME/tests/conftest.py           one line saying what to install when something is missing
    NAME/tests/test_NAME.py          the contract suite of uncle_bench.api.testing, tiny runs

:func:`plugin_names` derives the names from NAME: the distribution ``uncle-bench-NAME``, the
module ``uncle_bench_NAME`` and the registered name ``NAME``. Bad input raises
:class:`NewPluginError` naming the argument and what was expected; nothing is written then.
"""

from __future__ import annotations

import keyword
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Collection

import jinja2

import uncle_bench

__all__ = ["KINDS", "NewPluginError", "PluginNames", "new_plugin", "plugin_names"]


class NewPluginError(ValueError):
    """A name, kind or folder :func:`new_plugin` cannot use; the message says which and why."""


@dataclass(frozen=True)
class _Kind:
    """What differs between kinds of plugin: the registry kind, the hook and the README's words."""

    plural: str
    hook: str
    summary: str


#: the kinds of plugin :func:`new_plugin` writes
KINDS: dict[str, _Kind] = {
    "strategy": _Kind("strategies", "uncle_bench_register_strategies",
                      "a continual-learning strategy"),
}

_PREFIX = "uncle_bench_"
_NAME = re.compile(r"[a-z][a-z0-9]*(?:_[a-z0-9]+)*")


@dataclass(frozen=True)
class PluginNames:
    """The names a plugin package is known by."""

    #: the registered name (``uncle-bench run --strategy NAME``) and the folder's name
    name: str
    #: the distribution (``pip install``, ``uncle-bench plugins``, ``submit --plugin``)
    distribution: str
    #: the import name of the package under ``src/``
    module: str
    #: the class the package defines
    class_name: str


def plugin_names(name: str) -> PluginNames:
    """The names of the plugin ``name``: lower-cased, ``-``, ``.`` and spaces read as ``_``, and a
    leading ``uncle-bench-`` dropped (the distribution gets it anyway).

    :raises NewPluginError: when what is left is not a lower-case Python identifier of letters,
        digits and single underscores that starts with a letter (``si``, ``my_method``).
    """
    normal = re.sub(r"[-_.\s]+", "_", name.strip().lower())
    if normal.startswith(_PREFIX) and len(normal) > len(_PREFIX):
        normal = normal[len(_PREFIX):]
    if not _NAME.fullmatch(normal) or keyword.iskeyword(normal):
        raise NewPluginError(
            f"NAME {name!r} is not a plugin name: it must read as a lower-case Python identifier "
            f"(letters, digits, single underscores, a letter first; '-' counts as '_'), e.g. si "
            f"or my_method (got {normal!r})"
        )
    return PluginNames(
        name=normal,
        distribution="uncle-bench-" + normal.replace("_", "-"),
        module=_PREFIX + normal,
        class_name="".join(part.capitalize() for part in normal.split("_")),
    )


def _template(path: str) -> str:
    return (resources.files("uncle_bench.api") / "plugin_templates" / path).read_text("utf-8")


def _render(environment: jinja2.Environment, path: str, values: dict[str, str]) -> str:
    return environment.from_string(_template(path)).render(**values)


def _files(kind: str, names: PluginNames) -> dict[str, str]:
    """Relative path -> content of every file of the package."""
    spec = KINDS[kind]
    environment = jinja2.Environment(undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                                     autoescape=False)
    values = {
        "name": names.name, "distribution": names.distribution, "module": names.module,
        "class_name": names.class_name, "params_class": names.class_name + "Params",
        "folder": names.name, "kind": kind, "kind_plural": spec.plural, "hook": spec.hook,
        "summary": spec.summary, "uncle_bench_version": uncle_bench.__version__,
        "uncle_bench_requirement": f"uncle-bench>={uncle_bench.__version__}",
    }
    for part in ("description", "tests", "use"):  # the kind's paragraphs of the README
        values[part] = _render(environment, f"{kind}/{part}.md.tmpl", values).rstrip("\n")
    return {
        "pyproject.toml": _render(environment, "common/pyproject.toml.tmpl", values),
        "README.md": _render(environment, "common/README.md.tmpl", values),
        f"src/{names.module}/__init__.py": _render(environment, f"{kind}/module.py.tmpl", values),
        "tests/conftest.py": _render(environment, "common/conftest.py.tmpl", values),
        f"tests/test_{names.name}.py": _render(environment, f"{kind}/test.py.tmpl", values),
    }


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_plugin(name: str, kind: str, out_dir: str | os.PathLike[str] = ".", *,
               taken: Collection[str] = ()) -> Path:
    """Write the plugin package ``name`` of ``kind`` into the new folder ``out_dir/NAME``.

    :param name: the plugin's name (:func:`plugin_names`).
    :param kind: one of :data:`KINDS`.
    :param out_dir: an existing folder; ``NAME`` must not exist in it.
    :param taken: names already registered for ``kind`` (a plugin's registration of one of them
        would be dropped or clash, so it is refused).
    :return: the new folder. It appears whole or not at all: the files are written into a
        temporary folder next to it, which is then renamed.
    :raises NewPluginError: an unknown kind, a bad or taken name, a missing ``out_dir`` or an
        existing ``out_dir/NAME``.
    """
    if kind not in KINDS:
        raise NewPluginError(f"--kind {kind!r} is not a kind of plugin new-plugin writes; "
                             f"expected one of: {', '.join(KINDS)}")
    names = plugin_names(name)
    if names.name in taken:
        raise NewPluginError(
            f"NAME {name!r}: a {kind} named {names.name!r} is already registered (`uncle-bench "
            f"ls {KINDS[kind].plural}`); a plugin's {names.name!r} would be dropped or clash, "
            "so choose another NAME"
        )
    out = Path(out_dir)
    if not out.is_dir():
        raise NewPluginError(f"--out {str(out)!r} is not an existing folder")
    target = out / names.name
    if target.exists() or target.is_symlink():
        raise NewPluginError(f"folder {str(target)!r} already exists; new-plugin does not "
                             "overwrite: remove it, choose another NAME or another --out")
    files = _files(kind, names)
    staging = Path(tempfile.mkdtemp(prefix=f".{names.name}-", dir=out))
    try:
        staging.chmod(0o777 & ~_umask())  # mkdtemp's folder is private; the package is not
        for relative, content in files.items():
            path = staging / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(content, encoding="utf-8")
        if target.exists() or target.is_symlink():  # created meanwhile: rename would replace it
            raise NewPluginError(f"folder {str(target)!r} already exists; new-plugin does not "
                                 "overwrite")
        os.rename(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target
