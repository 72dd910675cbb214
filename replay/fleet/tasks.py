"""The fleet's task functions: (log path, config) -> rows, the same in-process and on a Dask worker.

A task reads its log itself (only the path travels), audits it with
:func:`replay.audit.analysis.audit`, checks that the recorded config's replay reproduces every
logged decision (:func:`replay.engine.verify`), scans ``score_on`` with the compiled sweep
(:func:`replay.sweep.run_sweep`), optionally writes the per-run reports, and returns plain
rows (JSON values only: the rows of a Dask run and of a serial run compare equal).

A task never raises for a bad log: a file that cannot be read is a ``failed`` row with its reason;
one the reader recovers only in part is ``damaged`` (audited over what is there).
"""

from __future__ import annotations

import json
import math
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from mrac_telemetry import __version__
from mrac_telemetry.config import Config
from mrac_telemetry.errors import MracTelemetryError
from mrac_telemetry.kernel.layout import sample_count
from mrac_telemetry.record_layout import (
    EV_FALLBACK,
    EV_RECOVER,
    EV_SENSOR_INVALID,
    EVENT_KIND_NAMES,
    INTERVENTION_KINDS,
    MODE_NAMES,
    MODE_NORMAL,
    RESET_KINDS,
)
from replay.audit.fault_response import (
    SAMPLE_LEVEL_KINDS,
    DropoutResponse,
    dropout_outcome,
    dropout_response,
    fault_end,
    intervals_between,
)

#: score_on values the per-log scan replays, as multiples of the recorded score_on
SCAN_FACTORS = tuple(round(0.5 + 0.05 * i, 2) for i in range(23))  # 0.50 ... 1.60
#: time after a fault interval (or an unlabelled fallback) within which a fallback must have recovered
RECOVERY_SLACK_S = 10.0
INTERVENTION_NAMES = frozenset(EVENT_KIND_NAMES[k] for k in INTERVENTION_KINDS)
TASK_VERSION = 3  # bump when the rows change: part of the results index key


