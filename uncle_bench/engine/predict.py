"""Run any :class:`~uncle_bench.api.DepthModel` on files: image + sparse depth + intrinsics.

File conventions (those of KITTI and of the official code, spec 1.1):

* image: any 8- or 16-bit image OpenCV reads (PNG, JPEG, ...), converted to RGB in [0, 1]. An image
  exactly three times as wide as the sparse depth is read as an official training triplet
  ``[I_{t-1} | I_t | I_{t+1}]`` and its middle third is used;
* sparse depth: a 16-bit PNG of metres x 256 (0 = no point), read with ``cv2.IMREAD_UNCHANGED``,
  or a ``.npy`` array of metres;
* intrinsics: a ``.npy`` 3 x 3 (or 4 x 4, whose top-left 3 x 3 is used) array, or a text file with
  3 x 3 / 4 x 4 numbers (or 9 numbers on one line);
* output: ``.npy`` (float32 metres, H x W) or ``.png`` (uint16 metres x 256, rounded, clipped to
  [0, 65535], i.e. at most 255.996 m).

Every error names the file it is about.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from uncle_bench.core.interfaces import DepthModel
from uncle_bench.core.params import module_device

__all__ = [
    "PredictError",
    "read_image",
    "read_sparse_depth",
    "read_intrinsics",
    "write_depth",
    "predict_arrays",
    "predict_files",
]

from uncle_bench.core.depth_files import (  # noqa: E402  (re-exported)
    PredictError,
    read_image,
    read_intrinsics,
    read_sparse_depth,
    write_depth,
)


def predict_arrays(
    model: DepthModel, image: np.ndarray, sparse_depth: np.ndarray, intrinsics: np.ndarray
) -> np.ndarray:
    """Dense ``(H, W)`` float32 metres from ``image (H, W, 3)`` in [0, 1], ``sparse_depth (H, W)``
    metres and ``intrinsics (3, 3)``; the model runs in eval mode without gradients."""
    device = module_device(model)
    img = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None].to(device)
    sparse = torch.from_numpy(np.ascontiguousarray(sparse_depth))[None, None].to(device)
    validity = (sparse > 0).to(sparse.dtype)
    k = torch.from_numpy(np.ascontiguousarray(intrinsics))[None].to(device)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            depth = model.forward_depth(img.float(), sparse.float(), validity.float(), k.float())
    finally:
        model.train(was_training)
    return depth[0, 0].detach().cpu().numpy().astype(np.float32)


def predict_files(
    model: DepthModel,
    image_path: str | Path,
    sparse_depth_path: str | Path,
    intrinsics_path: str | Path,
    out_path: str | Path | None,
) -> np.ndarray:
    """Read the three inputs, predict, write ``out_path`` (``.npy`` or ``.png``; ``None`` = do not
    write) and return the ``(H, W)`` float32 depth in metres."""
    if out_path is not None and Path(out_path).suffix.lower() not in (".npy", ".png"):
        raise PredictError(f"output file {out_path}: unsupported extension (use .npy or .png)")
    image = read_image(image_path)
    sparse = read_sparse_depth(sparse_depth_path)
    intrinsics = read_intrinsics(intrinsics_path)
    h, w = sparse.shape
    if image.shape[:2] != (h, w):
        if image.shape[0] == h and image.shape[1] == 3 * w:  # official [t-1 | t | t+1] triplet
            image = image[:, w : 2 * w]
        else:
            raise PredictError(
                f"image file {image_path} is {image.shape[0]}x{image.shape[1]} but sparse depth "
                f"file {sparse_depth_path} is {h}x{w}"
            )
    depth = predict_arrays(model, image, sparse, intrinsics)
    if out_path is not None:
        write_depth(depth, out_path)
    return depth
