"""Typed events: a kernel event record with everything a reader needs to judge the decision.

The kernel writes a compact :data:`~mrac_telemetry.record_layout.EVENT_DTYPE` record; this module
adds the names, the weighted score-term contributions, the thresholds in force, theta and
P before and after, persistence and dwell in seconds, the config hash, and one human
reason line. :func:`describe` is the single place that line is made: the Rerun text log,
the MCAP ``foxglove.Log`` channel and the CLI all print it.
"""

from __future__ import annotations

import math
from typing import Any

import attrs
import numpy as np

from ..config import Config
from ..errors import ArgumentError
from ..kernel.layout import COUNT_CAP
from ..record_layout import (
    EV_COVARIANCE_RESET,
    EV_DWELL_BLOCKED,
    EV_FALLBACK,
    EV_FREEZE,
    EV_HARD_RESET,
    EV_MODE_CHANGE,
    EV_OVERRUN,
    EV_RECOVER,
    EV_SENSOR_INVALID,
    EV_SOFT_RESET,
    EV_TELEMETRY_GAP,
    EVENT_DTYPE,
    EVENT_KIND_NAMES,
    MODE_NAMES,
    R_DELAY,
    R_DWELL,
    R_HOLD_EXPIRED,
    R_IMPLAUSIBLE,
    R_NEAR_BOUND,
    R_OVERFLOW,
    R_OVERRUN,
    R_RECOVERY_TEST,
    R_SCORE,
    R_SCORE_CLEARED,
    R_SENSOR_INVALID,
    R_TELEMETRY,
    R_TERM_BOUNDARY,
    R_TERM_ERROR,
    R_TERM_EXCITATION,
    R_TERM_RATE,
    R_TERM_SATURATION,
    STRATEGY_NAMES,
    TERM_NAMES,
    reason_names,
)

TERM_BITS = (R_TERM_ERROR, R_TERM_BOUNDARY, R_TERM_RATE, R_TERM_SATURATION, R_TERM_EXCITATION)

# how loud each kind is in a log viewer
SEVERITY = {
    EV_SOFT_RESET: "WARN",
    EV_HARD_RESET: "WARN",
    EV_COVARIANCE_RESET: "WARN",
    EV_FREEZE: "WARN",
    EV_FALLBACK: "ERROR",
    EV_RECOVER: "INFO",
    EV_MODE_CHANGE: "INFO",
    EV_SENSOR_INVALID: "ERROR",
    EV_TELEMETRY_GAP: "WARN",
    EV_OVERRUN: "WARN",
    EV_DWELL_BLOCKED: "INFO",
}


def _record(event) -> np.void:
    if isinstance(event, np.ndarray):
        if event.shape != (1,) and event.shape != ():
            raise ArgumentError(f"expected one event record (got shape {event.shape})")
        return event.reshape(-1)[0]
    return event


def _seconds(count: int, dt: float) -> str:
    return f"{count * dt:.2f} s"


def _terms_text(ev: np.void) -> str:
    """The score terms behind a decision: those that crossed their scale, largest first.

    When the crossed terms explain less than half of J, the largest remaining terms are
    added until they do, so the line always accounts for most of the score.
    """
    terms = [float(v) for v in ev["terms"]]
    reason = int(ev["reason"])
    order = sorted(range(len(TERM_NAMES)), key=lambda i: -terms[i])
    chosen = [i for i in order if reason & TERM_BITS[i]]
    score = float(ev["score"])
    for i in order:
        if sum(terms[j] for j in chosen) >= 0.5 * score or terms[i] <= 0.0:
            break
        if i not in chosen:
            chosen.append(i)
    chosen.sort(key=lambda i: -terms[i])
    return " + ".join(f"{TERM_NAMES[i]} term {terms[i]:.2f}" for i in chosen) or "no term"


def _invalid_text(ev: np.void, cfg: Config) -> str:
    reason = int(ev["reason"])
    m = cfg.monitor
    parts = []
    if reason & R_SENSOR_INVALID:
        y = float(ev["y"])
        parts.append(
            f"y = {y:g} is not finite"
            if not math.isfinite(y)
            else f"|y| = {abs(y):.3g} > sensor_limit = {m.sensor_limit:g}"
        )
    if reason & R_DELAY:
        parts.append(f"measurement older than max_delay = {m.max_delay:g} s")
    if reason & R_IMPLAUSIBLE:
        parts.append(f"|e| = {abs(float(ev['e'])):.3g} > plausibility_limit = {m.plausibility_limit:g}")
    return "; ".join(parts) or "measurement invalid"


def _mode_change(ev: np.void) -> str:
    before, after = int(ev["mode_before"]), int(ev["mode_after"])
    if before == after:
        return ""
    return f" ({MODE_NAMES.get(before, before)} -> {MODE_NAMES.get(after, after)})"


