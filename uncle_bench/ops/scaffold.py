"""Scaffolding: dense interpolation of sparse depth points.

``linear_interpolate`` is the piecewise-linear interpolation over the Delaunay triangulation of the
valid points (what VOICED calls scaffolding): inside the convex hull a pixel takes the barycentric
blend of its triangle's three depths; outside it is 0 (``fill="zero"``) or the depth of the nearest
valid point (``fill="nearest"``). It is also the "no learning" baseline of the benchmark.

How it is computed (fast path). The official VOICED code evaluates
``scipy.interpolate.LinearNDInterpolator`` at every pixel (a point-location walk per pixel), and
the first version of this module did the same with ``find_simplex``: on the 2-core CPU of the
harness about 25-55 ms (LinearNDInterpolator) / 136-170 ms (find_simplex) per 416 x 512 frame with
1,500 points, and 0.24-1 s / 0.15-0.28 s per 320 x 768 frame with ~12,000 lidar-like points.
Here the Delaunay triangulation (the same Qhull call, so the same triangles) is instead
*rasterised*: each triangle's plane ``z = a·row + b·col + c`` is solved once, the exact column span
of every triangle on every pixel row it covers is computed from its edges (vertices lie on the
integer pixel lattice, a pixel on an edge or vertex counts as inside, tolerance 1e-7 px), and the
spans are expanded into pixels with vectorised numpy. The result equals LinearNDInterpolator's to
float64 rounding (~1e-12 m; both use the same triangle's plane) with the same inside/outside mask,
in ~11-16 ms at 416 x 512 / 1,500 points and ~90 ms at 320 x 768 / 12,000 points, where Qhull
itself is most of the cost (~4 ms and ~50 ms). ``scaffold_batch`` runs the samples of a batch in a thread pool (Qhull and
the large numpy operations release the GIL).

A training stage meets the same frames again every epoch; with a :class:`ScaffoldCache`
``scaffold_batch`` computes each distinct point map once and returns the stored map after that
(the same float32 values, so caching changes no number).
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import numpy as np
import torch
from scipy.spatial import Delaunay, QhullError, cKDTree

from uncle_bench.ops.host import host_value

Fill = Literal["zero", "nearest"]

__all__ = ["Fill", "ScaffoldCache", "linear_interpolate", "scaffold_batch"]

# A pixel whose row/column lies within this distance (pixels) of a triangle is inside it.
_SPAN_EPS = 1e-7


def _nearest(points: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    _, idx = cKDTree(points).query(query, k=1)
    return values[idx]


def _rasterise(
    tri: Delaunay, points: np.ndarray, values: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Flat ``(H*W,)`` float64 interpolated values and bool inside-mask of a triangulation of
    ``points`` ``(M, 2)`` (row, col) with ``values`` ``(M,)``."""
    simplices = tri.simplices
    pr = points[simplices, 0]  # (T, 3) vertex rows
    pc = points[simplices, 1]  # (T, 3) vertex columns
    pz = values[simplices]
    dr1, dr2 = pr[:, 1] - pr[:, 0], pr[:, 2] - pr[:, 0]
    dc1, dc2 = pc[:, 1] - pc[:, 0], pc[:, 2] - pc[:, 0]
    dz1, dz2 = pz[:, 1] - pz[:, 0], pz[:, 2] - pz[:, 0]
    det = dr1 * dc2 - dr2 * dc1
    keep = np.nonzero(np.abs(det) > 1e-12)[0]  # zero-area slivers: their pixels lie on neighbours
    det = det[keep]
    slope_r = (dz1[keep] * dc2[keep] - dz2[keep] * dc1[keep]) / det
    slope_c = (dr1[keep] * dz2[keep] - dr2[keep] * dz1[keep]) / det
    offset = pz[keep, 0] - slope_r * pr[keep, 0] - slope_c * pc[keep, 0]
    pr, pc = pr[keep], pc[keep]

    # one (triangle, row) pair per pixel row a triangle covers
    row_lo = np.maximum(np.ceil(pr.min(1) - _SPAN_EPS), 0).astype(np.int64)
    row_hi = np.minimum(np.floor(pr.max(1) + _SPAN_EPS), height - 1).astype(np.int64)
    n_rows = np.maximum(row_hi - row_lo + 1, 0)
    t = np.repeat(np.arange(keep.size), n_rows)
    row = np.arange(t.size) - np.repeat(np.cumsum(n_rows) - n_rows - row_lo, n_rows)
    rowf = row.astype(np.float64)
    ptr, ptc = pr[t], pc[t]
    lo = np.full(row.size, np.inf)
    hi = np.full(row.size, -np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):  # the three edges: where does the row cross each?
        ra, rb, ca, cb = ptr[:, i], ptr[:, j], ptc[:, i], ptc[:, j]
        hit = (rowf >= np.minimum(ra, rb) - _SPAN_EPS) & (rowf <= np.maximum(ra, rb) + _SPAN_EPS)
        flat = ra == rb
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = ca + (rowf - ra) * (cb - ca) / (rb - ra)
        lo = np.where(hit, np.minimum(lo, np.where(flat, np.minimum(ca, cb), cross)), lo)
        hi = np.where(hit, np.maximum(hi, np.where(flat, np.maximum(ca, cb), cross)), hi)
    col_lo = np.maximum(np.ceil(lo - _SPAN_EPS), 0).astype(np.int64)
    col_hi = np.minimum(np.floor(hi + _SPAN_EPS), width - 1).astype(np.int64)
    length = np.maximum(col_hi - col_lo + 1, 0)

    # expand the spans into pixels
    pix_t = np.repeat(t, length)
    pix_row = np.repeat(row, length)
    pix_col = np.arange(pix_t.size) - np.repeat(np.cumsum(length) - length - col_lo, length)
    flat_index = pix_row * width + pix_col
    out = np.zeros(height * width, dtype=np.float64)
    inside = np.zeros(height * width, dtype=bool)
    out[flat_index] = slope_r[pix_t] * pix_row + slope_c[pix_t] * pix_col + offset[pix_t]
    inside[flat_index] = True
    return out, inside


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
    try:
        if ys.size < 3:
            raise QhullError("fewer than three points")
        tri = Delaunay(points)
    except QhullError:  # degenerate point set: nearest-neighbour everywhere
        gy, gx = np.mgrid[0:height, 0:width]
        query = np.stack([gy.ravel(), gx.ravel()], axis=1).astype(np.float64)
        out[:] = _nearest(points, values, query).reshape(height, width)
        return out
    flat, inside = _rasterise(tri, points, values, height, width)
    if fill == "nearest" and not inside.all():
        outside = np.flatnonzero(~inside)
        query = np.stack([outside // width, outside % width], axis=1).astype(np.float64)
        flat[outside] = _nearest(points, values, query)
    return flat.reshape(height, width).astype(np.float32)


_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _pool() -> ThreadPoolExecutor:
    """The shared thread pool (re-created in a forked child, whose copy has no threads)."""
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid():
        workers = max(1, min(8, os.cpu_count() or 1))
        _POOL = (os.getpid(), ThreadPoolExecutor(workers, thread_name_prefix="scaffold"))
    return _POOL[1]


class ScaffoldCache:
    """An LRU store of dense scaffolds keyed by their point map (a BLAKE2 digest of the map's
    shape, the fill, and the positions and float32 depths of its points), up to ``max_bytes`` of
    float32 maps (0 = store nothing). Copies and pickles of a cache start empty (the contents
    are derived data, and a deep-copied model should not hold a second copy of them)."""

    def __init__(self, max_bytes: int = 64 << 20):
        if max_bytes < 0:
            raise ValueError(f"ScaffoldCache: max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._maps: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    def __getstate__(self) -> dict:
        return {"max_bytes": self.max_bytes}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["max_bytes"])

    def __len__(self) -> int:
        return len(self._maps)

    @staticmethod
    def key(sparse: np.ndarray, fill: Fill) -> bytes:
        index = np.flatnonzero(sparse > 0)
        digest = hashlib.blake2b(digest_size=20)
        digest.update(f"{sparse.shape}|{fill}".encode())
        digest.update(index.astype(np.int64).tobytes())
        digest.update(sparse.ravel()[index].astype(np.float32).tobytes())
        return digest.digest()

    def get(self, key: bytes) -> np.ndarray | None:
        dense = self._maps.get(key)
        if dense is None:
            self.misses += 1
            return None
        self._maps.move_to_end(key)
        self.hits += 1
        return dense

    def put(self, key: bytes, dense: np.ndarray) -> None:
        if dense.nbytes > self.max_bytes or key in self._maps:
            return
        self._maps[key] = dense
        self._bytes += dense.nbytes
        while self._bytes > self.max_bytes:
            _, old = self._maps.popitem(last=False)
            self._bytes -= old.nbytes

    def clear(self) -> None:
        self._maps.clear()
        self._bytes = 0


def scaffold_batch(
    sparse_depth: torch.Tensor, fill: Fill = "zero", cache: ScaffoldCache | None = None
) -> torch.Tensor:
    """Apply :func:`linear_interpolate` to each map of an ``(N, 1, H, W)`` tensor (on the CPU,
    samples in parallel threads), returning a tensor of the same shape, dtype and device. A
    :func:`~uncle_bench.ops.host.host_value` (recorded/replayed in the Fisher pass's vmap). With
    ``cache``, maps seen before are read from it instead of being interpolated again."""
    if sparse_depth.dim() != 4 or sparse_depth.shape[1] != 1:
        raise ValueError(f"scaffold_batch expects (N, 1, H, W), got {tuple(sparse_depth.shape)}")
    return host_value(lambda: _scaffold_batch(sparse_depth, fill, cache), like=sparse_depth)


def _scaffold_batch(sparse_depth: torch.Tensor, fill: Fill, cache: ScaffoldCache | None) -> torch.Tensor:
    maps = [m[0] for m in sparse_depth.detach().to("cpu", torch.float32).numpy()]
    keys = [ScaffoldCache.key(m, fill) for m in maps] if cache is not None else None
    dense_maps: list[np.ndarray | None] = [None] * len(maps)
    if cache is not None:
        dense_maps = [cache.get(k) for k in keys]
    todo = [i for i, d in enumerate(dense_maps) if d is None]
    if len(todo) > 1:
        results = list(_pool().map(lambda i: linear_interpolate(maps[i], fill), todo))
    else:
        results = [linear_interpolate(maps[i], fill) for i in todo]
    for i, dense in zip(todo, results):
        dense_maps[i] = dense
        if cache is not None:
            cache.put(keys[i], dense)
    dense = np.stack([d[None] for d in dense_maps])
    return torch.from_numpy(dense).to(device=sparse_depth.device, dtype=sparse_depth.dtype)
