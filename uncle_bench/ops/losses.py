"""The unsupervised depth-completion loss, in two variants: ``unified`` and each model's ``official``.

``L = w_co (Lc_{t-1} + Lc_{t+1}) + w_st (Ls_{t-1} + Ls_{t+1}) + w_sz Lsz + w_sm Lsm``
``    [+ model.extra_losses(...)]`` (paper eq. "objective_function"; spec 3.2-3.3).

The three official model families compute the shared terms differently (spec, Addendum). A
:class:`LossVariant` names those conventions, and ``loss.variant`` (:class:`LossWeights`) picks one:

* ``unified`` (:data:`UNIFIED`; the default outside the ``paper`` preset): one definition for every
  model, so that models are compared under the same objective. It is the VOICED/FusionNet
  convention: SSIM with reflection padding 1 and 3 x 3 average pooling (a full H x W map), colour
  and structure terms as plain means over (n, h, w) of the channel sums, and the sparse-depth target
  *not* clamped to the model's maximum depth (VOICED).
* ``official`` (the ``paper`` preset's default): the model's own ``official_loss`` (a
  :class:`LossVariant`; a model without one gets :data:`UNIFIED`). KBNet's is an unpadded SSIM
  whose (H-2) x (W-2) map is resized back to H x W with nearest neighbour (``valid_nearest``),
  colour and SSIM sums divided per sample by the sum of the image weights (``weight_sum``), and the
  sparse target clamped to ``d_max``; FusionNet's the clamp; VOICED's is the unified one.

Model-specific terms (VOICED's pose consistency, FusionNet's prior depth) come from
``model.extra_losses`` under both variants: they belong to the model, not to the shared objective.

The image weight ``w`` of the colour and SSIM terms is ``batch.image_validity`` (the pixels that
come from the image and not from augmentation padding; ``None`` = all ones), as the official
``validity_map_image0``. Warped images are sampled with border padding and **not** masked by the
``inside`` map of :func:`uncle_bench.ops.geometry.warp` (no auto-masking, no min-reprojection), as
in the official code; ``LossWeights.out_of_view = "mask"`` multiplies the image weight by that map
(without gradient) instead, and ``LossWeights.smoothness_order = 2`` smooths second differences.
Smoothness acts on metric depth (``LossWeights.smoothness`` can normalise it first,
:func:`smoothness_target`) with the edge weight ``exp(-a |grad I|)``, ``a =
LossWeights.edge_sharpness`` (1 official); ``LossWeights.per_setting`` holds values for one
setting.
Outlier removal (7 x 7, 1.5 m) filters the sparse-depth target.

Where this code differs from the official code on purpose: a denominator that would be 0 (a sample
without sparse points, an all-zero image weight) is clamped to 1e-8, so that sample contributes 0
instead of NaN.

All functions are free of host syncs (no ``.item()``, no branching on tensor values).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Literal

import torch
import torch.nn.functional as F
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    model_serializer,
    model_validator,
)

from uncle_bench.core.interfaces import DepthModel
from uncle_bench.core.options import check_per_setting, for_setting
from uncle_bench.core.samples import Batch
from uncle_bench.ops.box_filter import box_mean3
from uncle_bench.ops.geometry import warp

__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "ssim",
    "color_loss",
    "structure_loss",
    "sparse_depth_loss",
    "smoothness_loss",
    "smoothness_target",
    "remove_outliers",
    "LossWeights",
    "LossVariant",
    "UNIFIED",
    "resolve_loss_variant",
    "unsupervised_loss",
]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


SSIMPadding = Literal["reflect", "valid_nearest"]
Normalisation = Literal["mean", "weight_sum"]


def ssim(x: torch.Tensor, y: torch.Tensor, *, padding: Literal["reflect", "valid"] = "reflect",
         fast: bool = False) -> torch.Tensor:
    """SSIM map of ``x`` and ``y`` ``(N, C, H, W)`` (images in [0, 1]).

    Local statistics are 3 x 3 means:
    ``SSIM = ((2 mu_x mu_y + C1)(2 s_xy + C2)) / ((mu_x^2 + mu_y^2 + C1)(s_x + s_y + C2))``
    with ``s_x = E[x^2] - mu_x^2``, ``s_xy = E[xy] - mu_x mu_y``, ``C1 = 0.01^2``, ``C2 = 0.03^2``.
    ``padding="reflect"`` pads both images by 1 pixel (reflection) and returns ``(N, C, H, W)``;
    ``"valid"`` does not pad and returns ``(N, C, H-2, W-2)`` (KBNet's official SSIM).
    ``fast``: the 3 x 3 means as separable box sums (:func:`~uncle_bench.ops.box_filter.box_mean3`,
    equal to ``avg_pool2d`` to float32 rounding) instead of ``F.avg_pool2d``.
    """
    if padding == "reflect":
        x = F.pad(x, (1, 1, 1, 1), mode="reflect")
        y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    elif padding != "valid":
        raise ValueError(f"ssim padding must be 'reflect' or 'valid', got {padding!r}")
    mean = box_mean3 if fast else _avg_pool3
    mu_x = mean(x)
    mu_y = mean(y)
    sigma_x = mean(x * x) - mu_x * mu_x
    sigma_y = mean(y * y) - mu_y * mu_y
    sigma_xy = mean(x * y) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return numerator / denominator


def _avg_pool3(x: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(x, 3, 1)


def _weighted_channel_sum(
    per_pixel: torch.Tensor, weight: torch.Tensor | None, normalisation: Normalisation = "mean"
) -> torch.Tensor:
    """``mean_{n,h,w}(sum_c w f)`` (``"mean"``) or ``mean_n(sum_{c,h,w} w f / sum_{h,w} w)``
    (``"weight_sum"``, ``w`` ``(N, 1, H, W)``; ``None`` = 1; a zero sum is clamped to 1e-8)."""
    if normalisation == "mean":
        if weight is not None:
            per_pixel = weight * per_pixel
        return per_pixel.sum(dim=1).mean()
    if normalisation != "weight_sum":
        raise ValueError(f"normalisation must be 'mean' or 'weight_sum', got {normalisation!r}")
    n = per_pixel.shape[0]
    if weight is None:
        weight = per_pixel.new_ones((n, 1, *per_pixel.shape[-2:]))
    numerator = (weight * per_pixel).reshape(n, -1).sum(1)
    denominator = weight.expand(n, -1, -1, -1)[:, :1].reshape(n, -1).sum(1).clamp(min=1e-8)
    return (numerator / denominator).mean()


def color_loss(
    target: torch.Tensor,
    reconstruction: torch.Tensor,
    weight: torch.Tensor | None = None,
    *,
    normalisation: Normalisation = "mean",
) -> torch.Tensor:
    """``mean_{n,h,w}( sum_c w |I - Î| )`` (scalar), or with ``normalisation="weight_sum"``
    ``mean_n( sum_{c,h,w} w |I - Î| / sum_{h,w} w )`` (KBNet's official normalisation).

    Args:
        target: ``I`` ``(N, C, H, W)``.
        reconstruction: ``Î`` ``(N, C, H, W)``.
        weight: ``w`` ``(N, 1, H, W)`` (broadcastable to ``(N, C, H, W)`` for ``"mean"``);
            ``None`` = 1.
    """
    return _weighted_channel_sum((target - reconstruction).abs(), weight, normalisation)


def structure_loss(
    target: torch.Tensor,
    reconstruction: torch.Tensor,
    weight: torch.Tensor | None = None,
    *,
    padding: SSIMPadding = "reflect",
    normalisation: Normalisation = "mean",
    fast: bool = False,
) -> torch.Tensor:
    """``mean_{n,h,w}( sum_c w clamp((1 - SSIM(Î, I)) / 2, 0, 1) )`` (scalar); see :func:`ssim`
    (``fast`` is its fast kernel).

    ``padding="reflect"``: the reflection-padded H x W SSIM map (VOICED, FusionNet, unified);
    ``"valid_nearest"``: the unpadded (H-2) x (W-2) map of ``clamp((1 - SSIM) / 2, 0, 1)``
    resized back to H x W with nearest neighbour (``F.interpolate``), as KBNet's official code.
    ``normalisation`` and the other arguments as :func:`color_loss`.
    """
    if padding == "reflect":
        dissimilarity = torch.clamp(
            (1.0 - ssim(reconstruction, target, fast=fast)) / 2.0, 0.0, 1.0)
    elif padding == "valid_nearest":
        dissimilarity = torch.clamp(
            (1.0 - ssim(reconstruction, target, padding="valid", fast=fast)) / 2.0, 0.0, 1.0
        )
        dissimilarity = F.interpolate(dissimilarity, size=target.shape[-2:], mode="nearest")
    else:
        raise ValueError(f"padding must be 'reflect' or 'valid_nearest', got {padding!r}")
    return _weighted_channel_sum(dissimilarity, weight, normalisation)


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


def smoothness_loss(
    depth: torch.Tensor, image: torch.Tensor, order: int = 1, edge_sharpness: float = 1.0
) -> torch.Tensor:
    """Edge-aware smoothness on metric depth (scalar, metres per pixel).

    ``mean(exp(-a mean_c |dx I|) |dx d|) + mean(exp(-a mean_c |dy I|) |dy d|)`` with forward
    differences ``dx f = f[..., :, :-1] - f[..., :, 1:]`` (and likewise along y); ``a =
    edge_sharpness``. ``order=1``, ``a=1`` is the official form. A larger ``a`` frees depth
    steps at fainter image edges (at ``a=10`` an intensity step of 0.1, a hazy skyline at twin
    resolution, keeps 37 % of the penalty instead of 90 %). ``order=2`` penalises the second
    differences ``|dxx d|`` (``|dyy d|``) instead, each weighted by ``exp(-a max(|dx I|,
    |dx I|'))`` of the two image gradients it spans (an image edge on either side frees it): a
    plane in the quantity smoothed (a road, in inverse depth) costs nothing.

    Args:
        depth: ``d`` ``(N, 1, H, W)`` metres.
        image: ``I`` ``(N, C, H, W)`` in [0, 1].
        order: 1 or 2.
        edge_sharpness: ``a`` (> 0).
    """
    depth_dx = depth[..., :, :-1] - depth[..., :, 1:]
    depth_dy = depth[..., :-1, :] - depth[..., 1:, :]
    image_dx = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    image_dy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    if edge_sharpness != 1.0:
        image_dx = image_dx * edge_sharpness
        image_dy = image_dy * edge_sharpness
    if order == 1:
        return (torch.exp(-image_dx) * depth_dx.abs()).mean() + (
            torch.exp(-image_dy) * depth_dy.abs()
        ).mean()
    if order != 2:
        raise ValueError(f"smoothness order must be 1 or 2, got {order!r}")
    weight_x = torch.exp(-torch.maximum(image_dx[..., :, :-1], image_dx[..., :, 1:]))
    weight_y = torch.exp(-torch.maximum(image_dy[..., :-1, :], image_dy[..., 1:, :]))
    depth_dxx = (depth_dx[..., :, :-1] - depth_dx[..., :, 1:]).abs()
    depth_dyy = (depth_dy[..., :-1, :] - depth_dy[..., 1:, :]).abs()
    return (weight_x * depth_dxx).mean() + (weight_y * depth_dyy).mean()


SmoothnessTarget = Literal["metric", "mean_normalised", "mean_normalised_inverse"]


def smoothness_target(depth: torch.Tensor, target: SmoothnessTarget = "metric") -> torch.Tensor:
    """What :func:`smoothness_loss` acts on (``depth`` ``(N, 1, H, W)``, metres):

    * ``"metric"``: the depth itself (the official form);
    * ``"mean_normalised"``: each sample's depth over its mean, ``d / mean_{h,w} d`` (independent
      of the scene's scale);
    * ``"mean_normalised_inverse"``: each sample's inverse depth over its mean,
      ``(1/d) / mean_{h,w}(1/d)``, as Monodepth2's smoothness: far pixels (sky, the end of a
      street) differ little in inverse depth, so the term does not drag them towards each other.

    The means are not detached (as Monodepth2); they are clamped to 1e-8.
    """
    if target == "metric":
        return depth
    if target == "mean_normalised":
        return depth / depth.mean(dim=(1, 2, 3), keepdim=True).clamp(min=1e-8)
    if target == "mean_normalised_inverse":
        inverse = 1.0 / depth.clamp(min=1e-8)
        return inverse / inverse.mean(dim=(1, 2, 3), keepdim=True).clamp(min=1e-8)
    raise ValueError(
        "smoothness target must be 'metric', 'mean_normalised' or 'mean_normalised_inverse', "
        f"got {target!r}"
    )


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


LossVariantName = Literal["unified", "official"]


class LossWeights(BaseModel):
    """Weights of the unsupervised loss; defaults are the official CL scripts' (spec 3.4). Also
    ``variant``: which :class:`LossVariant` the shared terms follow (``loss.variant``)."""

    model_config = ConfigDict(extra="forbid")

    w_color: float = Field(0.15, ge=0)
    w_structure: float = Field(0.95, ge=0)
    w_sparse_depth: float = Field(2.0, ge=0)
    w_smoothness: float = Field(2.0, ge=0)
    variant: LossVariantName = Field(
        "unified",
        description="'unified': one definition for every model; 'official': the model's own "
        "official_loss (the paper preset's default)",
    )
    smoothness: SmoothnessTarget = Field(
        "metric",
        description="what the smoothness term acts on: 'metric' depth (official), each "
        "sample's depth over its mean ('mean_normalised') or its inverse depth over the mean "
        "inverse depth ('mean_normalised_inverse', as Monodepth2)",
    )
    smoothness_order: Literal[1, 2] = Field(
        1,
        description="1: first differences (official); 2: second differences, under which a plane "
        "of the smoothed quantity is free (a road, in inverse depth)",
    )
    edge_sharpness: float = Field(
        1.0,
        gt=0,
        description="a in the smoothness term's edge weight exp(-a |grad I|): 1 (official); "
        "larger values free depth steps at fainter image edges",
    )
    out_of_view: Literal["border", "mask"] = Field(
        "border",
        description="reprojections that leave the source frame: sampled from its 'border' "
        "(official), or 'mask'ed out of the colour and structure terms (the mask is computed "
        "without gradient, so depth is not pushed towards or away from the frame's edge)",
    )
    per_setting: dict[Literal["indoor", "outdoor"], dict[str, Any]] = Field(
        default_factory=dict,
        description="values that replace the ones above for a model of that setting, e.g. "
        "{outdoor: {w_smoothness: 0.05}}",
    )

    @model_validator(mode="after")
    def _check_per_setting(self) -> "LossWeights":
        check_per_setting(self)
        return self

    def for_setting(self, setting: str | None) -> "LossWeights":
        """These weights with ``per_setting[setting]`` applied (``self`` when there is none)."""
        return for_setting(self, setting)

    @model_serializer(mode="wrap")
    def _omit_default_variant(self, handler):
        # at their defaults ``variant``, ``smoothness`` and ``per_setting`` are left out of the
        # dump, so such a config has the stage keys (which hash this dump) of one without them
        data = handler(self)
        if isinstance(data, dict):
            for key, default in (
                ("variant", "unified"), ("smoothness", "metric"), ("smoothness_order", 1),
                ("edge_sharpness", 1.0),
                ("out_of_view", "border"), ("per_setting", {}),
            ):
                if key in data and data[key] == default:
                    data.pop(key)
        return data


@dataclass(frozen=True)
class LossVariant:
    """How the shared loss terms are computed: one model family's official conventions.

    * ``ssim_padding``: ``"reflect"`` (VOICED, FusionNet) or ``"valid_nearest"`` (KBNet: no
      padding, the (H-2) x (W-2) map nearest-resized to H x W), :func:`structure_loss`;
    * ``photometric_normalisation``: ``"mean"`` (plain mean over (n, h, w)) or ``"weight_sum"``
      (KBNet: per sample, divided by the sum of the image weights), colour and SSIM terms;
    * ``clamp_sparse_depth``: clamp the sparse-depth target to ``model.max_depth`` (KBNet,
      FusionNet);
    * ``model_terms``: names of the terms the model's ``extra_losses`` adds to its official
      objective (descriptive: they are computed under both variants).

    :data:`UNIFIED` (the defaults) is ``loss.variant = "unified"``. A model declares its own as the
    class attribute ``official_loss`` (no attribute: :data:`UNIFIED`).
    """

    ssim_padding: SSIMPadding = "reflect"
    photometric_normalisation: Normalisation = "mean"
    clamp_sparse_depth: bool = False
    model_terms: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.ssim_padding not in ("reflect", "valid_nearest"):
            raise ValueError(f"ssim_padding must be 'reflect' or 'valid_nearest', got {self.ssim_padding!r}")
        if self.photometric_normalisation not in ("mean", "weight_sum"):
            raise ValueError(
                "photometric_normalisation must be 'mean' or 'weight_sum', "
                f"got {self.photometric_normalisation!r}"
            )

    def differences(self, other: "LossVariant | None" = None) -> dict[str, tuple[Any, Any]]:
        """``{field: (self's value, other's value)}`` for the shared-term conventions that differ
        from ``other`` (default :data:`UNIFIED`); ``model_terms`` is not compared."""
        other = UNIFIED if other is None else other
        out = {}
        for f in fields(self):
            if f.name == "model_terms":
                continue
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if mine != theirs:
                out[f.name] = (mine, theirs)
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-ready: every field, and ``differs_from_unified`` (see :meth:`differences`)."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["model_terms"] = list(self.model_terms)
        out["differs_from_unified"] = {k: list(v) for k, v in self.differences().items()}
        return out


#: ``loss.variant = "unified"``: reflection-padded SSIM, plain means, no sparse-depth clamp.
UNIFIED = LossVariant()


def resolve_loss_variant(model: DepthModel, variant: LossVariantName | LossVariant) -> LossVariant:
    """The :class:`LossVariant` that ``variant`` means for ``model``: ``"unified"`` ->
    :data:`UNIFIED`, ``"official"`` -> ``model.official_loss`` (:data:`UNIFIED` if it has none)."""
    if isinstance(variant, LossVariant):
        return variant
    if variant == "unified":
        return UNIFIED
    if variant != "official":
        raise ValueError(f"loss variant must be 'unified' or 'official', got {variant!r}")
    official = getattr(model, "official_loss", UNIFIED)
    if not isinstance(official, LossVariant):
        raise TypeError(
            f"model {getattr(model, 'name', type(model).__name__)!r}: official_loss must be a "
            f"LossVariant, got {type(official).__name__}"
        )
    return official


def unsupervised_loss(
    model: DepthModel,
    batch: Batch,
    weights: LossWeights | None = None,
    outlier_removal: bool = True,
    *,
    clamp_sparse_depth: bool = False,
    pose_source: str = "network",
    variant: LossVariant | LossVariantName | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """The unsupervised loss of ``model`` on one ``batch``.

    ``d = model.forward_depth(I_t, z, v, K)``; ``g_{tau t} = model.forward_pose(I_t, I_tau)`` for
    ``tau`` in {prev, next}; ``Î_tau = warp(I_tau, d, K, g_{tau t})``. With ``V`` the variant
    (``variant``, else ``weights.variant``, resolved by :func:`resolve_loss_variant`) and
    ``w = batch.image_validity`` (``None`` = 1), the terms (already weighted) are:

    * ``color = w_color (Lc(I_t, Î_prev) + Lc(I_t, Î_next))``  (:func:`color_loss` with ``w``
      and ``V.photometric_normalisation``)
    * ``structure = w_structure (Ls(...) + Ls(...))``  (:func:`structure_loss` with ``w``,
      ``V.ssim_padding`` and ``V.photometric_normalisation``)
    * ``sparse_depth = w_sparse_depth Lsz(d, z', v')`` with ``(z', v')`` the outlier-filtered
      sparse depth (:func:`remove_outliers`) when ``outlier_removal``, else ``(z, v)``;
      with ``V.clamp_sparse_depth`` (or ``clamp_sparse_depth``) z' is clamped to
      ``model.max_depth``
    * ``smoothness = w_smoothness Lsm(d', I_t)``  (:func:`smoothness_loss`) with ``d' = d``
      (``weights.smoothness == "metric"``), or the normalised depth or inverse depth of
      :func:`smoothness_target`
    * plus every term of ``model.extra_losses(batch', d)`` (a name clash raises ``ValueError``).

    ``weights.per_setting[model.setting]``, when given, first replaces the weights it names
    (:meth:`LossWeights.for_setting`).

    ``pose_source="dataset"`` warps with the batch's given poses ``batch.pose_prev/pose_next``
    instead of the pose network (the pose network then gets no gradient from these terms). The
    ``batch'`` that ``extra_losses`` sees carries ``pose_prev/pose_next`` only when the loss warped
    with them: with ``pose_source="network"`` they are ``None`` there (the poses were the pose
    network's), so a model-specific term can use the same poses as the photometric terms.

    A model whose ``fast_loss_kernels`` is true (:attr:`DepthModel.fast_loss_kernels`) gets the
    SSIM's fast kernel (``structure_loss(..., fast=True)``); every other model the stock one.

    Returns:
        ``(total, terms, depth)``: ``total = sum(terms.values())`` (scalar), the named terms, and
        the predicted depth ``(N, 1, H, W)`` (metres) so a strategy can reuse it.
    """
    weights = weights if weights is not None else LossWeights()
    weights = weights.for_setting(getattr(model, "setting", None))
    variant = resolve_loss_variant(model, variant if variant is not None else weights.variant)
    image = batch.image
    image_weight = batch.image_validity
    if image_weight is not None and (
        image_weight.dim() != 4 or image_weight.shape[1] != 1
        or image_weight.shape[0] != image.shape[0] or image_weight.shape[-2:] != image.shape[-2:]
    ):
        raise ValueError(
            f"batch.image_validity must be (N, 1, H, W) like the image {tuple(image.shape)}, got "
            f"{tuple(image_weight.shape)} (dataset {batch.dataset!r})"
        )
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
    normalisation = variant.photometric_normalisation
    fast_kernels = bool(getattr(model, "fast_loss_kernels", False))
    for i, source in enumerate((batch.prev, batch.next)):
        pose = model.forward_pose(image, source) if pose_source == "network" else given[i]
        reconstruction, inside = warp(source, depth, batch.intrinsics, pose)
        weight = image_weight
        if weights.out_of_view == "mask":
            inside = inside.detach().to(image.dtype)
            weight = inside if image_weight is None else image_weight * inside
        color = color + color_loss(image, reconstruction, weight, normalisation=normalisation)
        structure = structure + structure_loss(
            image, reconstruction, weight, padding=variant.ssim_padding,
            normalisation=normalisation, fast=fast_kernels,
        )

    if outlier_removal:
        target, target_validity = remove_outliers(batch.sparse_depth)
        target_validity = target_validity * batch.validity
    else:
        target, target_validity = batch.sparse_depth, batch.validity
    if clamp_sparse_depth or variant.clamp_sparse_depth:
        target = target.clamp(max=model.max_depth)

    terms: dict[str, torch.Tensor] = {
        "color": weights.w_color * color,
        "structure": weights.w_structure * structure,
        "sparse_depth": weights.w_sparse_depth
        * sparse_depth_loss(depth, target, target_validity),
        "smoothness": weights.w_smoothness
        * smoothness_loss(
            smoothness_target(depth, weights.smoothness), image, order=weights.smoothness_order,
            edge_sharpness=weights.edge_sharpness,
        ),
    }
    seen = batch
    if pose_source == "network" and (batch.pose_prev is not None or batch.pose_next is not None):
        seen = replace(batch, pose_prev=None, pose_next=None)
    extra = model.extra_losses(seen, depth)
    clash = sorted(set(extra) & set(terms))
    if clash:
        raise ValueError(f"model.extra_losses() returned reserved term names {clash}")
    terms.update(extra)
    total = torch.stack([value.reshape(()) for value in terms.values()]).sum()
    return total, terms, depth
