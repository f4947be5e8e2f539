"""Procedural scenes and camera trajectories: indoor rooms with furniture, outdoor streets.

Each *look* (``nyu``, ``scannet``, ``void``, ``kitti``, ``waymo``, ``vkitti``) fixes the scene's
statistics: room or street size, furniture or street furniture, palettes and texture kinds,
lighting. A generator takes a ``numpy.random.Generator`` and returns a :class:`~.render.Scene`;
the trajectory functions return camera-to-world matrices for consecutive frames whose depth
statistics fall inside the look's band (checked on a low-resolution depth probe).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .render import Lighting, Scene, SceneBuilder, look_at, pose_matrix, render

__all__ = [
    "IndoorStyle",
    "OutdoorStyle",
    "INDOOR_STYLES",
    "OUTDOOR_STYLES",
    "build_indoor",
    "build_outdoor",
    "indoor_trajectory",
    "outdoor_trajectory",
]

Range = tuple[float, float]


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _jit(rng: np.random.Generator, rgb, amount: float = 0.08) -> tuple[float, float, float]:
    c = np.clip(np.asarray(rgb, float) * (1.0 + rng.uniform(-amount, amount, 3)), 0.0, 1.0)
    return tuple(float(x) for x in c)


def _pick(rng: np.random.Generator, items):
    return items[int(rng.integers(len(items)))]


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


# ============================================================================================
# Indoor
# ============================================================================================


@dataclass(frozen=True)
class IndoorStyle:
    look: str
    room_w: Range
    room_d: Range
    room_h: Range
    furniture: tuple[int, int]
    decorations: tuple[int, int]
    clutter: tuple[int, int]
    light_rgb: tuple[float, float, float]
    light_power: Range
    ambient: float
    cam_height: Range
    pitch_deg: Range
    # depth probe band: median in ``median``; <= 3 % of pixels below/above ``limits``
    median: Range
    limits: Range
    wall_margin: float = 0.35


INDOOR_STYLES = {
    "nyu": IndoorStyle(
        look="nyu",
        room_w=(3.2, 5.0),
        room_d=(3.8, 5.6),
        room_h=(2.5, 2.9),
        furniture=(7, 12),
        decorations=(2, 4),
        clutter=(4, 10),
        light_rgb=(1.0, 0.8, 0.58),
        light_power=(1.5, 2.1),
        ambient=0.22,
        cam_height=(1.2, 1.6),
        pitch_deg=(-22.0, -6.0),
        median=(3.0, 4.2),
        limits=(0.9, 5.2),
    ),
    "scannet": IndoorStyle(
        look="scannet",
        room_w=(4.2, 7.0),
        room_d=(4.6, 7.4),
        room_h=(2.6, 3.2),
        furniture=(10, 16),
        decorations=(1, 3),
        clutter=(4, 10),
        light_rgb=(0.72, 0.86, 1.0),
        light_power=(1.8, 2.4),
        ambient=0.28,
        cam_height=(1.3, 1.8),
        pitch_deg=(-30.0, -10.0),
        median=(3.8, 5.2),
        limits=(1.0, 6.6),
    ),
    "void": IndoorStyle(
        look="void",
        room_w=(2.3, 3.4),
        room_d=(2.4, 3.6),
        room_h=(2.3, 2.6),
        furniture=(5, 9),
        decorations=(0, 2),
        clutter=(5, 10),
        light_rgb=(0.95, 0.93, 0.88),
        light_power=(0.55, 0.8),
        ambient=0.09,
        cam_height=(0.9, 1.4),
        pitch_deg=(-38.0, -12.0),
        median=(1.35, 2.3),
        limits=(0.65, 3.1),
        wall_margin=0.3,
    ),
}


def _indoor_materials(
    look: str, rng: np.random.Generator, sb: SceneBuilder
) -> dict[str, Callable[[], int]]:
    """Material factories of one room: ``wall``, ``floor``, ``ceiling``, ``wood``, ``fabric``,
    ``poster``, ``books``, ``dark``, ``window``, ``lamp``, ``door``, ``rug``."""
    s = lambda: _seed(rng)  # noqa: E731

    if look == "nyu":
        wall_rgb = _pick(
            rng, [(0.85, 0.78, 0.62), (0.9, 0.85, 0.72), (0.8, 0.72, 0.6), (0.88, 0.8, 0.78)]
        )
        wall_kind = _pick(rng, ["noise", "stripes", "noise"])

        def wall():
            c1 = _jit(rng, wall_rgb, 0.05)
            c2 = _jit(rng, np.asarray(c1) * 0.78, 0.05)
            if wall_kind == "stripes":
                return sb.material(
                    kind="stripes", c1=c1, c2=c2, period=_u(rng, (0.18, 0.4)), seed=s()
                )
            return sb.material(
                kind="noise", c1=c1, c2=c2, scale=_u(rng, (0.4, 1.2)), contrast=1.4, seed=s()
            )

        floor_kind = _pick(rng, ["planks", "planks", "noise"])

        def floor():
            if floor_kind == "planks":
                c = _pick(rng, [(0.55, 0.36, 0.2), (0.65, 0.45, 0.26), (0.45, 0.3, 0.18)])
                return sb.material(
                    kind="planks",
                    c1=_jit(rng, c),
                    c2=_jit(rng, np.asarray(c) * 0.7),
                    board=_u(rng, (0.14, 0.22)),
                    seed=s(),
                )
            c = _pick(rng, [(0.55, 0.42, 0.35), (0.45, 0.4, 0.36)])
            return sb.material(
                kind="noise", c1=c, c2=_jit(rng, np.asarray(c) * 0.65), scale=0.3, seed=s()
            )

        def wood():
            c = _pick(rng, [(0.6, 0.4, 0.22), (0.5, 0.32, 0.18), (0.72, 0.55, 0.35)])
            return sb.material(
                kind="planks",
                c1=_jit(rng, c),
                c2=_jit(rng, np.asarray(c) * 0.75),
                board=_u(rng, (0.1, 0.3)),
                length=_u(rng, (0.8, 2.0)),
                seed=s(),
            )

        def fabric():
            c = _pick(
                rng, [(0.7, 0.3, 0.25), (0.3, 0.45, 0.35), (0.6, 0.55, 0.4), (0.5, 0.35, 0.5)]
            )
            kind = _pick(rng, ["noise", "stripes"])
            return sb.material(
                kind=kind,
                c1=_jit(rng, c),
                c2=_jit(rng, np.asarray(c) * 0.6),
                scale=0.25,
                period=_u(rng, (0.1, 0.25)),
                seed=s(),
            )

        ceiling_rgb = (0.92, 0.9, 0.85)
    elif look == "scannet":
        wall_rgb = _pick(
            rng, [(0.9, 0.92, 0.95), (0.78, 0.82, 0.88), (0.85, 0.85, 0.85), (0.7, 0.78, 0.85)]
        )

        def wall():
            if rng.random() < 0.45:
                c1 = _jit(rng, (0.95, 0.95, 0.97), 0.03)
                c2 = _jit(
                    rng, _pick(rng, [(0.15, 0.15, 0.18), (0.2, 0.3, 0.5), (0.5, 0.1, 0.1)]), 0.1
                )
                return sb.material(kind="checker", c1=c1, c2=c2, size=_u(rng, (0.3, 0.6)), seed=s())
            return sb.material(
                kind="noise",
                c1=_jit(rng, wall_rgb, 0.04),
                c2=_jit(rng, np.asarray(wall_rgb) * 0.85),
                scale=1.5,
                contrast=0.8,
                seed=s(),
            )

        def floor():
            if rng.random() < 0.65:
                return sb.material(
                    kind="checker",
                    c1=_jit(rng, (0.9, 0.9, 0.92), 0.03),
                    c2=_jit(rng, (0.12, 0.12, 0.15), 0.2),
                    size=_u(rng, (0.3, 0.5)),
                    seed=s(),
                )
            return sb.material(
                kind="tiles",
                c1=_jit(rng, (0.7, 0.72, 0.75)),
                size=_u(rng, (0.4, 0.6)),
                var=0.5,
                grout=(0.15, 0.15, 0.18),
                seed=s(),
            )

        def wood():
            c = _pick(
                rng, [(0.9, 0.9, 0.9), (0.2, 0.22, 0.25), (0.65, 0.5, 0.35), (0.3, 0.45, 0.7)]
            )
            if rng.random() < 0.4:
                return sb.material(
                    kind="checker",
                    c1=_jit(rng, c),
                    c2=_jit(rng, np.asarray(c) * 0.3),
                    size=_u(rng, (0.15, 0.3)),
                    seed=s(),
                )
            return sb.material(kind="plain", c1=_jit(rng, c), amp=0.12, seed=s())

        def fabric():
            c = _pick(
                rng, [(0.85, 0.2, 0.15), (0.1, 0.4, 0.8), (0.95, 0.75, 0.1), (0.2, 0.65, 0.3)]
            )
            return sb.material(
                kind="checker",
                c1=_jit(rng, c),
                c2=_jit(rng, np.asarray(c) * 0.25),
                size=_u(rng, (0.12, 0.25)),
                seed=s(),
            )

        ceiling_rgb = (0.95, 0.96, 0.98)
    else:  # void: dim, plain, low texture
        wall_rgb = _pick(rng, [(0.75, 0.75, 0.73), (0.82, 0.8, 0.76), (0.65, 0.66, 0.68)])

        def wall():
            return sb.material(
                kind="plain", c1=_jit(rng, wall_rgb, 0.04), amp=0.025, scale=1.5, seed=s()
            )

        def floor():
            c = _pick(rng, [(0.45, 0.43, 0.4), (0.55, 0.5, 0.45), (0.35, 0.36, 0.38)])
            return sb.material(
                kind="noise",
                c1=_jit(rng, c),
                c2=_jit(rng, np.asarray(c) * 0.9),
                scale=0.6,
                contrast=0.8,
                seed=s(),
            )

        def wood():
            c = _pick(
                rng, [(0.3, 0.28, 0.26), (0.5, 0.48, 0.45), (0.6, 0.58, 0.55), (0.25, 0.22, 0.2)]
            )
            return sb.material(kind="plain", c1=_jit(rng, c), amp=0.04, seed=s())

        def fabric():
            c = _pick(rng, [(0.4, 0.4, 0.45), (0.5, 0.42, 0.38), (0.35, 0.4, 0.38)])
            return sb.material(kind="plain", c1=_jit(rng, c), amp=0.06, scale=0.4, seed=s())

        ceiling_rgb = (0.8, 0.8, 0.8)

    def ceiling():
        return sb.material(kind="plain", c1=_jit(rng, ceiling_rgb, 0.03), amp=0.02, seed=s())

    def poster():
        if look == "void":
            return sb.material(
                kind="plain", c1=_jit(rng, (0.6, 0.6, 0.62), 0.2), amp=0.05, seed=s()
            )
        c1 = tuple(float(x) for x in rng.uniform(0.1, 0.95, 3))
        c2 = tuple(float(x) for x in rng.uniform(0.05, 0.9, 3))
        return sb.material(
            kind="noise", c1=c1, c2=c2, scale=_u(rng, (0.1, 0.3)), contrast=2.0, seed=s()
        )

    def books():
        return sb.material(
            kind="books",
            c1=(0.45, 0.3, 0.18),
            width=_u(rng, (0.035, 0.06)),
            shelf=_u(rng, (0.32, 0.4)),
            seed=s(),
        )

    def dark():
        return sb.material(kind="plain", c1=_jit(rng, (0.08, 0.08, 0.09), 0.2), amp=0.05, seed=s())

    def window():
        return sb.material(
            kind="noise",
            c1=(0.85, 0.9, 1.0),
            c2=(0.55, 0.7, 0.85),
            scale=0.5,
            contrast=1.0,
            emissive=1.1,
            seed=s(),
        )

    def lamp():
        return sb.material(kind="plain", c1=(1.0, 0.97, 0.9), amp=0.0, emissive=1.4, seed=s())

    def door():
        if look == "nyu":
            return wood()
        return sb.material(kind="plain", c1=_jit(rng, (0.85, 0.85, 0.82), 0.1), amp=0.05, seed=s())

    def rug():
        c1 = tuple(float(x) for x in rng.uniform(0.2, 0.8, 3))
        kind = "checker" if look == "scannet" else ("plain" if look == "void" else "stripes")
        return sb.material(
            kind=kind,
            c1=c1,
            c2=_jit(rng, np.asarray(c1) * 0.5),
            size=0.25,
            period=0.2,
            amp=0.08,
            seed=s(),
        )

    def plant():
        c = _pick(rng, [(0.2, 0.42, 0.15), (0.28, 0.5, 0.2), (0.15, 0.35, 0.18)])
        if look == "void":
            c = (c[0] * 0.8, c[1] * 0.8, c[2] * 0.8)
        return sb.material(
            kind="foliage", c1=_jit(rng, np.asarray(c) * 0.5), c2=_jit(rng, c), scale=0.25, seed=s()
        )

    return dict(
        wall=wall,
        floor=floor,
        ceiling=ceiling,
        wood=wood,
        fabric=fabric,
        poster=poster,
        books=books,
        dark=dark,
        window=window,
        lamp=lamp,
        door=door,
        rug=rug,
        plant=plant,
    )


def _wall_box(
    W: float,
    D: float,
    wall: int,
    along: float,
    width: float,
    depth: float,
    y0: float,
    y1: float,
    gap: float = 0.0,
):
    """A box standing against ``wall`` (0: x=0, 1: x=W, 2: z=0, 3: z=D), centred at ``along``."""
    a0, a1 = along - width / 2, along + width / 2
    if wall == 0:
        return (gap, y0, a0), (gap + depth, y1, a1)
    if wall == 1:
        return (W - gap - depth, y0, a0), (W - gap, y1, a1)
    if wall == 2:
        return (a0, y0, gap), (a1, y1, gap + depth)
    return (a0, y0, D - gap - depth), (a1, y1, D - gap)


def build_indoor(style: IndoorStyle, rng: np.random.Generator) -> tuple[Scene, dict]:
    W, D, Hh = _u(rng, style.room_w), _u(rng, style.room_d), _u(rng, style.room_h)
    sb = SceneBuilder()
    mats = _indoor_materials(style.look, rng, sb)
    wall_a, wall_b = mats["wall"](), mats["wall"]()
    walls = [wall_a, wall_a, wall_a, wall_a]
    walls[int(rng.integers(4))] = wall_b  # an accent wall
    floor, ceiling = mats["floor"](), mats["ceiling"]()
    # face order -x +x -y +y -z +z: the room's floor is its -y face, the ceiling its +y face
    sb.box(
        (0, 0, 0), (W, Hh, D), [walls[0], walls[1], floor, ceiling, walls[2], walls[3]], inside=True
    )

    def wall_len(w: int) -> float:
        return D if w < 2 else W

    # furniture against the walls
    kinds = ["bed", "table", "cabinet", "shelf", "sofa", "desk", "chair", "box", "plant", "stand"]
    weights = {
        "nyu": [3, 2, 2, 3, 2, 2, 3, 1, 2, 1],
        "scannet": [1, 3, 2, 2, 2, 3, 5, 2, 1, 1],
        "void": [0, 2, 2, 2, 1, 3, 2, 4, 2, 1],
    }[style.look]
    p = np.asarray(weights, float) / sum(weights)
    for _ in range(int(rng.integers(style.furniture[0], style.furniture[1] + 1))):
        kind = kinds[int(rng.choice(len(kinds), p=p))]
        wall = int(rng.integers(4))
        L = wall_len(wall)
        if kind == "bed":
            w, d = _u(rng, (1.4, 2.0)), _u(rng, (1.9, 2.1))
            if d > min(W, D) - 0.8:
                continue
            a = _u(rng, (w / 2 + 0.1, max(w / 2 + 0.1, L - w / 2 - 0.1)))
            fab, wood = mats["fabric"](), mats["wood"]()
            sb.box(*_wall_box(W, D, wall, a, w, d, 0.0, 0.5), fab)
            sb.box(*_wall_box(W, D, wall, a, w, 0.08, 0.0, 1.05), wood)
        elif kind in ("table", "desk"):
            w, d = _u(rng, (0.9, 1.6)), _u(rng, (0.6, 0.9))
            a = _u(rng, (w / 2 + 0.05, max(w / 2 + 0.05, L - w / 2 - 0.05)))
            gap = 0.0 if kind == "desk" else _u(rng, (0.3, 1.2))
            wood = mats["wood"]()
            lo, hi = _wall_box(W, D, wall, a, w, d, 0.71, 0.75, gap)
            sb.box(lo, hi, wood)
            for side in (-1, 1):  # two panel legs
                llo, lhi = _wall_box(
                    W, D, wall, a + side * (w / 2 - 0.04), 0.05, d - 0.06, 0.0, 0.71, gap + 0.03
                )
                sb.box(llo, lhi, wood)
            if kind == "desk" and rng.random() < 0.8:
                mlo, mhi = _wall_box(
                    W, D, wall, a + _u(rng, (-0.2, 0.2)), 0.55, 0.04, 0.8, 1.15, 0.15
                )
                sb.box(mlo, mhi, mats["dark"]())
            for _ in range(int(rng.integers(0, 3))):  # things on the table
                s_ = _u(rng, (0.1, 0.3))
                blo, bhi = _wall_box(
                    W,
                    D,
                    wall,
                    a + _u(rng, (-w / 3, w / 3)),
                    s_,
                    s_,
                    0.75,
                    0.75 + _u(rng, (0.05, 0.3)),
                    gap + _u(rng, (0.05, d - s_ - 0.02)),
                )
                sb.box(blo, bhi, mats["poster"]())
        elif kind in ("cabinet", "shelf"):
            w, d, h = _u(rng, (0.6, 1.4)), _u(rng, (0.3, 0.6)), _u(rng, (0.8, 2.1))
            a = _u(rng, (w / 2, max(w / 2, L - w / 2)))
            lo, hi = _wall_box(W, D, wall, a, w, d, 0.0, min(h, Hh - 0.2))
            wood = mats["wood"]()
            front = mats["books"]() if kind == "shelf" else wood
            faces = [wood] * 6
            faces[[1, 0, 5, 4][wall]] = front  # the face towards the room
            sb.box(lo, hi, faces)
        elif kind == "sofa":
            w = _u(rng, (1.6, 2.4))
            a = _u(rng, (w / 2, max(w / 2, L - w / 2)))
            fab = mats["fabric"]()
            sb.box(*_wall_box(W, D, wall, a, w, 0.9, 0.0, 0.42), fab)
            sb.box(*_wall_box(W, D, wall, a, w, 0.22, 0.0, 0.85), fab)
        elif kind == "chair":
            x, z = _u(rng, (0.6, W - 0.6)), _u(rng, (0.6, D - 0.6))
            fab = mats["fabric"]()
            sb.box((x - 0.23, 0.42, z - 0.23), (x + 0.23, 0.47, z + 0.23), fab)
            sb.box((x - 0.21, 0.0, z - 0.21), (x + 0.21, 0.42, z - 0.17), mats["dark"]())
            sb.box((x - 0.23, 0.47, z + 0.19), (x + 0.23, 0.95, z + 0.23), fab)
        elif kind == "plant":
            x, z = _u(rng, (0.4, W - 0.4)), _u(rng, (0.4, D - 0.4))
            pot = _u(rng, (0.15, 0.25))
            ph = _u(rng, (0.25, 0.45))
            sb.box((x - pot, 0.0, z - pot), (x + pot, ph, z + pot), mats["wood"]())
            cr = _u(rng, (0.25, 0.5))
            sb.box(
                (x - cr, ph, z - cr), (x + cr, ph + _u(rng, (0.4, 1.1)), z + cr), mats["plant"]()
            )
        elif kind == "stand":  # floor lamp or coat stand: a pole and a head
            x, z = _u(rng, (0.4, W - 0.4)), _u(rng, (0.4, D - 0.4))
            top = _u(rng, (1.3, 1.8))
            sb.box((x - 0.03, 0.0, z - 0.03), (x + 0.03, top, z + 0.03), mats["dark"]())
            sb.box((x - 0.2, top, z - 0.2), (x + 0.2, top + 0.3, z + 0.2), mats["fabric"]())
        else:  # box on the floor
            s_ = _u(rng, (0.25, 0.7))
            a = _u(rng, (s_, max(s_, L - s_)))
            sb.box(
                *_wall_box(W, D, wall, a, s_, s_, 0.0, _u(rng, (0.25, 0.8)), _u(rng, (0.0, 0.8))),
                mats["poster"](),
            )

    # wall decorations: posters, doors, windows
    for _ in range(int(rng.integers(style.decorations[0], style.decorations[1] + 1))):
        wall = int(rng.integers(4))
        L = wall_len(wall)
        r = rng.random()
        if r < 0.55:
            w, h = _u(rng, (0.4, 1.2)), _u(rng, (0.4, 0.9))
            y0 = _u(rng, (1.0, max(1.0, Hh - h - 0.2)))
            mat = mats["poster"]()
        elif r < 0.8:
            w, h, y0 = 0.9, 2.05, 0.0
            mat = mats["door"]()
        else:
            if style.look == "void":
                continue
            w, h = _u(rng, (0.9, 1.6)), _u(rng, (1.0, 1.4))
            y0 = 0.9
            mat = mats["window"]()
        a = _u(rng, (w / 2 + 0.05, max(w / 2 + 0.05, L - w / 2 - 0.05)))
        sb.box(*_wall_box(W, D, wall, a, w, 0.03, y0, min(y0 + h, Hh - 0.05)), mat)

    # clutter and a rug on the floor
    for _ in range(int(rng.integers(style.clutter[0], style.clutter[1] + 1))):
        s_ = _u(rng, (0.15, 0.45))
        x, z = _u(rng, (0.3, W - 0.3)), _u(rng, (0.3, D - 0.3))
        sb.box(
            (x - s_ / 2, 0.0, z - s_ / 2),
            (x + s_ / 2, _u(rng, (0.1, 0.5)), z + s_ / 2),
            mats["poster"](),
        )
    if rng.random() < 0.6:
        rw, rd = _u(rng, (1.2, 2.2)), _u(rng, (1.0, 1.8))
        x, z = _u(rng, (rw / 2, W - rw / 2)), _u(rng, (rd / 2, D - rd / 2)) if D > rd else D / 2
        sb.box((x - rw / 2, 0.0, z - rd / 2), (x + rw / 2, 0.012, z + rd / 2), mats["rug"]())

    # ceiling lamps = the point lights
    lights = []
    n_lights = 1 if W * D < 18 else 2
    power = _u(rng, style.light_power)
    rgb = np.asarray(style.light_rgb) * power
    for i in range(n_lights):
        x = W * (0.5 if n_lights == 1 else (0.3 + 0.4 * i)) + _u(rng, (-0.4, 0.4))
        z = D * 0.5 + _u(rng, (-0.5, 0.5))
        sb.box((x - 0.18, Hh - 0.05, z - 0.18), (x + 0.18, Hh, z + 0.18), mats["lamp"]())
        lights.append((np.array([x, Hh - 0.25, z]), rgb / n_lights**0.5))
    amb = np.asarray(style.light_rgb) * style.ambient
    lighting = Lighting(points=lights, falloff=3.0 if style.look != "void" else 2.2, ambient=amb)
    scene = sb.build(lighting)
    return scene, {"room": (W, Hh, D)}


def _probe_ok(depth: np.ndarray, median: Range, limits: Range) -> bool:
    d = depth[np.isfinite(depth)]
    if d.size < 0.97 * depth.size:
        return False
    med = float(np.median(d))
    return (
        median[0] <= med <= median[1]
        and np.mean(d < limits[0]) <= 0.03
        and np.mean(d > limits[1]) <= 0.03
    )


def _probe_K(K: np.ndarray, H: int, W: int, ph: int, pw: int) -> np.ndarray:
    Kp = K.copy()
    Kp[0] *= pw / W
    Kp[1] *= ph / H
    return Kp


def indoor_trajectory(
    scene: Scene,
    info: dict,
    style: IndoorStyle,
    rng: np.random.Generator,
    n_frames: int,
    K: np.ndarray,
    H: int,
    W: int,
    max_tries: int = 80,
) -> list[np.ndarray]:
    """Camera-to-world matrices of ``n_frames`` consecutive frames of a hand-held camera:
    0.10-0.35 m per frame, up to 60 degrees off the viewing direction (sideways parallax), a
    few degrees of rotation per frame. Every frame lies in free space; the first passes the
    style's depth band on a 12x16 probe, the others a band 15 % wider (a step that fails is
    re-drawn up to 6 times before the sequence is restarted)."""
    RW, RH, RD = info["room"]
    m = style.wall_margin
    Kp = _probe_K(K, H, W, 12, 16)
    wide = (style.median[0] * 0.85, style.median[1] * 1.15)

    def frame_ok(c, yaw, pitch, roll, band) -> np.ndarray | None:
        inside = (m <= c[0] <= RW - m) and (m <= c[2] <= RD - m) and (0.5 <= c[1] <= RH - 0.4)
        if not inside or scene.contains(c, 0.15):
            return None
        pose = pose_matrix(look_at(yaw, pitch, roll), c)
        _, depth = render(scene, Kp, pose, 12, 16, image=False)
        return pose if _probe_ok(depth, band, style.limits) else None

    for attempt in range(max_tries):
        band = style.median if attempt < max_tries // 2 else wide
        c = np.array([_u(rng, (m, RW - m)), _u(rng, style.cam_height), _u(rng, (m, RD - m))])
        yaw = _u(rng, (-np.pi, np.pi))
        pitch = np.deg2rad(_u(rng, style.pitch_deg))
        roll = np.deg2rad(_u(rng, (-3.0, 3.0)))
        pose = frame_ok(c, yaw, pitch, roll, band)
        if pose is None:
            continue
        poses = [pose]
        off = np.deg2rad(_u(rng, (-60.0, 60.0)))  # motion direction relative to the view
        dyaw = np.deg2rad(_u(rng, (-4.0, 4.0)))
        dpitch = np.deg2rad(_u(rng, (-1.5, 1.5)))
        climb = _u(rng, (-0.15, 0.15))
        while len(poses) < n_frames:
            for _retry in range(6):
                step = _u(rng, (0.1, 0.35))
                ang = yaw + off + np.deg2rad(rng.normal(0.0, 8.0))
                dirv = np.array([np.sin(ang), climb, np.cos(ang)])
                c1 = c + step * dirv / np.linalg.norm(dirv)
                yaw1 = yaw + dyaw + np.deg2rad(rng.normal(0.0, 0.7))
                pitch1 = float(
                    np.clip(pitch + dpitch + np.deg2rad(rng.normal(0.0, 0.4)), -1.0, 0.3)
                )
                roll1 = roll + np.deg2rad(rng.normal(0.0, 0.4))
                pose = frame_ok(c1, yaw1, pitch1, roll1, wide)
                if pose is not None:
                    c, yaw, pitch, roll = c1, yaw1, pitch1, roll1
                    poses.append(pose)
                    break
                # turn the motion around and try another step
                off = np.deg2rad(_u(rng, (-60.0, 60.0))) + (np.pi if rng.random() < 0.5 else 0.0)
                dyaw = -dyaw
            else:
                break
        if len(poses) == n_frames:
            return poses
    TRAJECTORY_FALLBACKS[0] += 1
    return _fallback(scene, info, style, rng, n_frames)


#: how many trajectories ignored the depth band (diagnostics)
TRAJECTORY_FALLBACKS = [0]


def _fallback(scene, info, style, rng, n_frames):
    """A trajectory that ignores the depth band (rarely needed): centre of the room."""
    RW, RH, RD = info["room"]
    c = np.array([RW / 2, _u(rng, style.cam_height), RD / 2])
    yaw = _u(rng, (-np.pi, np.pi))
    out = []
    for k in range(n_frames):
        out.append(
            pose_matrix(
                look_at(yaw + 0.03 * k, np.deg2rad(-15)), c + np.array([0.2 * k, 0, 0.05 * k])
            )
        )
    return out


# ============================================================================================
# Outdoor
# ============================================================================================


@dataclass(frozen=True)
class OutdoorStyle:
    look: str
    road_w: Range
    sidewalk_w: Range
    setback: Range
    storeys: tuple[int, int]
    floor_h: Range
    building_w: Range
    gap_p: float
    parked_p: float
    lane_car_p: float
    trees_per_100m: Range
    poles_per_100m: Range
    cam_height: float
    speed: Range  # metres per frame
    max_depth: float
    rural: bool = False
    #: the street ends (a cross street's facades, or a tree line when rural) this many metres
    #: beyond the trajectory's end: real roads are seldom straight and open beyond ~50 m
    close: Range | None = None


OUTDOOR_STYLES = {
    "kitti": OutdoorStyle(
        look="kitti",
        road_w=(7.5, 10.0),
        sidewalk_w=(2.0, 3.2),
        setback=(0.0, 2.5),
        storeys=(2, 5),
        floor_h=(2.9, 3.3),
        building_w=(7.0, 18.0),
        gap_p=0.25,
        parked_p=0.6,
        lane_car_p=0.08,
        trees_per_100m=(4, 12),
        poles_per_100m=(3, 6),
        cam_height=1.65,
        speed=(0.5, 1.5),
        max_depth=80.0,
    ),
    "waymo": OutdoorStyle(
        look="waymo",
        road_w=(13.0, 20.0),
        sidewalk_w=(2.5, 4.0),
        setback=(2.0, 9.0),
        storeys=(1, 3),
        floor_h=(3.5, 4.2),
        building_w=(12.0, 35.0),
        gap_p=0.3,
        parked_p=0.35,
        lane_car_p=0.25,
        trees_per_100m=(2, 6),
        poles_per_100m=(4, 8),
        cam_height=2.1,
        speed=(0.8, 1.5),
        max_depth=80.0,
    ),
    "vkitti": OutdoorStyle(
        look="vkitti",
        road_w=(6.5, 8.0),
        sidewalk_w=(3.0, 6.0),
        setback=(6.0, 20.0),
        storeys=(1, 3),
        floor_h=(2.8, 3.2),
        building_w=(8.0, 14.0),
        gap_p=0.6,
        parked_p=0.2,
        lane_car_p=0.12,
        trees_per_100m=(8, 18),
        poles_per_100m=(2, 4),
        cam_height=1.6,
        speed=(0.5, 1.5),
        max_depth=100.0,
        rural=True,
    ),
}

VKITTI_VARIATIONS = ("clone", "morning", "sunset", "overcast", "fog", "rain")


def _outdoor_lighting(look: str, rng: np.random.Generator) -> tuple[Lighting, str]:
    def sun_dir(elev_deg: Range) -> np.ndarray:
        el = np.deg2rad(_u(rng, elev_deg))
        az = _u(rng, (-np.pi, np.pi))
        return np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])

    if look == "kitti":
        light = Lighting(
            sun=sun_dir((30, 55)),
            sun_rgb=np.array([1.0, 0.94, 0.82]) * _u(rng, (1.6, 2.0)),
            ambient=np.array([0.42, 0.48, 0.58]) * _u(rng, (0.55, 0.7)),
            sky=(np.array([0.78, 0.84, 0.9]), np.array([0.3, 0.48, 0.8])),
        )
        return light, "sunny"
    if look == "waymo":
        light = Lighting(
            sun=sun_dir((50, 75)),
            sun_rgb=np.array([1.0, 0.98, 0.93]) * _u(rng, (1.5, 1.8)),
            ambient=np.array([0.62, 0.64, 0.68]) * _u(rng, (0.55, 0.7)),
            sky=(np.array([0.9, 0.9, 0.88]), np.array([0.55, 0.68, 0.88])),
            fog=(np.array([0.8, 0.8, 0.79]), _u(rng, (180.0, 320.0))),
        )
        return light, "hazy"
    var = _pick(rng, VKITTI_VARIATIONS)
    if var == "clone":
        light = Lighting(
            sun=sun_dir((35, 60)),
            sun_rgb=np.array([1.0, 0.97, 0.9]) * 1.8,
            ambient=np.array([0.45, 0.5, 0.6]) * 0.6,
            sky=(np.array([0.7, 0.82, 0.95]), np.array([0.2, 0.45, 0.9])),
        )
    elif var == "morning":
        light = Lighting(
            sun=sun_dir((12, 25)),
            sun_rgb=np.array([1.0, 0.85, 0.65]) * 1.8,
            ambient=np.array([0.45, 0.45, 0.55]) * 0.55,
            sky=(np.array([0.95, 0.85, 0.7]), np.array([0.45, 0.6, 0.85])),
        )
    elif var == "sunset":
        light = Lighting(
            sun=sun_dir((3, 10)),
            sun_rgb=np.array([1.0, 0.55, 0.25]) * 1.7,
            ambient=np.array([0.45, 0.32, 0.35]) * 0.55,
            sky=(np.array([1.0, 0.6, 0.3]), np.array([0.35, 0.3, 0.5])),
        )
    elif var == "overcast":
        light = Lighting(
            sun=None,
            ambient=np.array([0.85, 0.87, 0.9]) * 0.95,
            sky=(np.array([0.8, 0.8, 0.82]), np.array([0.65, 0.66, 0.7])),
        )
    elif var == "fog":
        light = Lighting(
            sun=None,
            ambient=np.array([0.8, 0.8, 0.82]) * 0.9,
            sky=(np.array([0.75, 0.76, 0.78]), np.array([0.7, 0.71, 0.74])),
            fog=(np.array([0.72, 0.73, 0.75]), _u(rng, (25.0, 55.0))),
        )
    else:  # rain: dark overcast with light fog
        light = Lighting(
            sun=None,
            ambient=np.array([0.55, 0.57, 0.62]) * 0.9,
            sky=(np.array([0.55, 0.57, 0.6]), np.array([0.45, 0.47, 0.5])),
            fog=(np.array([0.5, 0.52, 0.55]), _u(rng, (90.0, 150.0))),
        )
    return light, var


def _outdoor_materials(look: str, rng: np.random.Generator, sb: SceneBuilder, variation: str):
    s = lambda: _seed(rng)  # noqa: E731
    flat = look == "vkitti"
    k = 0.35 if flat else 1.0  # texture contrast

    def facade():
        if look == "kitti":
            c = _pick(
                rng,
                [
                    (0.85, 0.8, 0.68),
                    (0.78, 0.7, 0.55),
                    (0.9, 0.88, 0.82),
                    (0.7, 0.68, 0.66),
                    (0.75, 0.55, 0.45),
                ],
            )
        elif look == "waymo":
            c = _pick(
                rng,
                [
                    (0.88, 0.8, 0.66),
                    (0.9, 0.72, 0.6),
                    (0.8, 0.8, 0.78),
                    (0.92, 0.88, 0.8),
                    (0.7, 0.62, 0.55),
                ],
            )
        else:
            c = _pick(
                rng, [(0.9, 0.85, 0.7), (0.7, 0.3, 0.25), (0.95, 0.95, 0.92), (0.55, 0.6, 0.7)]
            )
        c = _jit(rng, c, 0.05)
        spec = dict(
            kind="facade",
            c1=c,
            c2=_jit(rng, np.asarray(c) * 0.8),
            contrast=0.9 * k,
            spacing=_u(rng, (2.2, 3.4)),
            win_w=_u(rng, (0.9, 1.5)),
            win_h=_u(rng, (1.2, 1.7)),
            seed=s(),
        )
        if look == "waymo":
            spec.update(
                glass1=(0.12, 0.16, 0.2),
                glass2=(0.45, 0.55, 0.62),
                spacing=_u(rng, (3.0, 5.0)),
                win_w=_u(rng, (1.8, 3.0)),
            )
        return spec

    def roof():
        c = _pick(rng, [(0.45, 0.25, 0.2), (0.35, 0.35, 0.38), (0.55, 0.5, 0.45)])
        return sb.material(
            kind="noise", c1=c, c2=_jit(rng, np.asarray(c) * 0.7), scale=1.0, contrast=k, seed=s()
        )

    def road(width: float):
        lanes: list[tuple[float, str]] = []
        if look == "waymo":
            n = max(2, int(width // 3.5))
            lw = width / n
            for i in range(1, n):
                lanes.append((i * lw, "dashed" if i != n // 2 else "solid"))
            lanes += [(0.4, "solid"), (width - 0.4, "solid")]
        elif look == "kitti":
            if rng.random() < 0.5:
                lanes.append((width / 2, "dashed"))
        else:
            lanes += [(width / 2, "dashed"), (0.3, "solid"), (width - 0.3, "solid")]
        wet = variation == "rain"
        base = (0.22, 0.22, 0.23) if look != "waymo" else (0.3, 0.3, 0.31)
        if wet:
            base = (0.14, 0.14, 0.15)
        return sb.material(
            kind="road",
            c1=_jit(rng, base, 0.05),
            c2=_jit(rng, np.asarray(base) * 0.6),
            lanes=tuple(lanes),
            paint=(0.9, 0.9, 0.85) if look != "waymo" else (0.95, 0.95, 0.92),
            scale=0.5,
            seed=s(),
        )

    def sidewalk():
        if look == "vkitti":
            c = _pick(rng, [(0.3, 0.5, 0.2), (0.35, 0.55, 0.22)])  # grass verge
            return sb.material(
                kind="noise",
                c1=c,
                c2=_jit(rng, np.asarray(c) * 0.7),
                scale=1.0,
                contrast=0.8,
                seed=s(),
            )
        c = (0.6, 0.58, 0.55) if look == "kitti" else (0.78, 0.76, 0.72)
        return sb.material(
            kind="tiles",
            c1=_jit(rng, c, 0.05),
            size=_u(rng, (0.3, 0.6)),
            var=0.2,
            grout=(0.45, 0.44, 0.42),
            seed=s(),
        )

    def foliage():
        c = _pick(rng, [(0.2, 0.4, 0.12), (0.25, 0.45, 0.15), (0.3, 0.42, 0.18)])
        if variation in ("sunset", "morning"):
            c = (c[0] + 0.1, c[1], c[2])
        return sb.material(
            kind="foliage",
            c1=_jit(rng, np.asarray(c) * 0.5),
            c2=_jit(rng, c),
            scale=_u(rng, (0.6, 1.2)),
            seed=s(),
        )

    def bark():
        return sb.material(
            kind="noise",
            c1=(0.3, 0.22, 0.15),
            c2=(0.18, 0.13, 0.09),
            scale=0.3,
            contrast=k,
            seed=s(),
        )

    def car():
        c = (
            tuple(float(x) for x in rng.uniform(0.05, 0.9, 3))
            if rng.random() < 0.6
            else _pick(rng, [(0.9, 0.9, 0.9), (0.1, 0.1, 0.1), (0.5, 0.5, 0.52)])
        )
        return sb.material(kind="plain", c1=c, amp=0.04 * k, seed=s())

    def glass():
        return sb.material(
            kind="noise",
            c1=(0.05, 0.06, 0.08),
            c2=(0.3, 0.35, 0.4),
            scale=0.8,
            contrast=k,
            seed=s(),
        )

    def metal():
        return sb.material(kind="plain", c1=(0.45, 0.45, 0.47), amp=0.05, seed=s())

    def ground():
        if look == "vkitti":
            c = (0.32, 0.45, 0.2)
            return sb.material(
                kind="noise",
                c1=c,
                c2=_jit(rng, np.asarray(c) * 0.75),
                scale=2.0,
                contrast=0.8,
                seed=s(),
            )
        c = (0.5, 0.48, 0.45) if look == "kitti" else (0.7, 0.66, 0.58)
        return sb.material(
            kind="noise", c1=c, c2=_jit(rng, np.asarray(c) * 0.8), scale=1.5, contrast=0.8, seed=s()
        )

    return dict(
        facade=facade,
        roof=roof,
        road=road,
        sidewalk=sidewalk,
        foliage=foliage,
        bark=bark,
        car=car,
        glass=glass,
        metal=metal,
        ground=ground,
    )


def _pool(rng: np.random.Generator, factory: Callable[[], int], n: int) -> Callable[[], int]:
    """``n`` materials made once; each call returns one of them (few materials = fast shading)."""
    ids = [factory() for _ in range(n)]
    return lambda: ids[int(rng.integers(n))]


def _tint(rng: np.random.Generator, amount: float = 0.1) -> tuple[float, float, float]:
    g = rng.uniform(1.0 - amount, 1.0 + amount)
    return tuple(float(x) for x in g * rng.uniform(1.0 - amount / 3, 1.0 + amount / 3, 3))


def _car(
    sb: SceneBuilder, mats, rng: np.random.Generator, x: float, z: float, along_z: bool = True
) -> None:
    paint, glass, dark = mats["car"](), mats["glass"](), mats["tyre"]
    L, Wd = _u(rng, (3.9, 4.8)), _u(rng, (1.7, 1.9))
    hx, hz = (Wd / 2, L / 2) if along_z else (L / 2, Wd / 2)
    sb.box((x - hx + 0.1, 0.0, z - hz + 0.35), (x + hx - 0.1, 0.35, z + hz - 0.35), dark)  # wheels
    sb.box((x - hx, 0.3, z - hz), (x + hx, 0.95, z + hz), paint, tint=_tint(rng, 0.25))
    cx, cz = (hx - 0.12, hz * 0.55) if along_z else (hx * 0.55, hz - 0.12)
    sb.box((x - cx, 0.95, z - cz), (x + cx, 1.45, z + cz), glass)


def build_outdoor(
    style: OutdoorStyle, rng: np.random.Generator, length: float
) -> tuple[Scene, dict]:
    """A street along +z from ``z = -30`` to ``z = length + 150``; the road spans ``|x| < road/2``
    at ``y = 0``. Returns the scene and ``{'road': width, 'lane_x': x of the ego lane}``."""
    sb = SceneBuilder()
    lighting, variation = _outdoor_lighting(style.look, rng)
    mats = _outdoor_materials(style.look, rng, sb, variation)
    mats["tyre"] = sb.material(kind="plain", c1=(0.05, 0.05, 0.05), amp=0.0, seed=1)
    fh_lo, fh_hi = style.floor_h
    facade_spec = mats["facade"]

    def facade_mat() -> int:
        spec = facade_spec()
        spec["floor_h"] = _u(rng, (fh_lo, fh_hi))
        return sb.material(**spec)

    mats["facade"] = _pool(rng, facade_mat, 6)
    for name, n in (
        ("roof", 3),
        ("car", 5),
        ("glass", 1),
        ("foliage", 3),
        ("bark", 1),
        ("metal", 1),
    ):
        mats[name] = _pool(rng, mats[name], n)
    rw = _u(rng, style.road_w)
    z0, z1 = -30.0, length + 160.0
    sb.box((-rw / 2, -1.0, z0), (rw / 2, 0.0, z1), mats["road"](rw))
    ground = mats["ground"]()
    sb.box((-400.0, -1.0, z0), (-rw / 2 - 20.0, -0.02, z1 + 300.0), ground)
    sb.box((rw / 2 + 20.0, -1.0, z0), (400.0, -0.02, z1 + 300.0), ground)
    for side in (-1.0, 1.0):
        sw = _u(rng, style.sidewalk_w)
        curb = 0.12 if not style.rural else 0.03
        xa, xb = rw / 2, rw / 2 + sw
        walk = mats["sidewalk"]()
        sb.box((min(side * xa, side * xb), -1.0, z0), (max(side * xa, side * xb), curb, z1), walk)
        # the strip between sidewalk and buildings (front yards / verges / lots)
        yard = ground if style.rural or style.look == "waymo" else walk
        xc = xb + 20.0
        sb.box(
            (min(side * xb, side * xc), -1.0, z0),
            (max(side * xb, side * xc), curb - 0.01, z1),
            yard,
        )
        # buildings
        z = z0 + _u(rng, (0.0, 10.0))
        while z < z1:
            bw = _u(rng, style.building_w)
            if rng.random() < style.gap_p:
                z += _u(rng, (3.0, 12.0) if not style.rural else (8.0, 30.0))
                continue
            sback = _u(rng, style.setback)
            depth = _u(rng, (8.0, 15.0))
            storeys = int(rng.integers(style.storeys[0], style.storeys[1] + 1))
            if style.look == "waymo" and rng.random() < 0.12:
                storeys = int(rng.integers(5, 12))
            fmat = mats["facade"]()
            fh = sb.materials[fmat]["floor_h"]
            h = storeys * fh + _u(rng, (0.3, 1.2))
            rmat = mats["roof"]()
            x_in, x_out = xb + sback, xb + sback + depth
            sb.box(
                (min(side * x_in, side * x_out), 0.0, z),
                (max(side * x_in, side * x_out), h, z + bw),
                [fmat, fmat, fmat, rmat, fmat, fmat],
                tint=_tint(rng),
            )
            if rng.random() < 0.35:  # a taller building behind
                m2 = mats["facade"]()
                h2 = h + _u(rng, (3.0, 12.0))
                x2a, x2b = x_out + _u(rng, (2.0, 10.0)), x_out + _u(rng, (14.0, 24.0))
                sb.box(
                    (min(side * x2a, side * x2b), 0.0, z + 1.0),
                    (max(side * x2a, side * x2b), h2, z + bw - 1.0),
                    [m2, m2, m2, rmat, m2, m2],
                    tint=_tint(rng),
                )
            z += bw + (0.0 if rng.random() < 0.6 else _u(rng, (0.5, 3.0)))
        # street trees
        n_trees = int(_u(rng, style.trees_per_100m) * (z1 - z0) / 100.0)
        for _ in range(n_trees):
            tz = _u(rng, (z0, z1))
            if tz > length + 100.0 and rng.random() < 0.7:
                continue
            tx = side * (xb - _u(rng, (0.5, 1.0)) if not style.rural else xb + _u(rng, (1.0, 12.0)))
            palm = style.look == "waymo"
            th = _u(rng, (5.0, 8.5)) if palm else _u(rng, (1.8, 3.0))
            r = 0.12 if palm else 0.18
            sb.box((tx - r, 0.0, tz - r), (tx + r, th, tz + r), mats["bark"]())
            cr = _u(rng, (1.0, 1.8)) if palm else _u(rng, (1.4, 2.6))
            ch = _u(rng, (1.0, 1.6)) if palm else _u(rng, (2.0, 4.0))
            sb.box(
                (tx - cr, th, tz - cr),
                (tx + cr, th + ch, tz + cr),
                mats["foliage"](),
                tint=_tint(rng, 0.15),
            )
        # poles
        n_poles = int(_u(rng, style.poles_per_100m) * (z1 - z0) / 100.0)
        for _ in range(n_poles):
            pz = _u(rng, (z0, min(z1, length + 100.0)))
            px = side * (xa + 0.4)
            sb.box(
                (px - 0.08, 0.0, pz - 0.08),
                (px + 0.08, _u(rng, (4.0, 7.0)), pz + 0.08),
                mats["metal"](),
            )
        # parked cars along the curb
        zc = z0 + _u(rng, (0.0, 6.0))
        while zc < min(z1, length + 90.0):
            if rng.random() < style.parked_p:
                _car(sb, mats, rng, side * (rw / 2 - 1.1), zc + 2.4)
            zc += _u(rng, (5.2, 8.0))
        # hedges (rural) along the verge
        if style.rural:
            zh = z0
            while zh < z1:
                hl = _u(rng, (5.0, 25.0))
                if rng.random() < 0.45:
                    hx = side * (xb + _u(rng, (0.5, 3.0)))
                    sb.box(
                        (hx - 0.5, 0.0, zh),
                        (hx + 0.5, _u(rng, (0.8, 2.0)), zh + hl),
                        mats["foliage"](),
                    )
                zh += hl + _u(rng, (2.0, 15.0))
    # cars in the other lanes, ahead of the ego car
    # the ego lane keeps >= 1.4 m between the camera and the parked cars (outer 2 m of the road)
    lane_x = (
        float(np.clip(rw / 4, 0.0, rw / 2 - 3.4))
        if style.look != "waymo"
        else rw / 2 - _u(rng, (3.8, rw / 2.5))
    )
    zc = 12.0
    while zc < length + 120.0:
        if rng.random() < style.lane_car_p:
            x = -rw / 4 if style.look != "waymo" else _u(rng, (-rw / 2 + 2.0, rw / 2 - 2.0))
            if abs(x - lane_x) > 2.5:
                _car(sb, mats, rng, x, zc)
        zc += _u(rng, (6.0, 14.0))
    if style.close is not None:  # the street ends: a row of facades (tree line) across it
        zc = length + _u(rng, style.close)
        x = -120.0
        while x < 120.0:
            bw = _u(rng, (6.0, 18.0))
            if style.rural:
                h, mat = _u(rng, (6.0, 14.0)), mats["foliage"]()
                sb.box((x, 0.0, zc + _u(rng, (0.0, 6.0))), (x + bw, h, zc + 12.0), mat,
                       tint=_tint(rng, 0.15))
            else:
                storeys = int(rng.integers(style.storeys[0], style.storeys[1] + 2))
                fmat, rmat = mats["facade"](), mats["roof"]()
                h = storeys * sb.materials[fmat]["floor_h"] + _u(rng, (0.3, 1.2))
                sb.box((x, 0.0, zc + _u(rng, (0.0, 3.0))), (x + bw, h, zc + 12.0),
                       [fmat, fmat, fmat, rmat, fmat, fmat], tint=_tint(rng))
            x += bw
    if style.rural or style.look == "waymo":  # far background: forest / hills beyond the road end
        for _ in range(int(rng.integers(3, 7))):
            hx = _u(rng, (-250.0, 250.0))
            hz = z1 + _u(rng, (60.0, 250.0))
            hw = _u(rng, (60.0, 160.0))
            hh = _u(rng, (8.0, 40.0))
            sb.box(
                (hx - hw, 0.0, hz),
                (hx + hw, hh, hz + 40.0),
                mats["foliage"]() if style.rural else mats["roof"](),
            )
    scene = sb.build(lighting)
    return scene, {"road": rw, "lane_x": lane_x, "variation": variation}


def outdoor_trajectory(
    scene: Scene,
    info: dict,
    style: OutdoorStyle,
    rng: np.random.Generator,
    n_frames: int,
    K: np.ndarray,
    H: int,
    W: int,
    max_tries: int = 40,
) -> list[np.ndarray]:
    """Forward driving along the street: ``speed`` metres per frame, a small yaw, yaw rate and
    lateral drift; the camera stays in its lane and sees enough surface closer than the
    style's maximum depth."""
    ph, pw = 12, 24
    Kp = _probe_K(K, H, W, ph, pw)
    poses: list[np.ndarray] = []
    for _attempt in range(max_tries):
        x = info["lane_x"] + _u(rng, (-0.5, 0.5))
        z = _u(rng, (0.0, 10.0))
        yaw = np.deg2rad(_u(rng, (-4.0, 4.0)))
        pitch = np.deg2rad(_u(rng, (-2.5, 1.0)))
        speed = _u(rng, style.speed)
        dyaw = np.deg2rad(_u(rng, (-0.6, 0.6)))
        poses = []
        ok = True
        if _attempt == max_tries - 1:  # last resort: straight down the lane, no checks
            x, yaw, dyaw, z = info["lane_x"], 0.0, 0.0, 0.0
        for k in range(n_frames):
            if k > 0:
                step = speed * _u(rng, (0.92, 1.08))
                x += step * np.sin(yaw) + _u(rng, (-0.03, 0.03))
                z += step * np.cos(yaw)
                yaw += dyaw + np.deg2rad(rng.normal(0.0, 0.15))
            c = np.array([x, style.cam_height + _u(rng, (-0.01, 0.01)), z])
            if _attempt == max_tries - 1:
                poses.append(pose_matrix(look_at(yaw, pitch), c))
                continue
            if scene.contains(c, 0.5):
                ok = False
                break
            pose = pose_matrix(
                look_at(
                    yaw, pitch + np.deg2rad(rng.normal(0.0, 0.15)), np.deg2rad(rng.normal(0.0, 0.2))
                ),
                c,
            )
            _, depth = render(scene, Kp, pose, ph, pw, image=False)
            valid = np.isfinite(depth) & (depth < style.max_depth)
            if valid.mean() < 0.35 or np.mean(depth < 1.5) > 0.02:
                ok = False
                break
            poses.append(pose)
        if ok:
            return poses
    return poses
