"""The prepared manifest of a real dataset: what ``uncle-bench prepare`` writes once.

A manifest is one JSON file, ``<prepared>/manifest.json``::

    {"format": "uncle-bench-manifest", "version": 1, "dataset": "kitti",
     "layout": "...",                       # which publisher layout was read
     "params": {...},                       # the options that shape the lists (seeds, densities)
     "splits": {"train": [sample, ...], "test": [sample, ...]},   # sorted by sample["key"]
     "tables": {...},                       # shared values samples refer to (intrinsics per camera)
     "files": {"path": size, ...},          # every file the samples read, with its size in bytes
     "skipped": [{"path": ..., "reason": ...}],   # entries left out (bad or too few points)
     "checksum": "sha256 of the canonical JSON of everything above",
     "local": {...}}                        # optional: this machine's paths (outside the checksum)

Paths of the download are relative to ``--root``; derived files (the sparse depth a dataset
lacks, extracted frames) start with ``@prepared/`` and live under the prepared folder; a second
root (VKITTI's KITTI lidar masks) is ``@kitti/``, and where it was is kept in ``local`` (so
``verify`` and ``inspect`` find it again). The checksum is what a run records as its data
fingerprint: two machines with the same download and the same options get the same checksum.

Writes are atomic (temporary file, fsync, rename): an interrupted prepare leaves no manifest, and
the derived files it already wrote (each atomic too, under a folder named by the parameters'
hash) are reused by the next prepare, so a prepare can be resumed.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from uncle_bench.api.io import atomic_write_bytes

FORMAT = "uncle-bench-manifest"
VERSION = 1
PREPARED = "@prepared/"


class DatasetError(ValueError):
    """A dataset file is missing, malformed or inconsistent; the message names the file."""


def canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()


#: manifest keys the checksum leaves out
UNCHECKED = ("checksum", "local")


def checksum(body: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``body`` without its ``checksum`` and ``local``."""
    return hashlib.sha256(canonical({k: v for k, v in body.items() if k not in UNCHECKED})).hexdigest()


def params_tag(params: dict[str, Any]) -> str:
    """A short hash naming the derived-file folder of one set of parameters."""
    return hashlib.sha256(canonical(params)).hexdigest()[:12]


def build(dataset: str, layout: str, params: dict[str, Any], splits: dict[str, list[dict]],
          files: dict[str, int], tables: dict[str, Any] | None = None,
          skipped: list[dict] | None = None, local: dict[str, Any] | None = None
          ) -> dict[str, Any]:
    """The manifest of one scan; ``local`` (this machine's paths, e.g. a second root) is kept
    outside the checksum and left out when empty."""
    body: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "dataset": dataset, "layout": layout,
        "params": params,
        "splits": {name: sorted(samples, key=lambda s: s["key"]) for name, samples in splits.items()},
        "tables": tables or {}, "files": dict(sorted(files.items())),
        "skipped": sorted(skipped or [], key=lambda s: (s["path"], s["reason"])),
    }
    for name, samples in body["splits"].items():
        keys = [s["key"] for s in samples]
        if len(set(keys)) != len(keys):
            raise DatasetError(f"dataset {dataset!r}: duplicate sample keys in split {name!r}")
    body["checksum"] = checksum(body)
    if local:
        body["local"] = dict(local)
    return body


def write(manifest: dict[str, Any], path: Path) -> None:
    atomic_write_bytes(json.dumps(manifest, sort_keys=True, separators=(",", ":")).encode(), path,
                       check_space=True)


def read(path: Path, dataset: str) -> dict[str, Any]:
    """The manifest at ``path``; a file that is not one, or whose checksum does not match its
    content, is an error naming it."""
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable manifest ({exc}); run `uncle-bench prepare "
                           f"{dataset} --root DIR` again") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise DatasetError(f"{path}: not an uncle-bench manifest")
    if body.get("version") != VERSION:
        raise DatasetError(f"{path}: manifest version {body.get('version')!r}, this uncle-bench "
                           f"reads version {VERSION}; prepare the dataset again")
    if body.get("dataset") != dataset:
        raise DatasetError(f"{path}: a manifest of dataset {body.get('dataset')!r}, not {dataset!r}")
    if checksum(body) != body.get("checksum"):
        raise DatasetError(f"{path}: the manifest's checksum does not match its content (edited "
                           "or damaged); prepare the dataset again")
    return body


def file_sizes(paths: dict[str, Path]) -> dict[str, int]:
    """``{name: size}`` of each existing file; a missing one is an error naming it."""
    out = {}
    for name, path in paths.items():
        try:
            out[name] = os.stat(path).st_size
        except FileNotFoundError:
            raise DatasetError(f"missing file {path}") from None
    return out


def verify_files(manifest: dict[str, Any], resolve) -> list[str]:
    """One line per file of ``manifest["files"]`` that is missing or changed size."""
    problems = []
    for name, size in manifest["files"].items():
        path = resolve(name)
        try:
            actual = os.stat(path).st_size
        except FileNotFoundError:
            problems.append(f"missing: {path}")
            continue
        if actual != size:
            problems.append(f"changed: {path} has {actual} bytes, the manifest says {size}")
    return problems
