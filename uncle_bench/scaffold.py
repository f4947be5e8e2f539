"""Scaffolding: dense interpolation of sparse depth points.

``linear_interpolate`` is the piecewise-linear interpolation over the Delaunay triangulation of the
valid points (what VOICED calls scaffolding): inside the convex hull a pixel takes the barycentric
blend of its triangle's three depths; outside it is 0 (``fill="zero"``) or the depth of the nearest
valid point (``fill="nearest"``). It is also the "no learning" baseline of the benchmark.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from scipy.spatial import Delaunay, QhullError, cKDTree

Fill = Literal["zero", "nearest"]


def _nearest(points: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    _, idx = cKDTree(points).query(query, k=1)
    return values[idx]


def linear_interpolate(sparse: np.ndarray, fill: Fill = "zero") -> np.ndarray:
    """Dense ``(H, W)`` float32 map from a sparse ``(H, W)`` depth map (0 = no point).

    For a pixel x inside triangle (p1, p2, p3) with barycentric weights (b1, b2, b3):
    ``d(x) = b1 z(p1) + b2 z(p2) + b3 z(p3)``. With fewer than three points, or all points on a
    line, the interpolation degenerates to nearest-neighbour inside (or zeros with ``fill="zero"``
    when there is no point at all).
    """
    if sparse.ndim != 2:
        raise ValueError(f"linear_interpolate expects an (H, W) map, got shape {sparse.shape}")
    if fill not in ("zero", "nearest"):
        raise ValueError(f"fill must be 'zero' or 'nearest', got {fill!r}")
    height, width = sparse.shape
    ys, xs = np.nonzero(sparse > 0)
    out = np.zeros((height, width), dtype=np.float32)
    if ys.size == 0:
        return out
    points = np.stack([ys, xs], axis=1).astype(np.float64)
    values = sparse[ys, xs].astype(np.float64)
    gy, gx = np.mgrid[0:height, 0:width]
    query = np.stack([gy.ravel(), gx.ravel()], axis=1).astype(np.float64)
    try:
        if ys.size < 3:
            raise QhullError("fewer than three points")
        tri = Delaunay(points)
    except QhullError:  # degenerate point set: nearest-neighbour everywhere
        out[:] = _nearest(points, values, query).reshape(height, width)
        return out
    simplex = tri.find_simplex(query)
    inside = simplex >= 0
    s = simplex[inside]
    trans = tri.transform[s]  # (M, 3, 2): affine map to barycentric coordinates
    delta = query[inside] - trans[:, 2]
    bary2 = np.einsum("mij,mj->mi", trans[:, :2], delta)
    bary = np.concatenate([bary2, 1.0 - bary2.sum(axis=1, keepdims=True)], axis=1)
    verts = tri.simplices[s]
    flat = np.zeros(height * width, dtype=np.float64)
    flat[inside] = (bary * values[verts]).sum(axis=1)
    if fill == "nearest" and not inside.all():
        flat[~inside] = _nearest(points, values, query[~inside])
    return flat.reshape(height, width).astype(np.float32)


def scaffold_batch(sparse_depth: torch.Tensor, fill: Fill = "zero") -> torch.Tensor:
    """Apply :func:`linear_interpolate` to each map of an ``(N, 1, H, W)`` tensor (on the CPU),
    returning a tensor of the same shape, dtype and device."""
    if sparse_depth.dim() != 4 or sparse_depth.shape[1] != 1:
        raise ValueError(f"scaffold_batch expects (N, 1, H, W), got {tuple(sparse_depth.shape)}")
    maps = sparse_depth.detach().to("cpu", torch.float32).numpy()
    dense = np.stack([linear_interpolate(m[0], fill)[None] for m in maps])
    return torch.from_numpy(dense).to(device=sparse_depth.device, dtype=sparse_depth.dtype)
