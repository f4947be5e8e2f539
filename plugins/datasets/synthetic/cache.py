"""On-disk cache of generated twins: one compressed ``.npz`` per (twin, options, split).

The file name carries a hash of (generator version, twin name, the options that shape that split),
so a changed option or generator never reads a stale file. Writes are atomic (a temporary file in
the same folder, then ``os.replace``). A file that cannot be read, or whose stored metadata does
not match, is regenerated with a warning that names it.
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

__all__ = ["default_root", "split_path", "load_or_generate", "STATS", "CacheError"]

#: counters for tests and diagnostics: files generated (rendered) and files loaded from disk
STATS = {"generated": 0, "loaded": 0}

_META = "__meta__"


class CacheError(RuntimeError):
    """A cache file could not be written."""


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
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays, **{_META: np.array(json.dumps(meta, sort_keys=True))})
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
        if stored != json.loads(json.dumps(meta, sort_keys=True)):
            raise ValueError(f"metadata {stored} does not match the expected {dict(meta)}")
        return {k: z[k] for k in z.files if k != _META}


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
