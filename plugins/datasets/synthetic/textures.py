"""Procedural surface textures, evaluated vectorised on surface coordinates in metres.

Every texture is a pure function of ``(u, v)`` (coordinates on the hit face, in metres, relative
to the box corner), a per-material integer seed and the pixel ``footprint`` (metres covered by one
pixel at the hit point). The footprint fades detail that a pixel cannot resolve (octaves of noise,
checker squares, window frames), so a surface looks the same from the three frames of a triplet
instead of aliasing differently in each.

A material is a plain ``dict`` (``kind`` plus parameters); :func:`albedo` dispatches on ``kind``.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

__all__ = ["albedo", "fbm", "value_noise", "hash2", "KINDS"]

_M1 = np.uint32(0x27D4EB2D)
_M2 = np.uint32(0x165667B1)
_M3 = np.uint32(0x2C1B3C6D)
_M4 = np.uint32(0x297A2D39)
_LOW32 = np.int64(0xFFFFFFFF)
_SCALE = np.float32(1.0 / 16777216.0)


def hash2(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A float in [0, 1) per integer lattice point ``(ix, iy)`` (any shape), stable across runs."""
    a = (np.asarray(ix, np.int64) & _LOW32).astype(np.uint32)
    b = (np.asarray(iy, np.int64) & _LOW32).astype(np.uint32)
    h = a * _M1
    h ^= b * _M2
    h ^= np.uint32((seed * 0x9E3779B1) & 0xFFFFFFFF)
    h ^= h >> np.uint32(15)
    h *= _M3
    h ^= h >> np.uint32(12)
    h *= _M4
    h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) * _SCALE


def hash1(ix: np.ndarray, seed: int) -> np.ndarray:
    return hash2(ix, np.zeros_like(ix), seed)


_TABLE_BITS = 10
_TABLE_N = 1 << _TABLE_BITS
_TABLE_MASK = np.int64(_TABLE_N - 1)
_TABLE = hash2(
    np.arange(_TABLE_N * _TABLE_N, dtype=np.int64) // _TABLE_N,
    np.arange(_TABLE_N * _TABLE_N, dtype=np.int64) % _TABLE_N,
    0x5EED,
)


