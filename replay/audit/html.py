"""The audit report as one self-contained HTML file: ``render_html(report) -> str``.

A pure function of the report dict (AUDIT_CONTRACT.md): no log is read, nothing is
recomputed. Styles are inlined, plots are inline SVG (:mod:`replay.audit.plots`), there is no
script and no external reference, so the file opens offline and prints (``@media print``).

Size is bounded whatever the run's length: the timeline is drawn at one min/max pair per
pixel from the report's envelope, and each decision's window plot gets a share of a fixed
point budget (:data:`WINDOW_POINT_BUDGET`); past :data:`MAX_WINDOW_PLOTS` decisions the
remaining cards keep their numbers and say that their plot is left out.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

from replay.audit import numbers, plots

TEMPLATES = Path(__file__).parent / "templates"
WINDOW_POINTS = 420  # per series of one decision's window plot, at most (the analysis sends <= 401 samples)
WINDOW_POINT_BUDGET = 9_000  # per series, summed over all window plots
MAX_WINDOW_PLOTS = 60
MIN_WINDOW_POINTS = 100

MODE_NAMES = {0: "NORMAL", 1: "HOLD", 2: "FALLBACK"}
INT32_MAX = 2**31 - 1  # the kernel's "timer not running"

VERDICTS = {
    "justified": "inside an intervene interval of the ground truth: the supervisor acted on a real fault",
    "tolerable": "inside a tolerate interval: acting was allowed there, not required",
    "false": "outside every labelled fault: a false alarm",
    "premature": "during a genuine plant change (an adapt interval): adaptation should have followed, not a reset",
    "unlabelled": "the log carries no ground-truth labels, so no verdict against them",
}
VERDICT_ORDER = ("justified", "tolerable", "false", "premature", "unlabelled")
VERDICT_COLORS = {  # as the badges in style.css
    "justified": "#1b7f4b",
    "tolerable": "#9a6a00",
    "false": "#b3261e",
    "premature": "#8e3fb3",
    "unlabelled": "#5b5b63",
}

TERM_LABELS = {
    "c_error": "error",
    "c_rate": "rate",
    "c_boundary": "boundary",
    "c_saturation": "saturation",
    "c_excitation": "excitation",
}
MARGIN_KEYS = (
    ("score_on", "score_on", ""),
    ("persistence_time", "persistence_time", "s"),
    ("dwell_time", "dwell_time", "s"),
)


def _get(d: Any, *path, default=None):
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return default
        d = d[key]
    return default if d is None else d


def _finite(v) -> bool:
    return numbers.is_number(v)


def method_diff(report: dict, method: str) -> dict | None:
    """The decision diff of ``method`` ("shadow" or "resimulate") under a new config, if the report has one.

    The diff is the method's object itself, or nested under ``diff`` in it (both read).
    """
    entry = _get(report, "under_new_config", method)
    if not isinstance(entry, dict):
        return None
    inner = entry.get("diff")
    return inner if isinstance(inner, dict) else entry


# ---------------------------------------------------------------- plots


def _parameter_names(report: dict, p: int) -> list[str]:
    names = list(report.get("parameter_names") or [])
    return [names[i] if i < len(names) else f"θ{i}" for i in range(p)]


def _bounds(report: dict, i: int):
    cfg = report.get("config") or {}

    def pick(key):
        v = cfg.get(key) or []
        return v[i] if i < len(v) and _finite(v[i]) else None

    return pick("theta_lower"), pick("theta_upper"), pick("theta_safe")


def _theta_hlines(report: dict, i: int) -> list[plots.HLine]:
    lower, upper, safe = _bounds(report, i)
    out = []
    if lower is not None:
        out.append(plots.HLine("lower bound", lower, plots.GREY, "5 3"))
    if upper is not None:
        out.append(plots.HLine("upper bound", upper, plots.BLACK, "5 3"))
    if safe is not None:
        out.append(plots.HLine("θ_s", safe, plots.GREEN, "2 2"))
    return out


def _j_hlines(thresholds: dict) -> list[plots.HLine]:
    return [
        plots.HLine("score_on", _get(thresholds, "score_on"), plots.VERMILLION, "5 3"),
        plots.HLine("score_off", _get(thresholds, "score_off"), plots.ORANGE, "2 2"),
    ]


def _intervals(report: dict) -> list[plots.Interval]:
    out = []
    for lab in report.get("labels") or []:
        t0, t1 = lab.get("t_start"), lab.get("t_end")
        if not _finite(t0):
            continue
        exp = lab.get("expectation") or ""
        out.append(
            plots.Interval(
                float(t0),
                float(t1) if _finite(t1) else math.inf,
                f"{lab.get('name') or 'fault'} ({exp})",
                plots.EXPECTATION_FILL.get(exp, plots.GREY),
            )
        )
    for gap in report.get("gaps") or []:
        if _finite(gap.get("t_start")) and _finite(gap.get("t_end")):
            out.append(plots.Interval(float(gap["t_start"]), float(gap["t_end"]), "gap", kind="gap"))
    return out


def timeline_svg(report: dict) -> str:
    """The run's timeline: x vs x_m, u, θ, J, the mode band; faults shaded, gaps and decisions marked."""
    tl = report.get("timeline") or {}
    t = tl.get("t") or []
    series = tl.get("series") or {}
    if not t:
        return ""

    def env(name, label, color, dash=None, mirror=False):
        s = series.get(name)
        if not s:
            return None
        return plots.Series(label, t, s.get("min"), s.get("max"), color, dash, mirror=mirror)

    def panel(ylabel, items, hlines=(), height=112):
        return plots.Panel(ylabel, [s for s in items if s is not None], list(hlines), height)

    p = sum(1 for k in series if k.startswith("theta_"))
    names = _parameter_names(report, p)
    thresholds = _get(report, "config", "thresholds", default={})
    panels = [
        panel(
            "state x and reference model x_m (dimensionless)",
            [env("x_m", "x_m (model)", plots.GREY, "4 2"), env("x", "x (plant)", plots.BLUE)],
        ),
        panel(
            "control: commanded u_cmd, applied u_act, limit in force ±u_limit (dimensionless)",
            [
                env("u_cmd", "u_cmd", plots.SKY),
                env("u_act", "u_act", plots.BLUE),
                env("u_limit", "±u_limit", plots.BLACK, "4 2", mirror=True),
            ],
        ),
    ]
    for i in range(p):
        panels.append(
            panel(
                f"estimate {names[i]} with its bounds and θ_s (dimensionless)",
                [env(f"theta_{i}", names[i], plots.PALETTE[i % 7])],
                _theta_hlines(report, i),
                96,
            )
        )
    panels.append(
        panel(
            "score J with score_on and score_off (dimensionless)", [env("J", "J", plots.PURPLE)], _j_hlines(thresholds)
        )
    )
    mode = series.get("mode")
    band = plots.ModeBand(t, mode.get("max"), MODE_NAMES) if mode else None
    markers = [
        plots.Marker(float(d["t"]), f"#{i + 1}", VERDICT_COLORS.get(d.get("verdict"), plots.BLACK))
        for i, d in enumerate(report.get("decisions") or [])
        if _finite(d.get("t"))
    ]
    t_end = t[-1]
    duration = _get(report, "log", "duration_s")
    if _finite(duration) and _finite(t[0]):
        t_end = max(t_end, t[0] + duration) if t_end is not None else t[0] + duration
    return plots.time_figure(
        panels,
        t0=float(t[0]),
        t1=float(t_end),
        intervals=_intervals(report),
        markers=markers,
        mode_band=band,
        title="Run timeline",
    )


