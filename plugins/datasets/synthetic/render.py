"""Vectorised numpy ray casting of axis-aligned boxes, Lambertian shading, 2x2 supersampling.

Conventions
-----------
* World frame: right-handed, ``y`` up. A camera's frame is the usual pinhole one (``x`` right,
  ``y`` down, ``z`` forward); ``c2w`` (4x4) maps camera points to world points.
* Pixel ``(u, v)`` has its centre at integer coordinates (as the official back-projection, which
  uses ``K^-1 [u, v, 1]`` with ``u`` in ``0..W-1``). Colour averages four rays at ``(+-1/4, +-1/4)``
  around the centre; depth is the centre ray's, so it is exactly the depth that ``K^-1`` assumes.
* Ray directions have camera-``z`` component 1, so the ray parameter ``t`` of a hit **is** its depth
  (distance along the optical axis), the quantity depth-completion ground truth stores.
* A box is solid (rays enter it) unless flagged ``inside`` (a room: the camera is inside and rays
  exit through its walls). Faces are indexed ``2*axis + side`` with ``side`` 1 for the face at
  ``hi`` (``0:-x 1:+x 2:-y 3:+y 4:-z 5:+z``); each face has its own material.

Shading is view-independent (Lambertian, point or directional lights, ambient, distance fog), so
a surface point has the same colour in the three frames of a triplet: a photometric loss can
explain frame t from its neighbours with the true depth and pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .textures import albedo

__all__ = ["Scene", "Lighting", "render", "look_at", "pose_matrix"]

_EPS = 1e-4
_TILE = 16
_OFFSETS = np.array([[0.0, 0.0], [-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])
_EDGES = np.array(
    [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
)


@dataclass
class Lighting:
    """Lights of a scene. ``points``: list of ``(position (3,), rgb (3,))`` point lights with
    falloff ``1 / (1 + (r / falloff)^2)``; ``sun``: unit vector towards the sun (or None) with
    colour ``sun_rgb``; ``ambient``: rgb, scaled by ``0.75 + 0.25 n_y`` (more light from above);
    ``sky``: ``(horizon rgb, zenith rgb)`` for rays that hit nothing; ``fog``: ``(rgb, distance)``."""

    points: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    falloff: float = 3.0
    sun: np.ndarray | None = None
    sun_rgb: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.3))
    sky: tuple[np.ndarray, np.ndarray] | None = None
    fog: tuple[np.ndarray, float] | None = None


@dataclass
class Scene:
    lo: np.ndarray  # (M, 3) float64
    hi: np.ndarray  # (M, 3)
    inside: np.ndarray  # (M,) bool
    face_mat: np.ndarray  # (M, 6) int
    materials: list[dict[str, Any]]
    lighting: Lighting
    tint: np.ndarray | None = None  # (M, 3) float32 per-box albedo multiplier

    @property
    def size(self) -> int:
        return int(self.lo.shape[0])

    def contains(self, point: np.ndarray, margin: float = 0.0) -> bool:
        """Whether ``point`` lies inside a solid box grown by ``margin``."""
        solid = ~self.inside
        inb = np.all((point > self.lo[solid] - margin) & (point < self.hi[solid] + margin), axis=1)
        return bool(inb.any())


class SceneBuilder:
    """Collects boxes and materials; ``build(lighting)`` returns a :class:`Scene`."""

    def __init__(self) -> None:
        self.lo: list[np.ndarray] = []
        self.hi: list[np.ndarray] = []
        self.inside: list[bool] = []
        self.face_mat: list[list[int]] = []
        self.tint: list[tuple[float, float, float]] = []
        self.materials: list[dict[str, Any]] = []

    def material(self, **spec: Any) -> int:
        self.materials.append(dict(spec))
        return len(self.materials) - 1

    def box(self, lo, hi, mat: int | list[int], inside: bool = False, tint=(1.0, 1.0, 1.0)) -> int:
        lo = np.asarray(lo, np.float64)
        hi = np.asarray(hi, np.float64)
        a, b = np.minimum(lo, hi), np.maximum(lo, hi)
        self.lo.append(a)
        self.hi.append(b)
        self.inside.append(bool(inside))
        self.face_mat.append([mat] * 6 if isinstance(mat, (int, np.integer)) else list(mat))
        self.tint.append(tuple(float(x) for x in tint))
        return len(self.lo) - 1

    def build(self, lighting: Lighting) -> Scene:
        return Scene(
            lo=np.array(self.lo, np.float64).reshape(-1, 3),
            hi=np.array(self.hi, np.float64).reshape(-1, 3),
            inside=np.array(self.inside, bool),
            face_mat=np.array(self.face_mat, np.int64).reshape(-1, 6),
            materials=self.materials,
            lighting=lighting,
            tint=np.array(self.tint, np.float32).reshape(-1, 3),
        )


# --------------------------------------------------------------------------------------------
# Camera helpers
# --------------------------------------------------------------------------------------------


def look_at(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation for a camera looking along ``yaw`` (about world ``y``, 0 = +z)
    and ``pitch`` (positive up), rolled by ``roll`` (radians)."""
    f = np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)])
    up = np.array([0.0, 1.0, 0.0])
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        r, d = c * r + s * d, -s * r + c * d
    return np.stack([r, d, f], axis=1)


