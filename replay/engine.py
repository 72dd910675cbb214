"""verify, shadow and resimulate: the kernel re-run over a recorded log.

* :func:`verify` -- the recorded config over the recorded signals. The project's own logs
  must reproduce every monitor signal and every decision bit for bit (first divergent step
  and signal otherwise); a seed CSV must reproduce its score to 1e-9 and its reset steps
  (a forced replay: the file lacks the controller state, see :mod:`replay.seed_csv_reconstruction`).
* :func:`shadow` -- open loop: the recorded y and r drive the controller, the supervisor
  decides with a new config; the recorded trajectory is unchanged. With the recorded
  config it is :func:`verify`'s replay.
* :func:`resimulate` -- closed loop: a simulated log's recorded exogenous inputs and plant
  schedule re-drive plant and controller under a new config; a log without them (CSV,
  rig) is resimulated on an identified first-order plant, labelled model-based.
"""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import MracTelemetryError
from mrac_telemetry.kernel.layout import sample_count
from mrac_telemetry.loop import simulate
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, RESET_KINDS
from mrac_telemetry.scenarios import EXPECTATION_MEANINGS

from . import decisions as dec
from .block_compare import first_differing_row
from .identify import PlantFit, fit_first_order, model_scenario
from .journal import Bridge, bridge, journal_shortfall
from .run_log import PADDING_FIELDS, SIMULATION_FIELDS, RunLog
from .runner import ReplayOutput, replay

CSV_SCORE_TOLERANCE = 1e-9  # the score's (monitor_score) tolerance; every column's: replay.seed_csv_check
#: A model-based resimulation recomputes the plant from the fit and its one-step residuals, which
#: reproduces the recorded y only to rounding (a few ulp); a difference above this is a divergence.
MODEL_TRAJECTORY_TOLERANCE = 1e-9
MODEL_TRAJECTORY_FIELDS = ("y", "u_act", "theta", "J")
OPEN_LOOP_NOTE = (
    "open-loop replay: the recorded measurements drive the controller; after the first "
    "divergent decision the recorded plant no longer answers the replayed controller, so "
    "everything after it is only indicative (use resimulate for a closed-loop counterfactual)"
)

# fields the controller writes (its inputs are copied, its outputs recomputed)
CONTROLLER_FIELDS = tuple(
    n
    for n in (
        "step",
        "t",
        "r",
        "x_m",
        "y",
        "u_cmd",
        "u_act",
        "e",
        "phi",
        "theta",
        "theta_dot",
        "E",
        "R",
        "B",
        "lambda_min",
        "S",
        "c_error",
        "c_boundary",
        "c_rate",
        "c_saturation",
        "c_excitation",
        "J",
        "cov_trace",
        "mode",
        "persistence",
        "dwell",
        "reason",
        "events",
        "frozen",
        "alarm",
        "dead_zone",
        "projection",
        "sensor_invalid",
        "overrun",
        "override",
        "u_limit",
        "age",
    )
)


def compared_fields(fields: tuple[str, ...], recorded: Config, config: Config) -> tuple[str, ...]:
    """``fields`` less the samples' ``dwell`` when the two configs' dwell times differ in steps.

    A sample's dwell is the dwell steps still blocking a reset, N_d minus the steps since the
    last one: under another N_d the same trajectory records another count, which is no
    divergence of the loop (the decisions a new dwell time changes are compared as decisions).
    """
    if sample_count(recorded.supervisor.dwell_time, recorded.dt) == sample_count(
        config.supervisor.dwell_time, config.dt
    ):
        return fields
    return tuple(f for f in fields if f != "dwell")


# ----------------------------------------------------------------------------- comparison


@attrs.frozen
class Divergence:
    """The first sample (and signal) where two runs differ."""

    step: int
    t: float
    signal: str
    recorded: Any
    replayed: Any

    def to_dict(self) -> dict[str, Any]:
        return attrs.asdict(self)

    def text(self) -> str:
        return (
            f"first divergence at step {self.step} (t = {self.t:.2f} s) in {self.signal}: "
            f"recorded {self.recorded!r}, replayed {self.replayed!r}"
        )


def _as_python(v):
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    return v


def _field_mismatch(a: np.ndarray, b: np.ndarray, tolerance: float | None = None) -> np.ndarray:
    """(n,) or (n, p) mask of elements whose bytes differ (NaN payloads included), or, with a
    ``tolerance``, of floats further apart than it (NaN matches NaN)."""
    if a.dtype.kind == "f":
        if tolerance is not None:
            return ~((np.abs(a - b) <= tolerance) | (np.isnan(a) & np.isnan(b)))
        return a.view(np.int64) != b.view(np.int64)
    return a != b