def window_svg(report: dict, decision: dict, points: int) -> str:
    """A decision's pre/post window: e, u_cmd/u_act with u_limit, θ with bounds and θ_s, J with thresholds."""
    w = decision.get("window") or {}
    t = w.get("t") or []
    if len(t) < 2:
        return ""

    def line(name, label, color, dash=None, mirror=False):
        v = w.get(name)
        return plots.Series(label, t, v, None, color, dash, mirror=mirror) if v else None

    theta = w.get("theta") or []
    names = _parameter_names(report, len(theta))
    panels = [
        plots.Panel(
            "tracking error e (dimensionless)", [s for s in [line("e", "e = y − x_m", plots.BLUE)] if s], [], 84
        ),
        plots.Panel(
            "control: u_cmd, u_act, ±u_limit (dimensionless)",
            [
                s
                for s in (
                    line("u_cmd", "u_cmd", plots.SKY),
                    line("u_act", "u_act", plots.BLUE),
                    line("u_limit", "±u_limit", plots.BLACK, "4 2", mirror=True),
                )
                if s
            ],
            [],
            84,
        ),
    ]
    for i, values in enumerate(theta):
        panels.append(
            plots.Panel(
                f"estimate {names[i]} with its bounds and θ_s (dimensionless)",
                [plots.Series(names[i], t, values, None, plots.PALETTE[i % 7])],
                _theta_hlines(report, i),
                78,
            )
        )
    panels.append(
        plots.Panel(
            "score J with score_on and score_off (dimensionless)",
            [s for s in [line("J", "J", plots.PURPLE)] if s],
            _j_hlines(decision.get("thresholds") or _get(report, "config", "thresholds", default={})),
            84,
        )
    )
    # Reduce raw windows to the budget before drawing (an envelope of the samples).
    panels = [_reduce_panel(pn, points) for pn in panels]
    return plots.time_figure(
        panels,
        t0=float(t[0]),
        t1=float(t[-1]),
        intervals=[iv for iv in _intervals(report) if iv.kind == "gap"],
        markers=[plots.Marker(float(decision["t"]), str(decision.get("kind") or "decision"), plots.VERMILLION)]
        if _finite(decision.get("t"))
        else [],
        title=f"Window around the decision at t = {numbers.num(decision.get('t'))} s",
    )


