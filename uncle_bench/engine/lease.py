"""The run lease: while a process executes a run it holds the run's lease in the database.

The lease names its owner (``host:pid:token``) and carries a heartbeat that a background thread
renews every ``stale_after_s / 4`` seconds. A second ``--resume`` of a live run is refused with a
message naming the holder; a lease whose heartbeat is older than ``stale_after_s`` (the holder
crashed or was killed) is taken over. Every stage write and the final status check the lease in
the same transaction, so a process that lost its lease (stopped, then continued after another
took over) writes nothing.
"""

from __future__ import annotations

import os
import socket
import threading
import uuid

from uncle_bench.results.store import ResultStore

__all__ = ["Lease", "DEFAULT_STALE_AFTER_S", "new_owner"]

#: a lease without a heartbeat for this long is stale (``UNCLE_BENCH_LEASE_STALE_S`` overrides)
DEFAULT_STALE_AFTER_S = 120.0


def new_owner() -> str:
    """``host:pid:token``, unique per process and run."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def stale_after() -> float:
    return float(os.environ.get("UNCLE_BENCH_LEASE_STALE_S", DEFAULT_STALE_AFTER_S))


class Lease:
    """One process's lease on one run (use :meth:`acquire`, then :meth:`release`)."""

    def __init__(self, store: ResultStore, run_id: str, stale_after_s: float | None = None):
        self.store, self.run_id = store, run_id
        self.owner = new_owner()
        self.stale_after_s = stale_after() if stale_after_s is None else stale_after_s
        self.lost = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def acquire(self) -> "Lease":
        """Take the lease (marks the run ``running``) and start the heartbeat."""
        self.store.acquire_lease(self.run_id, self.owner, self.stale_after_s)
        self._thread = threading.Thread(target=self._beat, name=f"lease-{self.run_id}", daemon=True)
        self._thread.start()
        return self

    def _beat(self) -> None:
        interval = max(0.05, self.stale_after_s / 4)
        while not self._stop.wait(interval):
            try:
                if not self.store.heartbeat(self.run_id, self.owner):
                    self.lost = True
                    return
            except Exception:  # noqa: BLE001 - a busy database: try again at the next beat
                continue

    def stop(self) -> None:
        """Stop the heartbeat (the lease stays until released or stale)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def release(self) -> None:
        self.stop()
        self.store.release_lease(self.run_id, self.owner)
