"""The site's pictures as inline SVG, drawn here (no plotting library): the a_j^k heatmap and line
plots (error progression, loss and saturation history). Every text is XML-escaped; every picture
carries a ``<title>`` and ``role="img"``, and each mark a ``<title>`` tooltip."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from html import escape
from typing import Sequence

import numpy as np

__all__ = ["PALETTE", "Series", "heatmap", "line_plot", "nice_ticks", "format_value"]

#: line colours (Tableau 10)
PALETTE = ("#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1",
           "#ff9da7", "#9c755f", "#bab0ac")
#: viridis stops, dark to light: the heatmap maps the lowest error to the lightest colour
_VIRIDIS = ("#440154", "#3b528b", "#21918c", "#5ec962", "#fde725")
_FONT = 'font-family="system-ui, -apple-system, Segoe UI, Helvetica, Arial, sans-serif"'


def _e(text: object) -> str:
    return escape(str(text), quote=True)


def format_value(value: float, fmt: str = ".2f") -> str:
    if value is None or not math.isfinite(value):
        return "–"
    return format(value, fmt)


def _num(x: float) -> str:
    return f"{x:.2f}".rstrip("0").rstrip(".") if math.isfinite(x) else "0"


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def _interpolate(stops: Sequence[str], t: float) -> str:
    t = min(max(t, 0.0), 1.0) * (len(stops) - 1)
    i = min(int(t), len(stops) - 2)
    a, b = _rgb(stops[i]), _rgb(stops[i + 1])
    f = t - i
    r, g, bl = (round(a[c] + (b[c] - a[c]) * f) for c in range(3))
    return f"#{r:02x}{g:02x}{bl:02x}"


def _text_colour(fill: str) -> str:
    r, g, b = _rgb(fill)
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 140 else "#fff"


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """About ``count`` round tick values covering ``[lo, hi]``."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0, 1.0]
    if hi <= lo:
        pad = abs(lo) * 0.1 or 1.0
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(count, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = mag
    for m in (1, 2, 2.5, 5, 10):
        step = m * mag
        if (hi - lo) / step <= count:
            break
    start = math.floor(lo / step) * step
    ticks, t = [], start
    while t <= hi + step * 1e-9:
        ticks.append(round(t, 12))
        t += step
    if ticks[-1] < hi:
        ticks.append(round(t, 12))
    return ticks


def _tick_label(value: float, step: float) -> str:
    """``value`` with as many decimals as the tick step needs (2.5 -> one, 0.05 -> two)."""
    if abs(value) >= 1e6:
        return f"{value:.3g}"
    decimals = 0
    while decimals < 6 and abs(step * 10 ** decimals - round(step * 10 ** decimals)) > 1e-6:
        decimals += 1
    return f"{value:.{decimals}f}"


# --------------------------------------------------------------------------------------------
# Heatmap of a_j^k
# --------------------------------------------------------------------------------------------


def heatmap(matrix: np.ndarray, datasets: Sequence[str], *, title: str, unit: str,
            fmt: str = ".2f", element_id: str = "") -> str:
    """The ``(N+1) x N`` matrix (row k = after stage k, row 0 untrained) drawn as the paper's
    layout: a row per evaluated dataset j, a column per model (untrained, after stage 1..N),
    each value printed in its cell. Lighter is a lower error (colours scaled to this matrix);
    the just-trained cells a_j^j have a thick border, cells of datasets not trained yet
    (j > k) a dashed one; a missing cell is grey with "–"."""
    matrix = np.asarray(matrix, dtype=float)
    n = len(datasets)
    columns = ["untrained"] + [f"{k}: {d}" for k, d in enumerate(datasets, start=1)]
    cell_w, cell_h = 112, 34
    label_w = max(90, 7 * max((len(d) for d in datasets), default=8) + 16)
    top, left = 58, label_w
    legend_h = 62
    width = max(left + cell_w * (n + 1) + 16, left + 400)
    height = top + cell_h * n + legend_h
    values = matrix[np.isfinite(matrix)]
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
    span = hi - lo if hi > lo else 1.0
    attrs = f' id="{_e(element_id)}"' if element_id else ""
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="heatmap"{attrs} role="img" '
        f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" {_FONT} font-size="12">',
        f"<title>{_e(title)}</title>",
        f'<text x="{left}" y="16" font-weight="600" font-size="13">{_e(title)}</text>',
        f'<text x="{left}" y="32" fill="#555">column k: the model after stage k; '
        f"row j: the evaluated dataset; {_e(unit)}</text>",
    ]
    for k, label in enumerate(columns):
        x = left + k * cell_w + cell_w / 2
        out.append(f'<text x="{_num(x)}" y="{top - 8}" text-anchor="middle" '
                   f'font-weight="600">{_e(_clip(label, 16))}<title>{_e(label)}</title></text>')
    for j, name in enumerate(datasets):
        y = top + j * cell_h
        out.append(f'<text x="{left - 8}" y="{_num(y + cell_h / 2 + 4)}" text-anchor="end">'
                   f"{_e(name)}</text>")
        for k in range(n + 1):
            x = left + k * cell_w
            value = matrix[k, j] if k < matrix.shape[0] and j < matrix.shape[1] else math.nan
            if math.isfinite(value):
                fill = _interpolate(_VIRIDIS, 1.0 - (value - lo) / span)
                text = format(value, fmt)
            else:
                fill, text = "#e0e0e0", "–"
            stroke = ' stroke="#111" stroke-width="3"' if k >= 1 and k - 1 == j else (
                ' stroke="#fff" stroke-width="1" stroke-dasharray="4 3"' if k >= 1 and j > k - 1
                else ' stroke="#fff" stroke-width="1"')
            what = "untrained model" if k == 0 else f"after stage {k} ({datasets[k - 1]})"
            out.append(
                f'<g class="cell" data-stage="{k}" data-dataset="{_e(name)}">'
                f'<rect x="{x + 1}" y="{y + 1}" width="{cell_w - 2}" height="{cell_h - 2}" '
                f'fill="{fill}"{stroke}/>'
                f'<text x="{_num(x + cell_w / 2)}" y="{_num(y + cell_h / 2 + 4)}" '
                f'text-anchor="middle" fill="{_text_colour(fill)}">{_e(text)}</text>'
                f"<title>a_{j + 1}^{k} = {_e(text)} {_e(unit)}: {_e(name)}, {_e(what)}</title></g>"
            )
    # legend: a gradient from the lowest to the highest value
    ly = top + cell_h * n + 14
    steps = 24
    bar_w = min(240, cell_w * (n + 1))
    for i in range(steps):
        fill = _interpolate(_VIRIDIS, 1.0 - i / (steps - 1))
        out.append(f'<rect x="{_num(left + i * bar_w / steps)}" y="{ly}" '
                   f'width="{_num(bar_w / steps + 0.5)}" height="10" fill="{fill}"/>')
    out.append(f'<text x="{left}" y="{ly + 24}">{_e(format_value(lo, fmt))}</text>')
    out.append(f'<text x="{left + bar_w}" y="{ly + 24}" text-anchor="end">'
               f"{_e(format_value(hi, fmt))} {_e(unit)}</text>")
    out.append(f'<text x="{left}" y="{ly + 42}" fill="#555">thick border: a_j^j (just '
               "trained); dashed: not trained on yet</text>")
    out.append("</svg>")
    return "".join(out)


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


