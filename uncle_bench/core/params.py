"""Parameter and state helpers for strategies that keep per-parameter tensors (EWC, LwF, ANCL).

* :func:`named_depth_parameters`: what a regulariser acts on (``model.depth_parameters()``),
  keyed by their ``named_parameters()`` names so that stored tensors survive a resume.
* :func:`snapshot`, :func:`to_cpu`, :func:`to_device`: copies of such tensor dicts.
* :func:`frozen_copy`, :func:`trainable_copy`: a copy of the model (without its gradients).
* :func:`require`, :func:`check_tensors_match`: state validation whose errors name the key.
"""

from __future__ import annotations

import copy
from typing import Any, Iterable, Mapping

import torch
from torch import nn

from uncle_bench.core.interfaces import DepthModel

__all__ = [
    "named_depth_parameters",
    "snapshot",
    "to_cpu",
    "to_device",
    "frozen_copy",
    "trainable_copy",
    "module_device",
    "require",
    "check_tensors_match",
]


def module_device(module: nn.Module) -> torch.device:
    """The device of ``module``'s first parameter (CPU for a module without parameters)."""
    for parameter in module.parameters():
        return parameter.device
    return torch.device("cpu")


def trainable_copy(model: DepthModel) -> DepthModel:
    """A deep copy of ``model`` in train mode, without the gradients ``deepcopy`` would copy."""
    clone = copy.deepcopy(model)
    for p in clone.parameters():
        p.grad = None
    clone.train()
    return clone


def frozen_copy(model: DepthModel) -> DepthModel:
    """A deep copy of ``model`` in eval mode with ``requires_grad`` off (a teacher, an anchor)."""
    clone = copy.deepcopy(model)
    for p in clone.parameters():
        p.grad = None
    clone.eval()
    clone.requires_grad_(False)
    return clone


def named_depth_parameters(model: DepthModel) -> dict[str, nn.Parameter]:
    """``model.depth_parameters()`` keyed by their names in ``model.named_parameters()``."""
    wanted = {id(p) for p in model.depth_parameters()}
    named = {name: p for name, p in model.named_parameters() if id(p) in wanted}
    if len(named) != len(wanted):
        raise ValueError(
            f"model {type(model).__name__}: depth_parameters() returns parameters that are not "
            "in named_parameters()"
        )
    return named


def snapshot(params: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached copies of ``params`` (same device)."""
    return {name: p.detach().clone() for name, p in params.items()}


def to_cpu(tensors: Mapping[str, torch.Tensor] | None) -> dict[str, torch.Tensor] | None:
    """Detached CPU copies of ``tensors`` (a name -> tensor mapping), for a strategy's
    ``state_dict()``: a stage checkpoint then loads on any device, and later training cannot
    change the saved values. ``None`` (nothing computed yet) stays ``None``."""
    if tensors is None:
        return None
    return {name: t.detach().cpu().clone() for name, t in tensors.items()}


def to_device(tensors: Mapping[str, torch.Tensor] | None, device) -> dict[str, torch.Tensor] | None:
    """``tensors`` (a name -> tensor mapping) moved to ``device`` (a ``torch.device`` or its
    name, e.g. ``ctx.device``), e.g. a loaded Fisher before it meets the model's parameters. A
    tensor already there is the same object, not a copy; ``None`` stays ``None``."""
    if tensors is None:
        return None
    return {name: t.to(device) for name, t in tensors.items()}


def require(state: Mapping[str, Any], keys: Iterable[str], strategy: str) -> None:
    """Raise ``ValueError`` naming the first key of ``keys`` missing from ``state``."""
    if not isinstance(state, Mapping):
        raise ValueError(f"strategy {strategy!r}: state must be a mapping, got {type(state).__name__}")
    for key in keys:
        if key not in state:
            raise ValueError(
                f"strategy {strategy!r}: state has no {key!r} key (got {sorted(state)}); "
                f"was it written by another strategy?"
            )


def check_tensors_match(
    stored: Mapping[str, torch.Tensor], params: Mapping[str, torch.Tensor], what: str, strategy: str
) -> None:
    """Stored per-parameter tensors must have exactly the parameters' names and shapes."""
    missing = sorted(set(params) - set(stored))
    extra = sorted(set(stored) - set(params))
    if missing or extra:
        raise ValueError(
            f"strategy {strategy!r}: stored {what} does not match the model's depth parameters "
            f"(missing {missing[:3]}{'...' if len(missing) > 3 else ''}, "
            f"unexpected {extra[:3]}{'...' if len(extra) > 3 else ''})"
        )
    for name, p in params.items():
        if tuple(stored[name].shape) != tuple(p.shape):
            raise ValueError(
                f"strategy {strategy!r}: stored {what}[{name!r}] has shape "
                f"{tuple(stored[name].shape)}, the parameter has {tuple(p.shape)}"
            )
