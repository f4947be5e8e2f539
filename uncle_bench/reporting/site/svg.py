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
            fmt: str = ".2f", element_id: str = "",
            not_learned: Sequence[int] = ()) -> str:
    """The ``(N+1) x N`` matrix (row k = after stage k, row 0 untrained) drawn as the paper's
    layout: a row per evaluated dataset j, a column per stage (untrained, after stage 1..N),
    each value printed in its cell. Colours are scaled **per row**: in each dataset's row the
    lightest cell is that row's lowest error and the darkest its highest, so a change along a
    row (forgetting) shows however large the errors of the other datasets are. The just-trained
    cells a_j^j have a thick border, cells of datasets not trained yet (j > k) a dashed one; a
    missing cell is grey with "–". ``not_learned`` lists the stages k (1-based) whose a_k^k
    did not beat the untrained model or the previous stage (a red border and "did not learn"
    in the cell)."""
    matrix = np.asarray(matrix, dtype=float)
    n = len(datasets)
    flagged = set(not_learned)
    headers = [("untrained", "")] + [(f"after stage {k}", d) for k, d in enumerate(datasets, 1)]
    longest = max((len(d) for d in datasets), default=8)
    cell_w = max(112, math.ceil(6.8 * longest) + 10)  # a dataset name whole in its column
    cell_h = 38
    label_w = max(90, math.ceil(6.8 * longest) + 16)
    top, left = 74, label_w
    legend_h = 78
    width = max(left + cell_w * (n + 1) + 16, left + 460)
    height = top + cell_h * n + legend_h
    attrs = f' id="{_e(element_id)}"' if element_id else ""
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="heatmap"{attrs} role="img" '
        f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" {_FONT} font-size="12">',
        f"<title>{_e(title)}</title>",
        f'<text x="{left}" y="16" font-weight="600" font-size="13">{_e(title)}</text>',
        f'<text x="{left}" y="32" fill="#555">column: the model after each stage; '
        f"row j: the evaluated dataset; {_e(unit)}</text>",
    ]
    for k, (stage, dataset) in enumerate(headers):
        x = _num(left + k * cell_w + cell_w / 2)
        out.append(f'<text class="column-label" x="{x}" y="{top - 22}" text-anchor="middle" '
                   f'font-weight="600">{_e(stage)}</text>')
        if dataset:
            out.append(f'<text class="column-label" x="{x}" y="{top - 8}" '
                       f'text-anchor="middle">{_e(dataset)}</text>')
    for j, name in enumerate(datasets):
        y = top + j * cell_h
        row = [matrix[k, j] if k < matrix.shape[0] and j < matrix.shape[1] else math.nan
               for k in range(n + 1)]
        finite = [v for v in row if math.isfinite(v)]
        lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
        span = hi - lo if hi > lo else 1.0
        out.append(f'<text x="{left - 8}" y="{_num(y + cell_h / 2 + 4)}" text-anchor="end">'
                   f"{_e(name)}</text>")
        for k, value in enumerate(row):
            x = left + k * cell_w
            if math.isfinite(value):
                fill = _interpolate(_VIRIDIS, 1.0 - (value - lo) / span)
                text = format(value, fmt)
            else:
                fill, text = "#e0e0e0", "–"
            failed = k >= 1 and k - 1 == j and k in flagged
            if failed:
                stroke = ' stroke="#d00" stroke-width="3"'
            elif k >= 1 and k - 1 == j:
                stroke = ' stroke="#111" stroke-width="3"'
            elif k >= 1 and j > k - 1:
                stroke = ' stroke="#fff" stroke-width="1" stroke-dasharray="4 3"'
            else:
                stroke = ' stroke="#fff" stroke-width="1"'
            what = "untrained model" if k == 0 else f"after stage {k} ({datasets[k - 1]})"
            note = "; did not learn" if failed else ""
            ty = y + cell_h / 2 + (0 if failed else 4)
            mark = (f'<text x="{_num(x + cell_w / 2)}" y="{_num(y + cell_h - 5)}" '
                    f'text-anchor="middle" font-size="10" fill="{_text_colour(fill)}">'
                    "did not learn</text>") if failed else ""
            out.append(
                f'<g class="cell{" not-learned" if failed else ""}" data-stage="{k}" '
                f'data-dataset="{_e(name)}" data-fill="{fill}">'
                f'<rect x="{x + 1}" y="{y + 1}" width="{cell_w - 2}" height="{cell_h - 2}" '
                f'fill="{fill}"{stroke}/>'
                f'<text x="{_num(x + cell_w / 2)}" y="{_num(ty)}" '
                f'text-anchor="middle" fill="{_text_colour(fill)}">{_e(text)}</text>{mark}'
                f"<title>a_{j + 1}^{k} = {_e(text)} {_e(unit)}: {_e(name)}, {_e(what)}{note}"
                "</title></g>"
            )
    # legend: the per-row gradient, from a row's lowest to its highest value
    ly = top + cell_h * n + 14
    steps = 24
    bar_w = min(240, cell_w * (n + 1))
    for i in range(steps):
        fill = _interpolate(_VIRIDIS, 1.0 - i / (steps - 1))
        out.append(f'<rect x="{_num(left + i * bar_w / steps)}" y="{ly}" '
                   f'width="{_num(bar_w / steps + 0.5)}" height="10" fill="{fill}"/>')
    out.append(f'<text x="{left}" y="{ly + 24}">lowest in its row</text>')
    out.append(f'<text x="{left + bar_w}" y="{ly + 24}" text-anchor="end">highest in its row'
               "</text>")
    out.append(f'<text x="{left}" y="{ly + 42}" fill="#555">colours scaled per row: the '
               "change along a row is the forgetting</text>")
    out.append(f'<text x="{left}" y="{ly + 58}" fill="#555">thick border: a_j^j, just trained '
               "(red: did not learn); dashed: not trained on yet</text>")
    out.append("</svg>")
    return "".join(out)


