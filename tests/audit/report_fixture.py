"""A report dict shaped exactly like AUDIT_CONTRACT.md, built from a real log, for the renderer tests.

The renderers are pure functions of the report dict; these tests need a realistic dict whether
or not the analysis (``replay.audit.analysis.audit``) is importable. When it is, :func:`report`
returns its output; otherwise :func:`contract_report` builds one from the log's own samples and
events (recorded values only: no margins are computed here, they are left null, as the
contract allows, and the checks list says so).
"""

from __future__ import annotations

import copy
import functools
import math
from pathlib import Path

import numpy as np
from support import ROOT

SATURATION = ROOT / "sample_logs" / "saturation" / "run.mcap"
SEED = ROOT / "sample_logs" / "seed" / "run.mcap"


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _fl(a):
    return [_f(v) for v in np.asarray(a, dtype=float).ravel()]


def analysis_available() -> bool:
    try:
        from replay.audit.analysis import audit  # noqa: F401
    except ImportError:
        return False
    return True


def report(path: Path = SATURATION) -> dict:
    """The analysis' report when it exists, else the contract-shaped stand-in (a fresh copy each call)."""
    return copy.deepcopy(_report(str(path)))


@functools.lru_cache(maxsize=4)
def _report(path: str) -> dict:
    import replay

    log = replay.load(path)
    if analysis_available():
        from replay.audit.analysis import audit

        return audit(log)
    return contract_report(log)


def _envelope(t, columns: dict[str, np.ndarray], points: int = 2000):
    n = len(t)
    bucket = max(1, math.ceil(n / points))
    edges = np.arange(0, n, bucket)
    series = {}
    for name, col in columns.items():
        col = np.asarray(col, float)
        col = np.where(np.isfinite(col), col, np.nan)
        lo = np.fmin.reduceat(col, edges)
        hi = np.fmax.reduceat(col, edges)
        series[name] = {"min": _fl(lo), "max": _fl(hi)}
    return {"t": _fl(t[edges]), "bucket": int(bucket), "series": series}


