"""Run any :class:`~uncle_bench.interfaces.DepthModel` on files: image + sparse depth + intrinsics.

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

import cv2
import numpy as np
import torch

from uncle_bench.interfaces import DepthModel

__all__ = [
    "PredictError",
    "read_image",
    "read_sparse_depth",
    "read_intrinsics",
    "write_depth",
    "predict_arrays",
    "predict_files",
]

DEPTH_SCALE = 256.0


class PredictError(ValueError):
    """A prediction input or output file is missing, unreadable or inconsistent."""


def _existing(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise PredictError(f"{what} file not found: {path}")
    return path


def read_image(path: str | Path) -> np.ndarray:
    """``(H, W, 3)`` float32 RGB in [0, 1]."""
    path = _existing(path, "image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise PredictError(f"image file {path} cannot be read as an image")
    if raw.dtype == np.uint8:
        scale = 255.0
    elif raw.dtype == np.uint16:
        scale = 65535.0
    else:
        raise PredictError(f"image file {path} has unsupported pixel type {raw.dtype}")
    if raw.ndim == 2:
        rgb = np.repeat(raw[..., None], 3, axis=2)
    elif raw.shape[2] == 3:
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
    elif raw.shape[2] == 4:
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGRA2RGB)
    else:
        raise PredictError(f"image file {path} has {raw.shape[2]} channels (expected 1, 3 or 4)")
    return rgb.astype(np.float32) / scale


def read_sparse_depth(path: str | Path) -> np.ndarray:
    """``(H, W)`` float32 metres (0 = no point) from a uint16 PNG x 256 or a ``.npy``."""
    path = _existing(path, "sparse depth")
    if path.suffix.lower() == ".npy":
        try:
            depth = np.load(path)
        except Exception as exc:
            raise PredictError(f"sparse depth file {path} cannot be read: {exc}") from None
        depth = np.squeeze(np.asarray(depth, dtype=np.float32))
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise PredictError(f"sparse depth file {path} cannot be read as an image")
        if raw.ndim != 2:
            raise PredictError(
                f"sparse depth file {path} has {raw.shape[2]} channels; expected a single-channel "
                "16-bit PNG of metres x 256"
            )
        if raw.dtype not in (np.uint16, np.uint8):
            raise PredictError(
                f"sparse depth file {path} has pixel type {raw.dtype}; expected uint16"
            )
        depth = raw.astype(np.float32) / DEPTH_SCALE
    if depth.ndim != 2:
        raise PredictError(f"sparse depth file {path} has shape {depth.shape}; expected (H, W)")
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise PredictError(f"sparse depth file {path} has negative or non-finite values")
    return depth


def read_intrinsics(path: str | Path) -> np.ndarray:
    """``(3, 3)`` float32 camera matrix from ``.npy`` or text."""
    path = _existing(path, "intrinsics")
    try:
        if path.suffix.lower() == ".npy":
            k = np.asarray(np.load(path), dtype=np.float64)
        else:
            k = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except Exception as exc:
        raise PredictError(f"intrinsics file {path} cannot be read: {exc}") from None
    if k.size == 9:
        k = k.reshape(3, 3)
    elif k.size == 16:
        k = k.reshape(4, 4)[:3, :3]
    else:
        raise PredictError(
            f"intrinsics file {path} holds {k.size} numbers; expected a 3x3 or 4x4 matrix"
        )
    if not np.isfinite(k).all() or abs(np.linalg.det(k)) < 1e-12:
        raise PredictError(
            f"intrinsics file {path} is not an invertible finite 3x3 matrix: {k.tolist()}"
        )
    return k.astype(np.float32)


def write_depth(depth: np.ndarray, path: str | Path) -> None:
    """Write ``(H, W)`` metres as ``.npy`` float32 or ``.png`` uint16 x 256."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".png"):
        raise PredictError(
            f"output file {path}: unsupported extension {path.suffix!r} (use .npy or .png)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    depth = np.asarray(depth, dtype=np.float32)
    if suffix == ".npy":
        np.save(path, depth)
        return
    encoded = np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), encoded):
        raise PredictError(f"output file {path} could not be written")


def _model_device(model: torch.nn.Module) -> torch.device:
    for p in model.parameters():
        return p.device
    return torch.device("cpu")


def predict_arrays(
    model: DepthModel, image: np.ndarray, sparse_depth: np.ndarray, intrinsics: np.ndarray
) -> np.ndarray:
    """Dense ``(H, W)`` float32 metres from ``image (H, W, 3)`` in [0, 1], ``sparse_depth (H, W)``
    metres and ``intrinsics (3, 3)``; the model runs in eval mode without gradients."""
    device = _model_device(model)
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
