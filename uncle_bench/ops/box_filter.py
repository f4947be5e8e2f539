"""The 3 x 3 box mean of the SSIM term, computed separably (the loss's fast kernel).

``box_mean3(x)`` equals ``F.avg_pool2d(x, 3, stride=1)`` (no padding: ``(H-2) x (W-2)``) to
float32 rounding: it sums three columns, then three rows of those sums, then divides by 9, where
``avg_pool2d`` sums the nine values of a window in its own order. The CPU ``avg_pool2d`` and its
backward are memory-bound loops several times slower than these few whole-tensor additions; the
backward here is the adjoint box sum (the gradient zero-padded by 2, summed the same way).

:func:`uncle_bench.ops.losses.unsupervised_loss` uses it only for a model whose
``fast_loss_kernels`` is true (the paper models' training path); every other loss evaluation keeps
``avg_pool2d``, so the numbers of results computed without it do not move.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["box_mean3"]


def _box_sum3(x: torch.Tensor) -> torch.Tensor:
    """Valid 3 x 3 window sums of the last two dimensions: columns first, then rows."""
    w = x.shape[-1] - 2
    h = x.shape[-2] - 2
    cols = x[..., :, 0:w] + x[..., :, 1:w + 1]
    cols = cols + x[..., :, 2:w + 2]
    rows = cols[..., 0:h, :] + cols[..., 1:h + 1, :]
    return rows + cols[..., 2:h + 2, :]


class _BoxMean3(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        return _box_sum3(x) / 9.0

    @staticmethod
    def backward(ctx, grad):
        # each input pixel receives the gradient of the (up to) nine windows that contain it
        return _box_sum3(F.pad(grad, (2, 2, 2, 2))) / 9.0


def box_mean3(x: torch.Tensor) -> torch.Tensor:
    """``F.avg_pool2d(x, 3, stride=1)`` of ``x`` ``(..., H, W)`` (``H, W >= 3``), separably (module
    docstring); differentiable."""
    if x.shape[-1] < 3 or x.shape[-2] < 3:
        raise ValueError(f"box_mean3 needs at least 3 x 3 pixels, got {tuple(x.shape[-2:])}")
    return _BoxMean3.apply(x)