# --------------------------------------------------------------------------------------------
# Line plots
# --------------------------------------------------------------------------------------------


@dataclass
class Series:
    """One polyline: ``ys[i]`` at ``xs[i]``; a NaN breaks the line."""

    label: str
    xs: Sequence[float]
    ys: Sequence[float]
    colour: str | None = None
    dashed: bool = False


@dataclass
class _Axis:
    lo: float
    hi: float
    log: bool = False
    ticks: list[float] = field(default_factory=list)

    def scale(self, v: float) -> float:
        if self.log:
            v = math.log10(max(v, 1e-300))
            lo, hi = math.log10(self.lo), math.log10(self.hi)
        else:
            lo, hi = self.lo, self.hi
        return (v - lo) / (hi - lo) if hi > lo else 0.5


def _y_axis(values: list[float], log: bool | None, y_range: tuple[float, float] | None) -> _Axis:
    if y_range is not None:
        lo, hi = y_range
        return _Axis(lo, hi, False, nice_ticks(lo, hi))
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return _Axis(0.0, 1.0, False, [0.0, 0.5, 1.0])
    lo, hi = min(finite), max(finite)
    if log is None:
        log = lo > 0 and hi / lo > 50
    if log and lo > 0:
        a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
        if a == b:
            b += 1
        return _Axis(10.0 ** a, 10.0 ** b, True, [10.0 ** e for e in range(a, b + 1)])
    ticks = nice_ticks(lo, hi)
    return _Axis(ticks[0], ticks[-1], False, ticks)


