"""SIGINT and SIGTERM during a run: finish the current step, then stop cleanly.

:func:`handle_signals` installs handlers for the duration of a run (main thread only). The first
signal sets a flag that the training loop reads after each optimizer step (a plain Python bool:
no host sync) and the runner reads between phases; the run is then marked ``interrupted`` and the
process can exit 130 (SIGINT) or 143 (SIGTERM). A second signal stops at once.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

__all__ = ["RunInterrupted", "handle_signals", "check", "requested"]

_state = {"signal": None}


class RunInterrupted(Exception):
    """A run stopped on SIGINT/SIGTERM; ``exit_code`` is 130 or 143."""

    def __init__(self, signum: int):
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")


def requested() -> int | None:
    """The signal received since the run started, or ``None``."""
    return _state["signal"]


def check() -> None:
    """Raise :class:`RunInterrupted` when a stop was requested."""
    if _state["signal"] is not None:
        raise RunInterrupted(_state["signal"])


def _handler(signum, frame) -> None:
    if _state["signal"] is not None:  # a second signal: stop now
        raise KeyboardInterrupt
    _state["signal"] = signum


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """Within the block, SIGINT/SIGTERM request a stop instead of killing the process."""
    _state["signal"] = None
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _state["signal"] = None
