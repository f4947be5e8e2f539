"""Reading and writing the official on-disk formats: RGB images, depth PNGs (uint16, metres x 256,
0 = no value), intrinsics (``.npy`` or a 3x3 text file). Shared by ``predict`` and the real-dataset
adapters; every error names the file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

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