def _reduce_panel(panel: plots.Panel, points: int) -> plots.Panel:
    out = []
    for s in panel.series:
        t = plots.as_array(s.t)
        lo = plots.as_array(s.lo)
        hi = plots.as_array(s.hi) if s.hi is not None else lo
        if len(t) != len(lo):
            continue
        tt, ll, hh = plots.reduce_envelope(t, lo, hi, points)
        out.append(plots.Series(s.name, tt, ll, hh, s.color, s.dash, s.width, s.mirror))
    return plots.Panel(panel.ylabel, out, panel.hlines, panel.height)


def terms_svg(decision: dict) -> str:
    terms = decision.get("terms") or {}
    items = [(TERM_LABELS.get(k, k), v if _finite(v) else None) for k, v in terms.items()]
    if not items:
        return ""
    dominant = TERM_LABELS.get(decision.get("dominant_term"), decision.get("dominant_term"))
    return plots.bar_chart(items, highlight=dominant, unit="weighted contribution to J (dimensionless)")


def window_points(n_decisions: int) -> int:
    if n_decisions <= 0:
        return WINDOW_POINTS
    return max(MIN_WINDOW_POINTS, min(WINDOW_POINTS, WINDOW_POINT_BUDGET // n_decisions))


# ---------------------------------------------------------------- view helpers for the template


def _meter(count, limit) -> dict:
    """A progress meter of count against limit (persistence vs N_p, dwell vs N_d)."""
    if not _finite(count) or count >= INT32_MAX:
        return {"text": "not running", "fraction": 0.0, "running": False}
    if not _finite(limit) or limit <= 0:
        return {"text": numbers.num(count), "fraction": 0.0, "running": True}
    return {
        "text": f"{numbers.num(count)} / {numbers.num(limit)}",
        "fraction": max(0.0, min(1.0, float(count) / float(limit))),
        "running": True,
    }


def _search_note(search: Any, unit: str) -> str | None:
    """How a margin was found, when the analysis says (bracket of the bisection, replays run)."""
    if not isinstance(search, dict):
        return None
    parts = []
    bracket = search.get("bracket")
    if isinstance(bracket, (list, tuple)) and len(bracket) == 2 and all(_finite(b) for b in bracket):
        parts.append(f"between {numbers.num(bracket[0])} and {numbers.num(bracket[1])}{(' ' + unit) if unit else ''}")
    if _finite(search.get("evaluations")):
        parts.append(f"{numbers.num(search['evaluations'])} shadow replays")
    if search.get("status") and search.get("status") != "found":
        parts.insert(0, str(search["status"]).replace("_", " "))
    return "search: " + ", ".join(parts) if parts else None


def _margin_rows(margins: dict | None, searches: dict | None = None) -> list[dict]:
    rows = []
    for key, label, unit in MARGIN_KEYS:
        v = (margins or {}).get(key)
        if _finite(v):
            direction = "raise" if v > 0 else "lower"
            meaning = (
                f"{direction} {label} by {numbers.num(abs(v))}{(' ' + unit) if unit else ''} and this decision goes"
            )
        else:
            meaning = "no finite change of this key removes it"
        search = _search_note((searches or {}).get(key), unit)
        rows.append({"key": label, "value": numbers.signed(v), "unit": unit, "meaning": meaning, "search": search})
    return rows


def _diff_rows(items) -> list[dict]:
    rows = []
    for item in items or []:
        if isinstance(item, dict) and "recorded" in item and "new" in item:
            rec, new = item.get("recorded") or {}, item.get("new") or {}
            rows.append(
                {
                    "kind": rec.get("kind") or new.get("kind"),
                    "t": rec.get("t"),
                    "step": rec.get("step"),
                    "t_new": new.get("t"),
                    "dt": item.get("dt")
                    if _finite(item.get("dt"))
                    else (new["t"] - rec["t"] if _finite(new.get("t")) and _finite(rec.get("t")) else None),
                }
            )
        elif isinstance(item, dict):
            rows.append({"kind": item.get("kind"), "t": item.get("t"), "step": item.get("step")})
        else:
            rows.append({"kind": str(item), "t": None, "step": None})
    return rows


def _finalize(value):
    """Whatever reaches the page unformatted: never ``None`` or ``nan``."""
    if value is None:
        return numbers.MISSING
    if isinstance(value, float) and not math.isfinite(value):
        return numbers.MISSING
    return value


@functools.lru_cache(maxsize=1)
def environment():
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)),
        autoescape=jinja2.select_autoescape(("html", "j2"), default=True),
        undefined=jinja2.ChainableUndefined,
        finalize=_finalize,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(
        num=lambda v, sig=4: numbers.num(None if isinstance(v, jinja2.Undefined) else v, sig),
        signed=lambda v, sig=4: numbers.signed(None if isinstance(v, jinja2.Undefined) else v, sig),
        sec=lambda v, d=2: numbers.time_s(None if isinstance(v, jinja2.Undefined) else v, d),
        pct=lambda v: numbers.percent(None if isinstance(v, jinja2.Undefined) else v),
        vec=lambda v, sig=4: numbers.vector(None if isinstance(v, jinja2.Undefined) else v, sig),
        short=lambda v, n=12: numbers.short_hash(None if isinstance(v, jinja2.Undefined) else v, n),
        words=lambda v: (
            str(v).replace("_", " ") if v not in (None, "") and not isinstance(v, jinja2.Undefined) else numbers.MISSING
        ),
        plain=lambda v: str(int(v)) if numbers.is_number(v) else numbers.MISSING,
        term=lambda v: TERM_LABELS.get(v, str(v).replace("_", " ")) if isinstance(v, str) else numbers.MISSING,
        yesno=lambda v: "yes" if v is True else "no" if v is False else numbers.MISSING,
    )
    env.globals.update(VERDICTS=VERDICTS, VERDICT_ORDER=VERDICT_ORDER, MISSING=numbers.MISSING)
    return env