def first_sample_divergence(
    rec: np.ndarray, new: np.ndarray, fields, n: int, dt: float, tolerance: float | None = None
) -> Divergence | None:
    """Comparison of ``fields`` over the first n samples: bit-level, or within ``tolerance`` for floats."""
    if tolerance is None and rec.dtype == new.dtype and min(len(rec), len(new)) >= n:
        if first_differing_row(rec[:n], new[:n], fields) < 0:  # one compiled pass: the usual answer, none
            return None
    best = None
    for name in fields:
        a = np.ascontiguousarray(rec[name][:n])
        b = np.ascontiguousarray(new[name][:n])
        mism = _field_mismatch(a, b, tolerance)
        rows = mism if mism.ndim == 1 else mism.any(axis=1)
        idx = np.flatnonzero(rows)
        if len(idx) and (best is None or idx[0] < best[0]):
            k = int(idx[0])
            if mism.ndim == 1:
                best = (k, name, a[k], b[k])
            else:
                i = int(np.flatnonzero(mism[k])[0])
                best = (k, f"{name}[{i}]", a[k, i], b[k, i])
    if best is None:
        return None
    k, name, x, y = best
    return Divergence(k, k * dt, name, _as_python(x), _as_python(y))


def first_event_divergence(rec: np.ndarray, new: np.ndarray) -> str | None:
    """None when the two event lists are bit-identical, else a sentence naming the first difference."""
    from mrac_telemetry.record_layout import EVENT_KIND_NAMES

    for i in range(min(len(rec), len(new))):
        a, b = rec[i], new[i]
        name = _event_field_difference(a, b)
        if name is not None:
            return (
                f"event {i} ({EVENT_KIND_NAMES.get(int(a['kind']), a['kind'])} at step {int(a['step'])}) "
                f"differs in {name}: recorded {np.asarray(a[name]).tolist()!r}, replayed {np.asarray(b[name]).tolist()!r}"
            )
    if len(rec) != len(new):
        longer, which = (rec, "recorded") if len(rec) > len(new) else (new, "replayed")
        ev = longer[min(len(rec), len(new))]
        return (
            f"{len(rec)} recorded events, {len(new)} replayed: the first unmatched {which} event is "
            f"{EVENT_KIND_NAMES.get(int(ev['kind']), ev['kind'])} at step {int(ev['step'])}"
        )
    return None


def _event_field_difference(a, b) -> str | None:
    """The first field in which two event records differ bit for bit, or None."""
    from mrac_telemetry.record_layout import EVENT_DTYPE

    for name in EVENT_DTYPE.names:
        x = np.ascontiguousarray(np.asarray(a[name]))
        y = np.ascontiguousarray(np.asarray(b[name]))
        if x.tobytes() != y.tobytes():
            return name
    return None


def _unrecorded_events(rec: np.ndarray, new: np.ndarray) -> tuple[list[int], list[int]] | None:
    """When ``rec`` is ``new`` with some events taken out (every record bit-identical to its match, in
    order): the indices into ``new`` it skips before its last record, and those after it; else None.
    Greedy matching is exact: such a match exists iff matching each record to its earliest possible
    event finds one."""
    skipped, j = [], 0
    for a in rec:
        while j < len(new) and _event_field_difference(a, new[j]) is not None:
            skipped.append(j)
            j += 1
        if j == len(new):
            return None
        j += 1
    return skipped, list(range(j, len(new)))


def _coverage(log: RunLog, n: int) -> list[str]:
    """Statements of what the replay could not cover."""
    notes = []
    if n < log.steps:
        k = int(log.samples["step"][n]) if n < log.steps else n
        notes.append(
            f"samples are contiguous only up to step {n - 1}: the next recorded sample is step {k} "
            f"(telemetry gap); the {log.steps - n} samples after it cannot be replayed (the controller "
            "state across the gap is not in the log)"
        )
    for first, count in log.gaps:
        notes.append(f"telemetry gap: {count} samples lost from step {first}")
    if log.damage is not None:
        notes.append(f"damaged log: {log.damage.statement}")
    return notes


def _recorded_decision_events(log: RunLog) -> np.ndarray:
    return log.events[log.events["kind"] != EV_TELEMETRY_GAP]


def steps_and_seconds(steps: list[int], dt: float) -> str:
    """[4330, 5840] at dt 0.01 -> '[4330, 5840] (t = 43.30, 58.40 s)'."""
    if not steps:
        return "[]"
    return f"{steps} (t = {', '.join(f'{k * dt:.2f}' for k in steps)} s)"


def _reset_steps(events: np.ndarray, n: int | None = None) -> list[int]:
    mask = np.isin(events["kind"], list(RESET_KINDS))
    if n is not None:
        mask &= events["step"] < n
    return [int(s) for s in events["step"][mask]]


# ----------------------------------------------------------------------------- verify


