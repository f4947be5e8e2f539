"""Host values: tensors a model computes outside torch (e.g. a SciPy scaffold of the sparse
points), recorded once per batch and replayed per sample, so ``torch.func`` transforms can trace
the rest of the forward pass.

A model wraps such a computation in :func:`host_value`::

    scaffold = host_value(lambda: scaffold_batch(sparse), like=sparse)

Outside a tape this just calls the function. The Fisher pass
(:func:`uncle_bench.ops.importance.compute_fisher`) first runs the loss on the whole batch under
:func:`recording` (every host value is stored, in call order), then runs
``vmap(grad(loss))`` under :func:`replaying` with the stored values passed in as vmapped inputs:
each call returns its sample's slice instead of leaving torch. This is exact when the value does
not depend on the parameters and each sample's value depends only on that sample (true of the
scaffolds: a per-sample interpolation of the input points).
"""

from __future__ import annotations

import contextlib
from contextvars import ContextVar
from typing import Callable, Iterator, Sequence

import torch

__all__ = ["HostTape", "host_value", "recording", "replaying", "host_values_replayed"]


class HostTape:
    """The host values of one forward pass, in call order."""

    def __init__(self, values: Sequence[torch.Tensor] = ()):
        self.values: list[torch.Tensor] = list(values)
        self.position = 0
        self.mode = "record"


_TAPE: ContextVar[HostTape | None] = ContextVar("uncle_bench_host_tape", default=None)


def host_values_replayed() -> bool:
    """True inside :func:`replaying`: a host value must not be computed (its inputs may be
    ``torch.func`` wrappers without storage)."""
    tape = _TAPE.get()
    return tape is not None and tape.mode == "replay"


def host_value(compute: Callable[[], torch.Tensor], like: torch.Tensor | None = None) -> torch.Tensor:
    """``compute()`` (a tensor that does not depend on any parameter), recorded or replayed by the
    current tape. ``like``: a tensor of the expected shape, checked on replay."""
    tape = _TAPE.get()
    if tape is None:
        return compute()
    if tape.mode == "record":
        value = compute()
        tape.values.append(value.detach())
        return value
    if tape.position >= len(tape.values):
        raise RuntimeError(
            f"host value #{tape.position + 1} requested on replay, but only {len(tape.values)} "
            "were recorded: the forward pass calls host_value a different number of times"
        )
    value = tape.values[tape.position]
    tape.position += 1
    if like is not None and tuple(value.shape) != tuple(like.shape):
        raise RuntimeError(
            f"host value #{tape.position} has shape {tuple(value.shape)} on replay, expected "
            f"{tuple(like.shape)}"
        )
    return value


@contextlib.contextmanager
def recording() -> Iterator[HostTape]:
    """Record every :func:`host_value` computed inside the block (yields the tape)."""
    tape = HostTape()
    token = _TAPE.set(tape)
    try:
        yield tape
    finally:
        _TAPE.reset(token)


@contextlib.contextmanager
def replaying(values: Sequence[torch.Tensor]) -> Iterator[HostTape]:
    """Return ``values`` (in order) from the :func:`host_value` calls inside the block; raises if
    the block does not use them all."""
    tape = HostTape(values)
    tape.mode = "replay"
    token = _TAPE.set(tape)
    try:
        yield tape
    finally:
        _TAPE.reset(token)
    if tape.position != len(tape.values):
        raise RuntimeError(
            f"{len(tape.values)} host values were recorded but only {tape.position} replayed"
        )