def describe(event, cfg: Config) -> str:
    """One human line saying what the supervisor did and why, with the numbers that decided it.

    e.g. ``soft reset: error term 0.49 of J = 0.72 > score_on (J_on) = 0.65 for 0.70 s``.
    """
    ev = _record(event)
    kind = int(ev["kind"])
    reason = int(ev["reason"])
    dt = cfg.dt
    s = cfg.supervisor
    name = EVENT_KIND_NAMES.get(kind, f"event kind {kind}").replace("_", " ")
    J = float(ev["score"])
    if kind == EV_TELEMETRY_GAP:
        return f"telemetry gap: {int(ev['count'])} samples dropped from step {int(ev['step'])} (t = {float(ev['t']):.2f} s)"
    if reason & R_OVERFLOW:
        return f"{name}{_mode_change(ev)}: theta became non-finite, reset to theta_safe"
    if kind == EV_OVERRUN or (reason & R_OVERRUN and not reason & (R_SCORE | R_SENSOR_INVALID | R_DELAY)):
        return f"{name}: a step took longer than overrun_budget x dt = {cfg.monitor.overrun_budget * dt:g} s"
    if reason & R_SCORE:
        held = _seconds(int(ev["persistence"]), dt)
        if J > s.score_on:
            cause = f"{_terms_text(ev)} of J = {J:.2f} > score_on (J_on) = {s.score_on:.2f} for {held}"
        else:  # the leaky persistence counter still holds enough time above score_on
            cause = (
                f"{_terms_text(ev)} of J = {J:.2f} <= score_on (J_on) = {s.score_on:.2f}, "
                f"after {held} above score_on (T_p = {s.persistence_time:g} s)"
            )
        if reason & R_NEAR_BOUND:
            cause += f" (near a bound: B = {float(ev['B']):.2f} > {cfg.monitor.near_bound_ratio:g})"
        if reason & R_DWELL or kind == EV_DWELL_BLOCKED:
            cause += (
                f"; reset deferred: {_seconds(int(ev['dwell']), dt)} since the last reset < T_d = {s.dwell_time:g} s"
            )
    elif reason & R_SCORE_CLEARED:
        cause = f"J = {J:.2f} < score_off (J_off) = {s.score_off:.2f}"
    elif reason & R_HOLD_EXPIRED:
        cause = f"hold of {s.freeze_time:g} s ended with J = {J:.2f} >= score_off (J_off) = {s.score_off:.2f} or invalid signals"
    elif reason & R_RECOVERY_TEST:
        cause = f"recovery test passed: J < score_off (J_off) = {s.score_off:.2f} for {s.recovery_time:g} s"
    elif reason & (R_SENSOR_INVALID | R_DELAY | R_IMPLAUSIBLE):
        cause = _invalid_text(ev, cfg)
        if kind == EV_FALLBACK:
            cause += f" for {s.max_invalid_time:g} s"
    elif reason & R_TELEMETRY:
        cause = f"{int(ev['count'])} samples dropped"
    else:
        cause = f"reasons {', '.join(reason_names(reason)) or 'none'}"
    return f"{name}{_mode_change(ev)}: {cause}"


@attrs.frozen(eq=False)
class EventWindow:
    """Full sample records around an event: pre = the steps before it, post = from its step on."""

    pre: np.ndarray
    post: np.ndarray
    pre_expected: int
    post_expected: int

    @property
    def partial(self) -> bool:
        """True when a window is shorter than configured (run start or end, or dropped samples)."""
        return len(self.pre) < self.pre_expected or len(self.post) < self.post_expected


@attrs.frozen(eq=False)
class TypedEvent:
    """A kernel event record and what it means under its config."""

    index: int  # position in the run's event sequence
    record: np.ndarray  # one EVENT_DTYPE record (shape (1,))
    kind_name: str
    strategy_name: str
    reason_names: tuple[str, ...]
    contributions: dict[str, float]  # weighted score terms at the decision
    crossed: tuple[str, ...]  # the terms whose normalized metric crossed its scale
    thresholds: dict[str, Any]
    theta_before: np.ndarray
    theta_after: np.ndarray
    cov_before: np.ndarray  # diagonal of P (RLS)
    cov_after: np.ndarray
    persistence_s: float
    dwell_s: float  # inf when there was no earlier reset
    config_hash: str
    description: str
    severity: str
    t_ns: int

    @property
    def step(self) -> int:
        return int(self.record["step"][0])

    @property
    def kind(self) -> int:
        return int(self.record["kind"][0])