def line_plot(series: Sequence[Series], *, title: str, y_label: str, x_label: str = "",
              x_ticks: Sequence[tuple[float, str]] | None = None, log_y: bool | None = False,
              y_range: tuple[float, float] | None = None,
              vlines: Sequence[tuple[float, str]] = (), hlines: Sequence[tuple[float, str]] = (),
              markers: bool | None = None, width: int = 560, height: int = 320,
              element_id: str = "", css_class: str = "plot") -> str:
    """A line plot with axes, ticks, a legend and tooltips. ``x_ticks`` (value, label) replaces
    the numeric x ticks; ``vlines`` / ``hlines`` (value, label) are dashed reference lines;
    ``log_y=None`` picks a log axis when the positive values span more than 50x."""
    legend_rows = math.ceil(len(series) / 4)
    m_left, m_right, m_top = 64, 16, 34
    m_bottom = 44 + 18 * legend_rows + (14 if x_label else 0)
    pw, ph = width - m_left - m_right, height - m_top - m_bottom
    xs_all = [x for s in series for x in s.xs if math.isfinite(x)] + [v for v, _ in vlines]
    if x_ticks:
        xs_all += [t for t, _ in x_ticks]
    x_lo, x_hi = (min(xs_all), max(xs_all)) if xs_all else (0.0, 1.0)
    if x_hi == x_lo:
        x_lo, x_hi = x_lo - 0.5, x_hi + 0.5
    if x_ticks:  # labelled ticks (categories): room for the first and last label
        pad = 0.08 * (x_hi - x_lo)
        x_lo, x_hi = x_lo - pad, x_hi + pad
    x_axis = _Axis(x_lo, x_hi)
    y_axis = _y_axis([y for s in series for y in s.ys] + [v for v, _ in hlines], log_y, y_range)

    def px(x: float) -> float:
        return m_left + x_axis.scale(x) * pw

    def py(y: float) -> float:
        return m_top + (1.0 - y_axis.scale(y)) * ph

    attrs = f' id="{_e(element_id)}"' if element_id else ""
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="{_e(css_class)}"{attrs} role="img" '
        f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" {_FONT} font-size="11">',
        f"<title>{_e(title)}</title>",
        f'<text x="{m_left}" y="18" font-weight="600" font-size="13">{_e(title)}</text>',
        f'<rect x="{m_left}" y="{m_top}" width="{pw}" height="{ph}" fill="#fff" stroke="#999"/>',
    ]
    step = (y_axis.ticks[1] - y_axis.ticks[0]) if len(y_axis.ticks) > 1 else 1.0
    for t in y_axis.ticks:
        y = py(t)
        label = f"{t:g}" if y_axis.log else _tick_label(t, step)
        out.append(f'<line x1="{m_left}" x2="{m_left + pw}" y1="{_num(y)}" y2="{_num(y)}" '
                   'stroke="#eee"/>')
        out.append(f'<text x="{m_left - 6}" y="{_num(y + 4)}" text-anchor="end">{_e(label)}</text>')
    if x_ticks is None:
        ticks = nice_ticks(x_lo, x_hi, 6)
        xstep = ticks[1] - ticks[0] if len(ticks) > 1 else 1.0
        x_ticks = [(t, _tick_label(t, xstep)) for t in ticks if x_lo <= t <= x_hi]
    for t, label in x_ticks:
        x = px(t)
        out.append(f'<line x1="{_num(x)}" x2="{_num(x)}" y1="{m_top + ph}" y2="{m_top + ph + 4}" '
                   'stroke="#666"/>')
        out.append(f'<text x="{_num(x)}" y="{m_top + ph + 16}" text-anchor="middle">'
                   f"{_e(_clip(label, 18))}<title>{_e(label)}</title></text>")
    out.append(f'<text transform="translate(14 {_num(m_top + ph / 2)}) rotate(-90)" '
               f'text-anchor="middle">{_e(y_label)}{" (log)" if y_axis.log else ""}</text>')
    if x_label:
        out.append(f'<text x="{_num(m_left + pw / 2)}" y="{m_top + ph + 32}" '
                   f'text-anchor="middle">{_e(x_label)}</text>')
    for value, label in vlines:
        x = px(value)
        out.append(f'<line x1="{_num(x)}" x2="{_num(x)}" y1="{m_top}" y2="{m_top + ph}" '
                   'stroke="#888" stroke-dasharray="4 3"/>')
        if label:
            out.append(f'<text x="{_num(x + 3)}" y="{m_top + 11}" fill="#555">{_e(label)}</text>')
    for value, label in hlines:
        y = py(value)
        out.append(f'<line x1="{m_left}" x2="{m_left + pw}" y1="{_num(y)}" y2="{_num(y)}" '
                   'stroke="#c00" stroke-dasharray="5 3"/>')
        if label:
            out.append(f'<text x="{m_left + pw - 4}" y="{_num(y - 4)}" text-anchor="end" '
                       f'fill="#c00">{_e(label)}</text>')
    count = max((len(s.xs) for s in series), default=0)
    show_markers = count <= 40 if markers is None else markers
    for i, s in enumerate(series):
        colour = s.colour or PALETTE[i % len(PALETTE)]
        dash = ' stroke-dasharray="6 4"' if s.dashed else ""
        out.append(f'<g class="series" data-label="{_e(s.label)}">')
        segment: list[str] = []
        points = []
        for x, y in zip(s.xs, s.ys):
            if not (math.isfinite(x) and math.isfinite(y)) or (y_axis.log and y <= 0):
                if len(segment) > 1:
                    out.append(_polyline(segment, colour, dash))
                segment = []
                continue
            segment.append(f"{_num(px(x))},{_num(py(y))}")
            points.append((x, y))
        if len(segment) > 1:
            out.append(_polyline(segment, colour, dash))
        if show_markers or len(points) == 1:
            for x, y in points:
                out.append(f'<circle cx="{_num(px(x))}" cy="{_num(py(y))}" r="3.2" '
                           f'fill="{colour}"><title>{_e(s.label)}: {_e(f"{y:.4g}")}</title>'
                           "</circle>")
        out.append("</g>")
    # legend under the plot, four entries a row
    ly = m_top + ph + (48 if x_label else 34)
    col_w = pw / 4
    for i, s in enumerate(series):
        colour = s.colour or PALETTE[i % len(PALETTE)]
        x = m_left + (i % 4) * col_w
        y = ly + (i // 4) * 18
        dash = ' stroke-dasharray="6 4"' if s.dashed else ""
        out.append(f'<line x1="{_num(x)}" x2="{_num(x + 18)}" y1="{y}" y2="{y}" '
                   f'stroke="{colour}" stroke-width="2.5"{dash}/>')
        out.append(f'<text x="{_num(x + 23)}" y="{y + 4}">{_e(_clip(s.label, 24))}'
                   f"<title>{_e(s.label)}</title></text>")
    out.append("</svg>")
    return "".join(out)


def _polyline(points: list[str], colour: str, dash: str) -> str:
    return (f'<polyline fill="none" stroke="{colour}" stroke-width="2"{dash} '
            f'points="{" ".join(points)}"/>')