def decision_views(report: dict, with_plots: bool = True) -> list[dict]:
    """Per decision: the report's dict plus the pieces the template draws (plots, meters, margin rows)."""
    decisions = report.get("decisions") or []
    points = window_points(min(len(decisions), MAX_WINDOW_PLOTS))
    views = []
    for i, d in enumerate(decisions):
        theta_b = d.get("theta_before") or []
        theta_a = d.get("theta_after") or []
        star = _get(d, "jump", "theta_star") or []
        p = max(len(theta_b), len(theta_a))
        names = _parameter_names(report, p)
        rows = [
            {
                "name": names[k],
                "before": theta_b[k] if k < len(theta_b) else None,
                "after": theta_a[k] if k < len(theta_a) else None,
                "star": star[k] if k < len(star) else None,
                "safe": _bounds(report, k)[2],
                "lower": _bounds(report, k)[0],
                "upper": _bounds(report, k)[1],
            }
            for k in range(p)
        ]
        plot = ""
        plot_note = None
        if with_plots:
            if i < MAX_WINDOW_PLOTS:
                plot = window_svg(report, d, points)
                stride = _get(d, "window", "stride")
                if not plot:
                    plot_note = "no signal window recorded for this decision"
                elif _finite(stride) and stride > 1:
                    plot_note = f"window drawn from every {numbers.num(stride)}th sample (the report's stride)"
            else:
                plot_note = (
                    f"window plot left out (more than {MAX_WINDOW_PLOTS} decisions); the window is in report.json"
                )
        views.append(
            {
                "i": i + 1,
                "d": d,
                "anchor": f"decision-{i + 1}",
                "theta_rows": rows,
                "terms_svg": terms_svg(d),
                "persistence": _meter(_get(d, "persistence", "count"), _get(d, "persistence", "N_p")),
                "dwell": _meter(_get(d, "dwell", "timer"), _get(d, "dwell", "N_d")),
                "margins": _margin_rows(d.get("margins"), d.get("margin_search")),
                "window_svg": plot,
                "plot_note": plot_note,
            }
        )
    return views


