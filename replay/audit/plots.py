"""Inline SVG plots for the audit report: stacked time panels and small bar charts.

Hand-written SVG rather than a plotting library, for a bounded, fast, deterministic file:
every series is first reduced to at most one min/max pair per horizontal pixel (merging
buckets of an envelope is exact: the min of the minima, the max of the maxima), then drawn
as a polyline where the envelope is a line and as a filled band where it is not. The SVG
uses no ids, scripts or external references, so any number of plots can share a page.

Units: every panel carries its axis label with the unit; the shared x axis is time in s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

import numpy as np

from replay.audit.numbers import num

# Okabe-Ito: distinguishable for the common colour-vision deficiencies, and in print.
BLUE, ORANGE, GREEN, VERMILLION, PURPLE, SKY, YELLOW, BLACK, GREY = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#CC79A7",
    "#56B4E9",
    "#F0E442",
    "#222222",
    "#888888",
)
PALETTE = (BLUE, VERMILLION, GREEN, PURPLE, ORANGE, SKY, BLACK)
EXPECTATION_FILL = {"intervene": "#D55E00", "tolerate": "#E69F00", "adapt": "#0072B2"}
MODE_FILL = {"NORMAL": "#cfe8dc", "HOLD": "#f6d58e", "FALLBACK": "#eb9b86"}

FONT = 11
LEFT, RIGHT, TOP_STRIP, BOTTOM = 52, 158, 42, 34
PANEL_GAP = 8
LABEL_H = 15  # the panel's axis label (with its unit) sits above the panel


@dataclass
class Series:
    """One signal: an envelope (lo, hi) over t, or a line when hi is None."""

    name: str
    t: Sequence
    lo: Sequence
    hi: Sequence | None = None
    color: str = BLUE
    dash: str | None = None
    width: float = 1.3
    mirror: bool = False  # also draw -values (a symmetric limit such as ±u_limit)


@dataclass
class HLine:
    name: str
    y: float
    color: str = GREY
    dash: str | None = "5 3"


@dataclass
class Panel:
    ylabel: str
    series: list[Series] = field(default_factory=list)
    hlines: list[HLine] = field(default_factory=list)
    height: int = 112


@dataclass
class Interval:
    t_start: float
    t_end: float
    label: str
    fill: str = GREY
    kind: str = "fault"  # "fault" (shaded) or "gap" (grey, outlined)


@dataclass
class Marker:
    t: float
    label: str
    color: str = BLACK


@dataclass
class ModeBand:
    t: Sequence
    codes: Sequence  # the worst (largest) mode code in each bucket
    names: dict[int, str]


def as_array(values) -> np.ndarray:
    """Floats with NaN where the report has null."""
    if values is None:
        return np.zeros(0)
    return np.array(values, dtype=float)  # numpy reads None as NaN


def reduce_envelope(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, points: int):
    """Merge consecutive buckets so that at most ``points`` remain (exact for an envelope)."""
    n = len(t)
    if n <= points:
        return t, lo, hi
    step = math.ceil(n / points)
    edges = np.arange(0, n, step)
    with np.errstate(invalid="ignore"):
        lo_r = np.fmin.reduceat(lo, edges)
        hi_r = np.fmax.reduceat(hi, edges)
    return t[edges], lo_r, hi_r


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """Round tick values inside [lo, hi]: steps of 1, 2, 2.5 or 5 times a power of ten, at least 3 ticks."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(1, target)
    power = 10 ** math.floor(math.log10(raw))
    candidates = [m * p for p in (power / 10, power, power * 10) for m in (1, 2, 2.5, 5)]
    best = None
    for step in sorted(candidates):
        first = math.ceil(lo / step - 1e-9) * step
        count = int(math.floor((hi - first) / step + 1e-9)) + 1
        if count < 3:
            break
        best = step
        if count <= target + 1:
            break
    step = best or candidates[0]
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    v = first
    while v <= hi + step * 1e-9:
        ticks.append(0.0 if abs(v) < step * 1e-9 else v)
        v = first + len(ticks) * step
    return ticks


