"""Sparse-depth sensors and ground-truth masks of the six twins.

All samplers take the dense rendered depth ``depth (H, W)`` (metres, 0 = no surface or beyond the
twin's range) and return ``(H, W)`` float32 maps, 0 = no point. Points are only ever placed where
``depth > 0``; their value is the rendered depth at that pixel plus the sensor's noise.

* ``harris_kmeans`` (NYUv2, as UnCLe's ``setup_dataset_nyu_v2.py``): Harris response, the
  lowest 12.5 % of responses as candidates (the official ``argsort()[:30000]`` quirk at 416x576),
  two Lloyd iterations of k-means with ``n`` clusters, the rounded centres.
* ``fast`` (ScanNet): FAST corners (threshold 1, no non-maximum suppression), ``n`` at random.
* ``vio`` (VOID): Shi-Tomasi corners (``cv2.goodFeaturesToTrack``) of the frame, 1 % depth noise.
* ``lidar`` (KITTI, Waymo): scan lines of a spinning lidar co-located with the camera, projected
  with the camera intrinsics (constant-elevation cones bend away from the image centre); no return
  above the top beam, from the sky, or beyond the range.
* ``lidar_mask`` (Virtual KITTI, as the official setup): a KITTI lidar pattern of *another* drive
  (random pitch, phase and missing returns), multiplied with the dense ground truth; noise-free.

Ground truth: ``accumulated_lidar`` (KITTI/Waymo: 11 sweeps' lines, points at occlusion edges
removed, the frame's own sweep included) and ``kinect_holes`` (NYUv2/ScanNet: shadow holes at depth
edges and a few drop-outs).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from .textures import value_noise

__all__ = [
    "LidarSpec",
    "lidar_pattern",
    "lidar_points",
    "foreign_lidar_mask",
    "harris_kmeans",
    "fast_points",
    "vio_points",
    "accumulated_lidar",
    "kinect_holes",
    "edge_background",
]


def _gray(image_u8: np.ndarray) -> np.ndarray:
    """(3, H, W) uint8 RGB -> (H, W) uint8 gray."""
    return cv2.cvtColor(np.ascontiguousarray(image_u8.transpose(1, 2, 0)), cv2.COLOR_RGB2GRAY)


def _count(density: float, H: int, W: int, minimum: int = 6) -> int:
    return max(minimum, int(round(density * H * W)))


def _top_up(mask: np.ndarray, depth: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Add random valid pixels until ``mask`` has ``n`` points (weak features)."""
    have = int(mask.sum())
    if have >= n:
        return mask
    free = np.flatnonzero((depth > 0).ravel() & ~mask.ravel())
    if free.size:
        add = rng.choice(free, size=min(n - have, free.size), replace=False)
        mask = mask.copy().ravel()
        mask[add] = True
        mask = mask.reshape(depth.shape)
    return mask


# --------------------------------------------------------------------------------------------
# Indoor: feature points
# --------------------------------------------------------------------------------------------


