"""Supervisor decisions of a run, and the diff between two decision streams.

A *decision* is a supervisor event that acts on the loop: a reset (soft, hard,
covariance), a freeze, a fallback, a recovery or a mode change. *Interventions* (resets,
freezes, fallbacks) are what the diff pairs: each recorded intervention is matched, in
order, with the other run's nearest one within a window (by default the dwell time,
below which two resets of one episode cannot lie); matched pairs at different steps are
*shifted* (with Δt), unmatched recorded ones *removed*, unmatched new ones *added*.

The *first divergence* is the first step at which the per-step decision state (mode,
alarm, frozen flag, decision events of the step) differs. Up to it an open-loop replay is
exact; after it the replayed controller acts on measurements that the recorded
controller produced, so an open-loop result is only indicative.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import attrs
import numpy as np

from mrac_telemetry.record_layout import DECISION_KINDS, EVENT_KIND_NAMES, INTERVENTION_KINDS, TERM_NAMES, reason_names
from mrac_telemetry.scenarios import Label

MONITOR_NAMES = ("E", "R", "B", "lambda_min", "S")


def _num(v) -> float | None:
    v = float(v)
    return None if not np.isfinite(v) else v


def label_at(t: float, labels: Sequence[Label]) -> str | None:
    """The ground-truth expectation in force at t (intervene beats tolerate beats adapt)."""
    found = [label.expect for label in labels if label.start <= t < label.end]
    for expect in ("intervene", "tolerate", "adapt"):
        if expect in found:
            return expect
    return None


@attrs.frozen
class Decision:
    """One supervisor decision with the reason and monitor values at it."""

    step: int
    t: float
    kind: str
    reasons: tuple[str, ...]
    score: float | None
    monitors: dict[str, float | None]
    terms: dict[str, float | None]
    label: str | None = None

    @classmethod
    def from_event(cls, ev, labels: Sequence[Label] = ()) -> Decision:
        t = float(ev["t"])
        return cls(
            step=int(ev["step"]),
            t=t,
            kind=EVENT_KIND_NAMES.get(int(ev["kind"]), str(int(ev["kind"]))),
            reasons=tuple(reason_names(int(ev["reason"]))),
            score=_num(ev["score"]),
            monitors={name: _num(ev[name]) for name in MONITOR_NAMES},
            terms={name: _num(v) for name, v in zip(TERM_NAMES, ev["terms"])},
            label=label_at(t, labels),
        )

    def to_dict(self) -> dict[str, Any]:
        return attrs.asdict(self)

    def brief(self) -> str:
        mon = ", ".join(f"{k}={v:.4g}" for k, v in self.monitors.items() if v is not None)
        score = "n/a" if self.score is None else f"{self.score:.4f}"
        where = f" [{self.label}]" if self.label else ""
        return f"t={self.t:8.2f} s (step {self.step}) {self.kind}{where}: J={score}; reason {'+'.join(self.reasons) or '-'}; {mon}"


def decisions(
    events: np.ndarray, labels: Sequence[Label] = (), kinds=DECISION_KINDS, until: int | None = None
) -> list[Decision]:
    mask = np.isin(events["kind"], list(kinds))
    if until is not None:
        mask &= events["step"] < until
    return [Decision.from_event(ev, labels) for ev in events[mask]]


@attrs.frozen
class Shift:
    recorded: Decision
    new: Decision

    @property
    def dt(self) -> float:
        return self.new.t - self.recorded.t

    def to_dict(self) -> dict[str, Any]:
        return {"recorded": self.recorded.to_dict(), "new": self.new.to_dict(), "dt": self.dt}


@attrs.frozen
class DecisionDiff:
    """Interventions added, removed, shifted and unchanged, and the first divergent step."""

    added: tuple[Decision, ...]
    removed: tuple[Decision, ...]
    shifted: tuple[Shift, ...]
    unchanged: tuple[Decision, ...]
    first_divergence: int | None
    first_divergence_t: float | None
    window: float

    @property
    def identical(self) -> bool:
        return self.first_divergence is None

    def to_dict(self) -> dict[str, Any]:
        return {
            "added": [d.to_dict() for d in self.added],
            "removed": [d.to_dict() for d in self.removed],
            "shifted": [s.to_dict() for s in self.shifted],
            "unchanged": [d.to_dict() for d in self.unchanged],
            "first_divergence_step": self.first_divergence,
            "first_divergence_t": self.first_divergence_t,
            "match_window_s": self.window,
        }

    def lines(self) -> list[str]:
        out = []
        for d in self.removed:
            out.append(f"  removed  {d.brief()}")
        for d in self.added:
            out.append(f"  added    {d.brief()}")
        for s in self.shifted:
            out.append(f"  shifted  {s.recorded.t:.2f} s -> {s.new.t:.2f} s (dt = {s.dt:+.2f} s)")
            out.append(f"           was: {s.recorded.brief()}")
            out.append(f"           now: {s.new.brief()}")
        for d in self.unchanged:
            out.append(f"  same     {d.brief()}")
        if not out:
            out.append("  (no interventions in either run)")
        return out


def match(recorded: Sequence[Decision], new: Sequence[Decision], window: float):
    """Order-preserving pairing of two intervention lists within ``window`` seconds."""
    added, removed, shifted, unchanged = [], [], [], []
    i = j = 0
    while i < len(recorded) or j < len(new):
        if i < len(recorded) and j < len(new):
            a, b = recorded[i], new[j]
            if abs(a.t - b.t) <= window + 1e-9:
                if a.step == b.step:
                    unchanged.append(b)
                else:
                    shifted.append(Shift(a, b))
                i += 1
                j += 1
            elif a.t < b.t:
                removed.append(a)
                i += 1
            else:
                added.append(b)
                j += 1
        elif i < len(recorded):
            removed.append(recorded[i])
            i += 1
        else:
            added.append(new[j])
            j += 1
    return tuple(added), tuple(removed), tuple(shifted), tuple(unchanged)


def _decision_steps(events: np.ndarray, n: int) -> dict[int, int]:
    """Per step that has one: a bit mask of the decision kinds that fired (absent steps: none)."""
    out: dict[int, int] = {}
    mask = np.isin(events["kind"], list(DECISION_KINDS)) & (events["step"] < n) & (events["step"] >= 0)
    for ev in events[mask]:
        k = int(ev["step"])
        out[k] = out.get(k, 0) | 1 << int(ev["kind"])
    return out


FLAG_FIELDS = ("mode", "alarm", "frozen")  # the sample fields a decision shows in


def first_flag_difference(rec_samples, new_samples, n: int) -> int | None:
    """First of the n steps where mode, alarm or frozen differ (None: none)."""
    differs = np.zeros(n, bool)
    for name in FLAG_FIELDS:
        differs |= rec_samples[name][:n] != new_samples[name][:n]
    idx = np.flatnonzero(differs)
    return int(idx[0]) if len(idx) else None


def first_event_step_difference(rec_events, new_events, n: int) -> int | None:
    """First of the n steps where the decision events that fired differ (None: none)."""
    a, b = _decision_steps(rec_events, n), _decision_steps(new_events, n)
    differ = [k for k in a.keys() | b.keys() if a.get(k, 0) != b.get(k, 0)]
    return min(differ) if differ else None


def first_divergence(rec_samples, rec_events, new_samples, new_events, n: int) -> int | None:
    """First step where mode, alarm, frozen or the decision events differ."""
    return _earliest(first_flag_difference(rec_samples, new_samples, n), rec_events, new_events, n)


def _earliest(flag_step: int | None, rec_events, new_events, n: int) -> int | None:
    steps = [k for k in (flag_step, first_event_step_difference(rec_events, new_events, n)) if k is not None]
    return min(steps) if steps else None


def diff(
    rec_samples, rec_events, new_samples, new_events, n: int, dt: float, labels=(), window: float = 8.0
) -> DecisionDiff:
    return diff_of_events(
        rec_events, new_events, n, dt, first_flag_difference(rec_samples, new_samples, n), labels, window
    )


def diff_of_events(
    rec_events, new_events, n: int, dt: float, flag_step: int | None, labels=(), window: float = 8.0
) -> DecisionDiff:
    """:func:`diff` from the events and the first step whose flags differ (:func:`first_flag_difference`,
    found block by block by a streamed replay): nothing per sample is needed."""
    rec = decisions(rec_events, labels, INTERVENTION_KINDS, until=n)
    new = decisions(new_events, labels, INTERVENTION_KINDS, until=n)
    added, removed, shifted, unchanged = match(rec, new, window)
    first = _earliest(flag_step, rec_events, new_events, n)
    return DecisionDiff(added, removed, shifted, unchanged, first, None if first is None else first * dt, window)