@attrs.frozen(eq=False)
class VerifyReport:
    source: str
    format: str
    config_name: str
    config_hash: str
    criterion: str
    status: str  # reproduced | diverged | incomplete
    steps_checked: int
    steps_recorded: int
    reset_steps: list[int]
    recorded_reset_steps: list[int]
    max_score_deviation: float
    first_divergence: Divergence | None
    event_mismatch: str | None
    notes: list[str]
    replayed: ReplayOutput = attrs.field(repr=False)
    dt: float = 0.01
    checks: dict[str, dict[str, Any]] = attrs.field(factory=dict)

    @property
    def reproduced(self) -> bool:
        return self.status == "reproduced"

    def to_dict(self) -> dict[str, Any]:
        return {
            "command": "verify",
            "source": self.source,
            "format": self.format,
            "config_name": self.config_name,
            "config_hash": self.config_hash,
            "criterion": self.criterion,
            "status": self.status,
            "reproduced": self.reproduced,
            "steps_checked": self.steps_checked,
            "steps_recorded": self.steps_recorded,
            "reset_steps": self.reset_steps,
            "recorded_reset_steps": self.recorded_reset_steps,
            "max_score_deviation": self.max_score_deviation,
            "first_divergence": None if self.first_divergence is None else self.first_divergence.to_dict(),
            "event_mismatch": self.event_mismatch,
            "notes": self.notes,
            "checks": self.checks,
        }

    def text(self) -> str:
        lines = [
            f"verify {self.source} ({self.format}) with config {self.config_name} ({self.config_hash[:12]})",
            f"criterion: {self.criterion}",
            f"steps checked: {self.steps_checked} of {self.steps_recorded}",
            f"reset steps: replayed {steps_and_seconds(self.reset_steps, self.dt)}, "
            f"recorded {steps_and_seconds(self.recorded_reset_steps, self.dt)}",
            f"max |score deviation|: {self.max_score_deviation:.3g}",
        ]
        if self.first_divergence is not None:
            lines.append(self.first_divergence.text())
        if self.event_mismatch:
            lines.append(self.event_mismatch)
        lines.extend(f"note: {n}" for n in self.notes)
        failed = [name for name, c in self.checks.items() if c["ran"] and not c["passed"]]
        skipped = [name for name, c in self.checks.items() if not c["ran"]]
        lines.append(
            f"checks: {sum(c['ran'] for c in self.checks.values())} ran"
            + (f", failed: {', '.join(failed)}" if failed else ", all passed")
            + (f"; not run: {', '.join(skipped)}" if skipped else "")
        )
        verdict = {
            "reproduced": "REPRODUCED: every recorded decision is reproduced",
            "diverged": "NOT REPRODUCED",
            "incomplete": "INCOMPLETE: part of the log cannot be replayed (see notes)",
        }[self.status]
        lines.append(verdict)
        return "\n".join(lines)


@attrs.frozen
class LogFacts:
    """What verify needs to know of a log besides its samples: a whole RunLog or a block-wise reader."""

    source: str
    format: str
    config: Config
    steps: int  # samples held
    declared: int | None  # steps the log declares
    checks: dict[str, dict[str, Any]]  # the reader's integrity checks
    damage: Any
    dt: float
    forced: bool = False

    @classmethod
    def of(cls, log: RunLog) -> LogFacts:
        return cls(
            log.source,
            log.format,
            log.config,
            log.steps,
            log.declared_steps,
            dict(log.metadata.get("checks", {})),
            log.damage,
            log.dt,
            log.forced,
        )


def verify(log: RunLog, config: Config | None = None) -> VerifyReport:
    """Re-run the monitors and supervisor over the log with its recorded config (or ``config``).

    A rig log whose input journal holds every dropped sample's inputs is replayed through its gaps
    (:mod:`replay.journal`); one whose journal lacks some stops at the first gap, the reason stated.
    """
    cfg = log.config if config is None else config
    bridged = bridge(log) if log.is_rig and log.gaps else None
    if bridged is not None:
        return _verify_bridged(log, bridged, cfg, config)
    replayed = replay(log, cfg) if not log.forced else _forced_verify_replay(log, cfg)
    n = replayed.steps
    notes = _coverage(log, n)
    if log.is_rig and log.gaps:
        notes.append(f"the gaps are not bridged: {journal_shortfall(log)}")
    rec_events = _recorded_decision_events(log)
    scope_notes(notes, rec_events, n, log.config, config)
    dev = score_deviation(log.samples["J"][:n], replayed.samples["J"][:n])
    if log.forced:
        resets, rec_resets = _reset_steps(replayed.events), _reset_steps(rec_events, n)
        criterion, divergence, event_mismatch, extra = _verify_csv(log, replayed, n, resets, rec_resets, notes)
    else:
        criterion = OWN_LOG_CRITERION
        fields = compared_fields(CONTROLLER_FIELDS, log.config, cfg)
        divergence = first_sample_divergence(log.samples, replayed.samples, fields, n, cfg.dt)
        event_mismatch = own_log_event_mismatch(rec_events, replayed.events, n, log.damage, divergence, notes)
        plant, extra = _verify_plant(log, cfg, n)
        if divergence is None and plant is not None:
            divergence = plant
        if log.is_rig:
            extra.update(_overrun_check(log, cfg, n))
    per_step = int(np.asarray(log.samples["events"][:n], np.int64).sum()) if n else 0
    outcome = Outcome(replayed, criterion, divergence, event_mismatch, dev, per_step, extra)
    return verify_report(LogFacts.of(log), cfg, rec_events, outcome, notes)