def _num(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _plain(v):
    """A JSON value: numpy scalars unwrapped, NaN/inf as None."""
    if hasattr(v, "item"):
        v = v.item()
    return None if isinstance(v, float) and not math.isfinite(v) else v


def task_key(kind: str, log_hash: str, config_hash: str | None, options: dict) -> str:
    """The results index key: what the rows depend on (log bytes, config, tool and task version, options)."""
    import hashlib

    text = json.dumps([kind, log_hash, config_hash or "recorded", __version__, TASK_VERSION, options], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def failed_rows(spec: dict, reason: str) -> dict[str, Any]:
    """The result of a task that could not run: one run row with the reason, nothing else."""
    return {
        "key": spec["key"],
        "status": "failed",
        "run": {
            "run_id": spec["run_id"],
            "path": spec["path"],
            "log_sha256": spec["log_hash"],
            "config_hash": None,
            "audit_config_hash": spec.get("config_hash"),
            "tool_version": __version__,
            "status": "failed",
            "error": reason,
            "scenario": spec.get("scenario") or "unknown",
        },
        "decisions": [],
        "labels": [],
        "scan": [],
    }


# ----------------------------------------------------------------------------- audit task


def audit_task(spec: dict) -> dict[str, Any]:
    """Audit one log. ``spec``: path, run_id, key, log_hash, config_toml (None: the recorded config),
    config_hash, reports (folder for report.json/html/md, or None), scan (bool)."""
    from replay.loader import load

    try:
        log = load(spec["path"])
    except (MracTelemetryError, OSError) as exc:
        return failed_rows(spec, f"cannot read the log: {exc}")
    try:
        return _audit_rows(spec, log)
    except Exception as exc:  # a bug or an unforeseen log: reported on its row, the fleet goes on
        tail = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return failed_rows(spec, f"audit failed: {tail}")


def _audit_rows(spec: dict, log) -> dict[str, Any]:
    from replay.audit.analysis import audit
    from replay.engine import verify

    new = Config.from_toml(spec["config_toml"]) if spec.get("config_toml") else None
    report = audit(log, new)
    verified = verify(log, log.config)
    ident = {
        "run_id": spec["run_id"],
        "log_sha256": spec["log_hash"],
        "config_hash": log.config.hash,
        "scenario": report["log"]["scenario"] or "unknown",
        "seed": report["log"]["seed"],
    }
    decisions = [_decision_row(ident, log, report, d) for d in report["decisions"]]
    labels = _label_rows(ident, report, log)
    scan = _scan_rows(ident, log) if spec.get("scan") else []
    reports = None
    if spec.get("reports"):
        from replay.audit.command import write_report

        folder = Path(spec["reports"])
        write_report(report, folder)
        reports = str(folder)
    run = _run_row(spec, ident, log, report, verified, decisions, labels, new, reports)
    return {
        "key": spec["key"],
        "status": run["status"],
        "run": run,
        "decisions": decisions,
        "labels": labels,
        "scan": scan,
    }


def _run_row(spec, ident, log, report, verified, decisions, labels, new, reports) -> dict[str, Any]:
    cfg = log.config
    sup = cfg.supervisor
    lg, cs = report["log"], report["config"]
    damaged = not lg["damage"]["intact"]
    kinds = [d["kind"] for d in decisions]
    s = log.samples
    quiet = np.asarray(s["mode"]) == MODE_NORMAL
    t = np.asarray(s["t"], np.float64)
    for label in log.labels:
        if label.expect in ("intervene", "tolerate"):
            quiet &= ~((t >= label.start) & (t < label.end))
    J = np.asarray(s["J"], np.float64)[quiet]
    J = J[np.isfinite(J)]
    max_j = float(J.max()) if len(J) else None
    under = report.get("under_new_config")
    return {
        **ident,
        "path": spec["path"],
        "audit_config_hash": None if new is None else new.hash,
        "config_name": cfg.name,
        "tool_version": __version__,
        "status": "damaged" if damaged else "ok",
        "error": lg["damage"]["statement"] if damaged else None,
        "format": lg["format"],
        "samples": lg["samples"],
        "steps_declared": lg["steps_declared"],
        "duration_s": lg["duration_s"],
        "intact": bool(lg["damage"]["intact"]),
        "lost_samples": lg["damage"]["lost_samples"],
        "supervisor_mode": cs["supervisor_mode"],
        "bumpless_mode": cs["bumpless"],
        "score_on": sup.score_on,
        "score_off": sup.score_off,
        "dwell_time": sup.dwell_time,
        "N_d": cs["thresholds"]["N_d"],
        "control_rate_limit_per_sample": sup.control_rate_limit * cfg.dt,
        **{f"n_{k}": int(v) for k, v in report["counts"].items()},
        "resets": sum(1 for d in decisions if d["reset"]),
        "fallbacks": kinds.count("fallback"),
        "recovers": kinds.count("recover"),
        "dwell_blocked": kinds.count("dwell_blocked"),
        "faults": sum(1 for x in labels if x["expectation"] == "intervene"),
        "missed_faults": len(report["missed_faults"]),
        "near_misses": len(report["near_misses"]),
        "max_J_quiet": _num(max_j),
        "score_margin": None if max_j is None else _num(sup.score_on - max_j),
        "final_mode": MODE_NAMES.get(int(s["mode"][-1]), str(int(s["mode"][-1]))) if len(s) else None,
        "replay_status": verified.status,
        "replay_reproduced": bool(verified.reproduced),
        "logged_resets": len(verified.recorded_reset_steps),
        "replayed_resets": len(verified.reset_steps),
        "new_config_interventions": None if under is None else int(under["resimulate"]["counts"]["total"]),
        "new_config_false": None if under is None else int(under["resimulate"]["counts"]["false"]),
        "reports": reports,
    }


def _decision_row(ident, log, report, d) -> dict[str, Any]:
    i = d["index"]
    window = log.windows[i] if i < len(log.windows) else None
    window_logged = window is not None and len(window[0]) > 0 and not bool(window[2])
    kind_code = int(log.events[i]["kind"])
    ms = (d["margin_search"] or {}).get("score_on") or {}
    recovered_t = None
    recovery_expected = None
    fault_until = None
    if kind_code == EV_FALLBACK:
        ev = log.events
        later = ev["t"][(ev["step"] > d["step"]) & (ev["kind"] == EV_RECOVER)]
        recovered_t = _num(later.min()) if len(later) else None
        end = fault_end(d["t"], log.labels)
        sup = log.config.supervisor
        slack = max(sup.dwell_time, sup.recovery_time) + RECOVERY_SLACK_S
        recovery_expected = bool(end + slack <= report["log"]["duration_s"])
        fault_until = _num(end) if end > d["t"] else None
    b = d["bumpless"]
    return {
        **ident,
        "index": i,
        "t": d["t"],
        "step": d["step"],
        "kind": d["kind"],
        "intervention": d["intervention"],
        "reset": kind_code in RESET_KINDS,
        "verdict": d["verdict"],
        "label": d["label"],
        "detection_delay_s": d["detection_delay_s"],
        "score": d["score"],
        "dominant_term": d["dominant_term"],
        "reason": d["reason"],
        "mode_before": d["mode_before"],
        "mode_after": d["mode_after"],
        "persistence_count": d["persistence"]["count"],
        "dwell_timer": d["dwell"]["timer"],
        "N_d": d["dwell"]["N_d"],
        "bumpless_mode": b["mode"],
        "control_jump": b["control_jump"],
        "controller_jump": b["controller_jump"],
        "within_rate_limit": b["within_limit"],
        "theta_logged": all(v is not None for v in d["theta_before"] + d["theta_after"]),
        "window_logged": bool(window_logged),
        "trust": d["trust"],
        "margin_score_on": d["margins"]["score_on"],
        "margin_score_on_up": ms.get("up"),
        "margin_score_on_down": ms.get("down"),
        "margin_score_on_status": ms.get("status"),
        "recovered_t": recovered_t,
        "recovery_expected": recovery_expected,
        "fault_until_t": fault_until,
    }


def in_force(decisions: list[tuple[float, str]]) -> list[tuple[float, float]]:
    """Intervals [t0, t1) in which an intervention is in force: from an intervention (reset, freeze,
    fallback) to the next return to NORMAL (``mode_change``); open at the end of the run."""
    return intervals_between(decisions, INTERVENTION_NAMES, ("mode_change",))


def fault_outcome(start: float, end: float, decisions: list[tuple[float, str]], force=None):
    """(first intervention time inside [start, end) or None, True when an earlier intervention was in
    force at the onset). A fault that begins while the supervisor already holds or falls back is
    handled by that intervention; the audit's ``missed_faults`` lists it (it asks for an intervention
    inside), this row says which of the two it was."""
    inside = sorted(t for t, kind in decisions if kind in INTERVENTION_NAMES and start <= t < end)
    force = in_force(decisions) if force is None else force
    covered = any(a < start < b for a, b in force)
    return (inside[0] if inside else None), covered


def _responses(log) -> dict[int, DropoutResponse]:
    """The sample-level response to each dropout label, by the label's index in ``log.labels``."""
    n_invalid = max(1, sample_count(log.config.supervisor.max_invalid_time, log.dt))
    return {
        i: dropout_response(log.samples, x.start, x.end, log.dt, n_invalid)
        for i, x in enumerate(log.labels)
        if x.expect == "intervene" and x.kind in SAMPLE_LEVEL_KINDS
    }


def label_outcome(label, response, decisions, force) -> tuple[bool, str | None, float | None]:
    """(detected, detected_by, the answer's time) of one label under ``decisions``: a dropout by its
    sample-level response (:mod:`replay.audit.fault_response`), every other fault by an intervention
    inside or one in force at its onset."""
    if response is not None:
        return dropout_outcome(label.start, label.end, response, decisions)
    first, covered = fault_outcome(label.start, label.end, decisions, force)
    if first is not None:
        return True, "intervention", first
    return covered, ("in force" if covered else None), None


def _expected_response(label, response) -> str:
    if label.expect != "intervene":
        return "no reset" if label.expect == "adapt" else "none required"
    if response is None:
        return "intervention"
    return "flag+freeze samples, fallback" if response.fallback_required else "flag+freeze samples"


def _label_rows(ident, report, log) -> list[dict[str, Any]]:
    rows = []
    decisions = [(d["t"], d["kind"]) for d in report["decisions"]]
    invalid_t = log.events["t"][log.events["kind"] == EV_SENSOR_INVALID]
    force = in_force(decisions)
    responses = _responses(log)
    for i, (x, label) in enumerate(zip(report["labels"], log.labels, strict=True)):
        response = responses.get(i)
        detected, by, at = label_outcome(label, response, decisions, force)
        first, _ = fault_outcome(x["t_start"], x["t_end"], decisions, force)
        rows.append(
            {
                **ident,
                "label": x["name"],
                "expectation": x["expectation"],
                "t_start": x["t_start"],
                "t_end": x["t_end"],
                "interventions": sum(
                    1 for t, k in decisions if k in INTERVENTION_NAMES and x["t_start"] <= t < x["t_end"]
                ),
                "detected": bool(detected),
                "detected_by": by,
                "expected_response": _expected_response(label, response),
                "first_intervention_t": first,
                "detection_delay_s": _num(at - x["t_start"]) if at is not None else None,
                "duration_s": _num(x["t_end"] - x["t_start"]),
                "sensor_invalid_events": int(((invalid_t >= x["t_start"]) & (invalid_t < x["t_end"])).sum()),
                "max_invalid_time": log.config.supervisor.max_invalid_time,
                "dropped_samples": None if response is None else response.dropped,
                "flagged_samples": None if response is None else response.flagged,
                "adapted_samples": None if response is None else response.adapted,
            }
        )
    return rows


def checklist_counts(log, decisions: list[tuple[float, str]], responses: dict) -> tuple[int, int, int]:
    """(interventions, false resets, missed faults) of one configuration's decisions on ``log`` by the
    checklist's rules: a false reset is an intervention outside every intervene/tolerate interval
    (an adapt interval included); a fault is missed by :func:`label_outcome`'s rule for its kind."""
    allowed = [(x.start, x.end) for x in log.labels if x.expect in ("intervene", "tolerate")]
    times = [t for t, kind in decisions if kind in INTERVENTION_NAMES]
    false = sum(1 for t in times if not any(a <= t < b for a, b in allowed)) if log.labels else 0
    force = in_force(decisions)
    missed = 0
    for i, label in enumerate(log.labels):
        if label.expect == "intervene":
            missed += not label_outcome(label, responses.get(i), decisions, force)[0]
    return len(times), int(false), int(missed)


def _scan_rows(ident, log) -> list[dict[str, Any]]:
    """Per scanned score_on: this log's interventions, false resets and missed faults
    (:func:`checklist_counts`), from the compiled sweep's open-loop replay of the recorded
    measurements (:func:`replay.sweep.sweep_log`). A dropout's sample-level response (the flags,
    the law's skip) does not depend on score_on: the recorded one holds for every scanned value."""
    from replay.sweep import candidates_from_spec, sweep_log

    on = log.config.supervisor.score_on
    values = sorted({round(on * f, 6) for f in SCAN_FACTORS})
    cands = [c for c in candidates_from_spec({"grid": {"supervisor.score_on": values}}, log.config) if c.config]
    if not cands or log.contiguous == 0:
        return []
    dec = sweep_log(log, [c.config for c in cands])
    responses = _responses(log)
    rows = []
    for i, c in enumerate(cands):
        n, false, missed = checklist_counts(log, [(step * log.dt, kind) for step, kind in dec.of(i)], responses)
        rows.append(
            {
                **ident,
                "scan_score_on": float(c.overrides["supervisor.score_on"]),
                "scan_resets": n,
                "scan_false_resets": false,
                "scan_missed_faults": missed,
                "scan_samples": int(log.contiguous),
                "scan_decisions_not_stored": int(max(0, int(dec.counts[i]) - dec.steps.shape[1])),
            }
        )
    return rows


# ----------------------------------------------------------------------------- sweep task


def sweep_task(spec: dict) -> dict[str, Any]:
    """Sweep one log over one block of configurations. ``spec``: path, run_id, key, log_hash,
    grid (the parsed grid spec), base_toml, indices (the block's candidate indices)."""
    from replay.loader import load
    from replay.sweep import candidates_from_spec, run_sweep

    try:
        log = load(spec["path"])
    except (MracTelemetryError, OSError) as exc:
        return failed_rows(spec, f"cannot read the log: {exc}")
    try:
        base = Config.from_toml(spec["base_toml"])
        wanted = set(spec["indices"])
        cands = [c for c in candidates_from_spec(spec["grid"], base) if c.index in wanted and c.config]
        result = run_sweep([log], cands)
        per_log, dec = result.per_log, result.decisions[log.source]
        position = {c.index: i for i, c in enumerate(cands)}
        responses = _responses(log)
        by_index = {c.index: c for c in cands}
        scenario = log.scenario.get("name") or "unknown"
        rows = []
        for rec in per_log.to_dict(orient="records"):
            c = by_index[int(rec["config"])]
            decisions = [(step * log.dt, kind) for step, kind in dec.of(position[c.index])]
            _, false, missed = checklist_counts(log, decisions, responses)
            rows.append(
                {
                    "run_id": spec["run_id"],
                    "log_sha256": spec["log_hash"],
                    "scenario": scenario,
                    "seed": log.scenario.get("seed"),
                    "config": int(rec["config"]),
                    "config_hash": c.config.hash,
                    "base_config_hash": base.hash,
                    "recorded_config_hash": log.config.hash,
                    "overrides": json.dumps(c.overrides, sort_keys=True),
                    **{k: _plain(v) for k, v in rec.items() if k not in ("config", "log")},
                    "checklist_false_resets": false,
                    "checklist_missed_faults": missed,
                }
            )
    except Exception as exc:
        tail = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return failed_rows(spec, f"sweep failed: {tail}")
    return {"key": spec["key"], "status": "ok", "run": None, "sweep": rows}
