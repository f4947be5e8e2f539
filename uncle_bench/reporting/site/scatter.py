"""A scatter plot with interval bars, as inline SVG (the site's stability-plasticity view: one
point per method, Average Forgetting against Average Performance, each with its 95 % interval
over seeds). Drawn with :mod:`.svg`'s axes and escaping; no plotting library."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from uncle_bench.reporting.site.svg import (
    PALETTE,
    _Axis,
    _e,
    _num,
    _tick_label,
    legend_columns,
    nice_ticks,
    plot_frame,
)

__all__ = ["Point", "scatter_plot"]


@dataclass
class Point:
    """One labelled point at ``(x, y)`` with its intervals ``x_low..x_high`` and
    ``y_low..y_high`` (NaN: none drawn). ``hollow`` draws an open marker (e.g. not ranked)."""

    label: str
    x: float
    y: float
    x_low: float = math.nan
    x_high: float = math.nan
    y_low: float = math.nan
    y_high: float = math.nan
    colour: str | None = None
    hollow: bool = False


def _axis(values: Sequence[float]) -> _Axis:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return _Axis(0.0, 1.0, False, [0.0, 0.5, 1.0])
    ticks = nice_ticks(min(finite), max(finite))
    return _Axis(ticks[0], ticks[-1], False, ticks)


def _labels(ticks: list[float]) -> list[str]:
    step = ticks[1] - ticks[0] if len(ticks) > 1 else 1.0
    return [_tick_label(t, step) for t in ticks]


def scatter_plot(points: Sequence[Point], *, title: str, x_label: str, y_label: str,
                 width: int = 560, height: int = 380, element_id: str = "",
                 css_class: str = "plot scatter", note: str = "") -> str:
    """Points with horizontal and vertical interval bars, each numbered beside its marker, axes
    with ticks, a legend under the plot (number, marker, label) and a ``<title>`` tooltip per
    point. ``x = 0`` is drawn as a dashed line when it is inside the x range (no forgetting).
    The plot area keeps its size; legend rows add to ``height``."""
    m_left, m_right, m_top = 70, 16, 34
    pw = width - m_left - m_right
    labels = [f"{i + 1} {p.label}" for i, p in enumerate(points)]
    columns = legend_columns(labels, pw, most=3)
    legend_rows = max(1, math.ceil(len(points) / columns))
    height += 18 * (legend_rows - 1)
    m_bottom = 48 + 18 * legend_rows + (14 if note else 0)
    ph = height - m_top - m_bottom
    x_axis = _axis([v for p in points for v in (p.x, p.x_low, p.x_high)])
    y_axis = _axis([v for p in points for v in (p.y, p.y_low, p.y_high)])

    def px(x: float) -> float:
        return m_left + x_axis.scale(x) * pw

    def py(y: float) -> float:
        return m_top + (1.0 - y_axis.scale(y)) * ph

    out = plot_frame(title, css_class, element_id, width, height, (m_left, m_top, pw, ph))
    for t, label in zip(y_axis.ticks, _labels(y_axis.ticks)):
        y = _num(py(t))
        out.append(f'<line x1="{m_left}" x2="{m_left + pw}" y1="{y}" y2="{y}" stroke="#eee"/>')
        out.append(f'<text x="{m_left - 6}" y="{_num(py(t) + 4)}" text-anchor="end">'
                   f"{_e(label)}</text>")
    for t, label in zip(x_axis.ticks, _labels(x_axis.ticks)):
        x = _num(px(t))
        out.append(f'<line x1="{x}" x2="{x}" y1="{m_top}" y2="{m_top + ph}" stroke="#eee"/>')
        out.append(f'<text class="tick" x="{x}" y="{m_top + ph + 16}" text-anchor="middle">'
                   f"{_e(label)}</text>")
    if x_axis.lo < 0.0 < x_axis.hi:
        x0 = _num(px(0.0))
        out.append(f'<line x1="{x0}" x2="{x0}" y1="{m_top}" y2="{m_top + ph}" stroke="#888" '
                   'stroke-dasharray="4 3"/>')
    out.append(f'<text transform="translate(14 {_num(m_top + ph / 2)}) rotate(-90)" '
               f'text-anchor="middle">{_e(y_label)}</text>')
    out.append(f'<text x="{_num(m_left + pw / 2)}" y="{m_top + ph + 32}" '
               f'text-anchor="middle">{_e(x_label)}</text>')
    for i, p in enumerate(points):
        colour = p.colour or PALETTE[i % len(PALETTE)]
        out.append(f'<g class="series" data-label="{_e(p.label)}">')
        if not (math.isfinite(p.x) and math.isfinite(p.y)):
            out.append("</g>")
            continue
        cx, cy = px(p.x), py(p.y)
        if math.isfinite(p.x_low) and math.isfinite(p.x_high):
            out.append(_bar(px(p.x_low), cy, px(p.x_high), cy, colour, vertical=False))
        if math.isfinite(p.y_low) and math.isfinite(p.y_high):
            out.append(_bar(cx, py(p.y_low), cx, py(p.y_high), colour, vertical=True))
        fill = "#fff" if p.hollow else colour
        tip = f"{p.label}: {x_label} {p.x:.4g}, {y_label} {p.y:.4g}"
        if math.isfinite(p.x_low):
            tip += f" (intervals {p.x_low:.4g}–{p.x_high:.4g}, {p.y_low:.4g}–{p.y_high:.4g})"
        out.append(f'<circle cx="{_num(cx)}" cy="{_num(cy)}" r="4.5" fill="{fill}" '
                   f'stroke="{colour}" stroke-width="2"><title>{_e(tip)}</title></circle>')
        out.append("</g>")
    # each point's number beside it; points drawn on one spot share one label ("1, 3, 4")
    spots: dict[tuple[int, int], list[int]] = {}
    for i, p in enumerate(points):
        if math.isfinite(p.x) and math.isfinite(p.y):
            spots.setdefault((round(px(p.x) / 4), round(py(p.y) / 4)), []).append(i)
    for members in spots.values():
        first = points[members[0]]
        colour = first.colour or PALETTE[members[0] % len(PALETTE)]
        out.append(f'<text class="point-label" x="{_num(px(first.x) + 6)}" '
                   f'y="{_num(py(first.y) - 6)}" fill="{colour}" font-weight="600">'
                   f'{", ".join(str(i + 1) for i in members)}</text>')
    ly = m_top + ph + 50
    col_w = pw / columns
    for i, (p, label) in enumerate(zip(points, labels)):
        colour = p.colour or PALETTE[i % len(PALETTE)]
        x, y = m_left + (i % columns) * col_w, ly + (i // columns) * 18
        fill = "#fff" if p.hollow else colour
        out.append(f'<circle cx="{_num(x + 6)}" cy="{y}" r="4" fill="{fill}" stroke="{colour}" '
                   'stroke-width="2"/>')
        out.append(f'<text x="{_num(x + 16)}" y="{y + 4}">{_e(label)}</text>')
    if note:
        out.append(f'<text x="{m_left}" y="{ly + 18 * legend_rows + 4}" fill="#555">'
                   f"{_e(note)}</text>")
    out.append("</svg>")
    return "".join(out)


def _bar(x1: float, y1: float, x2: float, y2: float, colour: str, *, vertical: bool) -> str:
    """An interval bar with end caps."""
    cap = []
    for x, y in ((x1, y1), (x2, y2)):
        if vertical:
            cap.append(f'<line x1="{_num(x - 4)}" x2="{_num(x + 4)}" y1="{_num(y)}" '
                       f'y2="{_num(y)}" stroke="{colour}" stroke-width="1.5"/>')
        else:
            cap.append(f'<line x1="{_num(x)}" x2="{_num(x)}" y1="{_num(y - 4)}" '
                       f'y2="{_num(y + 4)}" stroke="{colour}" stroke-width="1.5"/>')
    return (f'<g class="interval"><line x1="{_num(x1)}" x2="{_num(x2)}" y1="{_num(y1)}" '
            f'y2="{_num(y2)}" stroke="{colour}" stroke-width="1.5"/>{"".join(cap)}</g>')