def _verify_bridged(log: RunLog, bridged: Bridge, cfg: Config, config: Config | None) -> VerifyReport:
    """verify of a rig log through its gaps: the kernel re-runs on the journalled inputs there, and every
    recorded sample after them and every event (those inside the gaps too) is compared bit for bit."""
    replayed = replay(attrs.evolve(log, samples=bridged.samples, gaps=[]), cfg)
    n = replayed.steps
    notes = [f"telemetry gap: {count} samples lost from step {first}" for first, count in log.gaps]
    if log.damage is not None:
        notes.append(f"damaged log: {log.damage.statement}")
    rec_events = _recorded_decision_events(log)
    scope_notes(notes, rec_events, n, log.config, config)
    held = replayed.samples[bridged.recorded]  # the replayed samples of the recorded steps, in step order
    dev = score_deviation(log.samples["J"], held["J"])
    fields = compared_fields(CONTROLLER_FIELDS, log.config, cfg)
    divergence = first_sample_divergence(log.samples, held, fields, log.steps, cfg.dt)
    if divergence is not None:  # its index is among the recorded samples: name the step
        step = int(log.samples["step"][divergence.step])
        divergence = attrs.evolve(divergence, step=step, t=step * cfg.dt)
    event_mismatch = own_log_event_mismatch(rec_events, replayed.events, n, log.damage, divergence, notes)
    extra = {"plant_resimulation": _check(False, None, "not a simulated log: the plant is not in it")}
    extra.update(_overrun_check(log, cfg, log.steps))
    extra["journal_bridge"] = _check(True, True, bridged.statement())
    per_step = int(np.asarray(log.samples["events"], np.int64).sum())
    per_step += int(np.asarray(replayed.samples["events"][~bridged.recorded], np.int64).sum())
    outcome = Outcome(replayed, OWN_LOG_CRITERION, divergence, event_mismatch, dev, per_step, extra)
    report = verify_report(LogFacts.of(log), cfg, rec_events, outcome, notes)
    if report.reproduced:
        notes.append(f"{bridged.statement()}; every recorded sample and every event reproduced")
    return report


OWN_LOG_CRITERION = "own log: every monitor signal and decision bit-identical, every event bit-identical"


@attrs.frozen
class Outcome:
    """What a replay found, whole or block by block."""

    replayed: ReplayOutput
    criterion: str
    divergence: Divergence | None
    event_mismatch: str | None
    max_score_deviation: float
    per_step_events: int  # the replayed samples' per-step event counts, summed
    extra_checks: dict[str, dict[str, Any]]
    #: checks a streaming pass could not make (each is in the checks, not run, with its reason)
    not_run_in_stream: tuple[str, ...] = ()


def scope_notes(notes: list[str], rec_events: np.ndarray, n: int, log_config: Config, config: Config | None) -> None:
    """The notes on recorded events beyond the replay and on a config that is not the log's."""
    unverifiable = int((rec_events["step"] >= n).sum())
    if unverifiable:
        notes.append(f"{unverifiable} recorded events lie beyond the replayable samples")
    if config is not None and config.hash != log_config.hash:
        notes.append(
            f"config {config.name} ({config.hash[:12]}) is not the log's recorded config ({log_config.hash[:12]})"
        )


def score_deviation(rec_j: np.ndarray, new_j: np.ndarray, so_far: float | None = None) -> float:
    """max |recorded J - replayed J| over the samples both have finite (inf when finiteness differs)."""
    if (np.isfinite(rec_j) != np.isfinite(new_j)).any():
        return float("inf")
    both = np.isfinite(rec_j) & np.isfinite(new_j)
    dev = float(np.abs(rec_j[both] - new_j[both]).max()) if both.any() else 0.0
    return dev if so_far is None else max(so_far, dev)


def verify_report(
    facts: LogFacts, cfg: Config, rec_events: np.ndarray, outcome: Outcome, notes: list[str]
) -> VerifyReport:
    """The one place verify's checks, notes and status are decided (whole and streaming verify)."""
    replayed = outcome.replayed
    n = replayed.steps
    unverifiable = int((rec_events["step"] >= n).sum())
    declared = facts.declared
    checks = dict(facts.checks)
    checks.update(_verify_checks(facts.forced, rec_events, outcome, n, declared, unverifiable, facts.damage))
    checks.update(outcome.extra_checks)
    if declared is not None and declared > n:
        notes.append(f"{declared - n} of the {declared} steps the log declares were not checked")
    if n == 0:
        notes.append("the log holds no sample to check: nothing was reproduced")
    failed = [
        name
        for name, c in checks.items()
        if c["ran"] and not c["passed"] and name not in ("replay", "events", "csv_columns")
    ]
    if failed and facts.damage is None:
        notes.append(f"checks failed: {', '.join(failed)}")
    skipped = list(outcome.not_run_in_stream)
    if skipped:
        notes.append(f"not checked in a streaming pass: {', '.join(skipped)} (the whole-log verify checks it)")
    incomplete = n < facts.steps or unverifiable or facts.damage is not None or n == 0 or failed or skipped
    if outcome.divergence is not None or outcome.event_mismatch is not None:
        status = "diverged"
    elif incomplete or (declared or 0) > n:
        status = "incomplete"
    else:
        status = "reproduced"
    return VerifyReport(
        source=facts.source,
        format=facts.format,
        config_name=cfg.name,
        config_hash=cfg.hash,
        criterion=outcome.criterion,
        status=status,
        steps_checked=n,
        steps_recorded=max(facts.steps, declared or 0),
        reset_steps=_reset_steps(replayed.events),
        recorded_reset_steps=_reset_steps(rec_events, n),
        max_score_deviation=outcome.max_score_deviation,
        first_divergence=outcome.divergence,
        event_mismatch=outcome.event_mismatch,
        notes=notes,
        replayed=replayed,
        dt=facts.dt,
        checks=checks,
    )


