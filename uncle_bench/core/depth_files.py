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


#: what a depth PNG must be (sparse depth and ground truth alike)
DEPTH_PNG = "a single-channel 16-bit PNG (uint16, metres x 256, 0 = no value)"


def _channels(raw: np.ndarray) -> int:
    return 1 if raw.ndim == 2 else int(raw.shape[2])


def depth_png_problem(raw: np.ndarray) -> str | None:
    """Why ``raw`` (as ``cv2.IMREAD_UNCHANGED`` decodes it) is not a depth PNG, or ``None``.

    A depth PNG is single-channel uint16: an 8-bit file would hold at most 255 / 256 = 0.996 m,
    and a colour file is an image, not a depth map."""
    channels = _channels(raw)
    if raw.dtype == np.uint16 and channels == 1:
        return None
    if raw.dtype == np.uint8 and channels == 1:
        return (
            "depth PNG must be 16-bit (uint16, metres x 256), got 8-bit (uint8); "
            "read as metres x 256 every depth would be at most 0.996 m"
        )
    if raw.dtype == np.uint8:
        kind = {2: "grey + alpha", 3: "colour", 4: "colour + alpha"}.get(channels, "multi-channel")
        return (
            f"depth PNG must be {DEPTH_PNG}, got an 8-bit {channels}-channel ({kind}) image; "
            "is an RGB image listed as depth?"
        )
    if raw.dtype == np.uint16:
        return (
            f"depth PNG must be {DEPTH_PNG}, got a 16-bit {channels}-channel image; "
            "write the depth as one channel"
        )
    return f"depth PNG must be {DEPTH_PNG}, got pixel type {raw.dtype} with {channels} channel(s)"


def read_sparse_depth(path: str | Path, *, what: str = "sparse depth") -> np.ndarray:
    """``(H, W)`` float32 metres (0 = no value) from a uint16 PNG x 256 or a float ``.npy``.

    ``what`` names the file's role in errors (``"sparse depth"``, ``"ground truth"``). An 8-bit,
    colour or multi-channel PNG, an integer ``.npy`` and negative or non-finite values are errors
    that name the file and what was expected."""
    path = _existing(path, what)
    if path.suffix.lower() == ".npy":
        try:
            depth = np.load(path)
        except Exception as exc:
            raise PredictError(f"{what} file {path} cannot be read: {exc}") from None
        depth = np.asarray(depth)
        if not np.issubdtype(depth.dtype, np.floating):
            raise PredictError(
                f"{what} file {path}: a .npy depth must hold float metres, got {depth.dtype} "
                f"(an integer map of metres x 256 belongs in {DEPTH_PNG})"
            )
        depth = np.squeeze(depth.astype(np.float32))
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise PredictError(f"{what} file {path} cannot be read as an image")
        problem = depth_png_problem(raw)
        if problem is not None:
            raise PredictError(f"{what} file {path}: {problem}")
        depth = raw.astype(np.float32) / DEPTH_SCALE
    if depth.ndim != 2:
        raise PredictError(f"{what} file {path} has shape {depth.shape}; expected (H, W)")
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise PredictError(f"{what} file {path} has negative or non-finite values")
    return depth


def read_ground_truth(path: str | Path) -> np.ndarray:
    """``(H, W)`` float32 metres (0 = invalid): :func:`read_sparse_depth` for a ground-truth file."""
    return read_sparse_depth(path, what="ground truth")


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


