"""The run lease: while a process executes a run it holds the run's lease in the database.

The lease names its owner (``host:pid:token``, :func:`uncle_bench.core.liveness.owner_tag`) and
carries a heartbeat that a background thread (:class:`Heartbeat`) renews every
``stale_after_s / 4`` seconds. A second ``--resume`` of a live run is refused with a message
naming the holder. A lease is taken over when its holder is a process of this host that is gone
(at once: :func:`uncle_bench.core.liveness.holder_gone`), or when its heartbeat is older than
``stale_after_s`` (a holder elsewhere that crashed or was killed). Every stage write and the
final status check the lease in the same transaction, so a process that lost its lease (stopped,
then continued after another took over) writes nothing.

A run holds one lease (:class:`Lease`); a sweep driver holds the leases of all its cells under
one owner, renewed by one :class:`Heartbeat`. A heartbeat that fails with a database error for
longer than ``stale_after_s / 2`` records the error (:attr:`Heartbeat.error`): the holder stops
rather than go on without a lease another process could soon take over.
"""

from __future__ import annotations

import threading
import time

from uncle_bench.core.liveness import DEFAULT_STALE_AFTER_S, owner_tag, stale_after
from uncle_bench.results.store import ResultStore

__all__ = ["Lease", "Heartbeat", "DEFAULT_STALE_AFTER_S", "new_owner", "stale_after"]


def new_owner() -> str:
    """``host:pid:token``, unique per process and run."""
    return owner_tag()


class Heartbeat:
    """One thread renewing ``owner``'s leases on a set of runs every ``interval`` seconds.

    :attr:`lost` holds the runs another process took over (no longer renewed); :attr:`error`
    the database error of beats that kept failing for ``fail_after`` seconds (``None`` while
    the database answers)."""

    def __init__(self, store: ResultStore, owner: str, interval: float,
                 fail_after: float | None = None):
        self.store, self.owner, self.interval = store, owner, interval
        self.fail_after = 2 * interval if fail_after is None else fail_after
        self.runs: set[str] = set()
        self.lost: set[str] = set()
        self.error: Exception | None = None
        self._failing_since: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"leases-{owner}", daemon=True)
        self._thread.start()

    def add(self, run_id: str) -> None:
        with self._lock:
            self.runs.add(run_id)

    def remove(self, run_id: str) -> None:
        with self._lock:
            self.runs.discard(run_id)

    def _beat(self) -> None:
        while not self._stop.wait(self.interval):
            with self._lock:
                runs = sorted(self.runs)
            for run_id in runs:
                try:
                    renewed = self.store.heartbeat(run_id, self.owner)
                except Exception as exc:  # noqa: BLE001 - a busy or lost database
                    self._failed(exc)
                    break
                self._failing_since = None
                if not renewed:
                    with self._lock:
                        self.lost.add(run_id)
                        self.runs.discard(run_id)

    def _failed(self, exc: Exception) -> None:
        """A beat failed: transient until the beats have failed for ``fail_after`` seconds."""
        now = time.monotonic()
        if self._failing_since is None:
            self._failing_since = now
        if now - self._failing_since >= self.fail_after:
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)


class Lease:
    """One process's lease on one run (use :meth:`acquire`, then :meth:`release`)."""

    def __init__(self, store: ResultStore, run_id: str, stale_after_s: float | None = None):
        self.store, self.run_id = store, run_id
        self.owner = new_owner()
        self.stale_after_s = stale_after() if stale_after_s is None else stale_after_s
        self._beat: Heartbeat | None = None

    @property
    def lost(self) -> bool:
        """Another process took the lease over."""
        return self._beat is not None and self.run_id in self._beat.lost

    @property
    def error(self) -> Exception | None:
        """The database error the heartbeat kept failing with (``None``: it answers)."""
        return None if self._beat is None else self._beat.error

    def acquire(self) -> "Lease":
        """Take the lease (marks the run ``running``) and start the heartbeat."""
        self.store.acquire_lease(self.run_id, self.owner, self.stale_after_s)
        self._beat = Heartbeat(self.store, self.owner, max(0.05, self.stale_after_s / 4))
        self._beat.add(self.run_id)
        return self

    def stop(self) -> None:
        """Stop the heartbeat (the lease stays until released, stale, or its process gone)."""
        if self._beat is not None:
            self._beat.stop()

    def release(self) -> None:
        self.stop()
        self.store.release_lease(self.run_id, self.owner)
