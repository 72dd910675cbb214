"""The audit of one recorded run: every decision explained, judged against ground truth, with margins.

:func:`audit` returns the report dict of the audit contract (``docs/audit-schema.md``, validated
by ``replay/audit/schema.json``): plain JSON values, no NaN or inf (null instead). It reads the
log and replays it with the kernel (:mod:`replay.audit.margins`, :mod:`replay.engine`); it never
computes a monitor, a law or a supervisor decision itself. Rendering is elsewhere
(``replay.audit.html``, ``replay.audit.markdown``).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mrac_telemetry import __version__
from mrac_telemetry.config import Config
from mrac_telemetry.kernel.layout import sample_count
from mrac_telemetry.record_layout import (
    EV_DWELL_BLOCKED,
    EV_FALLBACK,
    EV_MODE_CHANGE,
    EV_RECOVER,
    EVENT_KIND_NAMES,
    MODE_NAMES,
    MODE_NORMAL,
    R_DELAY,
    R_IMPLAUSIBLE,
    R_OVERFLOW,
    R_OVERRUN,
    R_SENSOR_INVALID,
    RESET_KINDS,
    STRATEGY_NAMES,
    reason_names,
)
from mrac_telemetry.scenarios import Label
from mrac_telemetry.telemetry.events import describe

from ..run_log import RunLog
from . import margins as mg
from .fault_response import SAMPLE_LEVEL_KINDS, dropout_outcome, dropout_response

SCHEMA_VERSION = 1
INTERVENTION_KINDS = frozenset(RESET_KINDS | {EV_FALLBACK})
DECISION_KINDS = frozenset(INTERVENTION_KINDS | {EV_RECOVER, EV_MODE_CHANGE, EV_DWELL_BLOCKED})
VERDICTS = {"intervene": "justified", "tolerate": "tolerable", "adapt": "premature"}
TERM_KEYS = ("c_error", "c_boundary", "c_rate", "c_saturation", "c_excitation")  # the kernel's term order
IMPLEMENTATION_BITS = {
    R_SENSOR_INVALID: "sensor_invalid",
    R_DELAY: "delay",
    R_IMPLAUSIBLE: "implausible",
    R_OVERRUN: "overrun",
    R_OVERFLOW: "overflow",
}
TIMELINE_POINTS = 2000
WINDOW_POINTS = 401
NEAR_MISS_FRACTION = 0.95
PLOT_DECIMALS = 6  # timeline and window values: enough for any plot, a fraction of the bytes


# ----------------------------------------------------------------------------- JSON values


def num(v) -> float | None:
    """A finite float, or None (JSON has no NaN/inf)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def nums(values) -> list[float | None]:
    return [num(v) for v in np.asarray(values, np.float64).ravel()]


def plot_values(values) -> list[float | None]:
    """A signal for plotting: rounded to PLOT_DECIMALS, non-finite as None."""
    a = np.round(np.asarray(values, np.float64), PLOT_DECIMALS)
    finite = np.isfinite(a)
    out = a.tolist()
    if not finite.all():
        for i in np.flatnonzero(~finite):
            out[i] = None
    return out


# ----------------------------------------------------------------------------- labels and verdicts


def label_at(t: float, labels: Sequence[Label]) -> Label | None:
    """The ground-truth interval in force at t (intervene beats tolerate beats adapt, as in replay.decisions)."""
    inside = [label for label in labels if label.start <= t < label.end]
    for expect in ("intervene", "tolerate", "adapt"):
        for label in inside:
            if label.expect == expect:
                return label
    return None


NOT_JUDGED = "n/a"  # a recovery or a return to NORMAL: not an action on a fault, so not judged against the labels


def verdict_of(t: float, labels: Sequence[Label], intervention: bool = True) -> tuple[str, Label | None]:
    """The ground-truth verdict of a decision at t and the label in force (n/a for a non-intervention)."""
    if not intervention:
        return NOT_JUDGED, label_at(t, labels)
    if not labels:
        return "unlabelled", None
    label = label_at(t, labels)
    return (VERDICTS[label.expect] if label else "false"), label


# ----------------------------------------------------------------------------- the audit


def audit(
    log: RunLog, config: Config | None = None, *, margins: bool = True, global_horizon: int = mg.GLOBAL_HORIZON
) -> dict[str, Any]:
    """The audit report of ``log`` (and, with ``config``, its judgement under that config)."""
    return _Audit(log, config, margins, global_horizon).report()