def harris_kmeans(image_u8, depth, density, rng, iterations=2) -> np.ndarray:
    H, W = depth.shape
    n = _count(density, H, W)
    resp = cv2.cornerHarris(_gray(image_u8).astype(np.float32), 5, 3, 0.04)
    valid = np.flatnonzero(depth.ravel() > 0)
    if valid.size == 0:
        return np.zeros_like(depth)
    m = max(n, int(round(0.125 * H * W)))
    cand = valid[np.argsort(resp.ravel()[valid], kind="stable")[:m]]
    pts = np.stack([cand // W, cand % W], axis=1).astype(np.float64)
    k = min(n, len(pts))
    centres = pts[rng.choice(len(pts), size=k, replace=False)]
    for _ in range(iterations):
        d2 = ((pts[:, None, :] - centres[None]) ** 2).sum(-1)
        lab = d2.argmin(1)
        counts = np.bincount(lab, minlength=k)
        sums = np.zeros_like(centres)
        np.add.at(sums, lab, pts)
        keep = counts > 0
        centres[keep] = sums[keep] / counts[keep, None]
    rc = np.clip(np.round(centres).astype(np.int64), 0, [H - 1, W - 1])
    mask = np.zeros((H, W), bool)
    mask[rc[:, 0], rc[:, 1]] = True
    mask &= depth > 0
    mask = _top_up(mask, depth, int(0.8 * n), rng)
    return np.where(mask, depth, 0.0).astype(np.float32)


def fast_points(image_u8, depth, density, rng) -> np.ndarray:
    H, W = depth.shape
    n = _count(density, H, W)
    det = cv2.FastFeatureDetector_create(threshold=1, nonmaxSuppression=False)
    kps = det.detect(_gray(image_u8), None)
    mask = np.zeros((H, W), bool)
    if kps:
        xy = np.array([kp.pt for kp in kps], np.float64)
        xy = np.unique(np.round(xy).astype(np.int64), axis=0)
        xy = xy[depth[xy[:, 1], xy[:, 0]] > 0]
        if len(xy):
            sel = rng.permutation(len(xy))[:n]
            mask[xy[sel, 1], xy[sel, 0]] = True
    mask = _top_up(mask, depth, int(0.8 * n), rng)
    return np.where(mask, depth, 0.0).astype(np.float32)


def vio_points(image_u8, depth, density, rng, noise=0.01) -> np.ndarray:
    H, W = depth.shape
    n = _count(density, H, W)
    gray = _gray(image_u8)
    pts = cv2.goodFeaturesToTrack(
        gray, maxCorners=2 * n, qualityLevel=0.002, minDistance=2, blockSize=3
    )
    mask = np.zeros((H, W), bool)
    if pts is not None:
        xy = np.round(pts.reshape(-1, 2)).astype(np.int64)
        xy[:, 0] = np.clip(xy[:, 0], 0, W - 1)
        xy[:, 1] = np.clip(xy[:, 1], 0, H - 1)
        xy = xy[depth[xy[:, 1], xy[:, 0]] > 0][:n]  # strongest first
        mask[xy[:, 1], xy[:, 0]] = True
    mask = _top_up(mask, depth, int(0.7 * n), rng)
    z = depth * (1.0 + noise * rng.standard_normal(depth.shape))
    return np.where(mask, z, 0.0).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Outdoor: lidar
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LidarSpec:
    """A spinning lidar at the camera centre. Elevations in degrees (top > bottom); at twin
    resolution the lines are ``row_px`` pixels apart (at most ``beams`` lines) and returns
    ``col_px`` pixels apart at the image centre. ``power`` > 1 packs the lines towards the top
    beam (Waymo's beams are denser near the horizon). ``noise``: range noise std (m).
    ``gt_row_px``: the line spacing of the sweeps that :func:`accumulated_lidar` accumulates
    (default ``row_px``): the frame's own scan can be sparser than the accumulated ground truth,
    as one KITTI scan is sparser than its 11-sweep ground truth."""

    top: float
    bottom: float
    beams: int
    row_px: float
    col_px: float
    power: float = 1.0
    dropout: float = 0.05
    jitter_deg: float = 0.05
    noise: float = 0.0
    gt_row_px: float | None = None


def lidar_pattern(
    spec: LidarSpec,
    K: np.ndarray,
    H: int,
    W: int,
    rng: np.random.Generator,
    pitch_deg: float = 0.0,
    col_px: float | None = None,
    dropout: float | None = None,
) -> np.ndarray:
    """Boolean (H, W) mask of the pixels one sweep returns from (before occlusion by sky)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    span = np.deg2rad(spec.top - spec.bottom)
    lines = int(np.clip(np.ceil(span * fy / spec.row_px) + 1, 2, spec.beams))
    t = np.linspace(0.0, 1.0, lines) ** spec.power
    el = np.deg2rad(spec.top - (spec.top - spec.bottom) * t + pitch_deg)
    el = el + np.deg2rad(spec.jitter_deg) * rng.standard_normal(lines)
    step = np.arctan((col_px or spec.col_px) / fx)
    a0 = -np.arctan((cx + 1.0) / fx)
    a1 = np.arctan((W - cx) / fx)
    az = np.arange(a0 - step, a1 + step, step)[None] + rng.uniform(
        0, step, (lines, 1)
    )  # per-beam phase
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    x = ce * np.sin(az)
    y = -se * np.ones_like(x)
    z = ce * np.cos(az)
    u = np.round(fx * x / z + cx).astype(np.int64).ravel()
    v = np.round(fy * y / z + cy).astype(np.int64).ravel()
    keep = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    drop = spec.dropout if dropout is None else dropout
    keep &= rng.random(keep.shape) >= drop
    mask = np.zeros((H, W), bool)
    mask[v[keep], u[keep]] = True
    return mask


def lidar_points(spec: LidarSpec, K, depth, rng) -> np.ndarray:
    H, W = depth.shape
    mask = lidar_pattern(spec, K, H, W, rng) & (depth > 0)
    z = depth + spec.noise * rng.standard_normal(depth.shape)
    return np.where(mask, np.maximum(z, 0.05), 0.0).astype(np.float32)


def foreign_lidar_mask(spec: LidarSpec, K, depth, rng) -> np.ndarray:
    """Virtual KITTI: a KITTI sweep of another scene (its own pitch, phase and holes where that
    scene had sky or no return), times the dense ground truth."""
    H, W = depth.shape
    mask = lidar_pattern(spec, K, H, W, rng, pitch_deg=float(rng.uniform(-1.5, 1.5)))
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float32)
    scale = max(H, W) / 10.0
    holes = value_noise(uu / scale, vv / scale, int(rng.integers(1 << 30)))
    mask &= holes > float(rng.uniform(0.1, 0.3))
    mask &= depth > 0
    return np.where(mask, depth, 0.0).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Ground truth
# --------------------------------------------------------------------------------------------


def edge_background(depth: np.ndarray, ratio: float = 1.1) -> np.ndarray:
    """Pixels on the far side of a depth edge (a 3x3 neighbour is ``ratio`` times nearer)."""
    d = np.where(depth > 0, depth, 1e4).astype(np.float32)
    near = cv2.erode(d, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return (d > ratio * near) & (depth > 0)


def accumulated_lidar(
    spec: LidarSpec,
    K,
    depth,
    sparse,
    rng,
    sweeps: int = 11,
    col_px: float = 2.0,
    dropout: float = 0.55,
) -> np.ndarray:
    """Semi-dense ground truth of accumulated sweeps: lines at random sub-line pitch offsets,
    no points at occlusion edges, the frame's own sweep (``sparse > 0``) included."""
    H, W = depth.shape
    if spec.gt_row_px is not None:
        spec = replace(spec, row_px=spec.gt_row_px)
    line_deg = np.rad2deg(spec.row_px / K[1, 1])
    mask = np.zeros((H, W), bool)
    for _ in range(sweeps):
        mask |= lidar_pattern(
            spec,
            K,
            H,
            W,
            rng,
            pitch_deg=float(rng.uniform(-0.5, 0.5) * line_deg),
            col_px=col_px,
            dropout=dropout,
        )
    mask &= (depth > 0) & ~edge_background(depth)
    mask |= sparse > 0
    return np.where(mask, depth, 0.0).astype(np.float32)


def kinect_holes(depth: np.ndarray, rng: np.random.Generator, blobs: float = 1.0) -> np.ndarray:
    """Dense depth with the holes of a structured-light sensor: the projector's shadow on the
    far side of depth edges (60 % of those pixels) and a few small drop-out blobs."""
    H, W = depth.shape
    hole = edge_background(depth, 1.08) & (rng.random((H, W)) < 0.6)
    for _ in range(int(rng.poisson(blobs))):
        r = float(rng.uniform(0.8, 2.2))
        cy, cx = rng.uniform(0, H), rng.uniform(0, W)
        vv, uu = np.ogrid[0:H, 0:W]
        hole |= (vv - cy) ** 2 + (uu - cx) ** 2 <= r * r
    return np.where(hole, 0.0, depth).astype(np.float32)
