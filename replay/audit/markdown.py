"""The audit report as a short Markdown summary for a test ticket: ``render_markdown(report) -> str``.

A pure function of the report dict (AUDIT_CONTRACT.md): the run and its config hash, the
damage statement first when the log is damaged, the counts by verdict, one table row per
decision (time, kind, mode path, verdict, label, delay, margins, trust), the missed faults
and, under a new config, the decision diff counts.
"""

from __future__ import annotations

from typing import Any

from replay.audit import numbers
from replay.audit.html import method_diff

MARGIN_KEYS = ("score_on", "persistence_time", "dwell_time")
VERDICT_ORDER = ("justified", "tolerable", "false", "premature", "unlabelled")


def _cell(v: Any) -> str:
    """A table cell: pipes escaped, missing as an em dash."""
    if v is None or v == "":
        return numbers.MISSING
    return str(v).replace("|", "\\|").replace("\n", " ")


def _get(d: Any, *path, default=None):
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return default
        d = d[key]
    return default if d is None else d


def _margin(v: Any, unit: str) -> str:
    text = numbers.signed(v)
    return text if text == numbers.MISSING or not unit else f"{text} {unit}"


def decision_row(i: int, d: dict, tdec: int) -> str:
    m = d.get("margins") or {}
    trust = d.get("trust")
    if trust == "reduced" and d.get("trust_reason"):
        trust = f"reduced: {d['trust_reason']}"
    cells = [
        str(i),
        numbers.time_s(d.get("t"), tdec),
        str(d["step"]) if numbers.is_number(d.get("step")) else numbers.MISSING,
        _cell(d.get("kind")) + (" (not counted)" if d.get("intervention") is False else ""),
        _cell(f"{d.get('mode_before') or numbers.MISSING} → {d.get('mode_after') or numbers.MISSING}"),
        f"**{_cell(d.get('verdict'))}**",
        _cell(d.get("label")),
        numbers.time_s(d.get("detection_delay_s"), tdec),
        _margin(m.get("score_on"), ""),
        _margin(m.get("persistence_time"), "s"),
        _margin(m.get("dwell_time"), "s"),
        _cell(trust),
    ]
    return "| " + " | ".join(cells) + " |"


def decision_table(decisions: list[dict], tdec: int) -> list[str]:
    head = [
        "| # | t | step | kind | mode | verdict | label | delay "
        "| Δscore_on | Δpersistence_time | Δdwell_time | trust |",
        "|---:|---:|---:|---|---|---|---|---:|---:|---:|---:|---|",
    ]
    return head + [decision_row(i + 1, d, tdec) for i, d in enumerate(decisions)]


def _us(seconds) -> str:
    return f"{numbers.num(seconds * 1e6)} µs" if numbers.is_number(seconds) else numbers.MISSING


def timing_lines(timing: dict, tdec: int) -> list[str]:
    """A rig log's timing section: cycle-time figures, histogram, overruns, decisions they touch."""
    el = timing.get("elapsed_s") or {}
    over = timing.get("overruns") or {}
    dev = timing.get("deviation_from_period_s") or {}
    lines = [
        "**Timing (rig):**",
        f"- Cycle time over {numbers.num(timing.get('samples_measured'))} measured cycles "
        f"(period {_us(timing.get('period_s'))}, overrun budget {_us(timing.get('budget_s'))}): "
        f"p50 {_us(el.get('p50'))}, p99 {_us(el.get('p99'))}, max {_us(el.get('max'))}; "
        f"|deviation from the period| p99 {_us(dev.get('p99_abs'))}, max {_us(dev.get('max_abs'))}",
        f"- Overruns: {numbers.num(over.get('count'))} cycles in {numbers.num(over.get('runs'))} run(s)",
    ]
    hist = timing.get("histogram") or {}
    edges, counts = hist.get("edges_s") or [], hist.get("counts") or []
    if counts:
        lines += ["", "| cycle time | cycles |", "|---|---:|"]
        lines += [f"| {_us(edges[i])}–{_us(edges[i + 1])} | {numbers.num(c)} |" for i, c in enumerate(counts) if c]
        lines.append(f"| above {_us(edges[-1])} | {numbers.num(hist.get('above'))} |")
    hit = timing.get("decisions_with_overrun") or []
    lines.append("")
    if hit:
        lines.append(f"Decisions with an overrun in their evidence window ({len(hit)}):")
        lines += [
            f"- #{d.get('index')} {_cell(d.get('kind'))} at {numbers.time_s(d.get('t'), tdec)} (step {d.get('step')}): "
            f"{numbers.num(d.get('overruns'))} overrun(s) from step {d.get('first_overrun_step')}, "
            f"longest cycle {_us(d.get('max_elapsed_s'))}"
            for d in hit
        ]
    else:
        lines.append("No decision had an overrun in its evidence window.")
    return lines


