"""Atomic file writes: a finished result is never left half-written."""

from __future__ import annotations

import errno
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch


class InsufficientSpaceError(OSError):
    """Not enough free disk space for a write; the message names the path and the bytes."""


#: kept free beyond the file itself when checking space before a write
SPACE_MARGIN_BYTES = 1 << 20


def ensure_free_space(path: str | os.PathLike, nbytes: int) -> None:
    """Raise :class:`InsufficientSpaceError` unless ``path``'s file system has ``nbytes`` (plus a
    1 MiB margin) free."""
    folder = Path(path).parent
    folder.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(folder).free
    if free < nbytes + SPACE_MARGIN_BYTES:
        raise InsufficientSpaceError(
            errno.ENOSPC,
            f"{path}: not enough free disk space: {nbytes} bytes needed, {free} free",
        )


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX: fsync the directory); a file system or OS
    that cannot open a directory skips it (the rename itself is still atomic)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_replace(path: str | os.PathLike, write) -> None:
    """Write through ``write(fh)`` to a temporary file in ``path``'s folder, fsync it, rename it
    over ``path`` and fsync the folder: a reader sees the old file or the whole new one, also
    after a crash or a killed process; a failed write removes the temporary file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_folder(path.parent)
    except OSError as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if exc.errno == errno.ENOSPC:
            raise InsufficientSpaceError(errno.ENOSPC, f"{path}: the disk is full") from None
        raise
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, then rename over ``path``."""
    _atomic_replace(path, lambda fh: torch.save(obj, fh))


def atomic_write_bytes(data: bytes, path: str | os.PathLike, *, check_space: bool = False) -> None:
    """Write ``data`` to ``path`` atomically; with ``check_space``, fail first (naming the path
    and the bytes needed) when the disk has not enough room."""
    if check_space:
        ensure_free_space(path, len(data))
    _atomic_replace(path, lambda fh: fh.write(data))


def atomic_write_json(obj: Any, path: str | os.PathLike) -> None:
    atomic_write_bytes(json.dumps(obj, indent=2, sort_keys=True).encode(), path)
