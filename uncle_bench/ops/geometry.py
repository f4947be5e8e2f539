"""Camera geometry for the photometric reprojection loss.

Conventions (see :mod:`uncle_bench.core.samples`): depth in metres ``(N, 1, H, W)``; intrinsics
``K`` ``(N, 3, 3)`` in pixels; a pose ``g_{tau t}`` ``(N, 4, 4)`` maps camera-t points into
camera tau. Pixel coordinates are the integer indices ``x = 0..W-1``, ``y = 0..H-1`` (no +0.5
offset), as in the official code (spec 3.2).

Nothing here synchronises with the host: no ``.item()``, no Python branching on tensor values,
no numpy. The only Python-level state is the small cache of pixel grids keyed by shape, device
and dtype.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "pixel_grid",
    "backproject",
    "project",
    "transform_points",
    "skew",
    "axis_angle_to_matrix",
    "pose_from_axis_angle",
    "euler_to_matrix",
    "pose_from_euler",
    "invert_pose",
    "warp",
]

_GRID_CACHE: dict[tuple[int, int, str, torch.dtype], torch.Tensor] = {}
_GRID_CACHE_MAX = 32

# Denominator guard of the perspective division, as the official ``project_to_pixel``.
PROJECTION_EPS = 1e-7


def pixel_grid(
    height: int,
    width: int,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Homogeneous pixel coordinates ``(3, H*W)``: rows ``[x, y, 1]``, row-major over (y, x).

    ``x`` runs over ``0..width-1`` and ``y`` over ``0..height-1``. The result is cached per
    ``(height, width, device, dtype)``; treat it as read-only.
    """
    device = torch.device(device) if device is not None else torch.device("cpu")
    key = (int(height), int(width), str(device), dtype)
    grid = _GRID_CACHE.get(key)
    if grid is None:
        ys, xs = torch.meshgrid(
            torch.arange(height, device=device, dtype=dtype),
            torch.arange(width, device=device, dtype=dtype),
            indexing="ij",
        )
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)], 0)
        if len(_GRID_CACHE) >= _GRID_CACHE_MAX:
            _GRID_CACHE.clear()
        _GRID_CACHE[key] = grid
    return grid


def _geometry_dtype(dtype: torch.dtype) -> torch.dtype:
    """At least float32: pixel coordinates in half precision are off by up to half a pixel."""
    return torch.promote_types(dtype, torch.float32)


def _inverse_intrinsics(intrinsics: torch.Tensor) -> torch.Tensor:
    """``K^-1`` ``(N, 3, 3)`` without the error check (and host sync) of ``torch.linalg.inv``."""
    inverse, _ = torch.linalg.inv_ex(intrinsics)
    return inverse