def tick_label(v: float, ticks: Sequence[float]) -> str:
    """The tick value with the fewest decimals that tell every tick of the axis apart exactly."""
    step = abs(ticks[1] - ticks[0]) if len(ticks) > 1 else abs(v) or 1.0
    span = max(abs(ticks[0]), abs(ticks[-1])) if ticks else abs(v)
    if span >= 1e5 or (span and span < 1e-3):
        return f"{v:.2g}"
    decimals = next(
        (d for d in range(7) if all(abs(round(x, d) - x) <= step * 1e-6 for x in ticks)),
        6,
    )
    text = f"{v:.{decimals}f}"
    return "0" if text.lstrip("-").strip("0.") == "" else text


def _text(x, y, s, size=FONT, anchor="start", color="#333", extra=""):
    return (
        f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" fill="{color}"{extra}>'
        f"{escape(s)}</text>"
    )


def _runs(mask: np.ndarray):
    """(start, stop) of the runs of True in mask."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _pts(xs, ys) -> str:
    flat = np.empty(2 * len(xs))
    flat[0::2], flat[1::2] = xs, ys
    return ("%.1f,%.1f " * len(xs) % tuple(flat.tolist()))[:-1]


def _text_width(s: str, size: float = FONT) -> float:
    return 0.58 * size * len(s)


class _Frame:
    """Maps data to pixels for one panel."""

    def __init__(self, t0, t1, y0, y1, left, top, width, height):
        self.t0, self.t1, self.y0, self.y1 = t0, t1, y0, y1
        self.left, self.top, self.width, self.height = left, top, width, height

    def x(self, t):
        return self.left + (np.asarray(t, float) - self.t0) / (self.t1 - self.t0) * self.width

    def y(self, v):
        return self.top + (self.y1 - np.asarray(v, float)) / (self.y1 - self.y0) * self.height


def _y_range(panel: Panel, t0: float, t1: float) -> tuple[float, float]:
    values = []
    for s in panel.series:
        t = as_array(s.t)
        inside = (t >= t0) & (t <= t1)
        for arr in (s.lo, s.hi if s.hi is not None else s.lo):
            a = as_array(arr)[inside] if len(as_array(arr)) == len(t) else as_array(arr)
            a = a[np.isfinite(a)]
            if a.size:
                values += [a.min(), a.max()]
                if s.mirror:
                    values += [-a.max(), -a.min()]
    values += [h.y for h in panel.hlines if h.y is not None and math.isfinite(h.y)]
    if not values:
        return -1.0, 1.0
    lo, hi = float(min(values)), float(max(values))
    if hi - lo < 1e-12 * max(1.0, abs(hi)):
        pad = max(abs(hi) * 0.1, 1e-3)
        return lo - pad, hi + pad
    pad = 0.06 * (hi - lo)
    return lo - pad, hi + pad


def _series_svg(frame: _Frame, s: Series, points: int) -> list[str]:
    t = as_array(s.t)
    lo = as_array(s.lo)
    hi = as_array(s.hi) if s.hi is not None else lo.copy()
    if not (len(t) == len(lo) == len(hi)) or len(t) == 0:
        return []
    t, lo, hi = reduce_envelope(t, lo, hi, points)
    out = []
    dash = f' stroke-dasharray="{s.dash}"' if s.dash else ""
    for sign in (1.0, -1.0) if s.mirror else (1.0,):
        a, b = (lo, hi) if sign > 0 else (-hi, -lo)
        finite = np.isfinite(t) & np.isfinite(a) & np.isfinite(b)
        for i, j in _runs(finite):
            xs = frame.x(t[i:j])
            ya, yb = frame.y(a[i:j]), frame.y(b[i:j])
            band = np.abs(ya - yb).max() > 1.0
            if band and s.dash and j - i > 1:  # a limit or threshold: its two envelope edges as dashed lines
                for edge in (ya, yb):
                    out.append(
                        f'<polyline points="{_pts(xs, edge)}" fill="none" stroke="{s.color}" stroke-width="{s.width}"'
                        f' stroke-linejoin="round"{dash}/>'
                    )
            elif band and j - i > 1:
                poly = _pts(np.concatenate((xs, xs[::-1])), np.concatenate((yb, ya[::-1])))
                out.append(
                    f'<polygon points="{poly}" fill="{s.color}" fill-opacity="0.35" stroke="{s.color}" '
                    f'stroke-width="0.6" stroke-linejoin="round"/>'
                )
            elif j - i > 1:
                mid = (ya + yb) / 2
                out.append(
                    f'<polyline points="{_pts(xs, mid)}" fill="none" stroke="{s.color}" stroke-width="{s.width}"'
                    f' stroke-linejoin="round"{dash}/>'
                )
            else:
                out.append(f'<circle cx="{xs[0]:.1f}" cy="{ya[0]:.1f}" r="1.6" fill="{s.color}"/>')
    return out


def _legend(x: float, y: float, entries: list[tuple[str, str, str | None, str]]) -> list[str]:
    """entries: (name, colour, dash, shape 'line'|'band'|'box')."""
    out = []
    for i, (name, color, dash, shape) in enumerate(entries):
        yy = y + 6 + i * 14
        if shape == "box":
            out.append(
                f'<rect x="{x:.1f}" y="{yy - 5:.1f}" width="16" height="9" fill="{color}" '
                f'stroke="#999" stroke-width="0.5"/>'
            )
        else:
            d = f' stroke-dasharray="{dash}"' if dash else ""
            out.append(
                f'<line x1="{x:.1f}" y1="{yy:.1f}" x2="{x + 16:.1f}" y2="{yy:.1f}" '
                f'stroke="{color}" stroke-width="2"{d}/>'
            )
        out.append(_text(x + 21, yy + 4, name, FONT - 0.5))
    return out


def _layout_labels(items: list[tuple[float, str]], rows: int, size: float) -> list[tuple[float, str, int]]:
    """Greedy: each label goes to the first row where it does not overlap; dropped when none is free."""
    ends = [-math.inf] * rows
    placed = []
    for x, s in sorted(items):
        for r in range(rows):
            if x >= ends[r] + 4:
                ends[r] = x + _text_width(s, size)
                placed.append((x, s, r))
                break
    return placed


def _figure_open(width: int, total_h: int, title: str | None) -> list[str]:
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {total_h}" width="100%" '
        f'font-family="system-ui, -apple-system, Segoe UI, Roboto, sans-serif" role="img"'
        + (f' aria-label="{escape(title)}"' if title else "")
        + ">"
    ]
    if title:
        out.append(f"<title>{escape(title)}</title>")
    return out


def _shaded_intervals(intervals: Sequence[Interval], areas, xclip, t0: float, t1: float) -> list[str]:
    """Intervals shaded inside every panel area, under everything else, with their labels in the top strip."""
    out = []
    label_items = []
    for iv in intervals:
        if iv.t_end < t0 or iv.t_start > t1:
            continue
        xa, xb = xclip(iv.t_start), xclip(iv.t_end if math.isfinite(iv.t_end) else t1)
        w = max(xb - xa, 1.0)
        for ya, h in areas:
            if iv.kind == "gap":
                out.append(
                    f'<rect x="{xa:.1f}" y="{ya}" width="{w:.1f}" height="{h}" fill="#777" fill-opacity="0.22" '
                    f'stroke="#555" stroke-width="0.8" stroke-dasharray="3 2"/>'
                )
            else:
                out.append(
                    f'<rect x="{xa:.1f}" y="{ya}" width="{w:.1f}" height="{h}" fill="{iv.fill}" fill-opacity="0.10"/>'
                    f'<line x1="{xa:.1f}" y1="{ya}" x2="{xa:.1f}" y2="{ya + h}" stroke="{iv.fill}" stroke-width="0.8" '
                    f'stroke-opacity="0.6"/>'
                )
        label_items.append((xa + 2, iv.label))
    for x, s, row in _layout_labels(label_items, 2, FONT - 1):
        out.append(_text(x, 10 + row * 11, s, FONT - 1, color="#555"))
    return out


def _panel_svg(panel: Panel, t0: float, t1: float, top: float, plot_w: float, points: int) -> list[str]:
    """One panel below its label: frame, y ticks, horizontal lines, series and legend."""
    out = [_text(LEFT, top - 4, panel.ylabel, FONT, "start", "#333", ' font-weight="600"')]
    y0, y1 = _y_range(panel, t0, t1)
    fr = _Frame(t0, t1, y0, y1, LEFT, top, plot_w, panel.height)
    out.append(
        f'<rect x="{LEFT}" y="{top}" width="{plot_w}" height="{panel.height}" fill="none" '
        f'stroke="#bbb" stroke-width="0.8"/>'
    )
    yt = nice_ticks(y0, y1, max(3, panel.height // 24))
    for v in yt:
        yy = float(fr.y(v))
        out.append(
            f'<line x1="{LEFT}" y1="{yy:.1f}" x2="{LEFT + plot_w}" y2="{yy:.1f}" stroke="#e6e6e6" stroke-width="0.7"/>'
        )
        out.append(_text(LEFT - 5, yy + 3.5, tick_label(v, yt), FONT - 1, "end", "#555"))
    legend = []
    for h in panel.hlines:
        if h.y is None or not math.isfinite(h.y):
            continue
        yy = float(fr.y(h.y))
        d = f' stroke-dasharray="{h.dash}"' if h.dash else ""
        out.append(
            f'<line x1="{LEFT}" y1="{yy:.1f}" x2="{LEFT + plot_w}" y2="{yy:.1f}" '
            f'stroke="{h.color}" stroke-width="1.1"{d}/>'
        )
        legend.append((h.name, h.color, h.dash, "line"))
    for s in panel.series:
        out += _series_svg(fr, s, points)
        legend.append((s.name, s.color, s.dash, "line"))
    out += _legend(LEFT + plot_w + 10, top + 2, legend)
    return out


def _mode_band_svg(mode_band: ModeBand, top: float, plot_w: float, points: int, xclip, t1: float) -> list[str]:
    """The supervisor-mode band: the worst mode of each pixel, named where it has room, with its legend."""
    t = as_array(mode_band.t)
    codes = as_array(mode_band.codes)
    band_h = 16
    out = [
        f'<rect x="{LEFT}" y="{top}" width="{plot_w}" height="{band_h}" fill="#f4f4f4" '
        f'stroke="#bbb" stroke-width="0.8"/>'
    ]
    if len(t) and len(t) == len(codes):
        tt, _, cc = reduce_envelope(t, codes, codes, points)
        edges = np.append(tt, t1)
        change = np.flatnonzero(np.diff(np.nan_to_num(cc, nan=-1)) != 0) + 1
        starts = np.concatenate(([0], change))
        stops = np.concatenate((change, [len(cc)]))
        for a, b in zip(starts, stops, strict=True):
            if not np.isfinite(cc[a]):
                continue
            name = mode_band.names.get(int(cc[a]), str(int(cc[a])))
            xa, xb = xclip(edges[a]), xclip(edges[b])
            out.append(
                f'<rect x="{xa:.1f}" y="{top}" width="{max(xb - xa, 0.8):.1f}" height="{band_h}" '
                f'fill="{MODE_FILL.get(name, "#ccc")}"/>'
            )
            if xb - xa > _text_width(name, FONT - 2) + 6:
                out.append(_text(xa + 3, top + 11.5, name, FONT - 2, color="#333"))
    out.append(_text(LEFT - 5, top + band_h / 2 + 4, "mode", FONT - 1, "end", "#333"))
    legend_x = LEFT + plot_w + 10
    for i, name in enumerate(mode_band.names.values()):
        col, row = i % 2, i // 2
        out += _legend(legend_x + col * 74, top - 1 + row * 14, [(name, MODE_FILL.get(name, "#ccc"), None, "box")])
    return out


def _markers_svg(markers: Sequence[Marker], xframe, t0: float, t1: float, body_top: float, body_bottom: float):
    """Markers over every panel; their labels in the top strip, dropped where they would collide."""
    out = []
    marker_items = []
    colors = {}
    opacity = 0.75 if len(markers) <= 40 else 0.35  # many decisions: lines that do not hide the signals
    for m in markers:
        if not (t0 <= m.t <= t1):
            continue
        xx = float(xframe.x(m.t))
        out.append(
            f'<line x1="{xx:.1f}" y1="{body_top}" x2="{xx:.1f}" y2="{body_bottom}" stroke="{m.color}" '
            f'stroke-width="1" stroke-dasharray="2 2" stroke-opacity="{opacity}"/>'
        )
        marker_items.append((xx - _text_width(m.label, FONT - 1) / 2, m.label))
        colors[m.label] = m.color
    for x, s, row in _layout_labels(marker_items, 2, FONT - 1):
        out.append(
            _text(x, body_top - 3 - 10 * row, s, FONT - 1, color=colors.get(s, BLACK), extra=' font-weight="600"')
        )
    return out


def _time_axis(xframe, t0: float, t1: float, axis_y: float, plot_w: float) -> list[str]:
    out = []
    xt = nice_ticks(t0, t1, 10)
    for v in xt:
        xx = float(xframe.x(v))
        out.append(f'<line x1="{xx:.1f}" y1="{axis_y - 6:.1f}" x2="{xx:.1f}" y2="{axis_y - 2:.1f}" stroke="#777"/>')
        out.append(_text(xx, axis_y + 8, tick_label(v, xt), FONT - 1, "middle", "#555"))
    out.append(_text(LEFT + plot_w / 2, axis_y + 24, "time t (s)", FONT, "middle"))
    return out


def time_figure(
    panels: Sequence[Panel],
    *,
    t0: float,
    t1: float,
    intervals: Sequence[Interval] = (),
    markers: Sequence[Marker] = (),
    mode_band: ModeBand | None = None,
    width: int = 960,
    title: str | None = None,
) -> str:
    """Stacked panels over a shared time axis, with intervals shaded and markers drawn through all panels."""
    if not (math.isfinite(t0) and math.isfinite(t1)) or t1 <= t0:
        t1 = t0 + 1.0 if math.isfinite(t0) else 1.0
        t0 = t1 - 1.0
    plot_w = width - LEFT - RIGHT
    points = int(plot_w)
    mode_h = 16 + 14 * 2 if mode_band is not None else 0
    total_h = (
        TOP_STRIP
        + sum(p.height for p in panels)
        + (PANEL_GAP + LABEL_H) * len(panels)
        + (mode_h + PANEL_GAP if mode_h else 0)
        + BOTTOM
    )
    body_top = TOP_STRIP
    body_bottom = total_h - BOTTOM
    out = _figure_open(width, total_h, title)
    xframe = _Frame(t0, t1, 0, 1, LEFT, 0, plot_w, 1)

    def xclip(t):
        return float(np.clip(xframe.x(t), LEFT, LEFT + plot_w))

    # Panel areas, known before drawing: intervals are shaded inside them, under everything else.
    areas = []
    y = body_top
    for panel in panels:
        y += LABEL_H
        areas.append((y, panel.height))
        y += panel.height + PANEL_GAP
    if mode_band is not None:
        areas.append((y, 16))
    out += _shaded_intervals(intervals, areas, xclip, t0, t1)
    for panel, (top, _) in zip(panels, areas, strict=False):
        out += _panel_svg(panel, t0, t1, top, plot_w, points)
    if mode_band is not None:
        out += _mode_band_svg(mode_band, areas[-1][0], plot_w, points, xclip, t1)
    out += _markers_svg(markers, xframe, t0, t1, body_top, body_bottom)
    out += _time_axis(xframe, t0, t1, body_bottom, plot_w)
    out.append("</svg>")
    return "".join(out)


def bar_chart(
    items: Sequence[tuple[str, float | None]], *, highlight: str | None = None, unit: str = "", width: int = 340
) -> str:
    """Horizontal bars (name, value); the highlighted one drawn in colour, the rest grey."""
    row, label_w, value_w = 17, 92, 62
    bar_w = width - label_w - value_w
    values = [v for _, v in items if v is not None and math.isfinite(v)]
    vmax = max([abs(v) for v in values] + [1e-12])
    h = row * len(items) + (22 if unit else 6)
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {h}" width="{width}" height="{h}" '
        f'font-family="system-ui, sans-serif" role="img">'
    ]
    for i, (name, v) in enumerate(items):
        y = 3 + i * row
        out.append(_text(label_w - 6, y + 11, name, FONT - 0.5, "end", "#333"))
        out.append(f'<rect x="{label_w}" y="{y + 2}" width="{bar_w}" height="{row - 5}" fill="#f1f1f1"/>')
        if v is not None and math.isfinite(v):
            w = abs(v) / vmax * bar_w
            color = VERMILLION if name == highlight else "#8aa4c0"
            out.append(f'<rect x="{label_w}" y="{y + 2}" width="{max(w, 0.5):.1f}" height="{row - 5}" fill="{color}"/>')
            out.append(_text(label_w + bar_w + 5, y + 11, num(v, 3), FONT - 0.5, "start", "#333"))
        else:
            out.append(_text(label_w + bar_w + 5, y + 11, "—", FONT - 0.5, "start", "#333"))
    if unit:
        out.append(_text(label_w + bar_w / 2, h - 3, unit, FONT - 1.5, "middle", "#555"))
    out.append("</svg>")
    return "".join(out)
