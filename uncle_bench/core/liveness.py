"""Whether the process that holds a lease still exists: owner tags and the one liveness rule.

An owner tag is ``host:pid:token``; the token is a random hex string, followed on Linux by
``.`` and the process's start time (clock ticks since boot, ``/proc/PID/stat``), which tells a
reused PID from the process that took the lease. :func:`holder_gone` is the rule: a holder on
this host whose PID does not exist, is a zombie, or belongs to a process started at another
time is gone at once; a holder on another host (or a tag of another form) is never known to be
gone, and only the heartbeat staleness rule (:func:`stale_after`) applies to it.
"""

from __future__ import annotations

import os
import socket
import uuid

__all__ = ["DEFAULT_STALE_AFTER_S", "stale_after", "owner_tag", "parse_owner", "process_start",
           "process_alive", "holder_gone", "this_host"]

#: a lease without a heartbeat for this long is stale (``UNCLE_BENCH_LEASE_STALE_S`` overrides)
DEFAULT_STALE_AFTER_S = 120.0


def stale_after() -> float:
    """Seconds without a heartbeat after which a lease is stale."""
    return float(os.environ.get("UNCLE_BENCH_LEASE_STALE_S", DEFAULT_STALE_AFTER_S))


def this_host() -> str:
    return socket.gethostname()


def _stat(pid: int) -> tuple[str, str] | None:
    """``(state, start time)`` of ``pid`` from ``/proc``; ``None`` where there is no such file."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            text = f.read().decode("ascii", "replace")
    except OSError:
        return None
    fields = text[text.rfind(")") + 2:].split()  # after "pid (comm) ": state is field 3
    return (fields[0], fields[19]) if len(fields) > 19 else None


def process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux), or ``None`` where it cannot be read."""
    stat = _stat(pid)
    return None if stat is None else stat[1]


def process_alive(pid: int, start: str | None = None) -> bool:
    """Whether process ``pid`` exists on this host and is not a zombie; with ``start``, also
    whether it is the process that started then (not a later one given the same PID)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, under another user
    stat = _stat(pid)
    if stat is None:  # no /proc: the signal test is all there is
        return True
    state, started = stat
    if state in ("Z", "X"):
        return False
    return start is None or started == start


def owner_tag() -> str:
    """``host:pid:token`` for this process (the token carries its start time where known)."""
    pid = os.getpid()
    start = process_start(pid)
    token = uuid.uuid4().hex[:8] + ("" if start is None else f".{start}")
    return f"{this_host()}:{pid}:{token}"


def parse_owner(owner: str) -> tuple[str, int, str | None] | None:
    """``(host, pid, start time or None)`` of an owner tag; ``None`` for a tag of another form."""
    host, sep, rest = owner.rpartition(":")
    host, sep2, pid = host.rpartition(":")
    if not (sep and sep2 and host) or not pid.isdigit():
        return None
    _token, dot, start = rest.partition(".")
    return host, int(pid), (start if dot and start.isdigit() else None)


def holder_gone(owner: str | None) -> bool:
    """The liveness rule: ``True`` when ``owner`` is a process of this host that no longer runs
    (no such PID, a zombie, or another process under its PID); ``False`` otherwise, including
    every holder on another host (the heartbeat decides there)."""
    if not owner:
        return False
    parsed = parse_owner(owner)
    if parsed is None or parsed[0] != this_host():
        return False
    _host, pid, start = parsed
    return not process_alive(pid, start)
