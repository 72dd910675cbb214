"""Two audit reports side by side (two runs, or one log under two configs).

``render_compare_html(a, b) -> str`` and ``render_compare_markdown(a, b) -> str`` are pure
functions of the two report dicts. Decisions are aligned by time: a decision of A pairs with
the nearest decision of the same kind in B within the match window (the smaller of the two
dwell times: two decisions of one episode cannot lie closer), closest pairs first; the
others stand alone on their side.
"""

from __future__ import annotations

import math

from markupsafe import Markup

from replay.audit import html, markdown, numbers

DEFAULT_WINDOW_S = 1.0


def match_window(a: dict, b: dict) -> float:
    """The smaller dwell time of the two configs, else 1 s."""
    dwell = [
        float(x)
        for x in (html._get(a, "config", "thresholds", "dwell_time"), html._get(b, "config", "thresholds", "dwell_time"))
        if numbers.is_number(x) and x > 0
    ]
    return min(dwell) if dwell else DEFAULT_WINDOW_S


def align(a_decisions: list[dict], b_decisions: list[dict], window: float) -> list[dict]:
    """Rows {"a": i|None, "b": j|None, "dt": tb - ta|None}, in time order."""
    pairs = []
    for i, da in enumerate(a_decisions):
        for j, db in enumerate(b_decisions):
            ta, tb = da.get("t"), db.get("t")
            if da.get("kind") == db.get("kind") and numbers.is_number(ta) and numbers.is_number(tb):
                if abs(tb - ta) <= window:
                    pairs.append((abs(tb - ta), i, j))
    used_a, used_b, rows = set(), set(), []
    for _, i, j in sorted(pairs):
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        rows.append({"a": i, "b": j, "dt": b_decisions[j]["t"] - a_decisions[i]["t"]})
    rows += [{"a": i, "b": None, "dt": None} for i in range(len(a_decisions)) if i not in used_a]
    rows += [{"a": None, "b": j, "dt": None} for j in range(len(b_decisions)) if j not in used_b]

    def when(row):
        t = a_decisions[row["a"]]["t"] if row["a"] is not None else b_decisions[row["b"]]["t"]
        return t if numbers.is_number(t) else math.inf

    return sorted(rows, key=when)


def _side(report: dict, label: str) -> dict:
    log = report.get("log") or {}
    return {
        "label": label,
        "r": report,
        "log": log,
        "config": report.get("config") or {},
        "damage": log.get("damage") or {},
        "counts": report.get("counts") or {},
        "tdec": numbers.time_decimals(log.get("dt")),
        "timeline_svg": Markup(html.timeline_svg(report)),
    }


def render_compare_html(a: dict, b: dict) -> str:
    """Two reports side by side: summaries, decisions aligned by time, both timelines."""
    da, db = a.get("decisions") or [], b.get("decisions") or []
    window = match_window(a, b)
    rows = align(da, db, window)
    return html.environment().get_template("compare.html.j2").render(
        A=_side(a, "A"),
        B=_side(b, "B"),
        rows=[{"a": da[r["a"]] if r["a"] is not None else None, "b": db[r["b"]] if r["b"] is not None else None,
               "ia": r["a"], "ib": r["b"], "dt": r["dt"]} for r in rows],
        window=window,
        tdec=max(numbers.time_decimals(html._get(a, "log", "dt")), numbers.time_decimals(html._get(b, "log", "dt"))),
    )


def _brief(d: dict | None, tdec: int) -> list[str]:
    if d is None:
        return [numbers.MISSING] * 4
    m = d.get("margins") or {}
    return [
        numbers.time_s(d.get("t"), tdec),
        markdown._cell(d.get("kind")),
        f"**{markdown._cell(d.get('verdict'))}**",
        markdown._margin(m.get("score_on"), ""),
    ]


def render_compare_markdown(a: dict, b: dict) -> str:
    """Two reports side by side in Markdown: one line per run, then the aligned decisions."""
    tdec = max(numbers.time_decimals(html._get(a, "log", "dt")), numbers.time_decimals(html._get(b, "log", "dt")))
    lines = ["### Reset audit comparison", ""]
    for label, r in (("A", a), ("B", b)):
        log, cfg, counts = r.get("log") or {}, r.get("config") or {}, r.get("counts") or {}
        damage = log.get("damage") or {}
        damaged = f"; **damaged:** {markdown._cell(damage.get('statement'))}" if damage.get("intact") is False else ""
        changed = cfg.get("changed_keys") or {}
        keys = f"; changed {', '.join(f'`{k}`' for k in sorted(changed))}" if changed else ""
        lines.append(
            f"- **{label}**: `{markdown._cell(log.get('path'))}`, config `{markdown._cell(cfg.get('name'))}` "
            f"hash `{numbers.short_hash(cfg.get('hash'), 16)}`{keys}; "
            + ", ".join(f"{numbers.num(counts.get(v, 0))} {v}" for v in markdown.VERDICT_ORDER)
            + damaged
        )
    da, db = a.get("decisions") or [], b.get("decisions") or []
    window = match_window(a, b)
    lines += [
        "",
        f"Decisions aligned by time (same kind within {numbers.num(window)} s):",
        "",
        "| A t | A kind | A verdict | A Δscore_on | Δt (B − A) | B t | B kind | B verdict | B Δscore_on |",
        "|---:|---|---|---:|---:|---:|---|---|---:|",
    ]
    for row in align(da, db, window):
        left = _brief(da[row["a"]] if row["a"] is not None else None, tdec)
        right = _brief(db[row["b"]] if row["b"] is not None else None, tdec)
        shift = numbers.signed(row["dt"]) + " s" if numbers.is_number(row["dt"]) else numbers.MISSING
        lines.append("| " + " | ".join(left + [shift] + right) + " |")
    if not da and not db:
        lines.append("| — | no decisions in either run | | | | | | | |")
    return "\n".join(lines).rstrip() + "\n"

