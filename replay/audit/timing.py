"""The audit's timing section for rig logs: the loop's measured cycle times and their overruns.

A rig recording (``StepController(record_to=...)``) holds, per sample, the caller's measured
cycle time ``elapsed`` and the overrun flag it set (elapsed > monitor.overrun_budget * dt).
This section reports their distribution, the runs of overrunning cycles, and which decisions
had an overrun inside their evidence window (the persistence window plus the pre-window, the
samples the decision's score was built from), so a reader can tell a decision taken on
late measurements. A simulated log has no measured cycle time: the section is absent.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

HISTOGRAM_BINS = 20  # between 0 and twice the overrun budget; longer cycles are counted in "above"
OVERRUN_RUNS_LISTED = 50


def timing_section(
    samples: np.ndarray, dt: float, budget: float, decisions: list[dict[str, Any]], evidence_steps: int
) -> dict[str, Any]:
    """The timing section of a rig log (``budget``: overrun_budget * dt, s; ``evidence_steps``: N_p + pre-window)."""
    elapsed = np.asarray(samples["elapsed"], np.float64)
    steps = np.asarray(samples["step"], np.int64)
    measured = np.isfinite(elapsed)
    values = elapsed[measured]
    edges = np.linspace(0.0, 2.0 * budget, HISTOGRAM_BINS + 1)
    counts, _ = np.histogram(np.clip(values, 0.0, None), bins=edges)  # the last bin holds its right edge
    above = int((values > edges[-1]).sum())
    overrun = np.asarray(samples["overrun"], bool)
    runs = _runs(steps, overrun)
    return {
        "period_s": num(dt),
        "budget_s": num(budget),
        "samples_measured": int(measured.sum()),
        "elapsed_s": _stats(values),
        "deviation_from_period_s": {
            "max_abs": num(float(np.abs(values - dt).max())) if len(values) else None,
            "p99_abs": num(float(np.percentile(np.abs(values - dt), 99))) if len(values) else None,
        },
        "histogram": {"edges_s": [num(e) for e in edges], "counts": [int(c) for c in counts], "above": above},
        "overruns": {
            "count": int(overrun.sum()),
            "fraction": num(float(overrun.mean())) if len(overrun) else None,
            "runs": len(runs),
            "listed": [_run_dict(samples, a, b, dt) for a, b in runs[:OVERRUN_RUNS_LISTED]],
        },
        "decisions_with_overrun": _decisions_with_overrun(steps, overrun, elapsed, decisions, evidence_steps),
    }


def num(v) -> float | None:
    """A JSON number: None for NaN or inf (the report holds no non-finite value)."""
    return float(v) if v is not None and math.isfinite(v) else None


def _stats(values: np.ndarray) -> dict[str, float | None]:
    if not len(values):
        return {"min": None, "p50": None, "p99": None, "max": None, "mean": None}
    return {
        "min": num(float(values.min())),
        "p50": num(float(np.percentile(values, 50))),
        "p99": num(float(np.percentile(values, 99))),
        "max": num(float(values.max())),
        "mean": num(float(values.mean())),
    }


def _runs(steps: np.ndarray, flag: np.ndarray) -> list[tuple[int, int]]:
    """(first row, last row) of every run of consecutive flagged samples (consecutive steps)."""
    rows = np.flatnonzero(flag)
    if not len(rows):
        return []
    breaks = np.flatnonzero((np.diff(rows) != 1) | (np.diff(steps[rows]) != 1)) + 1
    starts = np.r_[0, breaks]
    ends = np.r_[breaks - 1, len(rows) - 1]
    return [(int(rows[a]), int(rows[b])) for a, b in zip(starts, ends, strict=True)]


def _run_dict(samples: np.ndarray, a: int, b: int, dt: float) -> dict[str, Any]:
    first, last = int(samples["step"][a]), int(samples["step"][b])
    return {
        "step_start": first,
        "step_end": last,
        "t_start": num(first * dt),
        "t_end": num(last * dt),
        "max_elapsed_s": num(float(np.nanmax(samples["elapsed"][a : b + 1]))),
    }


def _decisions_with_overrun(steps, overrun, elapsed, decisions, evidence_steps: int) -> list[dict[str, Any]]:
    out = []
    flagged = steps[overrun]
    for d in decisions:
        step = int(d["step"])
        first = step - evidence_steps
        inside = flagged[(flagged >= first) & (flagged <= step)]
        if not len(inside):
            continue
        rows = (steps >= first) & (steps <= step)
        out.append(
            {
                "index": int(d["index"]),
                "step": step,
                "t": d["t"],
                "kind": d["kind"],
                "evidence_steps": [max(first, 0), step],
                "overruns": int(len(inside)),
                "first_overrun_step": int(inside[0]),
                "max_elapsed_s": num(float(np.nanmax(elapsed[rows]))),
            }
        )
    return out
