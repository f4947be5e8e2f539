"""The unsupervised depth-completion loss: one definition for every model.

``L = w_co (Lc_{t-1} + Lc_{t+1}) + w_st (Ls_{t-1} + Ls_{t+1}) + w_sz Lsz + w_sm Lsm``
``    [+ model.extra_losses(...)]`` (paper eq. "objective_function"; spec 3.2-3.3).

Which variant, and why. The three official model families compute the photometric terms
differently (spec, Addendum): KBNet's SSIM is unpadded and nearest-resized back to H x W and it
divides the colour/SSIM sums by the sum of the weights; VOICED and FusionNet reflection-pad the
3 x 3 SSIM and take plain means. A benchmark that compares models must score all of them with
the same objective, so this module implements the **VOICED/FusionNet variant** for everyone:

* SSIM with reflection padding 1 and 3 x 3 average pooling (a full H x W map, no resize; the
  border pixels are treated like the others);
* colour and structure terms are plain means over (n, h, w) of the channel sums (the image
  weight is all ones in the official code, so the normalisations would agree there anyway);
* the sparse-depth target is *not* clamped to the model's maximum depth by default (VOICED);
  ``clamp_sparse_depth=True`` gives the KBNet/FusionNet behaviour.

Warped images are sampled with border padding and **not** masked by the ``inside`` map of
:func:`uncle_bench.ops.geometry.warp` (no auto-masking, no min-reprojection), as in the official code.
Smoothness acts on metric depth. Outlier removal (7 x 7, 1.5 m) filters the sparse-depth target.

All functions are free of host syncs (no ``.item()``, no branching on tensor values).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field

from uncle_bench.core.interfaces import DepthModel
from uncle_bench.core.samples import Batch
from uncle_bench.ops.geometry import warp

__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "ssim",
    "color_loss",
    "structure_loss",
    "sparse_depth_loss",
    "smoothness_loss",
    "remove_outliers",
    "LossWeights",
    "unsupervised_loss",
]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM map ``(N, C, H, W)`` of ``x`` and ``y`` ``(N, C, H, W)`` (images in [0, 1]).

    Local statistics are 3 x 3 means after reflection padding by 1 pixel:
    ``SSIM = ((2 mu_x mu_y + C1)(2 s_xy + C2)) / ((mu_x^2 + mu_y^2 + C1)(s_x + s_y + C2))``
    with ``s_x = E[x^2] - mu_x^2``, ``s_xy = E[xy] - mu_x mu_y``, ``C1 = 0.01^2``, ``C2 = 0.03^2``.
    """
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return numerator / denominator


