"""A run that loses its results database: it stops with one line and records what it can.

When a stage write, the final status write or the heartbeat (:class:`~uncle_bench.engine.lease.
Heartbeat`) fails with a database error, the runner calls :func:`stop_on_outage`: it stops the
heartbeat, tries for :func:`outage_retry_s` seconds to record the run ``failed`` (which releases
the lease), and raises :class:`~uncle_bench.results.store.DatabaseUnreachable` naming the
database (password hidden), the error and the last finished stage. A run that could not be
recorded stays ``running`` under a lease whose process is gone: ``report`` and the site show it
as ``orphaned`` (:func:`~uncle_bench.results.store.shown_status`), and ``run --resume`` takes it
over at once.
"""

from __future__ import annotations

import os
import time
from typing import NoReturn

from sqlalchemy.exc import InterfaceError, OperationalError

from uncle_bench.results.store import DatabaseUnreachable, LeaseError

__all__ = ["DATABASE_ERRORS", "outage_retry_s", "mark_with_retry", "stop_on_outage"]

#: database errors that stop a run as "unreachable" (a lost connection, a missing or locked file)
DATABASE_ERRORS: tuple[type[BaseException], ...] = (OperationalError, InterfaceError)


def outage_retry_s() -> float:
    """How long a run that lost its database tries to record ``failed``
    (``UNCLE_BENCH_DB_RETRY_S``, default 30 s)."""
    return float(os.environ.get("UNCLE_BENCH_DB_RETRY_S", 30.0))


def mark_with_retry(run, status: str, wall_time_s: float) -> bool:
    """Record ``status`` (releasing the lease), retrying for :func:`outage_retry_s` seconds while
    the database stays unreachable; ``False`` when it never answered (or the lease is gone)."""
    deadline = time.monotonic() + outage_retry_s()
    delay = 0.2
    while True:
        try:
            run.store.finish_run(run.run_id, status, wall_time_s, lease_owner=run.lease.owner)
            return True
        except LeaseError:
            return False
        except DATABASE_ERRORS:
            if time.monotonic() + delay > deadline:
                return False
            run.store.engine.dispose()  # connections to a server that went away are dead
            time.sleep(delay)
            delay = min(2 * delay, 2.0)


def stop_on_outage(run, exc: BaseException, status: str = "failed") -> NoReturn:
    """The database went away during ``run`` (a :class:`~uncle_bench.engine.runner.RunState`):
    stop the heartbeat, try to record ``status`` (``failed``; ``complete`` when only the final
    status write failed), and raise :class:`DatabaseUnreachable` with the one line the command
    prints."""
    wall = time.perf_counter() - run.started
    marked = False
    try:
        if run.lease is not None:
            run.lease.stop()
            marked = not run.lease.lost and mark_with_retry(run, status, wall)
    finally:
        run.store.close()
    reason = exc.orig if getattr(exc, "orig", None) is not None else exc
    detail = str(reason).strip().splitlines()[0] if str(reason).strip() else type(reason).__name__
    state = (f"it is marked {status}" if marked else
             f"it could not be marked {status}: uncle-bench report shows it as orphaned")
    raise DatabaseUnreachable(
        f"the results database {run.store.shown} is unreachable "
        f"({type(exc).__name__}: {detail}); the run stopped after stage {len(run.stage_keys)}; "
        f"finished stages are kept, {state}; resume with uncle-bench run --resume {run.run_id}"
    ) from exc