def _csv_column_check(results) -> dict[str, Any]:
    """The seed-CSV column comparison as one named check (each column with its tolerance and deviation)."""
    columns = [c.to_dict() for c in results]
    bad = [c["column"] for c in columns if c["first_bad_step"] is not None]
    skipped = [c["column"] for c in columns if not c["checked"]]
    detail = "; ".join(
        f"{c['column']}: max |dev| {c['max_deviation']:.3g} (tolerance {c['tolerance']})"
        + (f", first outside at step {c['first_bad_step']}" if c["first_bad_step"] is not None else "")
        if c["checked"]
        else f"{c['column']}: {c['detail']}"
        for c in columns
    )
    return {"ran": True, "passed": not bad, "detail": detail, "columns": columns, "not_checked": skipped}


def _verify_plant(log: RunLog, cfg: Config, n: int) -> tuple[Divergence | None, dict[str, Any]]:
    """A simulated log's plant fields (true state, poles, exogenous inputs as applied) re-simulated.

    The controller replay re-derives the controller's fields from the recorded measurements;
    the plant's own fields (x, x_actuator, x_sensor, a_p, b_p, bias, noise, ...) are checked
    by re-running the recorded config's closed loop on the recorded inputs: bit for bit.
    """
    if not log.simulated or log.format == "memory":
        what = (
            "a rig log: its plant was real and is not in it"
            if log.is_rig
            else "not a simulated log: the plant is not in it"
        )
        return None, {"plant_resimulation": _check(False, None, what)}
    if n == 0 or n < log.steps or log.gaps or cfg.hash != log.config.hash:
        return None, {"plant_resimulation": _check(False, None, "needs every sample, no gap, and the log's own config")}
    try:
        result = simulate(cfg, log.scenario_for_replay())
    except MracTelemetryError as exc:
        return None, {"plant_resimulation": _check(True, False, f"the recorded inputs do not re-simulate: {exc}")}
    fields = tuple(f for f in SIMULATION_FIELDS if f not in PADDING_FIELDS)
    divergence = first_sample_divergence(log.samples, result.samples, fields, min(n, len(result.samples)), cfg.dt)
    detail = "every plant field bit-identical" if divergence is None else divergence.text()
    return divergence, {"plant_resimulation": _check(True, divergence is None, detail)}


def _overrun_check(log: RunLog, cfg: Config, n: int) -> dict[str, Any]:
    """A rig log: every recorded overrun flag is the one its recorded ``elapsed`` sets (the kernel's rule,
    elapsed > overrun_budget * dt, in the same float64 arithmetic), so the replay's input is the rig's."""
    from mrac_telemetry.kernel.layout import build_params

    q = build_params(cfg)[0]
    elapsed = log.samples["elapsed"][:n]
    if n == 0 or not np.isfinite(elapsed).all():
        return {"overrun_from_elapsed": _check(False, None, "the log's samples carry no measured elapsed")}
    derived = (elapsed > q["overrun_budget"] * q["dt"]).astype(np.uint8)
    bad = np.flatnonzero(derived != log.samples["overrun"][:n])
    overruns = int(derived.sum())
    detail = (
        f"{n} recorded overrun flags follow from elapsed > {float(q['overrun_budget'] * q['dt']):.6g} s ({overruns} overruns)"
        if not len(bad)
        else f"step {int(log.samples['step'][bad[0]])}: overrun {int(log.samples['overrun'][bad[0]])} but elapsed "
        f"{float(elapsed[bad[0]])!r} s ({len(bad)} samples disagree)"
    )
    return {"overrun_from_elapsed": _check(True, not len(bad), detail)}


def _check(ran: bool, passed: bool | None, detail: str) -> dict[str, Any]:
    return {"ran": ran, "passed": passed if ran else None, "detail": detail}


