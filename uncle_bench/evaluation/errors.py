"""Evaluation: the four depth-completion error metrics, per image, averaged over images.

Metrics (spec 5.1), on the pixels with ``min_depth < gt < max_depth`` (strict) after the
protocol's bottom-centre crop; ``gt`` and ``pred`` in metres, the prediction is not clipped:

* ``mae   = mean |1000 gt - 1000 pred|``                      (mm)
* ``rmse  = sqrt(mean (1000 gt - 1000 pred)^2)``              (mm)
* ``imae  = mean |1/(0.001 gt) - 1/(0.001 pred)|``            (1/km)
* ``irmse = sqrt(mean (1/(0.001 gt) - 1/(0.001 pred))^2)``    (1/km)

They are computed per image (in float64) and then averaged with ``nanmean`` over images (an image
without a valid pixel gives NaN and is skipped), as the official ``validate``.
"""

from __future__ import annotations

import warnings
from typing import Any, Callable

import numpy as np
import torch

from uncle_bench.core.interfaces import DatasetAdapter, DepthModel
from uncle_bench.core.params import module_device
from uncle_bench.core.samples import EvalProtocol, EvalSample
from uncle_bench.evaluation.specs import METRICS, UNITS

__all__ = ["METRICS", "UNITS", "bottom_center_crop", "error_metrics", "evaluate"]



def bottom_center_crop(x: Any, crop: tuple[int, int] | None) -> Any:
    """Bottom-centre crop of an array or tensor ``(..., H, W)`` to ``crop = (h, w)``.

    ``start_y = H - h``, ``start_x = W // 2 - w // 2``. Along an axis where the image is smaller
    than the crop the whole axis is kept (the official code wraps a negative index; we do not).
    ``crop=None`` returns ``x`` unchanged.
    """
    if crop is None:
        return x
    height, width = x.shape[-2], x.shape[-1]
    crop_h, crop_w = int(crop[0]), int(crop[1])
    if height >= crop_h:
        y0, y1 = height - crop_h, height
    else:
        y0, y1 = 0, height
    if width >= crop_w:
        x0 = width // 2 - crop_w // 2
        x1 = x0 + crop_w
    else:
        x0, x1 = 0, width
    return x[..., y0:y1, x0:x1]


def _as_numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        if x.dtype in (torch.bfloat16, torch.float16):
            x = x.float()  # numpy has no bfloat16; half-precision range tests are meaningless
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def error_metrics(prediction: Any, ground_truth: Any, protocol: EvalProtocol) -> dict[str, float]:
    """``mae``/``rmse`` (mm) and ``imae``/``irmse`` (1/km) of one image (formulas: module doc).

    Args:
        prediction: ``(1, H, W)`` or ``(H, W)`` metres (tensor or array).
        ground_truth: same shape, metres, 0 = no ground truth.
        protocol: ``crop`` is applied to both first; then pixels with
            ``min_depth < gt < max_depth`` are scored.

    Returns:
        The four metrics as floats; all NaN when no pixel is valid.
    """
    pred = _as_numpy(prediction)
    gt = _as_numpy(ground_truth)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    pred = bottom_center_crop(pred, protocol.crop)
    gt = bottom_center_crop(gt, protocol.crop)
    # The range test runs in the ground truth's own precision (a float32 0.2 is not > 0.2, as in
    # the official numpy code); the errors are then accumulated in float64.
    low, high = gt.dtype.type(protocol.min_depth), gt.dtype.type(protocol.max_depth)
    mask = (gt > 0) & (gt > low) & (gt < high)
    if not mask.any():
        return {name: float("nan") for name in METRICS}
    gt = gt[mask].astype(np.float64)
    pred = pred[mask].astype(np.float64)
    error_mm = 1000.0 * gt - 1000.0 * pred
    with np.errstate(divide="ignore"):
        error_inv_km = 1.0 / (0.001 * gt) - 1.0 / (0.001 * pred)
    return {
        "mae": float(np.mean(np.abs(error_mm))),
        "rmse": float(np.sqrt(np.mean(error_mm**2))),
        "imae": float(np.mean(np.abs(error_inv_km))),
        "irmse": float(np.sqrt(np.mean(error_inv_km**2))),
    }


def evaluate(
    model: DepthModel,
    adapter: DatasetAdapter,
    device: torch.device | str | None = "cpu",
    batch_size: int = 1,
    progress: Callable[..., Any] | None = None,
) -> dict[str, float]:
    """Score ``model`` on every evaluation frame of ``adapter``.

    Runs ``model.forward_depth`` under ``torch.no_grad()`` with every module in eval mode (each
    module's previous train/eval flag is restored afterwards). The model must already be on
    ``device`` (``None``: the device of its parameters); inputs are moved there. Consecutive
    frames of equal image size are batched ``batch_size`` at a time (the metrics are per image
    regardless, so the result does not depend on ``batch_size`` beyond float rounding).

    Args:
        progress: optional ``progress(iterable, desc=..., total=...)`` wrapper.

    Returns:
        ``{metric: nanmean over images}`` for :data:`METRICS` plus ``num_images`` (frames scored).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    device = module_device(model) if device is None else torch.device(device)
    protocol = adapter.protocol
    total = adapter.num_eval()
    indices: Any = range(total)
    if progress is not None:
        indices = progress(indices, desc=f"evaluate {getattr(adapter, 'name', '')}".strip(),
                           total=total)

    per_image: dict[str, list[float]] = {name: [] for name in METRICS}
    modes = {module: module.training for module in model.modules()}
    model.eval()

    def flush(group: list[EvalSample]) -> None:
        image = torch.stack([s.image for s in group]).to(device)
        sparse = torch.stack([s.sparse_depth for s in group]).to(device)
        validity = (sparse > 0).to(sparse.dtype)
        intrinsics = torch.stack([s.intrinsics for s in group]).to(device)
        prediction = model.forward_depth(image, sparse, validity, intrinsics).cpu()
        for sample, pred in zip(group, prediction, strict=True):
            metrics = error_metrics(pred, sample.ground_truth, protocol)
            for name in METRICS:
                per_image[name].append(metrics[name])

    try:
        with torch.no_grad():
            group: list[EvalSample] = []
            for index in indices:
                sample = adapter.eval_sample(index)
                if group and (
                    len(group) >= batch_size
                    or tuple(sample.image.shape) != tuple(group[0].image.shape)
                ):
                    flush(group)
                    group = []
                group.append(sample)
            if group:
                flush(group)
    finally:
        for module, mode in modes.items():
            module.training = mode

    result: dict[str, float] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)  # all-NaN metric -> NaN
        for name in METRICS:
            values = np.asarray(per_image[name], dtype=np.float64)
            result[name] = float(np.nanmean(values)) if values.size else float("nan")
    result["num_images"] = len(per_image["mae"])
    return result