def _weighted_channel_sum(per_pixel: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    if weight is not None:
        per_pixel = weight * per_pixel
    return per_pixel.sum(dim=1).mean()


def color_loss(
    target: torch.Tensor, reconstruction: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """``mean_{n,h,w}( sum_c w |I - Î| )`` (scalar).

    Args:
        target: ``I`` ``(N, C, H, W)``.
        reconstruction: ``Î`` ``(N, C, H, W)``.
        weight: ``w`` broadcastable to ``(N, C, H, W)`` (e.g. ``(N, 1, H, W)``); ``None`` = 1.
    """
    return _weighted_channel_sum((target - reconstruction).abs(), weight)


def structure_loss(
    target: torch.Tensor, reconstruction: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """``mean_{n,h,w}( sum_c w clamp((1 - SSIM(Î, I)) / 2, 0, 1) )`` (scalar); see :func:`ssim`.

    Arguments as :func:`color_loss`.
    """
    dissimilarity = torch.clamp((1.0 - ssim(reconstruction, target)) / 2.0, 0.0, 1.0)
    return _weighted_channel_sum(dissimilarity, weight)


def sparse_depth_loss(
    depth: torch.Tensor, sparse_depth: torch.Tensor, validity: torch.Tensor
) -> torch.Tensor:
    """``mean_n( sum_{h,w} v |d - z| / sum_{h,w} v )`` (scalar, metres).

    Args:
        depth: ``d`` ``(N, 1, H, W)`` predicted, metres.
        sparse_depth: ``z`` ``(N, 1, H, W)`` metres.
        validity: ``v`` ``(N, 1, H, W)`` in {0, 1}. A sample with no valid point contributes 0
            (its denominator is clamped to 1e-8; no branching).
    """
    n = depth.shape[0]
    numerator = (validity * (depth - sparse_depth).abs()).reshape(n, -1).sum(1)
    denominator = validity.reshape(n, -1).sum(1).clamp(min=1e-8)
    return (numerator / denominator).mean()


def smoothness_loss(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness on metric depth (scalar, metres per pixel).

    ``mean(exp(-mean_c |dx I|) |dx d|) + mean(exp(-mean_c |dy I|) |dy d|)`` with forward
    differences ``dx f = f[..., :, :-1] - f[..., :, 1:]`` (and likewise along y).

    Args:
        depth: ``d`` ``(N, 1, H, W)`` metres.
        image: ``I`` ``(N, C, H, W)`` in [0, 1].
    """
    depth_dx = (depth[..., :, :-1] - depth[..., :, 1:]).abs()
    depth_dy = (depth[..., :-1, :] - depth[..., 1:, :]).abs()
    image_dx = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    image_dy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (torch.exp(-image_dx) * depth_dx).mean() + (torch.exp(-image_dy) * depth_dy).mean()


def remove_outliers(
    sparse_depth: torch.Tensor, kernel_size: int = 7, threshold: float = 1.5
) -> tuple[torch.Tensor, torch.Tensor]:
    """Drop sparse points that lie far behind a nearer point in their neighbourhood.

    A point ``z(x) > 0`` is dropped when ``min_{k x k window around x} z < z(x) - threshold``;
    empty pixels count as ``10 · max(z)`` of their sample (so they never win the min).

    Args:
        sparse_depth: ``(N, 1, H, W)`` metres, 0 = none.
        kernel_size: ``k`` (odd), window side in pixels.
        threshold: metres.

    Returns:
        ``(filtered_sparse_depth, filtered_validity)``, both ``(N, 1, H, W)``; dropped points are 0.
    """
    n = sparse_depth.shape[0]
    validity = sparse_depth > 0
    fill = 10.0 * sparse_depth.reshape(n, -1).amax(dim=1).reshape(n, 1, 1, 1)
    filled = torch.where(validity, sparse_depth, fill.expand_as(sparse_depth))
    min_depth = -F.max_pool2d(-filled, kernel_size, stride=1, padding=kernel_size // 2)
    keep = validity & ~(min_depth < sparse_depth - threshold)
    keep = keep.to(sparse_depth.dtype)
    return sparse_depth * keep, keep


class LossWeights(BaseModel):
    """Weights of the unsupervised loss; defaults are the official CL scripts' (spec 3.4)."""

    model_config = ConfigDict(extra="forbid")

    w_color: float = Field(0.15, ge=0)
    w_structure: float = Field(0.95, ge=0)
    w_sparse_depth: float = Field(2.0, ge=0)
    w_smoothness: float = Field(2.0, ge=0)


def unsupervised_loss(
    model: DepthModel,
    batch: Batch,
    weights: LossWeights | None = None,
    outlier_removal: bool = True,
    *,
    clamp_sparse_depth: bool = False,
    pose_source: str = "network",
) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """The unsupervised loss of ``model`` on one ``batch``.

    ``d = model.forward_depth(I_t, z, v, K)``; ``g_{tau t} = model.forward_pose(I_t, I_tau)`` for
    ``tau`` in {prev, next}; ``Î_tau = warp(I_tau, d, K, g_{tau t})``. Terms (already weighted):

    * ``color = w_color (Lc(I_t, Î_prev) + Lc(I_t, Î_next))``  (:func:`color_loss`)
    * ``structure = w_structure (Ls(...) + Ls(...))``  (:func:`structure_loss`)
    * ``sparse_depth = w_sparse_depth Lsz(d, z', v')`` with ``(z', v')`` the outlier-filtered
      sparse depth (:func:`remove_outliers`) when ``outlier_removal``, else ``(z, v)``;
      with ``clamp_sparse_depth`` z' is clamped to ``model.max_depth`` (KBNet/FusionNet)
    * ``smoothness = w_smoothness Lsm(d, I_t)``  (:func:`smoothness_loss`)
    * plus every term of ``model.extra_losses(batch, d)`` (a name clash raises ``ValueError``).

    ``pose_source="dataset"`` warps with the batch's given poses ``batch.pose_prev/pose_next``
    instead of the pose network (the pose network then gets no gradient).

    Returns:
        ``(total, terms, depth)``: ``total = sum(terms.values())`` (scalar), the named terms, and
        the predicted depth ``(N, 1, H, W)`` (metres) so a strategy can reuse it.
    """
    weights = weights if weights is not None else LossWeights()
    image = batch.image
    depth = model.forward_depth(image, batch.sparse_depth, batch.validity, batch.intrinsics)

    color = image.new_zeros(())
    structure = image.new_zeros(())
    if pose_source == "dataset":
        if batch.pose_prev is None or batch.pose_next is None:
            raise ValueError(
                f"train.pose='dataset' but dataset {batch.dataset!r} provides no relative poses"
            )
        given = (batch.pose_prev, batch.pose_next)
    elif pose_source != "network":
        raise ValueError(f"pose_source must be 'network' or 'dataset', got {pose_source!r}")
    for i, source in enumerate((batch.prev, batch.next)):
        pose = model.forward_pose(image, source) if pose_source == "network" else given[i]
        reconstruction, _ = warp(source, depth, batch.intrinsics, pose)
        color = color + color_loss(image, reconstruction)
        structure = structure + structure_loss(image, reconstruction)

    if outlier_removal:
        target, target_validity = remove_outliers(batch.sparse_depth)
        target_validity = target_validity * batch.validity
    else:
        target, target_validity = batch.sparse_depth, batch.validity
    if clamp_sparse_depth:
        target = target.clamp(max=model.max_depth)

    terms: dict[str, torch.Tensor] = {
        "color": weights.w_color * color,
        "structure": weights.w_structure * structure,
        "sparse_depth": weights.w_sparse_depth
        * sparse_depth_loss(depth, target, target_validity),
        "smoothness": weights.w_smoothness * smoothness_loss(depth, image),
    }
    extra = model.extra_losses(batch, depth)
    clash = sorted(set(extra) & set(terms))
    if clash:
        raise ValueError(f"model.extra_losses() returned reserved term names {clash}")
    terms.update(extra)
    total = torch.stack([value.reshape(()) for value in terms.values()]).sum()
    return total, terms, depth
