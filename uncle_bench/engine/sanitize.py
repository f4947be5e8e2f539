"""A stored configuration (a bundle's, someone else's) as a :class:`RunConfig` that names no
location of its own: a config is data, never a place to read from or write to.

The locations a :class:`RunConfig` can name, and what becomes of each:

* ``data.datasets.NAME.root``: dropped. Every dataset opens at the registry's default (the
  synthetic twins' cache, ``$UNCLE_BENCH_DATA/synthetic``); a dataset that needs a root of its
  own (the real, file-list datasets) cannot be opened then, and says so.
* ``model.checkpoint``: refused. A bundle carries no weights; a run that starts from a file
  cannot be rebuilt from its config alone.
* a plugin's option naming a file or folder (``model.options``, ``strategy.params``,
  ``data.common_options``, ``data.datasets.NAME.options``): refused, naming the field. An option
  is taken for a location when its name says so (a ``_``-separated word such as ``path``,
  ``root``, ``dir``, ``file``, ``checkpoint``, ``weights``, ``prepared``) or its string value
  looks like one (a ``/`` or ``\\``, a leading ``~``, or a file suffix such as ``.pt``, ``.txt``).

The workdir, database and stage cache are not part of a config: whoever runs it passes its own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping

from pydantic import ValidationError

from uncle_bench.core.options import validation_lines
from uncle_bench.engine.config import RunConfig

__all__ = ["SafeConfig", "safe_config", "stored_config", "location_options"]

#: words of an option's name that make it a location
_LOCATION_WORDS = frozenset({"path", "paths", "root", "roots", "dir", "dirs", "directory",
                             "folder", "file", "files", "filename", "checkpoint", "ckpt",
                             "weights", "prepared", "cache", "workdir"})
#: suffixes of a string value that make it a file name
_FILE_SUFFIX = re.compile(r"\.(pt|pth|ckpt|bin|safetensors|pkl|pickle|npz|npy|h5|hdf5|mat|tar|"
                          r"gz|zip|txt|json|ya?ml|csv|png|jpe?g|parquet|tfrecord|sqlite|db)$",
                          re.IGNORECASE)


@dataclass
class SafeConfig:
    """The stored config with its locations taken out."""

    #: the config to run: no dataset root, no checkpoint
    config: RunConfig
    #: what was ignored, one line each
    notes: list[str] = field(default_factory=list)
    #: why it cannot be run as stored (a file it names), one line each; empty: it can
    refused: list[str] = field(default_factory=list)


def _looks_like_location(value: str) -> bool:
    text = value.strip()
    return bool(text) and ("/" in text or "\\" in text or text.startswith("~")
                           or _FILE_SUFFIX.search(text) is not None)


def _named_location(key: str) -> bool:
    return any(word in _LOCATION_WORDS for word in re.split(r"[_\-.\s]+", key.lower()))


def _strings(value: Any, where: str) -> Iterator[tuple[str, str]]:
    """``(field, text)`` of every string in ``value`` (nested mappings and lists)."""
    if isinstance(value, str):
        yield where, value
    elif isinstance(value, Mapping):
        for key, item in value.items():
            yield from _strings(item, f"{where}.{key}")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _strings(item, f"{where}[{i}]")


def location_options(config: RunConfig) -> list[str]:
    """One line per plugin option of ``config`` that names a file or folder."""
    groups: list[tuple[str, Mapping[str, Any]]] = [
        ("model.options", config.model.options),
        ("strategy.params", config.strategy.params),
        ("data.common_options", config.data.common_options),
    ] + [(f"data.datasets.{name}.options", d.options) for name, d in config.data.datasets.items()]
    out = []
    for prefix, options in groups:
        for key, value in options.items():
            named = _named_location(str(key))
            for where, text in _strings(value, f"{prefix}.{key}"):
                if text.strip() and (named or _looks_like_location(text)):
                    out.append(f"{where} names a file or folder ({text!r})")
    return out


def stored_config(stored: Any) -> RunConfig:
    """``stored`` validated as a :class:`RunConfig`, as it is (its locations still in it).

    :raises ValueError: not a valid RunConfig (one line, naming the fields).
    """
    try:
        return RunConfig.model_validate(stored)
    except ValidationError as exc:
        lines = [line.strip()[:200] for line in validation_lines(exc)]
        raise ValueError("invalid config: " + "; ".join(lines)) from None
    except RecursionError:
        raise ValueError("invalid config: nested too deep") from None


def safe_config(stored: Any) -> SafeConfig:
    """``stored`` validated as a :class:`RunConfig` (:func:`stored_config`), every dataset root
    dropped (a note each), and a refusal for ``model.checkpoint`` and each plugin option that
    names a location.

    :raises ValueError: ``stored`` is not a valid RunConfig (one line, naming the field).
    """
    config = stored_config(stored)
    notes = [f"data.datasets.{name}.root {d.root!r} ignored (datasets open at this machine's "
             "own locations)" for name, d in config.data.datasets.items() if d.root is not None]
    refused = []
    if config.model.checkpoint:
        refused.append(f"model.checkpoint names a weights file ({config.model.checkpoint!r}): a "
                       "bundle carries no weights, and no file a config names is read")
    refused += [f"{line}: no file a config names is read" for line in location_options(config)]
    datasets = {name: d.model_copy(update={"root": None})
                for name, d in config.data.datasets.items()}
    safe = config.model_copy(update={
        "data": config.data.model_copy(update={"datasets": datasets}),
        "model": config.model.model_copy(update={"checkpoint": None}),
    })
    return SafeConfig(safe, notes, refused)
