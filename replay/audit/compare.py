"""Two audit reports side by side (two runs, or one log under two configs).

``render_compare_html(a, b) -> str`` and ``render_compare_markdown(a, b) -> str`` are pure
functions of the two report dicts. Decisions are aligned by time (:func:`align`): in order on both
sides, a decision of A pairs with one of the same kind in B within the match window (the
smaller of the two dwell times: two decisions of one episode cannot lie closer), the most
pairs first, then the smallest total |Δt|; the others stand alone on their side.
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
        for x in (
            html._get(a, "config", "thresholds", "dwell_time"),
            html._get(b, "config", "thresholds", "dwell_time"),
        )
        if numbers.is_number(x) and x > 0
    ]
    return min(dwell) if dwell else DEFAULT_WINDOW_S


def _pairable(da: dict, db: dict, window: float) -> bool:
    ta, tb = da.get("t"), db.get("t")
    return (
        da.get("kind") == db.get("kind")
        and numbers.is_number(ta)
        and numbers.is_number(tb)
        and abs(tb - ta) <= window + 1e-9
    )


def align(a_decisions: list[dict], b_decisions: list[dict], window: float) -> list[dict]:
    """Rows {"a": i|None, "b": j|None, "dt": tb - ta|None}: an order-preserving pairing, in time order.

    Among the pairings that keep both runs' decisions in their order, the one with the most pairs
    (same kind, within ``window`` seconds), then the smallest total |Δt|; unpaired decisions
    between two pairs are interleaved by time, so both columns read in time order.
    """
    n, m = len(a_decisions), len(b_decisions)
    # best[i][j]: (pairs, -total |dt|) over a[:i], b[:j]
    best = [[(0, 0.0)] * (m + 1) for _ in range(n + 1)]
    for i in range(1, n + 1):
        row, up = best[i], best[i - 1]
        for j in range(1, m + 1):
            cand = max(up[j], row[j - 1])
            if _pairable(a_decisions[i - 1], b_decisions[j - 1], window):
                pairs, cost = up[j - 1]
                gap = abs(b_decisions[j - 1]["t"] - a_decisions[i - 1]["t"])
                cand = max(cand, (pairs + 1, cost - gap))
            row[j] = cand
    pairs = []
    i, j = n, m
    while i > 0 and j > 0:
        if best[i][j] == best[i - 1][j]:
            i -= 1
        elif best[i][j] == best[i][j - 1]:
            j -= 1
        else:
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
    pairs.reverse()

    def when(d: dict) -> float:
        t = d.get("t")
        return t if numbers.is_number(t) else math.inf

    rows = []
    ia = ib = 0
    for pa, pb in pairs + [(n, m)]:
        lone = [(when(a_decisions[k]), 0, k) for k in range(ia, pa)] + [
            (when(b_decisions[k]), 1, k) for k in range(ib, pb)
        ]
        for _, side, k in sorted(lone):
            rows.append({"a": k, "b": None, "dt": None} if side == 0 else {"a": None, "b": k, "dt": None})
        if pa < n and pb < m:
            rows.append({"a": pa, "b": pb, "dt": b_decisions[pb]["t"] - a_decisions[pa]["t"]})
        ia, ib = pa + 1, pb + 1
    return rows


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
    return (
        html.environment()
        .get_template("compare.html.j2")
        .render(
            A=_side(a, "A"),
            B=_side(b, "B"),
            rows=[
                {
                    "a": da[r["a"]] if r["a"] is not None else None,
                    "b": db[r["b"]] if r["b"] is not None else None,
                    "ia": r["a"],
                    "ib": r["b"],
                    "dt": r["dt"],
                }
                for r in rows
            ],
            window=window,
            tdec=max(
                numbers.time_decimals(html._get(a, "log", "dt")), numbers.time_decimals(html._get(b, "log", "dt"))
            ),
        )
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
        f"Decisions aligned by time (in order on both sides, same kind within {numbers.num(window)} s):",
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