def backproject(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Camera-frame points ``P = K^-1 [x, y, 1]^T d`` of every pixel.

    Args:
        depth: ``(N, 1, H, W)`` metres.
        intrinsics: ``(N, 3, 3)`` pixels.

    Returns:
        ``(N, 3, H*W)`` points in metres, pixel order row-major (as :func:`pixel_grid`).
    """
    n, _, h, w = depth.shape
    dtype = _geometry_dtype(depth.dtype)
    grid = pixel_grid(h, w, depth.device, dtype)
    rays = torch.matmul(_inverse_intrinsics(intrinsics.to(dtype)), grid)  # (N, 3, HW)
    return rays * depth.reshape(n, 1, h * w).to(dtype)


def project(points: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates ``(K P)_{xy} / ((K P)_z + 1e-7)``.

    Args:
        points: ``(N, 3, M)`` camera-frame points, metres.
        intrinsics: ``(N, 3, 3)`` pixels.

    Returns:
        ``(N, 2, M)`` pixel coordinates ``[x, y]``.
    """
    dtype = _geometry_dtype(points.dtype)
    pixels = torch.matmul(intrinsics.to(dtype), points.to(dtype))
    return pixels[:, :2] / (pixels[:, 2:3] + PROJECTION_EPS)


def transform_points(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply a rigid transform: ``R P + t`` with ``pose (N, 4, 4)``, ``points (N, 3, M)``."""
    return torch.matmul(pose[:, :3, :3], points) + pose[:, :3, 3:4]


def skew(vector: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix ``[v]_x`` ``(N, 3, 3)`` of ``vector (N, 3)``."""
    x, y, z = vector.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [
            torch.stack([zero, -z, y], -1),
            torch.stack([z, zero, -x], -1),
            torch.stack([-y, x, zero], -1),
        ],
        -2,
    )


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula ``R = I + A [v]_x + B [v]_x^2`` for ``axis_angle (N, 3)`` (radians).

    ``theta = |v|``, ``A = sin(theta)/theta``, ``B = (1 - cos(theta))/theta^2``. Below
    ``theta^2 = 1e-6`` the Taylor series ``A = 1 - theta^2/6 + theta^4/120``,
    ``B = 1/2 - theta^2/24 + theta^4/720`` is used, so the value and its gradient are finite at
    ``v = 0`` (where ``dR/dv = [dv]_x``). Both branches are evaluated (``torch.where``): no host
    sync. Returns ``(N, 3, 3)``.
    """
    theta_sq = (axis_angle * axis_angle).sum(-1)
    small = theta_sq < 1e-6
    # Keep the exact branch away from 0 so that neither it nor its gradient is NaN there.
    theta_sq_safe = torch.where(small, torch.ones_like(theta_sq), theta_sq)
    theta = torch.sqrt(theta_sq_safe)
    a_exact = torch.sin(theta) / theta
    b_exact = (1.0 - torch.cos(theta)) / theta_sq_safe
    a_taylor = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
    b_taylor = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    a = torch.where(small, a_taylor, a_exact)[:, None, None]
    b = torch.where(small, b_taylor, b_exact)[:, None, None]
    k = skew(axis_angle)
    eye = torch.eye(3, device=axis_angle.device, dtype=axis_angle.dtype).expand_as(k)
    return eye + a * k + b * torch.matmul(k, k)


def _rigid(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``[[R, t], [0, 1]]`` ``(N, 4, 4)`` from ``rotation (N, 3, 3)`` and ``translation (N, 3)``."""
    n = rotation.shape[0]
    top = torch.cat([rotation, translation.reshape(n, 3, 1)], dim=2)
    bottom = torch.zeros(n, 1, 4, device=rotation.device, dtype=rotation.dtype)
    bottom[:, 0, 3] = 1.0
    return torch.cat([top, bottom], dim=1)


def pose_from_axis_angle(axis_angle: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``M = T(t) · R(v)`` ``(N, 4, 4)``: rotate, then translate (``M P = R P + t``).

    Args:
        axis_angle: ``(N, 3)`` radians (axis times angle).
        translation: ``(N, 3)`` metres.
    """
    return _rigid(axis_angle_to_matrix(axis_angle), translation)


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """``R = Rx(a) · Ry(b) · Rz(c)`` ``(N, 3, 3)`` from ``angles (N, 3) = [a, b, c]`` (radians).

    The angles are clamped to ``[-pi, pi]`` (VOICED's parameterisation).
    """
    angles = angles.clamp(-torch.pi, torch.pi)
    cos, sin = torch.cos(angles), torch.sin(angles)
    one = torch.ones_like(angles[:, 0])
    zero = torch.zeros_like(one)

    def rot(rows):
        return torch.stack([torch.stack(r, -1) for r in rows], -2)

    ca, cb, cc = cos.unbind(-1)
    sa, sb, sc = sin.unbind(-1)
    rx = rot([[one, zero, zero], [zero, ca, -sa], [zero, sa, ca]])
    ry = rot([[cb, zero, sb], [zero, one, zero], [-sb, zero, cb]])
    rz = rot([[cc, -sc, zero], [sc, cc, zero], [zero, zero, one]])
    return rx @ ry @ rz


def pose_from_euler(angles: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``[R | t]`` ``(N, 4, 4)`` with ``R = Rx·Ry·Rz`` (:func:`euler_to_matrix`), ``t (N, 3)`` m."""
    return _rigid(euler_to_matrix(angles), translation)


def pose_from_vector(vector: torch.Tensor, rotation: str = "axis") -> torch.Tensor:
    """A pose network's 6-vector ``[r(3), t(3)]`` ``(N, 6)`` -> ``(N, 4, 4)``: ``r`` read as
    axis-angle (``rotation='axis'``, :func:`pose_from_axis_angle`) or Euler angles
    (``'euler'``, :func:`pose_from_euler`)."""
    if rotation == "axis":
        return pose_from_axis_angle(vector[:, :3], vector[:, 3:])
    if rotation == "euler":
        return pose_from_euler(vector[:, :3], vector[:, 3:])
    raise ValueError(f"rotation must be 'axis' or 'euler', got {rotation!r}")


def invert_pose(pose: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform ``(N, 4, 4)``: ``[[R^T, -R^T t], [0, 1]]``."""
    rotation_t = pose[:, :3, :3].transpose(1, 2)
    translation = -torch.matmul(rotation_t, pose[:, :3, 3:4])
    return _rigid(rotation_t, translation.squeeze(-1))


def warp(
    image_tau: torch.Tensor,
    depth_t: torch.Tensor,
    intrinsics: torch.Tensor,
    pose_tau_t: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct ``I_t`` from ``I_tau``: ``Î_t(x) = I_tau(π(K g_{tau t} K^-1 x̄ d_t(x)))``.

    Back-projects the depth of frame t, moves the points into camera tau with ``pose_tau_t``,
    projects them with the same intrinsics and samples ``image_tau`` bilinearly
    (``grid_sample``, ``padding_mode='border'``, ``align_corners=True``; x normalised as
    ``2·(x/(W-1) - 0.5)``, y likewise), as the official code.

    Args:
        image_tau: ``(N, C, H, W)`` the source frame.
        depth_t: ``(N, 1, H, W)`` metres, depth of the target frame t.
        intrinsics: ``(N, 3, 3)`` pixels (shared by both frames).
        pose_tau_t: ``(N, 4, 4)`` maps camera-t points into camera tau.

    Returns:
        ``(warped (N, C, H, W), inside (N, 1, H, W))``. ``inside`` is 1 where the projected
        point lies within ``[0, W-1] x [0, H-1]`` and in front of camera tau (z > 0), else 0.
        Coordinates are computed in at least float32 whatever the input dtypes. ``inside`` is
        for diagnostics only: the unsupervised loss (like the official one) does **not** mask
        by it by default; points outside are sampled from the border. Non-finite coordinates
        (a point at z = 0, a NaN depth) are sampled from the border or the centre instead of
        crashing ``grid_sample``.
    """
    n, _, h, w = depth_t.shape
    points = backproject(depth_t, intrinsics)  # at least float32
    points = transform_points(pose_tau_t.to(points.dtype), points)
    pixels = project(points, intrinsics)  # (N, 2, HW)
    x, y = pixels[:, 0], pixels[:, 1]
    x_norm = 2.0 * (x / max(w - 1, 1) - 0.5)
    y_norm = 2.0 * (y / max(h - 1, 1) - 0.5)
    grid = torch.stack([x_norm, y_norm], dim=-1).reshape(n, h, w, 2)
    # Border padding already reads the border (with zero gradient) beyond [-1, 1], so clamping to
    # [-2, 2] changes neither value nor gradient; it keeps points near or behind the camera (z ~ 0
    # gives inf) and NaN depths from reaching grid_sample, whose CPU backward segfaults on them.
    grid = torch.nan_to_num(grid, nan=0.0, posinf=2.0, neginf=-2.0).clamp(-2.0, 2.0)
    # Sample in the (at least float32) geometry precision; return the image's dtype.
    warped = F.grid_sample(
        image_tau.to(grid.dtype), grid, mode="bilinear", padding_mode="border",
        align_corners=True,
    ).to(image_tau.dtype)
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1) & (points[:, 2] > 0)
    return warped, inside.reshape(n, 1, h, w).to(image_tau.dtype)