def contract_report(log) -> dict:
    """Build the contract's report dict from the log's recorded samples and events."""
    from mrac_telemetry.record_layout import (
        EVENT_KIND_NAMES,
        MODE_NAMES,
        STRATEGY_NAMES,
        reason_names,
    )

    cfg = log.config
    s = log.samples
    p = log.p
    dt = float(log.dt)
    sup = cfg.supervisor
    ad = cfg.adaptation
    lower = np.asarray(ad.lower, float)
    upper = np.asarray(ad.upper, float)
    theta_safe = np.asarray(ad.theta_safe if ad.theta_safe is not None else (lower + upper) / 2, float)
    n_p = int(round(sup.persistence_time / dt))
    n_d = int(round(sup.dwell_time / dt))
    labels = [
        {"name": lab.kind, "expectation": lab.expect, "t_start": float(lab.start), "t_end": float(lab.end)}
        for lab in log.labels
    ]
    thresholds = {"score_on": sup.score_on, "score_off": sup.score_off, "N_p": n_p, "N_d": n_d}
    pre = int(round(cfg.telemetry.pre_window / dt))
    post = int(round(cfg.telemetry.post_window / dt))
    term_names = ("c_error", "c_boundary", "c_rate", "c_saturation", "c_excitation")
    gamma = np.asarray(ad.gamma, float)
    decisions = []
    for ev in log.events:
        kind = EVENT_KIND_NAMES[int(ev["kind"])]
        if kind in ("telemetry_gap", "overrun", "sensor_invalid", "mode_change"):
            continue
        k = int(ev["step"])
        t = float(ev["t"])
        th_b = np.asarray(ev["theta_before"][:p], float)
        th_a = np.asarray(ev["theta_after"][:p], float)
        terms = dict(zip(term_names, _fl(ev["terms"])))
        a_m, b_m = cfg.reference_model.a_m, cfg.reference_model.b_m
        theta_star = np.array([(a_m - s["a_p"][k]) / s["b_p"][k], b_m / s["b_p"][k]])
        err_b = float(np.linalg.norm(th_b - theta_star))
        err_a = float(np.linalg.norm(th_a - theta_star))
        v_b = float(np.sum((th_b - theta_star) ** 2 / gamma))
        v_a = float(np.sum((th_a - theta_star) ** 2 / gamma))
        label = next((lab for lab in labels if lab["t_start"] <= t < lab["t_end"]), None)
        verdict = (
            "false"
            if label is None
            else {"intervene": "justified", "tolerate": "tolerable"}.get(label["expectation"], "premature")
        )
        lo, hi = max(0, k - pre), min(len(s), k + post)
        w = s[lo:hi]
        u_limit = np.asarray(w["u_limit"], float)
        decisions.append(
            {
                "t": t,
                "step": k,
                "kind": kind,
                "reason": f"{kind.replace('_', ' ')}: " + ", ".join(reason_names(int(ev["reason"]))),
                "reason_code": reason_names(int(ev["reason"])),
                "mode_before": MODE_NAMES[int(ev["mode_before"])],
                "mode_after": MODE_NAMES[int(ev["mode_after"])],
                "strategy": STRATEGY_NAMES.get(int(ev["strategy"]), str(int(ev["strategy"]))),
                "thresholds": dict(thresholds),
                "persistence": {"count": int(ev["persistence"]), "N_p": n_p},
                "dwell": {"timer": int(min(ev["dwell"], 2**31 - 1)), "N_d": n_d},
                "score": _f(ev["score"]),
                "terms": terms,
                "dominant_term": max(terms, key=lambda name: terms[name] or 0.0),
                "implementation_monitor": None,
                "theta_before": _fl(th_b),
                "theta_after": _fl(th_a),
                "distance_to_theta_s": {
                    "before": float(np.linalg.norm(th_b - theta_safe)),
                    "after": float(np.linalg.norm(th_a - theta_safe)),
                },
                "distance_to_bounds": {
                    "before": float(np.min(np.minimum(th_b - lower, upper - th_b))),
                    "after": float(np.min(np.minimum(th_a - lower, upper - th_a))),
                },
                "jump": {
                    "theta_star": _fl(theta_star),
                    "theta_star_source": "true plant",
                    "param_error_before": err_b,
                    "param_error_after": err_a,
                    "V_before": v_b,
                    "V_after": v_a,
                    "improved": bool(err_a < err_b) if kind.endswith("reset") else None,
                },
                "bumpless": {
                    "control_jump": _f(abs(ev["u_after"] - ev["u_before"])),
                    "rate_limit": _f(sup.control_rate_limit * dt) if sup.control_rate_limit else None,
                    "within_limit": bool(abs(ev["u_after"] - ev["u_before"]) <= sup.control_rate_limit * dt)
                    if sup.control_rate_limit
                    else None,
                },
                "verdict": verdict,
                "label": label["name"] if label else None,
                "detection_delay_s": (t - label["t_start"]) if label else None,
                "margins": {"score_on": None, "persistence_time": None, "dwell_time": None},
                "trust": "full",
                "trust_reason": None,
                "window": {
                    "t": _fl(w["t"]),
                    "e": _fl(w["e"]),
                    "u_cmd": _fl(w["u_cmd"]),
                    "u_act": _fl(w["u_act"]),
                    "u_limit": _fl(np.where(np.isfinite(u_limit), u_limit, np.nan)),
                    "J": _fl(w["J"]),
                    "theta": [_fl(w["theta"][:, i]) for i in range(p)],
                },
            }
        )
    counts = {
        v: sum(d["verdict"] == v for d in decisions)
        for v in ("justified", "tolerable", "false", "premature", "unlabelled")
    }
    counts["total"] = len(decisions)
    columns = {
        "x": s["x"],
        "x_m": s["x_m"],
        "y": s["y"],
        "e": s["e"],
        "u_cmd": s["u_cmd"],
        "u_act": s["u_act"],
        "u_limit": s["u_limit"],
        "J": s["J"],
        "mode": s["mode"].astype(float),
    }
    for i in range(p):
        columns[f"theta_{i}"] = s["theta"][:, i]
    e = np.asarray(s["e"], float)
    u = np.asarray(s["u_act"], float)
    intervals = []
    outside = np.ones(len(s), bool)
    for lab in labels:
        m = (s["t"] >= lab["t_start"]) & (s["t"] < lab["t_end"])
        outside &= ~m
        intervals.append(
            {
                "name": lab["name"],
                "t_start": lab["t_start"],
                "t_end": lab["t_end"],
                "iae_e": float(np.sum(np.abs(e[m])) * dt),
                "control_effort": float(np.sum(u[m] ** 2) * dt),
            }
        )
    meta = log.metadata or {}
    return {
        "schema_version": 1,
        "tool_version": "0.1.0",
        "generated_at": "2026-12-15T03:30:00+00:00",
        "log": {
            "path": str(log.name),
            "name": Path(str(log.name)).parent.name or Path(str(log.name)).stem,
            "format": log.format,
            "source": "simulated" if log.simulated else "csv",
            "samples": len(s),
            "steps_declared": int(meta.get("steps", len(s))),
            "dt": dt,
            "duration_s": float(len(s) * dt),
            "scenario": meta.get("scenario"),
            "seed": meta.get("seed"),
            "damage": {
                "intact": True,
                "statement": "intact: every declared sample present",
                "lost_samples": 0,
                "notes": [],
            },
        },
        "config": {
            "name": cfg.name,
            "hash": meta.get("config_hash", "0" * 64),
            "changed_keys": {},
            "thresholds": {
                "score_on": sup.score_on,
                "score_off": sup.score_off,
                "persistence_time": sup.persistence_time,
                "dwell_time": sup.dwell_time,
                "N_p": n_p,
                "N_d": n_d,
            },
            "strategy": sup.reset_strategy,
            "theta_safe": _fl(theta_safe),
            "theta_lower": _fl(lower),
            "theta_upper": _fl(upper),
            "control_limit": cfg.plant.control_limit,
            "control_rate_limit": sup.control_rate_limit,
        },
        "labels": labels,
        "gaps": [],
        "decisions": decisions,
        "missed_faults": [],
        "near_misses": [],
        "counts": counts,
        "performance": {
            "intervals": intervals,
            "outside": {
                "iae_e": float(np.sum(np.abs(e[outside])) * dt),
                "control_effort": float(np.sum(u[outside] ** 2) * dt),
            },
        },
        "timeline": _envelope(np.asarray(s["t"], float), columns),
        "parameter_names": ["kx_hat", "kr_hat"][:p] + [f"theta_{i}" for i in range(2, p)],
        "checks": [
            {"name": "decisions", "ran": True, "detail": f"{len(decisions)} decisions from the recorded events"},
            {"name": "margins", "ran": False, "detail": "stand-in report: margins need the analysis"},
        ],
    }