def pose_matrix(rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = centre
    return m


# --------------------------------------------------------------------------------------------
# Ray casting
# --------------------------------------------------------------------------------------------


def _screen_bounds(lo, hi, inside, w2c, K, H, W):
    """Conservative pixel bounding boxes ``(M, 4)`` = umin, umax, vmin, vmax of every box
    clipped to the near plane; inside-boxes cover the screen; boxes behind the camera get an
    empty range."""
    M = lo.shape[0]
    corners = np.stack(
        [np.where(np.array([i & 1, i >> 1 & 1, i >> 2 & 1], bool)[None], hi, lo) for i in range(8)],
        axis=1,
    )  # (M, 8, 3)
    cam = corners @ w2c[:3, :3].T + w2c[:3, 3]
    near = 0.02
    z = cam[..., 2]
    a = cam[:, _EDGES[:, 0]]
    b = cam[:, _EDGES[:, 1]]
    za = a[..., 2] - near
    zb = b[..., 2] - near
    cross = za * zb < 0
    s = np.where(cross, za / np.where(cross, za - zb, 1.0), 0.0)
    e = a + (b - a) * s[..., None]
    pts = np.concatenate([cam, e], axis=1)
    ok = np.concatenate([z >= near, cross], axis=1)
    pz = np.where(ok, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / pz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / pz + K[1, 2]
    big = 1e9
    bounds = np.stack(
        [
            np.where(ok, u, big).min(1),
            np.where(ok, u, -big).max(1),
            np.where(ok, v, big).min(1),
            np.where(ok, v, -big).max(1),
        ],
        axis=1,
    )
    bounds[inside] = [-big, big, -big, big]
    del M
    return bounds


def _cast(d, lo, hi, inside):
    """Nearest hit of rays ``d`` (N, 3) from the origin (box coordinates are relative to the
    ray origin) against ``m`` boxes; returns (t (N,), local box index (N,), -1 for a miss)."""
    dd = np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)
    inv = np.float32(1.0) / dd
    tn = tf = None
    for a in range(3):
        ia = inv[:, a, None]
        t1 = lo[None, :, a] * ia
        t2 = hi[None, :, a] * ia
        near = np.minimum(t1, t2)
        far = np.maximum(t1, t2, out=t1)
        if tn is None:
            tn, tf = near, far
        else:
            np.maximum(tn, near, out=tn)
            np.minimum(tf, far, out=tf)
    t = np.where((tf >= tn) & (tn > _EPS), tn, np.float32(np.inf))
    if inside.any():
        cols = np.nonzero(inside)[0]
        t[:, cols] = np.where(tf[:, cols] > _EPS, tf[:, cols], np.float32(np.inf))
    j = t.argmin(axis=1)
    tb = t[np.arange(t.shape[0]), j]
    j = np.where(np.isfinite(tb), j, -1)
    return tb, j


def _direction_grid(K, R, H, W, samples):
    us = np.arange(W, dtype=np.float64)
    vs = np.arange(H, dtype=np.float64)
    off = _OFFSETS[:samples]
    uu = us[None, None, :] + off[:, 0, None, None]
    vv = vs[None, :, None] + off[:, 1, None, None]
    x = (uu - K[0, 2]) / K[0, 0] - K[0, 1] * (vv - K[1, 2]) / (K[0, 0] * K[1, 1])
    y = (vv - K[1, 2]) / K[1, 1]
    x, y = np.broadcast_arrays(x, y)
    cam = np.stack([x, y, np.ones_like(x)], axis=-1)  # (S, H, W, 3)
    return (cam @ R.T).astype(np.float32)


def cast_frame(scene: Scene, K: np.ndarray, c2w: np.ndarray, H: int, W: int, samples: int):
    """Cast ``samples`` rays per pixel. Returns ``(dirs (S,H,W,3), t (S,H,W), box (S,H,W))``."""
    R = c2w[:3, :3]
    o = c2w[:3, 3]
    w2c = np.linalg.inv(c2w)
    dirs = _direction_grid(K, R, H, W, samples)
    t_all = np.full((samples, H, W), np.inf, np.float32)
    j_all = np.full((samples, H, W), -1, np.int64)
    if scene.size == 0:
        return dirs, t_all, j_all
    bounds = _screen_bounds(scene.lo, scene.hi, scene.inside, w2c, K, H, W)
    lo = (scene.lo - o).astype(np.float32)
    hi = (scene.hi - o).astype(np.float32)
    visible = (
        (bounds[:, 1] >= -1) & (bounds[:, 0] <= W) & (bounds[:, 3] >= -1) & (bounds[:, 2] <= H)
    )
    for v0 in range(0, H, _TILE):
        v1 = min(H, v0 + _TILE)
        for u0 in range(0, W, _TILE):
            u1 = min(W, u0 + _TILE)
            sel = (
                visible & (bounds[:, 1] >= u0 - 1) & (bounds[:, 0] <= u1) & (bounds[:, 3] >= v0 - 1)
            )
            sel &= bounds[:, 2] <= v1
            ids = np.nonzero(sel)[0]
            if ids.size == 0:
                continue
            d = dirs[:, v0:v1, u0:u1].reshape(-1, 3)
            tb, jb = _cast(d, lo[ids], hi[ids], scene.inside[ids])
            shape = (samples, v1 - v0, u1 - u0)
            t_all[:, v0:v1, u0:u1] = tb.reshape(shape)
            j_all[:, v0:v1, u0:u1] = np.where(jb >= 0, ids[np.maximum(jb, 0)], -1).reshape(shape)
    return dirs, t_all, j_all


def _shade(scene: Scene, K, c2w, dirs, t, box):
    """Linear RGB ``(N, 3)`` of rays ``dirs (N,3)`` with hits ``t, box`` (flat arrays)."""
    N = dirs.shape[0]
    light = scene.lighting
    out = np.zeros((N, 3), np.float32)
    hit = box >= 0
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    if light.sky is not None:
        miss = ~hit
        el = np.clip(dn[miss, 1], 0.0, 1.0) ** 0.6
        hor, zen = (np.asarray(c, np.float32) for c in light.sky)
        sky = hor[None] + (zen - hor)[None] * el[:, None]
        if light.sun is not None:
            glow = np.clip(dn[miss] @ light.sun.astype(np.float32), 0.0, 1.0) ** 24
            sky = sky + 0.35 * glow[:, None] * light.sun_rgb.astype(np.float32)[None]
        if light.fog is not None:
            sky = 0.35 * sky + 0.65 * np.asarray(light.fog[0], np.float32)[None]
        out[miss] = sky
    if not hit.any():
        return out
    hi_idx = np.nonzero(hit)[0]
    d = dirs[hi_idx]
    th = t[hi_idx]
    b = box[hi_idx]
    o = c2w[:3, 3]
    lo = (scene.lo - o).astype(np.float32)[b]
    hi = (scene.hi - o).astype(np.float32)[b]
    inside = scene.inside[b]
    dd = np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)
    t1 = lo / dd
    t2 = hi / dd
    # the face: entry = axis of the largest near-slab t; exit (rooms) = smallest far-slab t
    kx, ky, kz = (
        np.where(inside, -np.maximum(t1[:, i], t2[:, i]), np.minimum(t1[:, i], t2[:, i]))
        for i in range(3)
    )
    axis = np.where((kx >= ky) & (kx >= kz), 0, np.where(ky >= kz, 1, 2))
    ax0, ax1, ax2 = axis == 0, axis == 1, axis == 2
    da = np.where(ax0, d[:, 0], np.where(ax1, d[:, 1], d[:, 2]))
    side = np.where(inside, da > 0, da < 0).astype(np.int64)
    sgn = -np.sign(da)
    normal = np.stack(
        [np.where(ax0, sgn, 0.0), np.where(ax1, sgn, 0.0), np.where(ax2, sgn, 0.0)], axis=1
    ).astype(np.float32)
    rel = th[:, None] * d  # hit point relative to the camera centre
    local = rel - lo
    size = hi - lo
    # face coordinates: x-faces (z, y), y-faces (x, z), z-faces (x, y)
    u = np.where(ax0, local[:, 2], local[:, 0])
    v = np.where(ax1, local[:, 2], local[:, 1])
    e0 = np.where(ax0, size[:, 2], size[:, 0])
    e1 = np.where(ax1, size[:, 2], size[:, 1])
    dnorm = np.sqrt(np.einsum("ij,ij->i", d, d))
    dist = th * dnorm
    cosine = np.abs(da) / dnorm
    focal = np.float32(0.5 * (K[0, 0] + K[1, 1]))
    footprint = th / focal / np.maximum(cosine, np.float32(0.2))
    mat = scene.face_mat[b, 2 * axis + side]
    order = np.argsort(mat, kind="stable")
    ms = mat[order]
    us, vs, fs, e0s, e1s = u[order], v[order], footprint[order], e0[order], e1[order]
    cuts = np.flatnonzero(np.diff(ms)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [ms.size]])
    alb_s = np.empty((ms.size, 3), np.float32)
    em_s = np.zeros(ms.size, np.float32)
    for a0, a1 in zip(starts.tolist(), ends.tolist()):
        spec = scene.materials[int(ms[a0])]
        sl = slice(a0, a1)
        alb_s[sl] = albedo(spec, us[sl], vs[sl], fs[sl], (e0s[sl], e1s[sl]))
        if spec.get("emissive"):
            em_s[sl] = float(spec["emissive"])
    alb = np.empty_like(alb_s)
    alb[order] = alb_s
    emissive = np.empty_like(em_s)
    emissive[order] = em_s
    if scene.tint is not None:
        alb *= scene.tint[b]
    irr = np.empty((hi_idx.size, 3), np.float32)
    irr[:] = np.asarray(light.ambient, np.float32)[None]
    irr *= (0.75 + 0.25 * normal[:, 1])[:, None]
    for pos, rgb in light.points:
        vec = (np.asarray(pos) - o).astype(np.float32)[None] - rel
        r2 = np.einsum("ij,ij->i", vec, vec)
        ndl = np.clip(np.einsum("ij,ij->i", normal, vec) / np.sqrt(r2), 0.0, None)
        irr += (
            np.asarray(rgb, np.float32)[None]
            * (ndl / (1.0 + r2 / np.float32(light.falloff**2)))[:, None]
        )
    if light.sun is not None:
        ndl = np.clip(normal @ light.sun.astype(np.float32), 0.0, None)
        irr += ndl[:, None] * np.asarray(light.sun_rgb, np.float32)[None]
    col = alb * irr
    em = emissive > 0
    col[em] = alb[em] * emissive[em, None]
    if light.fog is not None:
        fog_rgb, fog_dist = light.fog
        f = (1.0 - np.exp(-dist / fog_dist)).astype(np.float32)[:, None]
        col = col * (1.0 - f) + np.asarray(fog_rgb, np.float32)[None] * f
    out[hi_idx] = col
    return out


def render(
    scene: Scene,
    K: np.ndarray,
    c2w: np.ndarray,
    H: int,
    W: int,
    *,
    image: bool = True,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Render a frame. Returns ``(rgb (H, W, 3) float32 linear or None, depth (H, W) float32)``;
    depth is ``inf`` where the ray hits nothing. ``image=False`` casts only the centre rays."""
    K = np.asarray(K, np.float64)
    c2w = np.asarray(c2w, np.float64)
    samples = 5 if image else 1
    dirs, t, box = cast_frame(scene, K, c2w, H, W, samples)
    depth = t[0].copy()
    if not image:
        return None, depth
    rgb = _shade(scene, K, c2w, dirs[1:].reshape(-1, 3), t[1:].ravel(), box[1:].ravel())
    rgb = rgb.reshape(4, H, W, 3).mean(axis=0)
    return rgb, depth
