"""The checkpoint formats of uncle-bench, both directions, in one place.

Two kinds of file, each a ``torch.save`` dict written atomically (:mod:`uncle_bench.core.atomic`):

* **model file** (``DepthModel.save``, ``import-checkpoint``): ``{"model": name, "setting":
  "indoor" | "outdoor", "state_dict": ..., "extra": {...}}``.
* **stage checkpoint** (``runs/RUN_ID/stage-K.pt``, written by the runner after stage K): the whole
  resumable run state after that stage, ``{"format": "uncle-bench-stage", "format_version",
  "stage", "stage_key", "model_name", "setting", "model", "optimizer", "strategy", "rng",
  "stream", "config", "loss_history", "step", "in_stage"}``. ``model`` is the model's
  ``state_dict``; ``step`` and ``in_stage`` are ``None``.
* **mid-stage checkpoint** (``runs/RUN_ID/stage-K.partial.pt``, every ``train.checkpoint_every``
  steps inside stage K, removed once the stage's rows are written): the same dict in the middle
  of stage K: ``stage`` is K (in progress), ``step`` the optimizer steps done, ``stream`` the
  batch stream's position, ``strategy`` the strategy's state with its in-stage part, ``rng`` the
  global RNG states after that step, ``loss_history`` the read-outs so far, and ``in_stage`` the
  training loop's own state (``{"steps", "running", "since", "warned"}``: the stage's step count,
  the loss sums of the unfinished log interval as tensors, their step count, whether the collapse
  warning was given).

Format version 2 added ``step`` and ``in_stage``; a version-1 file reads as a stage-end checkpoint.

:func:`read_model_file` reads the weights out of either, so ``predict`` and
``model.checkpoint`` accept both.
"""

from __future__ import annotations

import contextlib
import io
import os
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch

from uncle_bench.core.atomic import atomic_torch_save, atomic_write_bytes

__all__ = [
    "CheckpointError",
    "ModelWeights",
    "save_model_file",
    "read_model_file",
    "StageCheckpoint",
    "save_stage_checkpoint",
    "load_stage_checkpoint",
    "STAGE_FORMAT",
    "STAGE_FORMAT_VERSION",
]

STAGE_FORMAT = "uncle-bench-stage"
STAGE_FORMAT_VERSION = 2


class CheckpointError(ValueError):
    """A file is not a readable uncle-bench checkpoint, or is for another model."""


@dataclass
class ModelWeights:
    """The weights in a model file or stage checkpoint, with what they are for."""

    model: str | None
    setting: str | None
    state_dict: Mapping[str, torch.Tensor]
    extra: dict[str, Any] = field(default_factory=dict)


def _legacy_globals():
    """A context in which ``torch.load(weights_only=True)`` may also build numpy arrays, and
    nothing else: stage checkpoints written before the RNG state became plain values hold one
    (numpy's RNG key). An array is data (no code runs to build it), so those checkpoints stay
    resumable without unpickling anything else. (torch < 2.5 has no allow-list: nothing extra.)"""
    if not hasattr(torch.serialization, "safe_globals"):
        return contextlib.nullcontext()
    import numpy as np

    try:
        from numpy._core.multiarray import _reconstruct as reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct as reconstruct
    allowed: list = [reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]
    if tuple(int(p) for p in re.findall(r"\d+", torch.__version__)[:2]) >= (2, 6):
        # a checkpoint pickled under the other numpy major names the function by its old path
        allowed += [(reconstruct, "numpy.core.multiarray._reconstruct"),
                    (reconstruct, "numpy._core.multiarray._reconstruct")]
    return torch.serialization.safe_globals(allowed)


def _unsafe_globals(path: Path) -> list[str]:
    """The objects other than tensors and plain containers that the file would build."""
    try:
        return list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # noqa: BLE001 - not a torch file at all
        return []


def _load(path: str | os.PathLike, map_location: Any = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``: tensors and plain containers only, never
    arbitrary pickled objects (a file that needs them is refused, naming them)."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a directory, expected an uncle-bench checkpoint file")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        with _legacy_globals():
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        names = _unsafe_globals(path)
        if not names:
            found = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", str(exc))
            reason = found.group(1) if found else str(exc).splitlines()[0]
            raise CheckpointError(
                f"{path}: not a readable checkpoint (UnpicklingError: {reason[:120]})"
            ) from None
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        raise CheckpointError(
            f"{path}: holds objects other than tensors and plain containers ({shown}); "
            "uncle-bench reads checkpoints with torch.load(weights_only=True) and never "
            "unpickles such objects"
        ) from None
    except Exception as exc:  # noqa: BLE001 - zip and EOF errors all mean "not readable"
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None


def save_model_file(model: Any, path: str | os.PathLike, extra: Mapping[str, Any] | None = None) -> None:
    """Write ``model``'s weights with its name and setting (a *model file*)."""
    atomic_torch_save(
        {
            "model": model.name,
            "setting": model.setting,
            "state_dict": model.state_dict(),
            "extra": dict(extra or {}),
        },
        path,
    )