def typed_event(index: int, record, cfg: Config) -> TypedEvent:
    """Enrich the kernel event ``record`` (the ``index``-th event of a run under ``cfg``)."""
    ev = _record(record)
    one = np.zeros(1, EVENT_DTYPE)
    one[0] = ev
    p = cfg.adaptation.dimension
    reason = int(ev["reason"])
    dt = cfg.dt
    dwell = int(ev["dwell"])
    strategy = int(ev["strategy"])
    return TypedEvent(
        index=index,
        record=one,
        kind_name=EVENT_KIND_NAMES.get(int(ev["kind"]), f"kind_{int(ev['kind'])}"),
        strategy_name=STRATEGY_NAMES.get(strategy, "none"),
        reason_names=tuple(reason_names(reason)),
        contributions={name: float(v) for name, v in zip(TERM_NAMES, ev["terms"])},
        crossed=tuple(name for name, bit in zip(TERM_NAMES, TERM_BITS) if reason & bit),
        thresholds=cfg.thresholds(),
        theta_before=ev["theta_before"][:p].copy(),
        theta_after=ev["theta_after"][:p].copy(),
        cov_before=ev["cov_before"][:p].copy(),
        cov_after=ev["cov_after"][:p].copy(),
        persistence_s=int(ev["persistence"]) * dt,
        dwell_s=math.inf if dwell >= COUNT_CAP else dwell * dt,
        config_hash=cfg.hash,
        description=describe(ev, cfg),
        severity=SEVERITY.get(int(ev["kind"]), "INFO"),
        t_ns=int(ev["step"]) * dt_ns(cfg.dt),
    )


def dt_ns(dt: float) -> int:
    """The sample period in integer nanoseconds (timestamps are step * dt_ns)."""
    return round(dt * 1e9)


def window_lengths(cfg: Config) -> tuple[int, int]:
    """Samples in the pre- and post-trigger windows of ``cfg``."""
    return round(cfg.telemetry.pre_window / cfg.dt), round(cfg.telemetry.post_window / cfg.dt)


class WindowCutter:
    """Cuts pre/post windows out of the sample stream with bounded memory.

    Samples arrive in step order (with holes where the ring dropped some). The cutter keeps
    the last ``pre + post + block`` of them; an event's window is cut as soon as the stream
    has passed the end of its post window, so memory does not depend on the event count.
    """

    def __init__(self, dtype: np.dtype, pre: int, post: int, block: int):
        self.pre = pre
        self.post = post
        keep = pre + post + block + 1
        self._keep = keep
        self._buf = np.zeros(2 * keep, dtype)
        self._n = 0
        self._pending: list[tuple[int, int]] = []  # (event index, step), in arrival order
        self.last_step = -1

    def add_samples(self, block: np.ndarray) -> list[tuple[int, EventWindow]]:
        """Take a block of samples; return the windows this completes."""
        i = 0
        done = []
        while i < len(block):
            if self._n == len(self._buf):
                self._buf[: self._keep] = self._buf[self._n - self._keep : self._n]
                self._n = self._keep
            take = min(len(block) - i, len(self._buf) - self._n)
            self._buf[self._n : self._n + take] = block[i : i + take]
            self._n += take
            i += take
            self.last_step = int(self._buf["step"][self._n - 1])
            done.extend(self._complete(final=False))
        return done

    def add_event(self, index: int, step: int) -> list[tuple[int, EventWindow]]:
        self._pending.append((index, step))
        return self._complete(final=False)

    def close(self) -> list[tuple[int, EventWindow]]:
        """Cut every pending window with what has arrived (the run has ended)."""
        return self._complete(final=True)

    def recent(self) -> np.ndarray:
        """The most recent samples held (at most pre + post + block of them)."""
        return self._buf[max(0, self._n - self._keep) : self._n].copy()

    def _complete(self, final: bool) -> list[tuple[int, EventWindow]]:
        done = []
        still = []
        for index, step in self._pending:
            if final or self.last_step >= step + self.post - 1:
                done.append((index, self._cut(step)))
            else:
                still.append((index, step))
        self._pending = still
        return done

    def _cut(self, step: int) -> EventWindow:
        steps = self._buf["step"][: self._n]
        a = np.searchsorted(steps, step - self.pre, "left")
        b = np.searchsorted(steps, step, "left")
        c = np.searchsorted(steps, step + self.post, "left")
        return EventWindow(self._buf[a:b].copy(), self._buf[b:c].copy(), self.pre, self.post)


def cut_windows(samples: np.ndarray, events: np.ndarray, cfg: Config) -> list[EventWindow]:
    """The windows of ``events`` cut from a complete, step-ordered sample array."""
    pre, post = window_lengths(cfg)
    steps = samples["step"]
    out = []
    for ev in events:
        k = int(ev["step"])
        a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
        out.append(EventWindow(samples[a:b].copy(), samples[b:c].copy(), pre, post))
    return out
