"""Charts as inline SVG: no JavaScript library, no CDN, escaped labels.

:func:`line_chart` draws one or more series (optionally with ±error bars) against a shared
x axis, on a linear or a log y axis, with "nice" ticks and a legend (below the plot when there
are more than :data:`LEGEND_INSIDE_MAX` series). :func:`parallel_chart` draws parallel
coordinates: one vertical axis per variable (numeric, log or categorical), one polyline per
item.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

#: a colour-blind-friendly cycle (Okabe–Ito)
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
MARGIN = {"left": 62, "right": 16, "top": 28, "bottom": 40}
#: share of the data range left free beyond the extremes of each axis
PAD = 0.04
#: at most this many legend entries inside the plot; more go in rows below it
LEGEND_INSIDE_MAX = 6
LEGEND_ROW = 14


@dataclass
class Series:
    """One line: (x, y) points, drawn in order of x; ``errors`` are ± half-widths per point."""

    name: str
    points: Sequence[tuple[float, float]]
    errors: Sequence[float | None] | None = None
    markers: bool = False
    color: str | None = None
    #: drawn dashed (e.g. a success curve from few trials)
    dashed: bool = False
    #: per point, the text of its marker's tooltip (default: "name: step x = y ± e")
    notes: Sequence[str] | None = None


def _finite_points(series: Series) -> Series:
    """The series without points whose x or y is NaN or infinite (a diverged training), and
    without error bars that are not finite."""
    keep = [i for i, (x, y) in enumerate(series.points)
            if math.isfinite(float(x)) and math.isfinite(float(y))]
    errors = None
    if series.errors:
        errors = [series.errors[i] if i < len(series.errors) else None for i in keep]
        errors = [e if e is not None and math.isfinite(float(e)) else None for e in errors]
    notes = None
    if series.notes:
        notes = [series.notes[i] if i < len(series.notes) else "" for i in keep]
    return Series(series.name, [series.points[i] for i in keep], errors, series.markers,
                  series.color, series.dashed, notes)


def nice_ticks(low: float, high: float, count: int = 5) -> list[float]:
    """About ``count`` round tick values covering [low, high]."""
    if not math.isfinite(low) or not math.isfinite(high):
        return []
    if high <= low:
        return [low]
    raw = (high - low) / max(1, count)
    magnitude = 10 ** math.floor(math.log10(raw))
    step = next(m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw)
    first = math.ceil(low / step - 1e-9) * step
    ticks, value = [], first
    while value <= high + step * 1e-9:
        ticks.append(round(value, 12))
        value += step
    return ticks


def _fmt(value: float) -> str:
    if value == 0:
        return "0"
    magnitude = abs(value)
    if magnitude >= 1e4 or magnitude < 1e-3:
        return f"{value:.0e}".replace("e+0", "e").replace("e-0", "e-")
    return f"{value:.4g}"


def _use_log(values: Sequence[float], log_y: bool | None) -> bool:
    if log_y is not None:
        return log_y and all(v > 0 for v in values)
    positive = [v for v in values if v > 0]
    return len(positive) == len(values) and bool(values) and max(values) / min(values) > 30


def line_chart(series: Sequence[Series], *, title: str = "", x_label: str = "",
               y_label: str = "", log_y: bool | None = None, width: int = 560,
               height: int = 280, y_range: tuple[float, float] | None = None,
               chart_id: str = "", legend_below: bool | None = None) -> str:
    """An ``<svg>`` element (a string) of the series; an empty-data note when none has points.

    Args:
        series: The lines to draw.
        title, x_label, y_label: Text drawn on the chart (escaped).
        log_y: Log y axis; None decides (positive values spanning > 30×).
        width, height: Size in pixels.
        y_range: Fixed y limits (e.g. (0, 1) for success rates).
        chart_id: ``id`` attribute of the element.
        legend_below: Legend in rows below the plot (grows the height) rather than inside it;
            None: below for more than :data:`LEGEND_INSIDE_MAX` series.
    """
    attrs = f' id="{escape(chart_id)}"' if chart_id else ""
    series = [_finite_points(s) for s in series]
    drawn = [s for s in series if s.points]
    below = len(drawn) > LEGEND_INSIDE_MAX if legend_below is None else legend_below
    legend_h = LEGEND_ROW * math.ceil(len(drawn) / 2) + 8 if below else 0
    plot_h = height - MARGIN["top"] - MARGIN["bottom"]
    height += legend_h
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" class="chart"{attrs} width="{width}" '
            f'height="{height}" viewBox="0 0 {width} {height}" role="img" '
            f'aria-label="{escape(title)}">')
    title_el = (f'<text x="{width / 2:.0f}" y="16" text-anchor="middle" '
                f'class="chart-title">{escape(title)}</text>')
    if not drawn:
        return (head + title_el + f'<text x="{width / 2:.0f}" y="{height / 2:.0f}" '
                'text-anchor="middle" class="chart-empty">no data yet</text></svg>')
    xs = [float(x) for s in drawn for x, _ in s.points]
    ys: list[float] = []
    for s in drawn:
        for i, (_, y) in enumerate(s.points):
            err = (s.errors[i] if s.errors and i < len(s.errors) else None) or 0.0
            ys.extend([float(y) - err, float(y) + err])
    log = _use_log([float(y) for s in drawn for _, y in s.points], log_y) and min(ys) > 0
    if y_range is not None:
        y_low, y_high = y_range
    elif log:
        y_low, y_high = math.log10(min(ys)), math.log10(max(ys))
    else:
        y_low, y_high = min(ys), max(ys)
    if y_high - y_low < 1e-12:
        pad = abs(y_high) * 0.1 or 1.0
        y_low, y_high = y_low - pad, y_high + pad
    elif y_range is None:  # a margin, so that points on the extremes are not cut by the frame
        pad = (y_high - y_low) * PAD
        y_low, y_high = y_low - pad, y_high + pad
    x_low, x_high = min(xs), max(xs)
    if x_high - x_low < 1e-12:
        x_low, x_high = x_low - 1, x_high + 1
    else:
        pad = (x_high - x_low) * PAD
        x_low, x_high = x_low - pad, x_high + pad
    left, top = MARGIN["left"], MARGIN["top"]
    plot_w = width - MARGIN["left"] - MARGIN["right"]

    def px(x: float) -> float:
        return left + (x - x_low) / (x_high - x_low) * plot_w

    def py(y: float) -> float:
        value = math.log10(y) if log else y
        return top + (1 - (value - y_low) / (y_high - y_low)) * plot_h

    parts = [head, title_el,
             f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" class="plot"/>']
    for tick in nice_ticks(x_low, x_high):
        x = px(tick)
        parts.append(f'<line x1="{x:.1f}" y1="{top + plot_h}" x2="{x:.1f}" y2="{top + plot_h + 4}" '
                     f'class="axis"/><text x="{x:.1f}" y="{top + plot_h + 16}" '
                     f'text-anchor="middle" class="tick">{escape(_fmt(tick))}</text>')
    y_ticks = ([10 ** e for e in range(math.floor(y_low), math.ceil(y_high) + 1)
                if y_low - 1e-9 <= e <= y_high + 1e-9] if log else nice_ticks(y_low, y_high))
    for tick in y_ticks:
        y = py(tick)
        parts.append(f'<line x1="{left}" y1="{y:.1f}" x2="{left + plot_w}" y2="{y:.1f}" '
                     f'class="grid"/><text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end" '
                     f'class="tick">{escape(_fmt(tick))}</text>')
    for index, s in enumerate(drawn):
        color = s.color or PALETTE[index % len(PALETTE)]
        points: list[tuple[float, float, float | None]] = sorted(
            ((float(x0), float(y0), s.errors[i] if s.errors and i < len(s.errors) else None)
             for i, (x0, y0) in enumerate(s.points)), key=lambda p: p[0])
        notes = {round(float(x0), 9): s.notes[i] for i, (x0, _) in enumerate(s.points)
                 if s.notes and i < len(s.notes) and s.notes[i]}
        path = " ".join(f"{px(cx):.1f},{py(cy):.1f}" for cx, cy, _ in points)
        dash = ' stroke-dasharray="5 3"' if s.dashed else ""
        parts.append(f'<polyline points="{path}" fill="none" stroke="{color}" '
                     f'stroke-width="1.8"{dash} class="series" data-series="{escape(s.name)}"/>')
        for cx, cy, half in points:
            if half:
                low = max(cy - half, min(ys)) if log else cy - half
                high = cy + half
                if y_range is not None:  # a bar stays inside the frame (0/2 ± 31 %)
                    low, high = max(low, y_range[0]), min(high, y_range[1])
                parts.append(f'<line x1="{px(cx):.1f}" y1="{py(low):.1f}" x2="{px(cx):.1f}" '
                             f'y2="{py(high):.1f}" stroke="{color}" class="errorbar"/>')
            if s.markers or half or len(points) < 3:  # a lone point has no line
                note = notes.get(round(cx, 9)) or (
                    f'step {_fmt(cx)} = {_fmt(cy)}{" ± " + _fmt(half) if half else ""}')
                hollow = ' fill-opacity="0.25"' if s.dashed else ""
                parts.append(f'<circle cx="{px(cx):.1f}" cy="{py(cy):.1f}" r="3" fill="{color}"'
                             f'{hollow} stroke="{color}"><title>{escape(s.name)}: '
                             f'{escape(note)}</title></circle>')
        if below:
            legend_x = left + (index % 2) * (plot_w / 2)
            legend_y = top + plot_h + 52 + LEGEND_ROW * (index // 2)
        else:
            legend_x, legend_y = left + plot_w - 150, top + 14 + 14 * index
        parts.append(f'<rect x="{legend_x:.0f}" y="{legend_y - 9}" width="10" height="10" '
                     f'fill="{color}"/><text x="{legend_x + 14:.0f}" y="{legend_y}" '
                     f'class="legend">{escape(s.name)}</text>')
    parts.append(f'<text x="{left + plot_w / 2:.0f}" y="{top + plot_h + 34}" '
                 f'text-anchor="middle" class="label">{escape(x_label)}</text>')
    parts.append(f'<text transform="translate(14,{top + plot_h / 2:.0f}) rotate(-90)" '
                 f'text-anchor="middle" class="label">{escape(y_label)}'
                 f'{" (log)" if log else ""}</text>')
    parts.append("</svg>")
    return "".join(parts)


# -- parallel coordinates -----------------------------------------------------------------------
#: where an item without a value on an axis is drawn: this far below the axis, labelled "n/a"
MISSING_GAP = 22
PC_MARGIN = {"left": 56, "right": 56, "top": 48, "bottom": 58}


@dataclass
class Axis:
    """One vertical axis: a value per item (None: missing), drawn by ``scale``.

    ``scale``: ``"linear"``, ``"log"`` (positive values; linear otherwise) or ``"category"``
    (distinct values evenly spaced, in sorted order). ``limits`` fixes a numeric range (e.g.
    (0, 1) for success rates).
    """

    name: str
    values: Sequence[float | str | None]
    scale: str = "linear"
    limits: tuple[float, float] | None = None


@dataclass
class Item:
    """One polyline across the axes: its name, colour, tooltip and whether it is dashed."""

    name: str
    color: str = "#0072B2"
    note: str = ""
    dashed: bool = False
    href: str = ""


def _number(value: float | str | None) -> float | None:
    if value is None or isinstance(value, str):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _category_key(value: str) -> tuple[int, float, str]:
    try:
        return (0, float(value), value)
    except ValueError:
        return (1, 0.0, value)


def _axis_positions(axis: Axis, top: float, bottom: float
                    ) -> tuple[list[float | None], list[tuple[float, str]]]:
    """The y of each item on ``axis`` (None: missing) and the (y, label) ticks."""
    height = bottom - top
    if axis.scale == "category":
        labels = [None if v is None else str(v) for v in axis.values]
        present = sorted({v for v in labels if v is not None}, key=_category_key)
        if not present:
            return [None] * len(labels), []
        step = height / max(1, len(present) - 1)
        where = {v: (bottom - i * step if len(present) > 1 else top + height / 2)
                 for i, v in enumerate(present)}
        return [None if v is None else where[v] for v in labels], \
            [(where[v], v) for v in present]
    numbers = [_number(v) for v in axis.values]
    finite = [v for v in numbers if v is not None]
    log = axis.scale == "log" and bool(finite) and min(finite) > 0
    if axis.limits is not None:
        low, high = axis.limits
    elif finite:
        low, high = min(finite), max(finite)
    else:
        return [None] * len(numbers), []
    if log:
        low, high = math.log10(max(low, min(finite))), math.log10(high)
    if high - low < 1e-12:  # one value: in the middle, its own tick
        middle = (top + bottom) / 2
        return [None if v is None else middle for v in numbers], [(middle, _fmt(finite[0]))]

    def y(value: float) -> float:
        v = math.log10(value) if log else value
        return bottom - (v - low) / (high - low) * height

    if log:
        decades = range(math.floor(low), math.ceil(high) + 1)
        ticks = [10.0 ** e for e in decades if low - 1e-9 <= e <= high + 1e-9]
        if len(ticks) < 2:  # less than a decade: the data's own extremes
            ticks = sorted({min(finite), max(finite)})
    else:
        ticks = nice_ticks(low, high)
    return [None if v is None else y(v) for v in numbers], [(y(t), _fmt(t)) for t in ticks]


def parallel_chart(axes: Sequence[Axis], items: Sequence[Item], *, title: str = "",
                   width: int = 960, height: int = 380, chart_id: str = "",
                   note: str = "") -> str:
    """An ``<svg>`` of parallel coordinates: one vertical axis per :class:`Axis`, one
    ``<polyline class="pc-line">`` per :class:`Item` through its value on each axis.

    An item without a value on an axis passes through that axis's "n/a" mark below it. Every
    label and tooltip is escaped.
    """
    attrs = f' id="{escape(chart_id)}"' if chart_id else ""
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" class="chart parallel"{attrs} '
            f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
            f'aria-label="{escape(title)}">')
    parts = [head, f'<text x="{width / 2:.0f}" y="16" text-anchor="middle" '
                   f'class="chart-title">{escape(title)}</text>']
    if not items or not axes:
        parts.append(f'<text x="{width / 2:.0f}" y="{height / 2:.0f}" text-anchor="middle" '
                     'class="chart-empty">no data yet</text></svg>')
        return "".join(parts)
    top = PC_MARGIN["top"]
    bottom = height - PC_MARGIN["bottom"] - MISSING_GAP
    left, right = PC_MARGIN["left"], width - PC_MARGIN["right"]
    gap = (right - left) / max(1, len(axes) - 1)
    xs = [left + i * gap for i in range(len(axes))] if len(axes) > 1 else [width / 2]
    columns = [_axis_positions(axis, top, bottom) for axis in axes]
    missing_y = bottom + MISSING_GAP
    for x, axis, (_, ticks) in zip(xs, axes, columns, strict=True):
        parts.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{bottom}" class="pc-axis"/>'
                     f'<text x="{x:.1f}" y="{top - 12}" text-anchor="middle" '
                     f'class="label">{escape(axis.name)}'
                     f'{" (log)" if axis.scale == "log" else ""}</text>')
        for y, label in ticks:
            parts.append(f'<line x1="{x - 4:.1f}" y1="{y:.1f}" x2="{x:.1f}" y2="{y:.1f}" '
                         f'class="axis"/><text x="{x - 6:.1f}" y="{y + 4:.1f}" '
                         f'text-anchor="end" class="tick">{escape(label)}</text>')
        if any(v is None for v in axis.values):
            parts.append(f'<text x="{x - 6:.1f}" y="{missing_y + 4:.1f}" text-anchor="end" '
                         'class="tick">n/a</text>')
    for index, item in enumerate(items):
        points = []
        for x, (ys, _) in zip(xs, columns, strict=True):
            at = ys[index] if index < len(ys) else None
            points.append(f"{x:.1f},{(missing_y if at is None else at):.1f}")
        dash = ' stroke-dasharray="5 3"' if item.dashed else ""
        line = (f'<polyline points="{" ".join(points)}" fill="none" stroke="{escape(item.color)}" '
                f'stroke-width="1.6"{dash} class="pc-line" data-item="{escape(item.name)}">'
                f'<title>{escape(item.note or item.name)}</title></polyline>')
        if item.href:
            line = f'<a href="{escape(item.href)}">{line}</a>'
        parts.append(line)
    if note:
        parts.append(f'<text x="{left}" y="{height - 10}" class="legend">{escape(note)}</text>')
    parts.append("</svg>")
    return "".join(parts)
