"""A sweep driver's worker processes, recorded in the workdir so that a driver started after it
died can end them.

``WORKDIR/sweeps/DRIVER/`` holds ``driver.json`` (``{"owner": "host:pid:token"}``, the owner of
the driver's leases) and one ``worker-PID.json`` per worker process (``{"host", "pid",
"start"}``), which the worker writes itself when it starts (:func:`record_worker`, the local
executor's pool initializer). A driver that ends removes its folder (:func:`close_driver`).

:func:`end_orphaned_workers`, called when a driver starts, applies the lease liveness rule
(:func:`uncle_bench.core.liveness.holder_gone`) to every recorded driver: for one of this host
whose process is gone it ends each recorded worker that still runs as the very process that
recorded itself (same PID and start time, so a process that later got a reused PID is never
touched): SIGTERM, then SIGKILL after a grace period. Then it removes that driver's folder.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import time
from pathlib import Path

from uncle_bench.core.liveness import holder_gone, process_alive, process_start, this_host

__all__ = ["SWEEPS", "open_driver", "record_worker", "close_driver", "end_orphaned_workers"]

#: the folder of the workdir where drivers record their workers
SWEEPS = "sweeps"


def _write_json(path: Path, data: dict) -> None:
    """Write ``data`` so that a reader sees the whole file or none."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def open_driver(workdir: str | os.PathLike, owner: str) -> Path:
    """Create the record folder of the driver ``owner``; returns it (hand it to the workers)."""
    folder = Path(workdir) / SWEEPS / re.sub(r"[^A-Za-z0-9._-]+", "_", owner)
    folder.mkdir(parents=True, exist_ok=True)
    _write_json(folder / "driver.json", {"owner": owner})
    return folder


def record_worker(folder: str) -> None:
    """In a worker process: record this process in its driver's folder."""
    pid = os.getpid()
    _write_json(Path(folder) / f"worker-{pid}.json",
                {"host": this_host(), "pid": pid, "start": process_start(pid)})


def close_driver(folder: Path) -> None:
    """The driver ended (its workers with it): remove its record folder."""
    shutil.rmtree(folder, ignore_errors=True)


def _read(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _end(pids: list[int], starts: dict[int, str | None], grace_s: float) -> None:
    """SIGTERM each process, then SIGKILL those still running after ``grace_s`` seconds."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            if process_alive(pid, starts[pid]):
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(process_alive(p, starts[p]) for p in pids):
            time.sleep(0.05)


def end_orphaned_workers(workdir: str | os.PathLike, grace_s: float = 5.0) -> list[str]:
    """End the workers of every driver of this host recorded under ``workdir`` whose process is
    gone, and remove its record; returns a line per such driver (what was ended)."""
    lines = []
    root = Path(workdir) / SWEEPS
    for folder in sorted(p for p in (root.iterdir() if root.is_dir() else ()) if p.is_dir()):
        driver = _read(folder / "driver.json")
        if driver is None or not holder_gone(driver.get("owner")):
            continue  # a live driver, one of another host, or a folder being written
        workers = [w for w in map(_read, sorted(folder.glob("worker-*.json"))) if w is not None]
        starts = {int(w["pid"]): w.get("start") for w in workers
                  if w.get("host") == this_host() and isinstance(w.get("pid"), int)}
        alive = [pid for pid, start in starts.items() if process_alive(pid, start)]
        _end(alive, starts, grace_s)
        close_driver(folder)
        if alive:
            lines.append(f"ended {len(alive)} orphaned worker process(es) (pid "
                         f"{', '.join(map(str, alive))}) of sweep driver {driver['owner']}, "
                         "which is gone")
    return lines