def render_markdown(report: dict) -> str:
    """A paste-ready summary of the audit report."""
    log = report.get("log") or {}
    cfg = report.get("config") or {}
    tdec = numbers.time_decimals(log.get("dt"))
    damage = log.get("damage") or {}
    lines = [f"### Reset audit: {_cell(log.get('name') or log.get('path'))}", ""]
    if damage.get("intact") is False:
        lost = damage.get("lost_samples")
        statement = str(damage.get("statement") or "")
        stated = numbers.is_number(lost) and str(lost) in statement
        extra = f" ({numbers.num(lost)} samples lost)" if numbers.is_number(lost) and lost and not stated else ""
        lines += [f"> **Damaged log:** {_cell(damage.get('statement'))}{extra}", ""]
    scenario = f", scenario {log['scenario']}" if log.get("scenario") else ""
    lines.append(
        f"- Run: `{_cell(log.get('path'))}` ({_cell(log.get('format'))}, {_cell(log.get('source'))}{scenario}), "
        f"{numbers.num(log.get('samples'))} samples, {numbers.time_s(log.get('duration_s'), tdec)}"
    )
    lines.append(f"- Config: `{_cell(cfg.get('name'))}` hash `{numbers.short_hash(cfg.get('hash'), 16)}`")
    changed = cfg.get("changed_keys") or {}
    if changed:
        parts = [
            f"`{k}` {numbers.num(_get(v, 'recorded'))} → {numbers.num(_get(v, 'new'))}"
            for k, v in sorted(changed.items())
        ]
        lines.append(f"- Changed keys: {', '.join(parts)}")
    counts = report.get("counts") or {}
    interventions = any("intervention" in d for d in report.get("decisions") or [])
    lines.append(
        ("- Interventions: " if interventions else "- Decisions: ")
        + ", ".join(f"{numbers.num(counts.get(v, 0))} {v}" for v in VERDICT_ORDER)
        + f" (total {numbers.num(counts.get('total', len(report.get('decisions') or [])))})"
    )
    gaps = report.get("gaps") or []
    if gaps:
        lines.append(f"- Telemetry gaps: {len(gaps)}")
    lines.append("")
    decisions = report.get("decisions") or []
    if decisions:
        lines += decision_table(decisions, tdec)
        lines += [
            "",
            "Margins: the signed change of each key that removes the decision (— where no finite change does).",
        ]
    else:
        lines.append("No decisions: the supervisor never reset, froze, fell back or recovered in this log.")
    lines.append("")
    missed = report.get("missed_faults") or []
    if missed:
        lines.append(f"**Missed faults ({len(missed)}):**")
        for m in missed:
            mm = m.get("margins") or {}
            lines.append(
                f"- {_cell(m.get('label'))} "
                f"{numbers.time_s(m.get('t_start'), tdec)}–{numbers.time_s(m.get('t_end'), tdec)}, "
                f"max J {numbers.num(m.get('max_J'))}; caught with Δscore_on {_margin(mm.get('score_on'), '')}, "
                f"Δpersistence_time {_margin(mm.get('persistence_time'), 's')}, "
                f"Δdwell_time {_margin(mm.get('dwell_time'), 's')}"
            )
    else:
        lines.append("Missed faults: none.")
    near = report.get("near_misses") or []
    if near:
        lines += ["", f"Near-misses: {len(near)} (J above 95 % of score_on without a decision)."]
    if report.get("timing"):
        lines += [""] + timing_lines(report["timing"], tdec)
    for k, method in enumerate(m for m in ("shadow", "resimulate") if method_diff(report, m) is not None):
        diff = method_diff(report, method)
        if k == 0:
            lines += ["", "**Under the new config:**"]
        first = diff.get("first_divergent_step")
        lines.append(
            f"- {method}: {len(diff.get('added') or [])} added, {len(diff.get('removed') or [])} removed, "
            f"{len(diff.get('shifted') or [])} shifted; "
            f"first divergent step {first if numbers.is_number(first) else 'none'}"
        )
    return "\n".join(lines).rstrip() + "\n"