#: about the width of a character of the 11 px font, for laying out legends
_CHAR_W = 6.2


def legend_columns(labels: Sequence[str], width: float, most: int = 4) -> int:
    """How many legend entries fit side by side in ``width`` px with the longest label whole
    (1 to ``most``)."""
    longest = max((len(label) for label in labels), default=1)
    return max(1, min(most, int(width // (longest * _CHAR_W + 30))))


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


# --------------------------------------------------------------------------------------------
# Line plots
# --------------------------------------------------------------------------------------------


def plot_frame(title: str, css_class: str, element_id: str, width: int, height: int,
               area: tuple[float, float, float, float]) -> list[str]:
    """The opening of a plot's SVG: the element (class, id, size, font), its ``<title>``, the
    title line and the plot area ``(left, top, width, height)`` as a framed white box."""
    left, top, pw, ph = area
    attrs = f' id="{_e(element_id)}"' if element_id else ""
    return [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="{_e(css_class)}"{attrs} role="img" '
        f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" {_FONT} font-size="11">',
        f"<title>{_e(title)}</title>",
        f'<text x="{left}" y="18" font-weight="600" font-size="13">{_e(title)}</text>',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="#fff" stroke="#999"/>',
    ]


@dataclass
class Series:
    """One polyline: ``ys[i]`` at ``xs[i]``; a NaN breaks the line. ``low`` / ``high`` (same
    length as ``ys``, optional) draw a band around it, e.g. the range over seeds."""

    label: str
    xs: Sequence[float]
    ys: Sequence[float]
    colour: str | None = None
    dashed: bool = False
    low: Sequence[float] | None = None
    high: Sequence[float] | None = None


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
    ``log_y=None`` picks a log axis when the positive values span more than 50x. A tick label
    with a newline is drawn on two lines (e.g. ``"after stage 1\\nsynthetic-nyu_v2"``)."""
    two_line = any("\n" in label for _, label in x_ticks or ())
    tick_h = 13 if two_line else 0
    m_left, m_right, m_top = 64, 16, 34
    pw = width - m_left - m_right
    columns = legend_columns([s.label for s in series], pw)
    legend_rows = max(1, math.ceil(len(series) / columns))
    height += 18 * (legend_rows - 1)  # the plot keeps its size; the legend adds rows below it
    m_bottom = 44 + tick_h + 18 * legend_rows + (14 if x_label else 0)
    ph = height - m_top - m_bottom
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
    banded = [v for s in series for v in [*(s.low or ()), *(s.high or ())]]
    y_axis = _y_axis([y for s in series for y in s.ys] + banded + [v for v, _ in hlines], log_y,
                     y_range)

    def px(x: float) -> float:
        return m_left + x_axis.scale(x) * pw

    def py(y: float) -> float:
        return m_top + (1.0 - y_axis.scale(y)) * ph

    out = plot_frame(title, css_class, element_id, width, height, (m_left, m_top, pw, ph))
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
        for line, part in enumerate(label.split("\n")):
            out.append(f'<text class="tick" x="{_num(x)}" y="{m_top + ph + 16 + 13 * line}" '
                       f'text-anchor="middle">{_e(part)}</text>')
    out.append(f'<text transform="translate(14 {_num(m_top + ph / 2)}) rotate(-90)" '
               f'text-anchor="middle">{_e(y_label)}{" (log)" if y_axis.log else ""}</text>')
    if x_label:
        out.append(f'<text x="{_num(m_left + pw / 2)}" y="{m_top + ph + 32 + tick_h}" '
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
        if s.low is not None and s.high is not None:
            out.extend(_band(s, px, py, colour, y_axis.log))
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
    # legend under the plot, as many entries a row as fit whole
    ly = m_top + ph + tick_h + (48 if x_label else 34)
    col_w = pw / columns
    chars = max(4, int((col_w - 30) / _CHAR_W))
    for i, s in enumerate(series):
        colour = s.colour or PALETTE[i % len(PALETTE)]
        x = m_left + (i % columns) * col_w
        y = ly + (i // columns) * 18
        dash = ' stroke-dasharray="6 4"' if s.dashed else ""
        out.append(f'<line x1="{_num(x)}" x2="{_num(x + 18)}" y1="{y}" y2="{y}" '
                   f'stroke="{colour}" stroke-width="2.5"{dash}/>')
        out.append(f'<text x="{_num(x + 23)}" y="{y + 4}">{_e(_clip(s.label, chars))}'
                   f"<title>{_e(s.label)}</title></text>")
    out.append("</svg>")
    return "".join(out)


def _band(s: Series, px, py, colour: str, log: bool) -> list[str]:
    """The filled band between ``s.low`` and ``s.high``, one polygon per unbroken stretch."""
    out, stretch = [], []
    for x, lo, hi in [*zip(s.xs, s.low or (), s.high or ()), (math.nan, math.nan, math.nan)]:
        if all(math.isfinite(v) for v in (x, lo, hi)) and not (log and lo <= 0):
            stretch.append((x, lo, hi))
            continue
        if len(stretch) > 1:
            upper = [f"{_num(px(x))},{_num(py(hi))}" for x, _, hi in stretch]
            lower = [f"{_num(px(x))},{_num(py(lo))}" for x, lo, _ in reversed(stretch)]
            out.append(f'<polygon class="band" fill="{colour}" fill-opacity="0.16" '
                       f'stroke="none" points="{" ".join(upper + lower)}"/>')
        stretch = []
    return out


def _polyline(points: list[str], colour: str, dash: str) -> str:
    return (f'<polyline fill="none" stroke="{colour}" stroke-width="2"{dash} '
            f'points="{" ".join(points)}"/>')