def _is_stage_checkpoint(payload: Any) -> bool:
    return isinstance(payload, dict) and "model_name" in payload and "model" in payload


def read_model_file(
    path: str | os.PathLike,
    *,
    expect_model: str | None = None,
    expect_setting: str | None = None,
) -> ModelWeights:
    """The weights of a model file or a stage checkpoint.

    :raises CheckpointError: not a checkpoint, or (with ``expect_model``/``expect_setting``) one
        for another model or setting; the message names the file and both.
    """
    payload = _load(path)
    if _is_stage_checkpoint(payload):
        weights = ModelWeights(
            payload["model_name"],
            payload.get("setting"),
            payload["model"],
            {"stage": payload.get("stage"), "stage_key": payload.get("stage_key")},
        )
    elif isinstance(payload, dict) and "state_dict" in payload:
        weights = ModelWeights(
            payload.get("model"), payload.get("setting"), payload["state_dict"],
            dict(payload.get("extra") or {}),
        )
    else:
        raise CheckpointError(f"{path}: not an uncle-bench checkpoint (no 'state_dict' key)")
    if expect_model is not None and (
        weights.model != expect_model or (expect_setting is not None and weights.setting != expect_setting)
    ):
        raise CheckpointError(
            f"{path}: checkpoint is for model {weights.model!r} ({weights.setting}), "
            f"expected {expect_model!r} ({expect_setting})"
        )
    return weights


def peek_setting(path: str | os.PathLike) -> str | None:
    """The setting recorded in a model file or stage checkpoint (``None`` if it has none)."""
    payload = _load(path)
    return payload.get("setting") if isinstance(payload, dict) else None


@dataclass
class StageCheckpoint:
    """The resumable state of a run after stage ``stage``, or inside it after ``step`` optimizer
    steps (a mid-stage checkpoint: ``step`` and ``in_stage`` set; see the module docstring)."""

    stage: int
    stage_key: str
    model_name: str
    setting: str
    model: Mapping[str, Any]
    optimizer: Mapping[str, Any]
    strategy: Mapping[str, Any]
    rng: Mapping[str, Any]
    stream: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)
    loss_history: list = field(default_factory=list)
    #: optimizer steps done in ``stage`` (mid-stage checkpoints only)
    step: int | None = None
    #: the training loop's state inside the stage (mid-stage checkpoints only)
    in_stage: Mapping[str, Any] | None = None

    @property
    def mid_stage(self) -> bool:
        return self.step is not None

    def to_payload(self) -> dict[str, Any]:
        return {
            "format": STAGE_FORMAT,
            "format_version": STAGE_FORMAT_VERSION,
            "stage": self.stage,
            "stage_key": self.stage_key,
            "model_name": self.model_name,
            "setting": self.setting,
            "model": self.model,
            "optimizer": self.optimizer,
            "strategy": self.strategy,
            "rng": self.rng,
            "stream": dict(self.stream),
            "config": dict(self.config),
            "loss_history": list(self.loss_history),
            "step": self.step,
            "in_stage": None if self.in_stage is None else dict(self.in_stage),
        }


def save_stage_checkpoint(checkpoint: StageCheckpoint, path: str | os.PathLike) -> None:
    """Write ``checkpoint`` atomically to ``path``: serialised in memory first, then the free
    space is checked (:class:`~uncle_bench.core.atomic.InsufficientSpaceError` names the path and
    the bytes needed) and the bytes are written; a failed write leaves no temporary file."""
    buffer = io.BytesIO()
    torch.save(checkpoint.to_payload(), buffer)
    atomic_write_bytes(buffer.getvalue(), path, check_space=True)


_REQUIRED = ("stage", "stage_key", "model_name", "model", "optimizer", "strategy", "rng")


def load_stage_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> StageCheckpoint:
    """Read a stage checkpoint; :class:`CheckpointError` names the file and the missing key."""
    payload = _load(path, map_location)
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: not a stage checkpoint (a {type(payload).__name__})")
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: not a stage checkpoint (no {missing[0]!r} key)")
    if payload.get("step") is not None and not isinstance(payload.get("in_stage"), Mapping):
        raise CheckpointError(f"{path}: mid-stage checkpoint (step {payload['step']}) without "
                              "its 'in_stage' training-loop state")
    version = payload.get("format_version", STAGE_FORMAT_VERSION)
    if version > STAGE_FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: stage checkpoint format {version} is newer than this uncle-bench reads "
            f"({STAGE_FORMAT_VERSION}); upgrade uncle-bench"
        )
    return StageCheckpoint(
        stage=int(payload["stage"]),
        stage_key=payload["stage_key"],
        model_name=payload["model_name"],
        setting=payload.get("setting", ""),
        model=payload["model"],
        optimizer=payload["optimizer"],
        strategy=payload["strategy"],
        rng=payload["rng"],
        stream=payload.get("stream", {}),
        config=payload.get("config", {}),
        loss_history=payload.get("loss_history", []),
        step=None if payload.get("step") is None else int(payload["step"]),
        in_stage=payload.get("in_stage"),
    )