class _Audit:
    def __init__(self, log: RunLog, config: Config | None, margins: bool, global_horizon: int):
        self.log = log
        self.cfg = log.config
        self.new = config if (config is not None and config.hash != log.config.hash) else None
        self.want_margins = margins
        self.global_horizon = global_horizon
        self.dt = log.dt
        self.p = log.p
        self.s = log.samples
        self.steps = self.s["step"].astype(np.int64)
        self.contiguous = log.contiguous
        self.checks: list[dict[str, Any]] = []
        sup = self.cfg.supervisor
        self.n_p = sample_count(sup.persistence_time, self.dt)
        self.n_d = sample_count(sup.dwell_time, self.dt)
        self.n_pre = int(round(self.cfg.telemetry.pre_window / self.dt))
        self.n_post = int(round(self.cfg.telemetry.post_window / self.dt))
        ev = log.events
        self.decision_index = [i for i in range(len(ev)) if int(ev[i]["kind"]) in DECISION_KINDS]

    # ------------------------------------------------------------------ helpers

    def check(self, name: str, ran: bool, detail: str) -> None:
        self.checks.append({"name": name, "ran": bool(ran), "detail": detail})

    def row(self, step: int) -> int | None:
        """The sample index holding ``step`` (None when that sample is not in the log)."""
        if step < self.contiguous:
            return step
        i = int(np.searchsorted(self.steps, step))
        return i if i < len(self.steps) and self.steps[i] == step else None

    def rows_between(self, first: int, last: int) -> slice:
        a = int(np.searchsorted(self.steps, first, side="left"))
        b = int(np.searchsorted(self.steps, last, side="right"))
        return slice(a, b)

    # ------------------------------------------------------------------ sections

    def report(self) -> dict[str, Any]:
        self.gaps = self.gap_list()
        self.fit = self.identify()
        self.replayed_events = self.csv_replayed_events()
        margins, fault_margins = self.margin_results()
        decisions = [self.decision(i, margins.get(f"decision:{i}")) for i in self.decision_index]
        missed = self.missed_faults(fault_margins)
        report = {
            "schema_version": SCHEMA_VERSION,
            "tool_version": __version__,
            "generated_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "log": self.log_section(),
            "config": self.config_section(),
            "parameter_names": self.parameter_names(),
            "labels": [
                {"name": label.kind, "expectation": label.expect, "t_start": num(label.start), "t_end": num(label.end)}
                for label in self.log.labels
            ],
            "gaps": self.gaps,
            "decisions": decisions,
            "missed_faults": missed,
            "near_misses": self.near_misses(),
            "counts": counts(decisions),
            "performance": self.performance(),
            "timeline": self.timeline(),
        }
        if self.log.is_rig:  # only a rig log measures its cycle times (simulated reports are unchanged)
            report["timing"] = self.timing(decisions)
        if self.new is not None:
            report["under_new_config"] = self.under_new_config()
        self.summary_checks(decisions, missed)
        report["checks"] = self.checks
        return report

    def log_section(self) -> dict[str, Any]:
        log = self.log
        declared = log.scenario.get("steps")
        damage = log.damage
        notes = []
        if self.contiguous < log.steps:
            notes.append(
                f"samples are contiguous up to step {self.contiguous - 1}; replay and margins cover only those"
            )
        for g in self.gaps:
            notes.append(
                f"{g['reason']}: {g['samples_lost']} samples lost, steps {g['step_start']}-{g['step_end']} "
                f"(t = {g['t_start']:.2f}-{g['t_end']:.2f} s)"
            )
        if log.format == "csv":
            notes.append(
                "seed CSV: the fields the file does not hold are reconstructed (replay.seed_csv_reconstruction); "
                "the estimate before each reset comes from the forced kernel replay"
            )
        lost = 0 if damage is None else int(damage.samples_lost or 0)
        if damage is None and not self.gaps:
            statement = "intact: every declared sample and event is present"
            if declared is not None and int(declared) != log.steps:
                statement = f"{log.steps} of {declared} declared samples present"
        elif damage is None:
            statement = f"telemetry gaps: {sum(g['samples_lost'] for g in self.gaps)} samples lost (see gaps)"
        else:
            statement = damage.statement
        return {
            "path": log.source,
            "name": display_name(log),
            "format": log.format,
            "source": "simulated" if log.simulated else ("csv" if log.format == "csv" else "rig"),
            "samples": int(log.steps),
            "steps_declared": None if declared is None else int(declared),
            "dt": num(self.dt),
            "duration_s": num((int(self.steps[-1]) + 1) * self.dt) if log.steps else 0.0,
            "scenario": log.scenario.get("name"),
            "seed": None if log.scenario.get("seed") is None else int(log.scenario["seed"]),
            "damage": {
                "intact": damage is None and not self.gaps,
                "statement": statement,
                "lost_samples": lost + sum(g["samples_lost"] for g in self.gaps if g["reason"] != "damaged"),
                "notes": notes,
            },
        }

    def config_section(self) -> dict[str, Any]:
        cfg = self.cfg
        sup, ad = cfg.supervisor, cfg.adaptation
        changed = {}
        if self.new is not None:
            from ..engine import config_changes

            changed = config_changes(cfg, self.new)
        rate = sup.control_rate_limit if (sup.mode == "hybrid" and sup.bumpless == "rate_limit") else None
        return {
            "name": cfg.name,
            "hash": cfg.hash,
            "changed_keys": changed,
            "new_config": None if self.new is None else {"name": self.new.name, "hash": self.new.hash},
            "supervisor_mode": sup.mode,
            "thresholds": {
                "score_on": sup.score_on,
                "score_off": sup.score_off,
                "persistence_time": sup.persistence_time,
                "dwell_time": sup.dwell_time,
                "N_p": self.n_p,
                "N_d": self.n_d,
            },
            "strategy": sup.reset_strategy,
            "bumpless": sup.bumpless if sup.mode == "hybrid" else "none",
            "theta_safe": list(cfg.theta_safe),
            "theta_lower": list(ad.lower),
            "theta_upper": list(ad.upper),
            "gamma": list(ad.gamma),
            "control_limit": cfg.plant.control_limit,
            "control_rate_limit": rate,
        }

    def parameter_names(self) -> list[str]:
        names = ["kx_hat", "kr_hat", "kb_hat"]
        return [names[i] if i < len(names) else f"theta_{i}" for i in range(self.p)]

    def gap_list(self) -> list[dict[str, Any]]:
        out = []
        for first, count in self.log.gaps:
            first, count = int(first), int(count)
            out.append(
                {
                    "t_start": first * self.dt,
                    "t_end": (first + count) * self.dt,
                    "step_start": first,
                    "step_end": first + count - 1,
                    "samples_lost": count,
                    "reason": "telemetry gap",
                }
            )
        # steps missing between recorded samples that no gap event names (e.g. a lost chunk)
        jumps = np.flatnonzero(np.diff(self.steps) > 1)
        named = {(g["step_start"], g["step_end"]) for g in out}
        for j in jumps:
            a, b = int(self.steps[j]) + 1, int(self.steps[j + 1]) - 1
            if (a, b) not in named:
                out.append(
                    {
                        "t_start": a * self.dt,
                        "t_end": (b + 1) * self.dt,
                        "step_start": a,
                        "step_end": b,
                        "samples_lost": b - a + 1,
                        "reason": "missing samples",
                    }
                )
        declared = self.log.scenario.get("steps")
        if self.log.damage is not None and declared is not None and self.log.steps:
            last = int(self.steps[-1])
            if int(declared) - 1 > last:
                out.append(
                    {
                        "t_start": (last + 1) * self.dt,
                        "t_end": int(declared) * self.dt,
                        "step_start": last + 1,
                        "step_end": int(declared) - 1,
                        "samples_lost": int(declared) - 1 - last,
                        "reason": "damaged",
                    }
                )
        out.sort(key=lambda g: g["step_start"])
        return out

    # ------------------------------------------------------------------ ideal parameters

    def identify(self):
        """The identified plant for logs without the true plant (CSV, rig)."""
        if self.log.simulated:
            return None
        from mrac_telemetry.errors import LogFormatError

        from ..identify import fit_first_order

        try:
            return fit_first_order(self.s[: self.contiguous], self.dt, self.log.source)
        except LogFormatError as exc:
            self.check("plant identification", False, f"no identified plant: {exc}")
            return None

    def theta_star(self, row: int | None) -> tuple[np.ndarray | None, str | None]:
        """θ* = [(a_m - a_p)/b_p, b_m/b_p] of the plant in force (p = 2 only)."""
        if self.p != 2:
            return None, None
        rm = self.cfg.reference_model
        if self.log.simulated and row is not None:
            a_p, b_p = float(self.s["a_p"][row]), float(self.s["b_p"][row])
            source = "true plant"
        elif self.fit is not None:
            a_p, b_p = self.fit.a, self.fit.b
            source = f"identified plant (R²={self.fit.r_squared:.4f})"
        else:
            return None, None
        if not (math.isfinite(a_p) and math.isfinite(b_p)) or b_p == 0:
            return None, None
        return np.array([(rm.a_m - a_p) / b_p, rm.b_m / b_p]), source

    # ------------------------------------------------------------------ CSV: the estimate before each reset

    def csv_replayed_events(self) -> np.ndarray | None:
        if not self.log.forced:
            return None
        from ..runner import replay

        return replay(self.log, self.cfg).events

    # ------------------------------------------------------------------ margins

    def margin_results(self):
        if not self.want_margins:
            self.check("margins", False, "not requested (margins=False)")
            return {}, {}
        search = mg.MarginSearch(self.log, global_horizon=self.global_horizon)
        targets = mg.decision_targets(self.log.events, self.decision_index, self.cfg)
        self.fault_list = self.missed_fault_labels()
        for j, label in enumerate(self.fault_list):
            first = int(math.ceil(label.start / self.dt - 1e-9))
            last = int(math.ceil(label.end / self.dt - 1e-9)) - 1
            targets.append(mg.fault_target(j, first, last))
        results = search.run(targets)
        self.margin_search = search
        dec = {k: v for k, v in results.items() if k.startswith("decision:")}
        faults = {k: v for k, v in results.items() if k.startswith("fault:")}
        return dec, faults

    # ------------------------------------------------------------------ one decision

    def decision(self, index: int, margins: dict | None) -> dict[str, Any]:
        ev = self.log.events[index]
        cfg, p = self.cfg, self.p
        kind = int(ev["kind"])
        step = int(ev["step"])
        t = float(ev["t"])
        row = self.row(step)
        bits = int(ev["reason"])
        terms = np.array(ev["terms"], np.float64)
        if not np.isfinite(terms).all() and row is not None:  # CSV events hold no terms: the samples' (forced replay)
            terms = np.array([self.s[k][row] for k in TERM_KEYS], np.float64)
        term_dict = {k: num(v) for k, v in zip(TERM_KEYS, terms)}
        finite_terms = {k: v for k, v in term_dict.items() if v is not None}
        dominant = max(finite_terms, key=finite_terms.get) if finite_terms else None
        before = np.array(ev["theta_before"][:p], np.float64)
        after = np.array(ev["theta_after"][:p], np.float64)
        if not np.isfinite(before).all() and self.replayed_events is not None:
            same = self.replayed_events[(self.replayed_events["step"] == step) & (self.replayed_events["kind"] == kind)]
            if len(same):
                before = np.array(same[0]["theta_before"][:p], np.float64)
        safe = np.array(cfg.theta_safe, np.float64)
        lower, upper = np.array(cfg.adaptation.lower), np.array(cfg.adaptation.upper)
        verdict, label = verdict_of(t, self.log.labels, kind in INTERVENTION_KINDS)
        impl = [name for bit, name in IMPLEMENTATION_BITS.items() if bits & bit]
        persistence = int(ev["persistence"])
        dwell = int(ev["dwell"])
        return {
            "index": index,
            "t": t,
            "step": step,
            "kind": EVENT_KIND_NAMES.get(kind, str(kind)),
            "intervention": kind in INTERVENTION_KINDS,
            "reason": describe(ev, cfg),
            "reason_code": reason_names(bits),
            "mode_before": MODE_NAMES.get(int(ev["mode_before"]), str(int(ev["mode_before"]))),
            "mode_after": MODE_NAMES.get(int(ev["mode_after"]), str(int(ev["mode_after"]))),
            "strategy": STRATEGY_NAMES.get(int(ev["strategy"]), cfg.supervisor.reset_strategy),
            "thresholds": {
                "score_on": cfg.supervisor.score_on,
                "score_off": cfg.supervisor.score_off,
                "N_p": self.n_p,
                "N_d": self.n_d,
            },
            "persistence": {"count": persistence if persistence >= 0 else None, "N_p": self.n_p},
            "dwell": {"timer": dwell if dwell >= 0 else None, "N_d": self.n_d},
            "score": num(ev["score"]),
            "terms": term_dict,
            "dominant_term": dominant,
            "implementation_monitor": "+".join(impl) if impl else None,
            "theta_before": nums(before),
            "theta_after": nums(after),
            "distance_to_theta_s": {"before": _norm(before - safe), "after": _norm(after - safe)},
            "distance_to_bounds": {
                "before": _bound_distance(before, lower, upper),
                "after": _bound_distance(after, lower, upper),
            },
            "jump": self.jump(row, before, after),
            "bumpless": self.bumpless(ev, row),
            "verdict": verdict,
            "label": None if label is None else label.kind,
            "detection_delay_s": None if label is None or verdict == NOT_JUDGED else num(t - label.start),
            "margins": {k: (None if margins is None else margins[k].change) for k in mg.MARGIN_KEYS},
            "margin_search": None if margins is None else {k: margins[k].to_dict() for k in mg.MARGIN_KEYS},
            **self.trust(step, index),
            "window": self.window(step),
        }

    def jump(self, row, before, after) -> dict[str, Any]:
        star, source = self.theta_star(row)
        if star is None or not (np.isfinite(before).all() and np.isfinite(after).all()):
            return {
                "theta_star": None if star is None else nums(star),
                "theta_star_source": source,
                "param_error_before": None,
                "param_error_after": None,
                "V_before": None,
                "V_after": None,
                "improved": None,
            }
        gamma_inv = 1.0 / np.array(self.cfg.adaptation.gamma, np.float64)
        eb, ea = before - star, after - star
        vb, va = float(eb @ (gamma_inv * eb)), float(ea @ (gamma_inv * ea))
        return {
            "theta_star": nums(star),
            "theta_star_source": source,
            "param_error_before": _norm(eb),
            "param_error_after": _norm(ea),
            "V_before": num(vb),
            "V_after": num(va),
            "improved": bool(va < vb),
        }

    def bumpless(self, ev, row) -> dict[str, Any]:
        sup = self.cfg.supervisor
        mode = sup.bumpless if sup.mode == "hybrid" else "none"
        jump = None
        if row is not None and row > 0 and self.steps[row - 1] == self.steps[row] - 1:
            jump = num(abs(float(self.s["u_act"][row]) - float(self.s["u_act"][row - 1])))
        limit = sup.control_rate_limit * self.dt if mode == "rate_limit" else None
        within = None if (limit is None or jump is None) else bool(jump <= limit * (1 + 1e-9))
        return {
            "mode": mode,
            "control_jump": jump,
            "controller_jump": num(abs(float(ev["u_after"]) - float(ev["u_before"]))),
            "rate_limit": limit,
            "within_limit": within,
        }

    def trust(self, step: int, index: int) -> dict[str, Any]:
        """Reduced when the evidence window (persistence window + pre-window) meets a gap or damage."""
        first = step - self.n_p - self.n_pre
        reasons = []
        for g in self.gaps:
            if g["step_start"] <= step and g["step_end"] >= first:
                reasons.append(
                    f"the evidence window (steps {max(first, 0)}-{step}) overlaps a {g['reason']} "
                    f"(steps {g['step_start']}-{g['step_end']}, t = {g['t_start']:.2f}-{g['t_end']:.2f} s)"
                )
        if self.row(step) is None:
            reasons.append("the decision's own sample is not in the log")
        window = self.log.windows[index] if index < len(self.log.windows) else None
        if window is not None and window[2]:
            reasons.append("the recorded event window is cut short")
        return {"trust": "reduced" if reasons else "full", "trust_reason": "; ".join(reasons) if reasons else None}

    def timing(self, decisions) -> dict[str, Any]:
        """The rig's cycle times, overruns, and the decisions with an overrun in their evidence window."""
        from .timing import timing_section

        budget = self.cfg.monitor.overrun_budget * self.dt
        section = timing_section(self.s, self.dt, budget, decisions, self.n_p + self.n_pre)
        hit = section["decisions_with_overrun"]
        self.check(
            "timing",
            section["samples_measured"] > 0,
            f"{section['samples_measured']} measured cycle times, {section['overruns']['count']} overruns "
            f"(elapsed > {budget:.6g} s); {len(hit)} decision(s) with an overrun in their evidence window"
            if section["samples_measured"]
            else "the rig log's samples carry no measured elapsed",
        )
        return section

    def window(self, step: int) -> dict[str, Any]:
        sl = self.rows_between(step - self.n_pre, step + self.n_post)
        idx = np.arange(sl.start, sl.stop)
        stride = max(1, -(-len(idx) // WINDOW_POINTS))
        if stride > 1:  # keep the decision's own sample
            anchor = int(np.searchsorted(self.steps[idx], step))
            idx = idx[(np.arange(len(idx)) - anchor) % stride == 0]
        s = self.s[idx]
        return {
            "stride": stride,
            "t": plot_values(s["t"]),
            "e": plot_values(s["e"]),
            "u_cmd": plot_values(s["u_cmd"]),
            "u_act": plot_values(s["u_act"]),
            "u_limit": plot_values(np.minimum(s["u_limit"], self.cfg.plant.control_limit)),
            "J": plot_values(s["J"]),
            "theta": [plot_values(s["theta"][:, i]) for i in range(self.p)],
        }

    # ------------------------------------------------------------------ faults

    def intervention_times(self) -> np.ndarray:
        ev = self.log.events
        return ev["t"][np.isin(ev["kind"], list(INTERVENTION_KINDS))]

    def missed_fault_labels(self) -> list[Label]:
        """The intervene labels the run did not answer: no intervention inside, or for a dropout its
        sample-level response (:mod:`replay.audit.fault_response`) not given."""
        times = self.intervention_times()
        ev = self.log.events
        decisions = [(float(t), EVENT_KIND_NAMES.get(int(k), str(k))) for t, k in zip(ev["t"], ev["kind"])]
        n_invalid = max(1, sample_count(self.cfg.supervisor.max_invalid_time, self.dt))
        out = []
        for label in self.log.labels:
            if label.expect != "intervene":
                continue
            if label.kind in SAMPLE_LEVEL_KINDS:
                response = dropout_response(self.log.samples, label.start, label.end, self.dt, n_invalid)
                if not dropout_outcome(label.start, label.end, response, decisions)[0]:
                    out.append(label)
            elif not ((times >= label.start) & (times < label.end)).any():
                out.append(label)
        return out

    def missed_faults(self, fault_margins: dict) -> list[dict[str, Any]]:
        labels = getattr(self, "fault_list", None)
        if labels is None:
            labels = self.missed_fault_labels()
        out = []
        for j, label in enumerate(labels):
            sl = self.rows_between(
                int(math.ceil(label.start / self.dt - 1e-9)), int(math.ceil(label.end / self.dt - 1e-9)) - 1
            )
            J = self.s["J"][sl]
            m = fault_margins.get(f"fault:{j}")
            out.append(
                {
                    "label": label.kind,
                    "t_start": label.start,
                    "t_end": label.end,
                    "max_J": num(np.nanmax(J)) if len(J) and np.isfinite(J).any() else None,
                    "margins": {k: (None if m is None else m[k].change) for k in mg.MARGIN_KEYS},
                    "margin_search": None if m is None else {k: m[k].to_dict() for k in mg.MARGIN_KEYS},
                }
            )
        return out

    def near_misses(self) -> list[dict[str, Any]]:
        """Runs of J > 95 % of J_on in NORMAL mode lasting >= T_p/2 with no decision inside."""
        on = self.cfg.supervisor.score_on
        J = self.s["J"]
        high = (J > NEAR_MISS_FRACTION * on) & (self.s["mode"] == MODE_NORMAL)
        high &= np.concatenate(([True], np.diff(self.steps) == 1))  # a run does not bridge a gap
        min_len = max(1, int(math.ceil(0.5 * self.cfg.supervisor.persistence_time / self.dt - 1e-9)))
        ev = self.log.events
        dec_steps = np.sort(ev["step"][np.isin(ev["kind"], list(DECISION_KINDS))])
        out = []
        edges = np.diff(np.concatenate(([0], high.astype(np.int8), [0])))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        for a, b in zip(starts, ends):  # rows a..b-1
            if b - a < min_len:
                continue
            s0, s1 = int(self.steps[a]), int(self.steps[b - 1])
            i = int(np.searchsorted(dec_steps, s0))
            if i < len(dec_steps) and dec_steps[i] <= s1:
                continue
            peak = float(np.nanmax(J[a:b]))
            out.append(
                {
                    "t_start": s0 * self.dt,
                    "t_end": (s1 + 1) * self.dt,
                    "step_start": s0,
                    "step_end": s1,
                    "max_J": num(peak),
                    "fraction_of_score_on": num(peak / on),
                }
            )
        return out

    # ------------------------------------------------------------------ run-level

    def performance(self) -> dict[str, Any]:
        """IAE of e and control effort per label interval and outside every label (prefix sums:
        one pass over the samples however many labels)."""
        dt = self.dt
        e = np.nan_to_num(np.abs(np.asarray(self.s["e"], np.float64)), nan=0.0, posinf=0.0)
        u = np.asarray(self.s["u_act"], np.float64)
        u2 = np.nan_to_num(u * u, nan=0.0, posinf=0.0)
        ce = np.concatenate(([0.0], np.cumsum(e)))
        cu = np.concatenate(([0.0], np.cumsum(u2)))
        inside_any = np.zeros(len(e), bool)
        intervals = []
        for label in self.log.labels:
            a = int(np.searchsorted(self.steps, math.ceil(label.start / dt - 1e-9)))
            b = int(np.searchsorted(self.steps, math.ceil(label.end / dt - 1e-9)))
            inside_any[a:b] = True
            intervals.append(
                {
                    "name": label.kind,
                    "t_start": label.start,
                    "t_end": label.end,
                    "iae_e": num((ce[b] - ce[a]) * dt),
                    "control_effort": num((cu[b] - cu[a]) * dt),
                }
            )
        out = ~inside_any
        return {
            "intervals": intervals,
            "outside": {"iae_e": num(float(e[out].sum()) * dt), "control_effort": num(float(u2[out].sum()) * dt)},
            "definitions": {
                "iae_e": "sum of |e| dt over the recorded samples",
                "control_effort": "sum of u_act^2 dt over the recorded samples",
            },
        }

    def timeline(self) -> dict[str, Any]:
        n = self.log.steps
        bucket = max(1, -(-n // TIMELINE_POINTS))
        starts = np.arange(0, n, bucket)
        s = self.s
        series_src = {
            "x": s["x"],
            "x_m": s["x_m"],
            "y": s["y"],
            "e": s["e"],
            "u_cmd": s["u_cmd"],
            "u_act": s["u_act"],
            "u_limit": np.minimum(s["u_limit"], self.cfg.plant.control_limit),
            "J": s["J"],
            **{f"theta_{i}": s["theta"][:, i] for i in range(self.p)},
            "mode": s["mode"].astype(np.float64),
        }
        series = {}
        for name, col in series_src.items():
            col = np.ascontiguousarray(col, np.float64)
            if n:
                lo, hi = np.fmin.reduceat(col, starts), np.fmax.reduceat(col, starts)  # NaN-ignoring
            else:
                lo = hi = np.zeros(0)
            series[name] = {"min": plot_values(lo), "max": plot_values(hi)}
        return {"t": plot_values(self.steps[starts] * self.dt), "bucket": bucket, "series": series}

    def under_new_config(self) -> dict[str, Any]:
        from ..engine import resimulate, shadow

        out = {}
        for name, fn in (("shadow", shadow), ("resimulate", resimulate)):
            rep = fn(self.log, self.new)
            d = rep.diff
            out[name] = {
                "added": [self.diff_decision(x) for x in d.added],
                "removed": [self.diff_decision(x) for x in d.removed],
                "shifted": [
                    {"recorded": self.diff_decision(x.recorded), "new": self.diff_decision(x.new), "dt": x.dt}
                    for x in d.shifted
                ],
                "unchanged": [self.diff_decision(x) for x in d.unchanged],
                "first_divergent_step": d.first_divergence,
                "first_divergent_t": num(d.first_divergence_t),
                "method": rep.method,
                "notes": list(rep.notes),
                "counts": counts(
                    [
                        {"verdict": verdict_of(x.t, self.log.labels)[0], "intervention": True}
                        for x in rep.new_decisions
                        if x.kind in _INTERVENTION_NAMES
                    ]
                ),
            }
        return out

    def diff_decision(self, d) -> dict[str, Any]:
        verdict, label = verdict_of(d.t, self.log.labels, d.kind in _INTERVENTION_NAMES)
        return {
            "t": d.t,
            "step": d.step,
            "kind": d.kind,
            "reason_code": list(d.reasons),
            "score": d.score,
            "verdict": verdict,
            "label": None if label is None else label.kind,
        }

    def summary_checks(self, decisions, missed) -> None:
        log = self.log
        self.check(
            "ground truth",
            bool(log.labels),
            f"{len(log.labels)} labelled interval(s)"
            if log.labels
            else "the log has no ground-truth labels: every verdict is 'unlabelled'",
        )
        star_sources = {d["jump"]["theta_star_source"] for d in decisions if d["jump"]["theta_star_source"]}
        if self.p != 2:
            self.check("jump analysis", False, f"θ* is defined for the 2-parameter regressor only (p = {self.p})")
        elif decisions:
            self.check(
                "jump analysis",
                bool(star_sources),
                "θ* from " + ", ".join(sorted(star_sources)) if star_sources else "no θ* available",
            )
        if self.want_margins:
            search = self.margin_search
            statuses: dict[str, int] = {}
            bases: dict[str, int] = {}
            for d in decisions + missed:
                for m in (d["margin_search"] or {}).values():
                    statuses[m["status"]] = statuses.get(m["status"], 0) + 1
                    bases[m["basis"]] = bases.get(m["basis"], 0) + 1
            csv_note = (
                "; a seed CSV is replayed free-running here (replay shadow forces the file's estimate "
                "while decisions agree), checked by the recorded config's replay reproducing each decision"
                if log.forced
                else ""
            )
            self.check(
                "margins",
                True,
                f"{search.evaluations} kernel replays over the recorded inputs ({log.contiguous} replayable samples); "
                f"results by status {dict(sorted(statuses.items()))}, by basis {dict(sorted(bases.items()))}"
                + csv_note,
            )
            unreproduced = [
                d
                for d in decisions
                if d["margin_search"] and any(m["status"] == "not_reproduced" for m in d["margin_search"].values())
            ]
            beyond = sum(
                1
                for d in decisions
                if d["margin_search"] and any(m["status"] == "not_replayable" for m in d["margin_search"].values())
            )
            self.check(
                "replay reproduces the recorded decisions",
                not unreproduced,
                (
                    "every replayable recorded decision recurs in its window in the replay with the recorded config"
                    + (f"; {beyond} decision(s) lie beyond the replayable samples (margins null)" if beyond else "")
                )
                if not unreproduced
                else f"{len(unreproduced)} decision(s) not reproduced by the replay: their margins are null",
            )
        self.outcome_checks(decisions, missed)

    def outcome_checks(self, decisions, missed) -> None:
        """The checks that state what the audit found: decisions, missed faults, trust, new config."""
        log = self.log
        self.check(
            "decisions",
            True,
            f"{len(decisions)} decision(s), {sum(1 for d in decisions if d['intervention'])} intervention(s)"
            if decisions
            else "the log holds no supervisor decision",
        )
        self.check(
            "missed faults",
            bool(log.labels),
            f"{len(missed)} intervene interval(s) without an intervention"
            if log.labels
            else "no ground truth: missed faults cannot be known",
        )
        reduced = sum(1 for d in decisions if d["trust"] == "reduced")
        self.check("trust", True, f"{reduced} decision(s) with reduced trust (evidence window meets a gap or damage)")
        self.check(
            "under new config",
            self.new is not None,
            "shadow and resimulate diffs against the recording"
            if self.new is not None
            else "no new config given (--config/--set)",
        )


VOLATILE = ("generated_at", "tool_version", "log.path")


def redacted(report: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``report`` with its volatile fields (wall-clock time, version, paths) replaced by
    "<redacted>": what golden files hold and compare."""
    import copy

    out = copy.deepcopy(report)
    for dotted in VOLATILE:
        *parents, leaf = dotted.split(".")
        node = out
        for key in parents:
            node = node[key]
        node[leaf] = "<redacted>"
    return out


def display_name(log: RunLog) -> str:
    """A run folder's name for its run.mcap / run.rrd, else the log's file name."""
    from pathlib import Path

    path = Path(log.source)
    if log.format in ("mcap", "rrd") and path.stem == "run" and path.parent.name:
        return path.parent.name
    return log.name


_INTERVENTION_NAMES = frozenset(EVENT_KIND_NAMES[k] for k in INTERVENTION_KINDS)


def counts(decisions) -> dict[str, int]:
    """Interventions by verdict (recoveries, returns to NORMAL and withheld resets are not counted)."""
    out = {v: 0 for v in ("justified", "tolerable", "false", "premature", "unlabelled")}
    for d in decisions:
        if d.get("intervention", True):
            out[d["verdict"]] += 1
    out["total"] = sum(out.values())
    return out


def _norm(v) -> float | None:
    v = np.asarray(v, np.float64)
    return num(np.sqrt(v @ v)) if np.isfinite(v).all() else None


def _bound_distance(theta, lower, upper) -> float | None:
    """Distance to the nearest bound of the box (negative outside it)."""
    if not np.isfinite(theta).all():
        return None
    return num(np.min(np.minimum(theta - lower, upper - theta)))