def _verify_checks(forced: bool, rec_events: np.ndarray, outcome: Outcome, n: int, declared, unverifiable, damage):
    """What verify itself checked, by name: the replay, the events, and the counts the log declares."""
    divergence, event_mismatch = outcome.divergence, outcome.event_mismatch
    in_range = int((rec_events["step"] < n).sum())
    out = {
        "replay": _check(
            n > 0,
            divergence is None,
            "no sample replayed"
            if n == 0
            else (f"{n} samples replayed, every compared field identical" if divergence is None else divergence.text()),
        ),
        "events": _check(n > 0, event_mismatch is None, event_mismatch or f"{in_range} recorded events matched"),
        "declared_steps": _check(
            declared is not None,
            declared is not None and declared == n,
            "the log declares no step count" if declared is None else f"{n} steps checked of the {declared} declared",
        ),
        "beyond_replay": _check(True, unverifiable == 0, f"{unverifiable} recorded events beyond the replayed samples"),
    }
    if not forced:
        # a damaged log's replayed events with no record (own_log_event_mismatch stated them) are counted
        unrecorded = len(outcome.replayed.events) - in_range if damage is not None and event_mismatch is None else 0
        out["per_step_event_counts"] = _check(
            n > 0,
            outcome.per_step_events == in_range + unrecorded,
            f"the samples count {outcome.per_step_events} events in steps 0-{n - 1}, "
            f"{in_range} event records are there"
            + (f", {unrecorded} replayed events have none in the damaged log" if unrecorded else ""),
        )
    return out


def own_log_event_mismatch(
    rec_events: np.ndarray, replayed_events: np.ndarray, n: int, damage, divergence: Divergence | None, notes: list[str]
) -> str | None:
    """An own log (MCAP, RRD, memory): the first difference between recorded and replayed events, or None.

    A damaged log can keep samples whose event records are lost (event records travel in chunks of
    their own). When every sample replayed bit for bit, its per-step event counts included, the
    replayed events the file has no record of are stated, not called a divergence, provided every
    record that is there matches a replayed event in order, and no more are skipped before the last
    record than the reader found missing (``damage.events_missing``); after it, a cut tail may hold any.
    """
    in_range = rec_events[rec_events["step"] < n]
    event_mismatch = first_event_divergence(in_range, replayed_events)
    if event_mismatch is None or damage is None or divergence is not None:
        return event_mismatch
    unrecorded = _unrecorded_events(in_range, replayed_events)
    if unrecorded is None or len(unrecorded[0]) > damage.events_missing:
        return event_mismatch
    interior, tail = unrecorded
    skipped = interior + tail
    steps = ", ".join(str(int(replayed_events["step"][j])) for j in skipped[:8]) + (", ..." if len(skipped) > 8 else "")
    where = "lost with the damaged part of the file" if interior else "lost with its tail"
    notes.append(
        f"{len(skipped)} replayed event(s) (at steps {steps}) have no record in the damaged log ({where}); "
        f"the {len(in_range)} records there match the other replayed events in order, and the intact samples' "
        "per-step event counts match them all"
    )
    return None


def _verify_csv(
    log: RunLog, replayed: ReplayOutput, n: int, resets: list[int], rec_resets: list[int], notes: list[str]
):
    """A seed CSV (forced replay): (criterion, first divergence, reset-step mismatch); every column compared."""
    from .seed_csv_check import check_columns, criterion

    plant_exo = None
    if log.metadata.get("seed_scenario"):
        from mrac_telemetry.scenarios import make_scenario

        plant_exo = make_scenario("seed", log.config).exo
    columns = check_columns(log, replayed.samples, n, plant_exo)
    bad = [c for c in columns if c.first_bad_step is not None]
    order = [c.column for c in columns]
    divergence = None
    if bad:
        c = min(bad, key=lambda c: (c.first_bad_step, order.index(c.column)))
        divergence = Divergence(c.first_bad_step, c.first_bad_step * log.dt, c.column, c.recorded, c.replayed)
    for c in columns:
        if not c.checked:
            notes.append(f"column {c.column}: {c.detail}")
    event_mismatch = None if resets == rec_resets else f"reset steps differ: recorded {rec_resets}, replayed {resets}"
    notes.append(
        "forced replay: the estimate and freeze counter entering each step are the file's "
        "(see replay.seed_csv_reconstruction)"
    )
    return criterion(), divergence, event_mismatch, {"csv_columns": _csv_column_check(columns)}


def _forced_verify_replay(log: RunLog, cfg: Config) -> ReplayOutput:
    from .runner import forced_replay, same_law

    if same_law(cfg, log.config):
        return forced_replay(log, cfg, stop_on_divergence=False)
    return replay(log, cfg)


# ----------------------------------------------------------------------------- shadow


def config_changes(old: Config, new: Config) -> dict[str, dict[str, Any]]:
    """Dotted keys whose value differs: {key: {"recorded": v, "new": w}}."""
    a, b = old.to_dict(), new.to_dict()
    out = {}
    for key in ("name", "dt"):
        if a.get(key) != b.get(key):
            out[key] = {"recorded": a.get(key), "new": b.get(key)}
    for section in a:
        if not isinstance(a[section], dict):
            continue
        keys = set(a[section]) | set(b.get(section, {}))
        for k in sorted(keys):
            va, vb = a[section].get(k), b.get(section, {}).get(k)
            if va != vb:
                out[f"{section}.{k}"] = {"recorded": va, "new": vb}
    return out


