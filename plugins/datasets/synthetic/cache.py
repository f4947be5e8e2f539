"""On-disk cache of generated twins: one compressed ``.npz`` per (twin, options, split).

The file name carries a hash of (generator version, twin name, the options that shape that split),
so a changed option or generator never reads a stale file. Writes are atomic (a temporary file in
the same folder, then ``os.replace``). A file that cannot be read, or whose stored metadata does
not match, is regenerated with a warning that names it.

Content hashes: the metadata stored in the file (``__meta__``, written in the same atomic write
as the arrays) records the SHA-256 of every array (its dtype, shape and bytes), and loading
verifies each one. A file whose arrays changed since they were written (say, replaced by a valid
``.npz`` with altered ground truth), that lacks an array, has an extra one, or was written before
hashes were recorded, is regenerated with a warning that names the file and the arrays. Verifying
costs one SHA-256 pass over the decompressed arrays: for a default-size synthetic-nyu_v2 training
split (9.9 MB file, 18 MB of arrays) 16 ms next to 84-120 ms for ``np.load`` itself (measured on
the project's 2-core CPU machine, 2026-12-16). The file name and the arrays do not depend on the
hashes.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

__all__ = [
    "default_root",
    "split_path",
    "load_or_generate",
    "array_sha256",
    "STATS",
    "CacheError",
    "CacheMismatch",
]

#: counters for tests and diagnostics: files generated (rendered), loaded from disk, and found
#: not to match their recorded content hashes (then regenerated)
STATS = {"generated": 0, "loaded": 0, "mismatched": 0}

_META = "__meta__"
_HASHES = "sha256"  # the key of the per-array hashes in the stored metadata


class CacheError(RuntimeError):
    """A cache file could not be written."""


class CacheMismatch(ValueError):
    """A cache file's arrays do not match the content hashes recorded when it was written."""


def array_sha256(array: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and C-order bytes (hex)."""
    array = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    h.update(memoryview(array).cast("B") if array.size else b"")
    return h.hexdigest()


def default_root() -> Path:
    """``$UNCLE_BENCH_DATA/synthetic`` if that variable is set, else ``~/.cache/uncle-bench/synthetic``."""
    env = os.environ.get("UNCLE_BENCH_DATA")
    if env:
        return Path(env).expanduser() / "synthetic"
    return Path("~/.cache/uncle-bench/synthetic").expanduser()


def _digest(meta: Mapping[str, Any]) -> str:
    blob = json.dumps(meta, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def split_path(root: str | os.PathLike | None, meta: Mapping[str, Any]) -> Path:
    """``<root>/<twin>-<split>-<hash>.npz`` for ``meta`` (which has ``name`` and ``split``)."""
    base = Path(root).expanduser() if root is not None else default_root()
    return base / f"{meta['name']}-{meta['split']}-{_digest(meta)}.npz"


def _write(path: Path, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise CacheError(f"cannot write the synthetic-data cache {path}: {exc}") from exc
    try:
        stored = {**meta, _HASHES: {k: array_sha256(v) for k, v in arrays.items()}}
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays, **{_META: np.array(json.dumps(stored, sort_keys=True))})
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files; a shared cache must stay readable
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _read(path: Path, meta: Mapping[str, Any]) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        stored = json.loads(str(z[_META][()]))
        hashes = stored.pop(_HASHES, None) if isinstance(stored, dict) else None
        if stored != json.loads(json.dumps(meta, sort_keys=True)):
            raise ValueError(f"metadata {stored} does not match the expected {dict(meta)}")
        if not isinstance(hashes, dict):
            raise CacheMismatch("no content hashes recorded (written by an older uncle-bench)")
        arrays = {k: z[k] for k in z.files if k != _META}
    missing, extra = sorted(set(hashes) - set(arrays)), sorted(set(arrays) - set(hashes))
    changed = sorted(k for k in set(arrays) & set(hashes) if array_sha256(arrays[k]) != hashes[k])
    if missing or extra or changed:
        parts = [f"{label} {', '.join(map(repr, names))}"
                 for label, names in (("changed", changed), ("missing", missing), ("unexpected", extra))
                 if names]
        raise CacheMismatch(
            "arrays do not match the SHA-256 recorded when the file was written: " + "; ".join(parts)
        )
    return arrays


def load_or_generate(
    root: str | os.PathLike | None,
    meta: Mapping[str, Any],
    generate: Callable[[], dict[str, np.ndarray]],
) -> tuple[dict[str, np.ndarray], Path]:
    """The arrays of ``meta``'s split: read from the cache, or generated, written, returned."""
    path = split_path(root, meta)
    if path.exists():
        try:
            arrays = _read(path, meta)
        except CacheMismatch as exc:  # altered since written: regenerate
            STATS["mismatched"] += 1
            warnings.warn(
                f"synthetic-data cache file {path} failed its content check ({exc}); "
                "regenerating it",
                RuntimeWarning,
                stacklevel=3,
            )
        except Exception as exc:  # corrupt, truncated, foreign or stale: regenerate
            warnings.warn(
                f"synthetic-data cache file {path} is unreadable or stale "
                f"({type(exc).__name__}: {exc}); regenerating it",
                RuntimeWarning,
                stacklevel=3,
            )
        else:
            STATS["loaded"] += 1
            return arrays, path
    arrays = generate()
    STATS["generated"] += 1
    _write(path, arrays, meta)
    return arrays, path