def value_noise(u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1) with unit lattice spacing (period 1024 lattice cells; the
    seed shifts the lattice)."""
    fu = np.floor(u)
    fv = np.floor(v)
    a = (u - fu).astype(np.float32)
    b = (v - fv).astype(np.float32)
    a = a * a * (3.0 - 2.0 * a)
    b = b * b * (3.0 - 2.0 * b)
    off = (seed * 2654435761) & 0xFFFFFFFF
    iu = fu.astype(np.int64) + np.int64(off & 0xFFFF)
    iv = fv.astype(np.int64) + np.int64(off >> 16)
    r0 = (iu & _TABLE_MASK) << _TABLE_BITS
    r1 = ((iu + 1) & _TABLE_MASK) << _TABLE_BITS
    c0 = iv & _TABLE_MASK
    c1 = (iv + 1) & _TABLE_MASK
    n00 = _TABLE.take(r0 | c0)
    n10 = _TABLE.take(r1 | c0)
    n01 = _TABLE.take(r0 | c1)
    n11 = _TABLE.take(r1 | c1)
    top = n00 + (n10 - n00) * a
    bot = n01 + (n11 - n01) * a
    return top + (bot - top) * b


def _fade(feature: float | np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """1 where a feature of size ``feature`` (m) spans >= 2 pixels, 0 below ~1 pixel."""
    return np.clip(np.asarray(feature, np.float32) / np.maximum(footprint, 1e-6) - 1.0, 0.0, 1.0)


def fbm(
    u: np.ndarray,
    v: np.ndarray,
    seed: int,
    scale: float,
    footprint: np.ndarray,
    octaves: int = 4,
    gain: float = 0.5,
) -> np.ndarray:
    """Fractal noise, zero mean, roughly in [-0.5, 0.5]; ``scale`` is the largest feature (m)."""
    total = np.zeros(np.shape(u), np.float32)
    norm = 0.0
    amp = 1.0
    size = float(scale)
    fmin = float(footprint.min()) if footprint.size else 0.0
    for o in range(octaves):
        if size > fmin:  # an octave finer than every pixel's footprint contributes nothing
            n = value_noise(u / size, v / size, seed + 7919 * o) - 0.5
            total += np.float32(amp) * _fade(size, footprint) * n
        norm += amp
        amp *= gain
        size *= 0.5
    return total * np.float32(1.6 / norm)


def _col(c: Any) -> np.ndarray:
    return np.asarray(c, np.float32).reshape(1, 3)


def _lerp(c1: Any, c2: Any, t: np.ndarray) -> np.ndarray:
    c1 = _col(c1)
    c2 = _col(c2)
    return c1 + (c2 - c1) * t[:, None]


def _plain(u, v, fp, p, ext=None):
    n = fbm(u, v, p["seed"], p.get("scale", 0.8), fp, 3)
    return _col(p["c1"]) * (1.0 + p.get("amp", 0.06) * 2.0 * n)[:, None]


def _noise(u, v, fp, p, ext=None):
    n = fbm(u, v, p["seed"], p.get("scale", 0.5), fp, p.get("octaves", 4))
    t = np.clip(0.5 + p.get("contrast", 1.6) * n, 0.0, 1.0)
    return _lerp(p["c1"], p["c2"], t)


def _stripes(u, v, fp, p, ext=None):
    period = float(p.get("period", 0.3))
    coord = v if p.get("axis", "u") == "v" else u
    warp = fbm(u, v, p["seed"], period * 3.0, fp, 2) * p.get("warp", 0.4) * period
    s = 0.5 + 0.5 * np.sin(2.0 * np.pi * (coord + warp) / period)
    s = s ** p.get("sharp", 1.0)
    t = 0.5 + (s - 0.5) * _fade(period * 0.5, fp)
    base = _lerp(p["c1"], p["c2"], t.astype(np.float32))
    n = fbm(u, v, p["seed"] + 3, period * 2.0, fp, 2)
    return base * (1.0 + 0.15 * n)[:, None]


def _planks(u, v, fp, p, ext=None):
    bw = float(p.get("board", 0.18))
    length = float(p.get("length", 1.6))
    row = np.floor(v / bw).astype(np.int64)
    shift = hash1(row, p["seed"]) * length
    col = np.floor((u + shift) / length).astype(np.int64)
    tone = hash2(row, col, p["seed"] + 1) - 0.5
    grain = value_noise(u / 0.6 + tone * 10.0, v / 0.03, p["seed"] + 2) - 0.5
    grain *= _fade(0.03, fp)
    t = np.clip(0.5 + 0.9 * tone + 0.5 * grain, 0.0, 1.0)
    c = _lerp(p["c1"], p["c2"], t)
    fv = v / bw - np.floor(v / bw)
    gap = ((fv < 0.08) | (fv > 0.96)).astype(np.float32) * _fade(bw * 0.3, fp)
    return c * (1.0 - 0.45 * gap)[:, None]


def _checker(u, v, fp, p, ext=None):
    s = float(p.get("size", 0.4))
    k = (np.floor(u / s).astype(np.int64) + np.floor(v / s).astype(np.int64)) & 1
    t = 0.5 + (k.astype(np.float32) - 0.5) * _fade(s * 0.7, fp)
    c = _lerp(p["c1"], p["c2"], t)
    n = fbm(u, v, p["seed"], 0.6, fp, 2)
    return c * (1.0 + 0.1 * n)[:, None]


def _tiles(u, v, fp, p, ext=None):
    s = float(p.get("size", 0.5))
    iu = np.floor(u / s).astype(np.int64)
    iv = np.floor(v / s).astype(np.int64)
    tone = hash2(iu, iv, p["seed"]) - 0.5
    c = _col(p["c1"]) * (1.0 + p.get("var", 0.25) * tone)[:, None]
    fu = u / s - np.floor(u / s)
    fv = v / s - np.floor(v / s)
    g = p.get("grout_w", 0.06)
    grout = ((fu < g) | (fv < g)).astype(np.float32) * _fade(s * 0.25, fp)
    c = c * (1.0 - grout)[:, None] + _col(p.get("grout", (0.3, 0.3, 0.3))) * grout[:, None]
    n = fbm(u, v, p["seed"] + 1, 0.5, fp, 2)
    return c * (1.0 + 0.1 * n)[:, None]


def _bricks(u, v, fp, p, ext=None):
    h = float(p.get("height", 0.075))
    w = float(p.get("width", 0.22))
    row = np.floor(v / h).astype(np.int64)
    uu = u + (row & 1) * (w * 0.5)
    col = np.floor(uu / w).astype(np.int64)
    tone = hash2(row, col, p["seed"]) - 0.5
    c = _col(p["c1"]) * (1.0 + 0.5 * tone)[:, None]
    fu = uu / w - np.floor(uu / w)
    fv = v / h - np.floor(v / h)
    mortar = ((fu < 0.06) | (fv < 0.12)).astype(np.float32) * _fade(h, fp)
    c = c * (1.0 - mortar)[:, None] + _col(p.get("mortar", (0.7, 0.68, 0.62))) * mortar[:, None]
    # far away a brick wall averages to its mean colour
    return c


def _books(u, v, fp, p, ext=None):
    w = float(p.get("width", 0.05))
    shelf = float(p.get("shelf", 0.4))
    srow = np.floor(v / shelf).astype(np.int64)
    col = np.floor(u / w + hash1(srow, p["seed"]) * 7.0).astype(np.int64)
    r = hash2(col, srow, p["seed"] + 1)
    g = hash2(col, srow, p["seed"] + 2)
    b = hash2(col, srow, p["seed"] + 3)
    c = np.stack([r, g, b], 1) * 0.7 + 0.1
    f = _fade(w, fp)[:, None]
    c = c * f + (1.0 - f) * 0.45
    fv = v / shelf - np.floor(v / shelf)
    board = (fv < 0.1).astype(np.float32)
    return c * (1.0 - board)[:, None] + _col(p.get("c1", (0.5, 0.35, 0.2))) * board[:, None]


def _facade(u, v, fp, p, ext=None):
    """Plaster wall with a grid of windows; ``ext`` (face width, height) keeps margins."""
    wall = _noise(u, v, fp, {**p, "scale": 2.0, "contrast": p.get("contrast", 0.8)})
    fh = float(p.get("floor_h", 3.0))
    sx = float(p.get("spacing", 2.6))
    ww = float(p.get("win_w", 1.2))
    wh = float(p.get("win_h", 1.5))
    fu = u / sx - np.floor(u / sx)
    fvv = v / fh - np.floor(v / fh)
    inw = (np.abs(fu - 0.5) * sx < ww * 0.5) & (np.abs(fvv - 0.55) * fh < wh * 0.5)
    inw &= v > p.get("ground", 0.8)
    if ext is not None:  # keep a margin to the building's corners and roof
        inw &= (u > 0.7) & (u < ext[0] - 0.7) & (v < ext[1] - 0.6)
    iu = np.floor(u / sx).astype(np.int64)
    iv = np.floor(v / fh).astype(np.int64)
    tone = hash2(iu, iv, p["seed"] + 5)
    glass = _lerp(p.get("glass1", (0.06, 0.08, 0.1)), p.get("glass2", (0.3, 0.35, 0.4)), tone)
    f = np.minimum(_fade(ww * 0.5, fp), _fade(wh * 0.5, fp))
    mix = inw.astype(np.float32) * f + (1.0 - f) * (ww * wh) / (sx * fh) * 0.8
    return wall * (1.0 - mix)[:, None] + glass * mix[:, None]


def _road(u, v, fp, p, ext=None):
    """Asphalt across ``u`` (metres from the road's left edge) along ``v``; lane markings."""
    c = _noise(u, v, fp, {**p, "scale": p.get("scale", 0.6), "contrast": 0.7})
    lanes = p.get("lanes", ())
    paint = np.zeros(u.shape, np.float32)
    for x, kind in lanes:
        line = np.abs(u - x) < 0.075
        if kind == "dashed":
            line &= (v / 9.0 - np.floor(v / 9.0)) < 0.33
        paint = np.maximum(paint, line.astype(np.float32))
    f = _fade(0.15, fp)
    paint = paint * (0.5 + 0.5 * f)
    col = _col(p.get("paint", (0.85, 0.85, 0.8)))
    return c * (1.0 - paint)[:, None] + col * paint[:, None]


def _foliage(u, v, fp, p, ext=None):
    n = fbm(u, v, p["seed"], p.get("scale", 0.8), fp, 4)
    blot = value_noise(u / 0.35, v / 0.35, p["seed"] + 9) * _fade(0.35, fp)
    t = np.clip(0.5 + 1.8 * n + 0.3 * (blot - 0.5), 0.0, 1.0)
    return _lerp(p["c1"], p["c2"], t)


KINDS: dict[str, Callable[..., np.ndarray]] = {
    "plain": _plain,
    "noise": _noise,
    "stripes": _stripes,
    "planks": _planks,
    "checker": _checker,
    "tiles": _tiles,
    "bricks": _bricks,
    "books": _books,
    "facade": _facade,
    "road": _road,
    "foliage": _foliage,
}


def albedo(
    material: Mapping[str, Any],
    u: np.ndarray,
    v: np.ndarray,
    footprint: np.ndarray,
    extent: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Albedo ``(N, 3)`` float32 of ``material`` at face coordinates ``u, v`` (metres).

    ``extent`` is the face's size along ``u`` and ``v`` per point (facades keep a margin)."""
    kind = material["kind"]
    try:
        fn = KINDS[kind]
    except KeyError:  # pragma: no cover - a programming error in a scene generator
        raise ValueError(f"unknown texture kind {kind!r}") from None
    u = u.astype(np.float32) + np.float32(material.get("offset_u", 0.0))
    v = v.astype(np.float32) + np.float32(material.get("offset_v", 0.0))
    out = fn(u, v, footprint.astype(np.float32), material, extent)
    return np.clip(out * np.float32(material.get("gain", 1.0)), 0.0, 1.5).astype(np.float32)