@attrs.frozen(eq=False)
class CounterfactualReport:
    """What a new config would have decided on a recorded log (shadow or resimulate)."""

    command: str  # shadow | resimulate
    source: str
    method: str
    recorded_config_hash: str
    config_name: str
    config_hash: str
    changes: dict[str, dict[str, Any]]
    steps: int
    recorded_decisions: list[dec.Decision]
    new_decisions: list[dec.Decision]
    diff: dec.DecisionDiff
    reset_steps: list[int]
    recorded_reset_steps: list[int]
    trajectory_divergence: Divergence | None
    notes: list[str]
    samples: np.ndarray = attrs.field(repr=False)
    events: np.ndarray = attrs.field(repr=False)
    fit: PlantFit | None = None
    reproduction: dict[str, Any] | None = None
    trajectory_criterion: str = "bit-identical"
    recorded_config_name: str = ""
    dt: float = 0.01

    def to_dict(self) -> dict[str, Any]:
        return {
            "command": self.command,
            "source": self.source,
            "method": self.method,
            "recorded_config_name": self.recorded_config_name,
            "recorded_config_hash": self.recorded_config_hash,
            "config_name": self.config_name,
            "config_hash": self.config_hash,
            "changes": self.changes,
            "steps": self.steps,
            "reset_steps": self.reset_steps,
            "recorded_reset_steps": self.recorded_reset_steps,
            "recorded_decisions": [d.to_dict() for d in self.recorded_decisions],
            "new_decisions": [d.to_dict() for d in self.new_decisions],
            "diff": self.diff.to_dict(),
            "trajectory_criterion": self.trajectory_criterion,
            "trajectory_divergence": None
            if self.trajectory_divergence is None
            else self.trajectory_divergence.to_dict(),
            "fit": None if self.fit is None else self.fit.to_dict(),
            "reproduction": self.reproduction,
            "notes": self.notes,
        }

    def text(self) -> str:
        lines = [
            f"{self.command} {self.source}: {self.method}",
            f"config {self.config_name} ({self.config_hash[:12]}); recorded config "
            f"{self.recorded_config_name} ({self.recorded_config_hash[:12]})",
        ]
        if self.changes:
            lines.append(
                "config changes: "
                + ", ".join(f"{k} {v['recorded']!r} -> {v['new']!r}" for k, v in self.changes.items())
            )
        else:
            lines.append("config changes: none (the recorded config)")
        if self.fit is not None:
            lines.append(self.fit.summary())
        if self.reproduction is not None:
            lines.append(
                "model check with the log's config: reset steps "
                f"{self.reproduction['reset_steps']} (recorded {self.reproduction['recorded_reset_steps']}), "
                f"max |y - y_recorded| {self.reproduction['max_abs_y_deviation']:.3g}"
            )
        lines.append(
            f"reset steps: new {steps_and_seconds(self.reset_steps, self.dt)}, "
            f"recorded {steps_and_seconds(self.recorded_reset_steps, self.dt)}"
        )
        lines.append(f"trajectory criterion: {self.trajectory_criterion}")
        lines.append("decision diff (interventions):")
        if any(d.label for d in (*self.recorded_decisions, *self.new_decisions)):
            lines.append(
                "  ([label] is the scenario's ground truth at the decision: "
                + "; ".join(f"{k} = {v}" for k, v in EXPECTATION_MEANINGS.items())
                + ")"
            )
        lines.extend(self.diff.lines())
        if self.diff.first_divergence is None:
            lines.append("decision streams identical throughout")
        else:
            lines.append(
                f"decision streams first diverge at step {self.diff.first_divergence} (t = {self.diff.first_divergence_t:.2f} s)"
            )
        if self.trajectory_divergence is not None:
            lines.append("trajectory: " + self.trajectory_divergence.text())
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def _match_window(a: Config, b: Config) -> float:
    return max(1.0, a.supervisor.dwell_time, b.supervisor.dwell_time)


SHADOW_METHOD = "open-loop shadow replay (recorded measurements, new supervisor decisions)"
SHADOW_CRITERION = "every controller signal bit-identical"


def open_loop_note(d: dec.DecisionDiff) -> str:
    """The shadow's note on how far its open-loop result is exact."""
    if d.first_divergence is not None:
        return (
            f"decisions first diverge at step {d.first_divergence} (t = {d.first_divergence_t:.2f} s): "
            + OPEN_LOOP_NOTE
        )
    return "open-loop replay: no decision differs from the recording, so the result is exact"


def shadow(log: RunLog, config: Config) -> CounterfactualReport:
    """Open-loop replay with ``config``: the supervisor's decisions on the recorded signals."""
    replayed = replay(log, config)
    n = replayed.steps
    rec_events = _recorded_decision_events(log)
    d = dec.diff(
        log.samples,
        rec_events,
        replayed.samples,
        replayed.events,
        n,
        log.dt,
        log.labels,
        _match_window(log.config, config),
    )
    notes = _coverage(log, n) + [open_loop_note(d)]
    if log.forced:
        if replayed.forced_until == 0:
            notes.append("the config changes the adaptive law: the CSV replay runs free from the first step")
        elif replayed.forced_until is not None:
            notes.append(
                f"forced replay (recorded estimate injected) up to step {replayed.forced_until - 1}, free-running after"
            )
        else:
            notes.append("forced replay throughout: the recorded estimate was injected at every step")
    fields = compared_fields(CONTROLLER_FIELDS, log.config, config)
    divergence = None if log.forced else first_sample_divergence(log.samples, replayed.samples, fields, n, log.dt)
    criterion = "not compared (a forced CSV replay reuses the recorded estimate)" if log.forced else SHADOW_CRITERION
    return _report(
        "shadow",
        SHADOW_METHOD,
        log,
        config,
        rec_events,
        replayed.samples,
        replayed.events,
        n,
        d,
        divergence,
        notes,
        trajectory_criterion=criterion,
    )


