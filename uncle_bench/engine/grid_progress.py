"""The progress display of a grid: a line per finished task and per finished cell with its time,
and an overall line ``done/total tasks, elapsed, ETA``. Plain text through ``echo`` (one line per
event, no cursor movement), so it reads the same in a terminal, a log file or CI.

The ETA is the elapsed time scaled by the expected cost still to run over the cost done
(the plan's task costs, :mod:`uncle_bench.engine.grid_plan`).
"""

from __future__ import annotations

import time
from typing import Callable

__all__ = ["GridProgress", "format_duration", "format_overall"]


def format_duration(seconds: float) -> str:
    """``H:MM:SS`` (``M:SS`` under an hour)."""
    total = max(0, int(round(seconds)))
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def format_overall(done: int, total: int, elapsed_s: float, eta_s: float | None) -> str:
    """``[done/total tasks] elapsed M:SS, ETA M:SS`` (ETA ``?`` before the first task is done)."""
    eta = "?" if eta_s is None else format_duration(eta_s)
    return f"[{done}/{total} tasks] elapsed {format_duration(elapsed_s)}, ETA {eta}"


class GridProgress:
    """Counts finished tasks against ``total`` (grown by :meth:`add`) and their expected cost
    against ``total_cost``, echoing a line per event; ``echo=None`` prints nothing."""

    def __init__(self, echo: Callable[[str], None] | None, total: int = 0,
                 total_cost: float = 0.0, clock: Callable[[], float] = time.monotonic):
        self.total, self.total_cost = total, total_cost
        self.echo, self.clock = echo, clock
        self.started = clock()
        self.done = 0
        self.done_cost = 0.0

    def eta_s(self) -> float | None:
        """Seconds still to go, from the cost done so far (``None`` while nothing is done)."""
        if self.done_cost <= 0:
            return None
        elapsed = self.clock() - self.started
        return elapsed * max(0.0, self.total_cost - self.done_cost) / self.done_cost

    def overall(self) -> str:
        return format_overall(self.done, self.total, self.clock() - self.started, self.eta_s())

    def add(self, cost: float) -> None:
        """One more task to run, of expected ``cost`` (a stage finished before, or another
        process's, is never added, so it does not shorten the ETA)."""
        self.total += 1
        self.total_cost += cost

    def task_done(self, what: str, seconds: float, cost: float,
                  planned: float | None = None) -> None:
        """A task of expected ``cost`` finished in ``seconds``. ``planned``: the cost it was added
        with when that differs (a stage planned as a cache reuse that had to train: the total
        grows by the difference, so the ETA does not count the surprise as cheap progress)."""
        if planned is not None:
            self.total_cost += cost - planned
        self.done += 1
        self.done_cost += cost
        if self.echo is not None:
            self.echo(f"{what} in {seconds:.1f} s")
            self.echo(self.overall())

    def cell_done(self, label: str, status: str, seconds: float) -> None:
        if self.echo is not None:
            self.echo(f"{label}: run {status} ({seconds:.1f} s of tasks)")