def damaged(rep: dict) -> dict:
    """The report of a log that lost samples: damage stated, a gap in the timeline, one decision's trust reduced."""
    rep = copy.deepcopy(rep)
    t = rep["timeline"]["t"]
    a, b = len(t) // 3, len(t) // 3 + 40
    for series in rep["timeline"]["series"].values():
        for key in ("min", "max"):
            series[key][a:b] = [None] * (b - a)
    lost = (b - a) * rep["timeline"]["bucket"]
    rep["log"]["damage"] = {
        "intact": False,
        "statement": f"damaged: {lost} samples lost between t = {t[a]:.2f} s and {t[b]:.2f} s (truncated chunk)",
        "lost_samples": lost,
        "notes": ["chunk 3 failed its CRC and was skipped"],
    }
    rep["gaps"] = [
        {
            "t_start": t[a],
            "t_end": t[b],
            "step_start": a * rep["timeline"]["bucket"],
            "step_end": b * rep["timeline"]["bucket"],
            "samples_lost": lost,
            "reason": "chunk CRC mismatch",
        }
    ]
    if rep["decisions"]:
        rep["decisions"][0]["trust"] = "reduced"
        rep["decisions"][0]["trust_reason"] = f"evidence window overlaps the gap at t = {t[a]:.2f}-{t[b]:.2f} s"
    rep["missed_faults"] = [
        {
            "label": "sensor_bias",
            "t_start": 70.0,
            "t_end": 80.0,
            "max_J": 0.41,
            "margins": {"score_on": -0.05, "persistence_time": -0.2, "dwell_time": None},
        }
    ]
    rep["near_misses"] = [
        {
            "t_start": 72.0,
            "t_end": 73.5,
            "step_start": 7200,
            "step_end": 7350,
            "max_J": 0.44,
            "fraction_of_score_on": 0.978,
        }
    ]
    return rep


def under_new_config(rep: dict) -> dict:
    """The report with a new config: changed keys and a shadow/resimulate decision diff."""
    rep = copy.deepcopy(rep)
    rep["config"]["changed_keys"] = {"supervisor.score_on": {"recorded": 0.45, "new": 0.6}}
    d = rep["decisions"]
    first = d[0] if d else {"t": 1.0, "step": 100, "kind": "soft_reset"}

    def brief(x, dt=0.0):
        return {"t": x["t"] + dt, "step": x["step"] + int(round(dt / rep["log"]["dt"])), "kind": x["kind"]}

    rep["under_new_config"] = {
        "shadow": {
            "added": [],
            "removed": [brief(first)],
            "shifted": [{"recorded": brief(x), "new": brief(x, 0.37), "dt": 0.37} for x in d[1:2]],
            "first_divergent_step": first["step"],
            "method": "shadow (open loop on the recorded inputs)",
            "notes": ["after the first divergence an open-loop replay is only indicative"],
        },
        "resimulate": {
            "added": [brief(first, 2.5)],
            "removed": [brief(first)],
            "shifted": [],
            "first_divergent_step": first["step"] - 3,
            "method": "resimulate (closed loop, true plant)",
            "notes": [],
        },
    }
    return rep


def real_under_new_config(path: Path, overrides: dict) -> dict | None:
    """The analysis' report of ``path`` under its config with ``overrides`` (None without the analysis)."""
    if not analysis_available():
        return None
    return copy.deepcopy(_real_under(str(path), tuple(sorted(overrides.items()))))


@functools.lru_cache(maxsize=2)
def _real_under(path: str, overrides: tuple) -> dict:
    import replay
    from replay.audit.analysis import audit

    log = replay.load(path)
    return audit(log, log.config.with_overrides(dict(overrides)))


def no_decisions(rep: dict) -> dict:
    """The report of a log in which the supervisor never acted."""
    rep = copy.deepcopy(rep)
    rep["decisions"] = []
    rep["counts"] = {k: 0 for k in rep["counts"]}
    return rep