def _report(command, method, log, config, rec_events, samples, events, n, d, divergence, notes, **extra):
    """The counterfactual report shared by shadow and resimulate."""
    return CounterfactualReport(
        command=command,
        source=log.source,
        method=method,
        recorded_config_name=log.config.name,
        recorded_config_hash=log.config.hash,
        dt=log.dt,
        config_name=config.name,
        config_hash=config.hash,
        changes=config_changes(log.config, config),
        steps=n,
        recorded_decisions=dec.decisions(rec_events, log.labels, until=n),
        new_decisions=dec.decisions(events, log.labels),
        diff=d,
        reset_steps=_reset_steps(events),
        recorded_reset_steps=_reset_steps(rec_events, n),
        trajectory_divergence=divergence,
        notes=notes,
        samples=samples,
        events=events,
        **extra,
    )


# ----------------------------------------------------------------------------- resimulate

SIMULATED_FIELDS = tuple(n for n in CONTROLLER_FIELDS) + tuple(n for n in SIMULATION_FIELDS if n not in PADDING_FIELDS)


RESIMULATE_EXACT_METHOD = "closed-loop resimulation on the recorded exogenous inputs and plant schedule (exact)"
RESIMULATE_EXACT_CRITERION = "exact: every controller and plant signal bit-identical"


def same_trajectory_note(tolerance: float | None) -> str:
    same = "bit-identical to" if tolerance is None else f"within {tolerance:g} of"
    return f"the resimulated trajectory is {same} the recording"


def resimulate(log: RunLog, config: Config, residuals: bool = True) -> CounterfactualReport:
    """Closed-loop counterfactual: the plant answers the new controller.

    A simulated log re-drives its own recorded exogenous inputs (exact: with the recorded
    config the recording is reproduced bit for bit). Any other log is resimulated on an
    identified first-order plant (model-based).
    """
    rec_events = _recorded_decision_events(log)
    notes = _coverage(log, log.contiguous)
    fit = None
    reproduction = None
    if log.simulated:
        scenario = log.scenario_for_replay()
        result = simulate(config, scenario)
        method = RESIMULATE_EXACT_METHOD
    else:
        fit = fit_first_order(log.samples[: log.contiguous], log.dt, log.source)
        scenario = model_scenario(log, fit, residuals=residuals)
        model_cfg = config.with_overrides({"plant.x0": fit.y0})
        result = simulate(model_cfg, scenario)
        method = "MODEL-BASED closed-loop resimulation on an identified first-order plant " + (
            "(fit residuals held fixed as disturbance)" if residuals else "(noise-free model)"
        )
        why = "a rig log: its plant was real, " if log.is_rig else ""
        notes.append(
            f"model-based: the log holds no exogenous inputs ({why}no true state), so the plant is the identified "
            f"model (R² = {fit.r_squared:.4f}); its counterfactual is only as good as the fit"
        )
        check = simulate(log.config.with_overrides({"plant.x0": fit.y0}), scenario)
        n0 = len(check.samples)
        reproduction = {
            "reset_steps": _reset_steps(check.events),
            "recorded_reset_steps": _reset_steps(rec_events, n0),
            "max_abs_y_deviation": float(np.nanmax(np.abs(check.samples["y"] - log.samples["y"][:n0]))),
        }
    n = len(result.samples)
    d = dec.diff(
        log.samples, rec_events, result.samples, result.events, n, log.dt, log.labels, _match_window(log.config, config)
    )
    if log.simulated:
        tolerance, fields = None, compared_fields(SIMULATED_FIELDS, log.config, config)
        criterion = RESIMULATE_EXACT_CRITERION
    else:
        tolerance, fields = MODEL_TRAJECTORY_TOLERANCE, MODEL_TRAJECTORY_FIELDS
        criterion = (
            f"model-based: {', '.join(fields)} within |replayed - recorded| <= {tolerance:g} "
            "(the model reproduces the recorded plant only to rounding)"
        )
    divergence = first_sample_divergence(log.samples, result.samples, fields, n, log.dt, tolerance)
    if divergence is None:
        notes.append(same_trajectory_note(tolerance))
    return _report(
        "resimulate",
        method,
        log,
        config,
        rec_events,
        result.samples,
        result.events,
        n,
        d,
        divergence,
        notes,
        fit=fit,
        reproduction=reproduction,
        trajectory_criterion=criterion,
    )
