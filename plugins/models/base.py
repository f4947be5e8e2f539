"""Shared machinery of the three paper models (a :class:`DepthModel` subclass).

* :func:`inverse_depth_to_depth`: the official output head ``d = d_min / (s + d_min / d_max)``
  for ``s`` in [0, 1] (a sigmoid read as scaled inverse depth). ``s = 0`` gives ``d_max``; ``s = 1``
  gives ``d_min / (1 + d_min / d_max)``, slightly *below* ``d_min`` (0.0988 m for 0.1/8, 1.478 m
  for 1.5/100). We keep that official behaviour (no clamp), so an imported checkpoint computes the
  same function; :attr:`PaperModel.prediction_range` reports the exact bounds.
* A small pose cache: the loss (:func:`uncle_bench.api.ops.unsupervised_loss`) calls
  ``forward_pose(I_t, I_tau)`` before ``extra_losses(batch, depth)``; VOICED's pose-consistency
  and FusionNet's prior-depth terms reuse those poses (matched by tensor identity) instead of
  running the pose network again, as the official code does. Only the last few calls made with
  gradients in training mode are kept, and the cache is cleared by ``extra_losses``.
* Official checkpoints: a subclass declares its file layout as :attr:`PaperModel.official_layout`
  (read by :mod:`.official_import`) and may override :meth:`PaperModel.after_official_import`.
* Official loss: a subclass declares its family's loss conventions as
  :attr:`PaperModel.official_loss` (a :class:`~uncle_bench.api.ops.LossVariant`), used under
  ``loss.variant = "official"`` (the ``paper`` preset).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch

from uncle_bench.api import DepthModel
from uncle_bench.api.ops import UNIFIED, LossVariant

from .layers import count_parameters
from .official_import import OfficialLayout

__all__ = ["inverse_depth_to_depth", "PaperModel"]

_POSE_CACHE_SIZE = 4


def inverse_depth_to_depth(s: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """``d_min / (s + d_min / d_max)``: ``s`` in [0, 1] -> depth in metres."""
    return min_depth / (s + min_depth / max_depth)


class PaperModel(DepthModel):
    """Base class of ``voiced``, ``fusionnet`` and ``kbnet``."""

    official_parameters: dict[str, int] = {}
    uses_pose_cache = True  # extra_losses reuses the loss's poses
    #: the official checkpoint files of this model (read by :mod:`.official_import`)
    official_layout: ClassVar[OfficialLayout | None] = None
    #: the official code's loss conventions for this model (``loss.variant = "official"``)
    official_loss: ClassVar[LossVariant] = UNIFIED

    def __init__(self, setting, min_depth, max_depth):
        super().__init__(setting, min_depth, max_depth)
        self._pose_cache: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    @property
    def fast_loss_kernels(self) -> bool:
        """The shared loss's fast kernels follow the ``paths`` option: on in training (fast by
        default), off in evaluation (exact by default)."""
        return self.options.paths.fast(self.training)

    # -- output range -------------------------------------------------------------------------

    @property
    def prediction_range(self) -> tuple[float, float]:
        """Exact ``(lowest, highest)`` depth the output head can produce (metres)."""
        return self.min_depth / (1.0 + self.min_depth / self.max_depth), self.max_depth

    # -- pose with cache ----------------------------------------------------------------------

    def forward_pose(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        pose = self.pose_net(image_t, image_tau)
        if self.uses_pose_cache and self.training and torch.is_grad_enabled():
            self._pose_cache.append((image_t, image_tau, pose))
            del self._pose_cache[:-_POSE_CACHE_SIZE]
        return pose

    def cached_pose(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        """The pose computed for exactly these tensors in this step, or a fresh one."""
        for a, b, pose in reversed(self._pose_cache):
            if a is image_t and b is image_tau:
                return pose
        return self.pose_net(image_t, image_tau)

    def clear_cache(self) -> None:
        self._pose_cache.clear()

    def train(self, mode: bool = True):
        self.clear_cache()
        return super().train(mode)

    def __getstate__(self):  # deep copies / pickles never carry per-step tensors
        state = self.__dict__.copy()
        state["_pose_cache"] = []
        return state

    # -- official checkpoints -----------------------------------------------------------------

    def after_official_import(self, info: dict[str, Any]) -> None:
        """Called by :func:`.official_import.import_official_checkpoint` once the official files
        (``info``: ``depth_checkpoint``, ``train_step``, ``pose_checkpoint``) are loaded."""

    # -- info ---------------------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Architecture configuration for :meth:`describe` (subclasses extend it)."""
        return {}

    def parameter_breakdown(self) -> dict[str, int]:
        """Parameter counts per named sub-network (subclasses extend it)."""
        return {}

    def describe(self) -> dict[str, Any]:
        info = super().describe()
        info["depth_network_parameters"] = count_parameters(self.depth_net)
        info["pose_network"] = type(self.pose_net).__name__
        info["prediction_range"] = list(self.prediction_range)
        info["parameter_breakdown"] = self.parameter_breakdown()
        info["official_parameters"] = dict(self.official_parameters)
        info["config"] = self.config()
        options = getattr(self, "options", None)
        info["options"] = options.model_dump() if options is not None else {}
        return info