def page_context(report: dict) -> dict:
    log = report.get("log") or {}
    tdec = numbers.time_decimals(log.get("dt"))
    counts = report.get("counts") or {}
    new = report.get("under_new_config") or {}
    diffs = []
    for method in ("shadow", "resimulate"):
        diff = method_diff(report, method)
        if diff is None:
            continue
        diffs.append(
            {
                "method": method,
                "how": diff.get("method"),
                "counts": diff.get("counts") if isinstance(diff.get("counts"), dict) else None,
                "added": _diff_rows(diff.get("added")),
                "removed": _diff_rows(diff.get("removed")),
                "shifted": _diff_rows(diff.get("shifted")),
                "first_divergent_step": diff.get("first_divergent_step"),
                "notes": diff.get("notes") or [],
            }
        )
    from markupsafe import Markup

    return {
        "r": report,
        "log": log,
        "config": report.get("config") or {},
        "damage": log.get("damage") or {},
        "counts": counts,
        "tdec": tdec,
        "timeline_svg": Markup(timeline_svg(report)),
        "decisions": [
            dict(v, terms_svg=Markup(v["terms_svg"]), window_svg=Markup(v["window_svg"]))
            for v in decision_views(report)
        ],
        "diffs": diffs,
        "counts_interventions": any("intervention" in d for d in report.get("decisions") or []),
        "has_new_config": bool(new) or bool(_get(report, "config", "changed_keys")),
        "bucket": _get(report, "timeline", "bucket", default=1),
        "timing": timing_view(report.get("timing")),
    }


def _us(seconds) -> str:
    return f"{numbers.num(seconds * 1e6)} µs" if numbers.is_number(seconds) else numbers.MISSING


def timing_view(timing: dict | None) -> dict | None:
    """A rig log's timing section prepared for the page (None for a simulated log: no section)."""
    if not timing:
        return None
    el = timing.get("elapsed_s") or {}
    dev = timing.get("deviation_from_period_s") or {}
    over = timing.get("overruns") or {}
    hist = timing.get("histogram") or {}
    edges, counts = hist.get("edges_s") or [], list(hist.get("counts") or [])
    rows = [(f"{_us(edges[i])} – {_us(edges[i + 1])}", c) for i, c in enumerate(counts)]
    rows.append((f"above {_us(edges[-1]) if edges else numbers.MISSING}", hist.get("above") or 0))
    peak = max([c for _, c in rows] + [1])
    budget = timing.get("budget_s")
    return {
        "figures": [
            ("measured cycles", numbers.num(timing.get("samples_measured"))),
            ("period", _us(timing.get("period_s"))),
            ("overrun budget", _us(budget)),
            ("cycle time p50 / p99 / max", f"{_us(el.get('p50'))} / {_us(el.get('p99'))} / {_us(el.get('max'))}"),
            ("|deviation from the period| p99 / max", f"{_us(dev.get('p99_abs'))} / {_us(dev.get('max_abs'))}"),
            ("overruns", f"{numbers.num(over.get('count'))} cycles in {numbers.num(over.get('runs'))} run(s)"),
        ],
        "histogram": [
            {"range": r, "count": numbers.num(c), "width": round(100.0 * c / peak, 1), "over": i >= len(counts) // 2}
            for i, (r, c) in enumerate(rows)
        ],
        "decisions": [
            {
                "index": d.get("index"),
                "kind": d.get("kind"),
                "t": d.get("t"),
                "step": d.get("step"),
                "evidence": f"{d['evidence_steps'][0]}–{d['evidence_steps'][1]}" if d.get("evidence_steps") else "",
                "overruns": numbers.num(d.get("overruns")),
                "first": d.get("first_overrun_step"),
                "longest": _us(d.get("max_elapsed_s")),
            }
            for d in timing.get("decisions_with_overrun") or []
        ],
    }


def render_html(report: dict) -> str:
    """The audit report as one self-contained HTML page."""
    return environment().get_template("report.html.j2").render(**page_context(report))
