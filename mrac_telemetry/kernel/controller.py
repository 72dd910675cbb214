"""One controller step: reference model, control, adaptive law, monitors, supervisor.

:func:`controller_step` is the single implementation of the monitored MRAC. The live
simulation, the externally driven step API, replay (verify/shadow/resimulate) and the
threshold sweep all call it; only where the measurement comes from differs.

Order within a step (the seed's): x_m advances; u = theta' phi is commanded and clipped;
e = y - x_m; theta advances by the law and is projected; the monitors advance; the score
is formed; the supervisor decides (and may jump theta).

A step is two halves. :func:`_sense` is what the measurements alone determine: the
reference model, the implementation checks, the regressor, the law's drive, E, G and
lambda_min, and the error and excitation terms of the score. The state half, the rest of
:func:`_controller_step`, depends on theta, P and the supervisor. Their operations are
those of one step in the seed's order (no result of one half is read by the other before it
is formed), so the split changes no bit.

The state half is itself a sequence of inline-compiled pieces, each one concept:
:func:`_control`, :func:`_adapt_and_project`, :func:`_monitor_and_score`, the overflow
check and reset (:func:`_overflowed`, :func:`_overflow_reset`), the implementation-condition
events (:func:`_condition_events`), the supervisor (:func:`_supervise`), and the record
(:func:`_record_monitors`, :func:`_record_rest`). Inlined at numba's level, they compile to
the single body they were cut from, with the same operations in the same order. What
travels between them goes in named tuples: :data:`StepInput` (a sample's inputs),
:data:`Sensed` (what :func:`_sense` hands on) and :data:`Signals` (what an event records).

The step is inlined (at numba's level) into its loops: :func:`controller_step` (replay),
the live loops (``loops.py``) and the threshold sweep's loops. A call of a whole step with
its dozen arguments costs a third of the step, and inlined, LLVM keeps the parameters in
registers across the loop. Each inlined body costs seconds of compilation, so each loop
compiles the one body for the dimension p its sample record carries
(:func:`record_dimension`): the seed's run compiles one step body, for p = 2.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np
from numba.core import errors, types
from numba.extending import intrinsic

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
    INVALID_MASK,
    MODE_FALLBACK,
    MODE_HOLD,
    MODE_NORMAL,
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
)
from ..record_layout import STRATEGY_COVARIANCE as _COV
from ..record_layout import STRATEGY_COVARIANCE_HARD as _COV_HARD
from ..record_layout import STRATEGY_COVARIANCE_SOFT as _COV_SOFT
from ..record_layout import STRATEGY_FALLBACK as _FALLBACK
from ..record_layout import STRATEGY_FREEZE as _FREEZE
from ..record_layout import STRATEGY_HARD as _HARD
from ..record_layout import STRATEGY_SOFT as _SOFT
from ._jit import helper_jit, inline_jit, jit
from .law import adapt_inline, fill_regressor, integrate_inline, measured_law
from .layout import COUNT_CAP, SUP_HYBRID
from .monitors import (
    boundary_ratio,
    crossing_bits,
    score,
    signal_terms,
    state_score,
    update_signal_monitors,
    update_state_monitors,
)

# A typed (not literal) integer for begin_event's kind, reason and p: numba compiles a called
# function once per literal argument, and the bare EV_*/R_* codes compiled it 19 times.
_code = np.int64

# What drives one step: the measured output y, the reference r, the actuator limit in force,
# the measurement's age (s) and the overrun flag of the previous step.
StepInput = namedtuple("StepInput", ["y", "r", "u_limit", "age", "overrun"])
# The step's signals that an event records: score J, boundary ratio B, measured y, error e,
# and the control u in force before the action (all float64).
Signals = namedtuple("Signals", ["J", "B", "y", "e", "u"])
# What the measurement half hands the state half: error e, the implementation-condition
# reason bits, and whether |e| is within the dead-zone threshold (the parameter ``dead_zone``).
Sensed = namedtuple("Sensed", ["e", "reason", "in_dead_zone"])


@helper_jit
def control_output(q, gains, phi, p):
    """u = gains' phi, accumulated like the seed's theta[0]*x + theta[1]*r."""
    u = gains[0] * phi[0]
    for i in range(1, p):
        u = u + gains[i] * phi[i]
    return u


@helper_jit
def begin_event(q, st, events, ectl, kind, reason, sig, p):
    """Claim the next event slot, fill what is known before the action (sig: :data:`Signals`),
    return the slot."""
    slot = ectl[0] & (events.shape[0] - 1)  # capacities are powers of two
    ectl[0] += 1
    ev = events[slot]
    k = st["k"]
    ev["step"] = k
    ev["t"] = k * q["dt"]
    ev["kind"] = kind
    ev["strategy"] = q["strategy"]
    ev["reason"] = reason
    ev["mode_before"] = st["mode"]
    ev["mode_after"] = st["mode"]
    ev["persistence"] = min(st["exceed"], COUNT_CAP)
    ev["dwell"] = min(st["since_reset"], COUNT_CAP)
    ev["count"] = 0
    ev["score"] = sig.J
    for i in range(5):
        ev["terms"][i] = st["terms"][i]
    ev["E"] = st["E"]
    ev["R"] = st["R"]
    ev["B"] = sig.B
    ev["lambda_min"] = st["lambda_min"]
    ev["S"] = st["S"]
    ev["y"] = sig.y
    ev["e"] = sig.e
    ev["u_before"] = sig.u
    ev["u_after"] = sig.u
    theta = st["theta"]
    P = st["P"]
    for i in range(ev["theta_before"].shape[0]):
        if i < p:
            ev["theta_before"][i] = theta[i]
            ev["theta_after"][i] = theta[i]
            ev["cov_before"][i] = P[i, i]
            ev["cov_after"][i] = P[i, i]
        else:
            ev["theta_before"][i] = 0.0
            ev["theta_after"][i] = 0.0
            ev["cov_before"][i] = 0.0
            ev["cov_after"][i] = 0.0
    return slot


@helper_jit  # a decision's path: called, not inlined
def decision_bits(q, st, sig, override):
    """The reason bits of a decision on this step's score: the terms that crossed
    (:func:`crossing_bits` on ``st["terms"]`` and sig.B) and the near-bound override."""
    bits = crossing_bits(q, st["terms"], sig.B)
    if override:
        bits |= R_NEAR_BOUND
    return bits


@helper_jit
def end_event(q, st, events, slot, u_after, p):
    """Fill what the action changed."""
    ev = events[slot]
    ev["mode_after"] = st["mode"]
    ev["u_after"] = u_after
    theta = st["theta"]
    P = st["P"]
    for i in range(p):
        ev["theta_after"][i] = theta[i]
        ev["cov_after"][i] = P[i, i]


@helper_jit
def current_gains_output(q, st, phi, p):
    if st["mode"] == MODE_FALLBACK:
        return control_output(q, q["fallback_gains"], phi, p)
    return control_output(q, st["theta"], phi, p)


@helper_jit
def start_bumpless(q, st, u_old, u_new):
    """Bumpless transfer from the controller that produced u_old to the one giving u_new."""
    if q["bumpless"] == 1:
        st["blend_offset"] = u_old - u_new
        st["blend_left"] = q["n_blend"]
    elif q["bumpless"] == 2:
        st["rate_active"] = 1


@helper_jit
def reset_covariance(q, st, alpha, p):
    """P+ = (1 - alpha) P- + alpha P0 with P0 = rls_p0 I (convex: stays positive definite)."""
    P = st["P"]
    p0 = q["rls_p0"]
    for i in range(p):
        for j in range(p):
            target = p0 if i == j else 0.0
            P[i, j] = (1.0 - alpha) * P[i, j] + alpha * target


@helper_jit
def soft_reset(q, theta, rho, p):
    """theta+ = (1 - rho) theta- + rho theta_s (the seed's expression)."""
    safe = q["theta_safe"]
    for i in range(p):
        theta[i] = (1.0 - rho) * theta[i] + rho * safe[i]


@helper_jit
def hard_reset(q, theta, p):
    safe = q["theta_safe"]
    for i in range(p):
        theta[i] = safe[i]


@helper_jit
def enter_fallback(q, st, events, ectl, reason, sig, p):
    u_cmd = sig.u
    slot = begin_event(q, st, events, ectl, _code(EV_FALLBACK), reason, sig, _code(p))
    st["mode"] = MODE_FALLBACK
    st["since_switch"] = 0
    st["freeze"] = 0
    st["recovery"] = 0
    u_new = control_output(q, q["fallback_gains"], st["phi"], p)
    start_bumpless(q, st, u_cmd, u_new)
    end_event(q, st, events, slot, u_new, p)


@helper_jit
def reset_action(q, st, events, ectl, reason, sig, p):
    """The configured parameter action when the persistent alarm fires (hybrid mode)."""
    strategy = q["strategy"]
    if strategy == _FREEZE:
        kind = EV_FREEZE
    elif strategy == _SOFT:
        kind = EV_SOFT_RESET
    elif strategy == _HARD:
        kind = EV_HARD_RESET
    elif strategy == _FALLBACK:
        kind = EV_FALLBACK
    else:
        kind = EV_COVARIANCE_RESET
    u_cmd = sig.u
    slot = begin_event(q, st, events, ectl, kind, reason, sig, _code(p))
    theta = st["theta"]
    if strategy == _SOFT or strategy == _COV_SOFT:
        soft_reset(q, theta, q["reset_fraction"], p)
    elif strategy == _HARD or strategy == _COV_HARD:
        hard_reset(q, theta, p)
    if strategy == _COV or strategy == _COV_SOFT or strategy == _COV_HARD:
        reset_covariance(q, st, q["covariance_reset_fraction"], p)
    st["since_switch"] = 0
    if strategy == _FALLBACK:
        st["mode"] = MODE_FALLBACK
        st["recovery"] = 0
    else:
        st["mode"] = MODE_HOLD
        st["freeze"] = q["n_freeze"]
    st["alarm"] = 1
    st["exceed"] = 0
    st["since_reset"] = 0
    st["blocked_reported"] = 0
    st["last_reset_time"] = st["k"] * q["dt"]
    st["n_resets"] += 1
    u_new = current_gains_output(q, st, st["phi"], p)
    start_bumpless(q, st, u_cmd, u_new)
    end_event(q, st, events, slot, u_new, p)


@inline_jit  # into the step, and into the sweep's light step (a call costs ~3 ns of 7)
def _supervise_seed(q, st, events, ectl, sig, override, p):
    """The seed's supervisor: leaky persistence counter, hysteresis alarm, dwell, soft reset, freeze.

    override: the score's near-bound override (0 or 1); a decision's reason bits are formed
    only when it acts (:func:`decision_bits`)."""
    J = sig.J
    if J > q["score_on"]:
        st["exceed"] += 1
    elif J < q["release_level"]:
        st["exceed"] = max(0, st["exceed"] - q["persistence_decrement"])
    t = st["k"] * q["dt"]
    persistent = st["exceed"] * q["dt"] >= q["persistence_time"]
    dwell_satisfied = t - st["last_reset_time"] >= q["dwell_time"]
    if (not st["alarm"]) and persistent and dwell_satisfied:
        st["alarm"] = 1
        bits = decision_bits(q, st, sig, override)
        slot = begin_event(q, st, events, ectl, _code(EV_SOFT_RESET), R_SCORE | bits, sig, _code(p))
        soft_reset(q, st["theta"], q["reset_fraction"], p)
        st["freeze"] = q["n_freeze"]
        st["last_reset_time"] = t
        st["exceed"] = 0
        st["since_reset"] = 0
        st["n_resets"] += 1
        end_event(q, st, events, slot, sig.u, p)
    if st["alarm"] and J < q["score_off"]:
        st["alarm"] = 0


@helper_jit  # an event path: called, not inlined (less to compile into every step)
def _recover(q, st, events, ectl, sig, bits, p):
    """FALLBACK -> HOLD after the recovery test: adaptation restarts from theta_s and P0."""
    slot = begin_event(q, st, events, ectl, _code(EV_RECOVER), R_RECOVERY_TEST | bits, sig, _code(p))
    # the estimate that failed its hold is not trusted again: adaptation restarts from
    # the validated theta_s (and P0), so a recovered loop cannot fall back on the same theta
    hard_reset(q, st["theta"], p)
    reset_covariance(q, st, 1.0, p)
    st["mode"] = MODE_HOLD
    st["since_switch"] = 0
    st["freeze"] = q["n_freeze"]
    st["recovery"] = 0
    st["exceed"] = 0
    u_new = control_output(q, st["theta"], st["phi"], p)
    start_bumpless(q, st, sig.u, u_new)
    end_event(q, st, events, slot, u_new, p)


@inline_jit  # into the step, and into the sweep's light step (a call costs ~3 ns of 7)
def _supervise_hybrid(q, st, events, ectl, sig, override, valid, p):
    """Section 7 state machine: NORMAL -> RESET -> HOLD -> NORMAL | FALLBACK -> HOLD.

    override as for :func:`_supervise_seed`: the reason bits are formed where it acts."""
    J = sig.J
    if J > q["score_on"]:
        st["exceed"] = min(st["exceed"] + 1, COUNT_CAP)
    elif J < q["release_level"]:
        st["exceed"] = max(0, st["exceed"] - q["persistence_decrement"])
    persistent = st["exceed"] >= q["n_persist"]
    dwell_satisfied = st["since_reset"] >= q["n_dwell"]
    below_off = J < q["score_off"]
    if (not valid) and st["invalid_run"] >= q["n_invalid"] and st["mode"] != MODE_FALLBACK:
        enter_fallback(q, st, events, ectl, R_SENSOR_INVALID | decision_bits(q, st, sig, override), sig, p)
    mode = st["mode"]
    if mode == MODE_NORMAL:
        if persistent:
            if dwell_satisfied:
                reset_action(q, st, events, ectl, R_SCORE | decision_bits(q, st, sig, override), sig, p)
            else:
                st["alarm"] = 1
            if not dwell_satisfied and not st["blocked_reported"]:
                # once per dwell period: a score hovering near J_off would otherwise re-arm it often
                st["blocked_reported"] = 1
                bits = decision_bits(q, st, sig, override)
                slot = begin_event(
                    q, st, events, ectl, _code(EV_DWELL_BLOCKED), R_SCORE | R_DWELL | bits, sig, _code(p)
                )
                end_event(q, st, events, slot, sig.u, p)
    elif mode == MODE_HOLD:
        if st["freeze"] == 0:
            if valid and below_off:
                bits = decision_bits(q, st, sig, override)
                slot = begin_event(q, st, events, ectl, _code(EV_MODE_CHANGE), R_SCORE_CLEARED | bits, sig, _code(p))
                st["mode"] = MODE_NORMAL
                st["since_switch"] = 0
                st["exceed"] = 0
                end_event(q, st, events, slot, sig.u, p)
            else:
                enter_fallback(q, st, events, ectl, R_HOLD_EXPIRED | decision_bits(q, st, sig, override), sig, p)
    else:
        if valid and below_off:
            st["recovery"] += 1
        else:
            st["recovery"] = 0
        # the dwell time holds for every switch, so FALLBACK and HOLD cannot flap
        if st["recovery"] >= q["n_recovery"] and dwell_satisfied and st["since_switch"] >= q["n_dwell"]:
            _recover(q, st, events, ectl, sig, decision_bits(q, st, sig, override), p)
    if st["alarm"] and below_off:
        st["alarm"] = 0


@inline_jit
def _sense(q, st, inp, p):
    """The measurement half of a step (see the module doc); returns :data:`Sensed`."""
    dt = q["dt"]
    y = inp.y
    r = inp.r
    st["x_m"] = st["x_m"] + dt * (q["a_m"] * st["x_m"] + q["b_m"] * r)
    x_m = st["x_m"]

    # implementation-condition checks (section 5.5)
    reason = 0
    if not math.isfinite(y) or abs(y) > q["sensor_limit"]:
        reason |= R_SENSOR_INVALID
    if inp.age > q["max_delay"]:
        reason |= R_DELAY
    y_ctrl = st["y_last"] if reason & R_SENSOR_INVALID else y
    e = y_ctrl - x_m
    if abs(e) > q["plausibility_limit"]:
        reason |= R_IMPLAUSIBLE
    if inp.overrun:
        reason |= R_OVERRUN
    valid = (reason & INVALID_MASK) == 0
    if valid:
        st["y_last"] = y
    fill_regressor(q, y_ctrl, r, st["phi"])
    in_dead_zone = measured_law(q, st, e, p)
    update_signal_monitors(q, st, e, st["phi"], valid, p)
    signal_terms(q, st["E"], st["lambda_min"], st["terms"])
    return Sensed(e, reason, in_dead_zone)


@inline_jit
def _control(q, st, u_limit, p):
    """The active gains' u = gains' phi with bumpless transfer and the rate limit, then the
    actuator limit; returns (u_cmd, u_act)."""
    u = current_gains_output(q, st, st["phi"], p)
    if st["blend_left"] > 0:
        u = u + st["blend_offset"] * (st["blend_left"] / q["n_blend"])
        st["blend_left"] -= 1
    if st["rate_active"]:
        step = q["control_rate_limit"] * q["dt"]
        lo = st["u_prev"] - step
        hi = st["u_prev"] + step
        if u < lo:
            u = lo
        elif u > hi:
            u = hi
        else:
            st["rate_active"] = 0
    u_cmd = u
    limit = min(q["control_limit"], u_limit)
    u_act = max(-limit, min(limit, u_cmd))
    return u_cmd, u_act


@inline_jit
def _adapt_and_project(q, st, e, in_dead_zone, valid, p):
    """The adaptive law (no drive while frozen, outside NORMAL or on an invalid sample), then
    the integration and projection of theta; returns (adaptation_suppressed, projected)."""
    theta_dot = st["theta_dot"]
    adaptation_suppressed = 0
    if st["freeze"] > 0:
        for i in range(p):
            theta_dot[i] = 0.0
        st["freeze"] -= 1
    elif st["mode"] != MODE_NORMAL or not valid:
        for i in range(p):
            theta_dot[i] = 0.0
    else:
        adaptation_suppressed = adapt_inline(q, st, e, in_dead_zone, theta_dot, p)
    projected = integrate_inline(q, st["theta"], theta_dot, st["P"], st["work"], st["work2"], p)
    return adaptation_suppressed, projected


@inline_jit
def _monitor_and_score(q, st, u_cmd, u_act, valid, p):
    """The step counters, the state monitors and the composite score; returns (B, J, override)."""
    st["since_reset"] = min(st["since_reset"] + 1, COUNT_CAP)
    st["since_switch"] = min(st["since_switch"] + 1, COUNT_CAP)
    if valid:
        st["invalid_run"] = 0
    else:
        st["invalid_run"] += 1
    update_state_monitors(q, st, st["theta_dot"], u_cmd, u_act, p)
    B = boundary_ratio(q, st["theta"], p)
    J, override = state_score(q, st["R"], B, st["S"], st["terms"])
    return B, J, override


@inline_jit
def _overflowed(theta, J, p):
    """A non-finite score or estimate (numerical overflow)."""
    overflow = not math.isfinite(J)
    for i in range(p):
        if not math.isfinite(theta[i]):
            overflow = True
    return overflow


@helper_jit  # an event path: called, not inlined (less to compile into every step)
def _overflow_reset(q, st, events, ectl, sig, p):
    """Sanitize after an overflow: theta_s, P0, monitors cleared; returns the new (B, J, override)."""
    # a persisting cause (e.g. an absurd but in-range input) is reported once, then sanitized
    st["overflow_run"] += 1
    slot = -1
    if st["overflow_run"] == 1:
        slot = begin_event(q, st, events, ectl, _code(EV_HARD_RESET), _code(R_OVERFLOW), sig, _code(p))
    theta = st["theta"]
    hard_reset(q, theta, p)
    P = st["P"]
    for i in range(p):
        for j in range(p):
            P[i, j] = q["rls_p0"] if i == j else 0.0
    st["E"] = 0.0
    st["R"] = 0.0
    st["S"] = 0.0
    st["n_resets"] += 1
    st["since_reset"] = 0
    if q["supervisor"] == SUP_HYBRID:
        st["mode"] = MODE_FALLBACK
        st["since_switch"] = 0
        st["recovery"] = 0
    else:
        st["freeze"] = q["n_freeze"]
    if slot >= 0:
        end_event(q, st, events, slot, sig.u, p)
    B = boundary_ratio(q, theta, p)
    J, override = score(q, st["E"], st["R"], B, st["S"], st["lambda_min"], st["terms"])
    return B, J, override


@inline_jit
def _condition_events(q, st, events, ectl, sig, reason, overrun, p):
    """The events of the implementation conditions: a sensor-invalid run starts, an overrun run starts."""
    if st["invalid_run"] == 1:
        slot = begin_event(q, st, events, ectl, _code(EV_SENSOR_INVALID), reason, sig, _code(p))
        end_event(q, st, events, slot, sig.u, p)
    if overrun:
        st["overrun_run"] += 1
        if st["overrun_run"] == 1:
            slot = begin_event(q, st, events, ectl, _code(EV_OVERRUN), _code(R_OVERRUN), sig, _code(p))
            end_event(q, st, events, slot, sig.u, p)
    else:
        st["overrun_run"] = 0


@inline_jit
def _supervise(q, st, events, ectl, sig, override, valid, p):
    """The configured supervisor on this step's score; the reasons of a decision (the score
    terms that crossed) are formed only when it acts: nothing it does changes them before."""
    if q["supervisor"] == SUP_HYBRID:
        _supervise_hybrid(q, st, events, ectl, sig, override, valid, p)
    else:
        _supervise_seed(q, st, events, ectl, sig, override, p)


@inline_jit
def _record_monitors(st, rec, B, J, valid):
    """The part of the sample record a sweep shares: the monitor signals and the score."""
    rec["E"] = st["E"]
    rec["R"] = st["R"]
    rec["B"] = B
    rec["lambda_min"] = st["lambda_min"]
    rec["S"] = st["S"]
    rec["J"] = J
    rec["sensor_invalid"] = 0 if valid else 1


@inline_jit
def _record_rest(q, st, rec, inp, x_m, sig, u_act, flags, n_events, p):
    """The rest of the sample record; flags = (reason, override, adaptation_suppressed, projected)."""
    # The record's field keeps the log format's name ``dead_zone`` (record_layout.py says what it means).
    k = st["k"]
    rec["step"] = k
    rec["t"] = k * q["dt"]
    rec["r"] = inp.r
    rec["x_m"] = x_m
    rec["y"] = inp.y
    rec["u_cmd"] = sig.u
    rec["u_act"] = u_act
    rec["e"] = sig.e
    phi = st["phi"]
    theta = st["theta"]
    theta_dot = st["theta_dot"]
    for i in range(p):
        rec["phi"][i] = phi[i]
        rec["theta"][i] = theta[i]
        rec["theta_dot"][i] = theta_dot[i]
    terms = st["terms"]
    rec["c_error"] = terms[0]
    rec["c_boundary"] = terms[1]
    rec["c_rate"] = terms[2]
    rec["c_saturation"] = terms[3]
    rec["c_excitation"] = terms[4]
    trace = 0.0
    for i in range(p):
        trace += st["P"][i, i]
    rec["cov_trace"] = trace
    rec["mode"] = st["mode"]
    rec["persistence"] = st["exceed"]
    # the dwell steps still blocking a reset (0: none), not the steps since the last reset: that
    # count starts at COUNT_CAP (no reset yet), a sentinel that wrecks a plot's autoscaling
    rec["dwell"] = max(0, q["n_dwell"] - st["since_reset"])
    reason, override, adaptation_suppressed, projected = flags
    rec["reason"] = reason | (R_NEAR_BOUND if override else 0)
    rec["events"] = n_events
    rec["frozen"] = 1 if (st["freeze"] > 0 or st["mode"] != MODE_NORMAL) else 0
    rec["alarm"] = st["alarm"]
    rec["dead_zone"] = adaptation_suppressed
    rec["projection"] = projected
    rec["overrun"] = 1 if inp.overrun else 0
    rec["override"] = override
    rec["u_limit"] = inp.u_limit
    rec["age"] = inp.age


@inline_jit
def _controller_step(q, st, inp, rec, events, ectl, p, full, supervised):
    """Advance the monitored controller by one sample; write its record; return u_act.

    q, st: parameter and state records; inp: the step's :data:`StepInput`.
    rec: the sample record to fill; events/ectl: the event ring and its [head, tail].
    p: the parameter dimension (a compile-time constant: :func:`record_dimension`).
    full: write the whole sample record (else only the monitor signals a sweep shares).
    supervised=False leaves the supervisor out, for a controller whose supervisor never acts
    (a threshold sweep's shared trajectory, whose parameters give score_on = inf: the seed
    supervisor then only compares); state, record and events are otherwise the same.
    """
    sensed = _sense(q, st, inp, p)
    # the state half, in this body rather than a function of its own: numba's inliner copies
    # an inlined callee's whole body at every level, so one level fewer is seconds less compile
    events_before = ectl[0]
    x_m = st["x_m"]
    e = sensed.e
    reason = sensed.reason
    valid = (reason & INVALID_MASK) == 0
    u_cmd, u_act = _control(q, st, inp.u_limit, p)
    adaptation_suppressed, projected = _adapt_and_project(q, st, e, sensed.in_dead_zone, valid, p)
    B, J, override = _monitor_and_score(q, st, u_cmd, u_act, valid, p)
    overflow = _overflowed(st["theta"], J, p)
    if overflow:
        B, J, override = _overflow_reset(q, st, events, ectl, Signals(J, B, inp.y, e, u_cmd), p)
    else:
        st["overflow_run"] = 0
    sig = Signals(J, B, inp.y, e, u_cmd)
    _condition_events(q, st, events, ectl, sig, reason, inp.overrun, p)
    if supervised and not overflow:
        _supervise(q, st, events, ectl, sig, override, valid, p)
    st["u_prev"] = u_cmd
    _record_monitors(st, rec, B, J, valid)
    if full:
        flags = (reason, override, adaptation_suppressed, projected)
        _record_rest(q, st, rec, inp, x_m, sig, u_act, flags, ectl[0] - events_before, p)
    st["k"] += 1
    return u_act


# Public entry points. Loops over the parameter vector run with a compile-time trip count,
# which LLVM unrolls: about a third of the step's cost on the seed's p = 2.


def _record_dimension_type(rec):
    """p of a sample record type: the length of its ``theta`` field (a sample record is sized to p)."""
    theta = rec.typeof("theta") if isinstance(rec, types.Record) and "theta" in rec.fields else None
    if not isinstance(theta, types.NestedArray) or theta.ndim != 1:
        raise errors.TypingError(f"a sample record with a theta[p] field was expected, got {rec}")
    return theta.shape[0]


@intrinsic
def _record_dimension(typingctx, rec):
    p = _record_dimension_type(rec)

    def codegen(context, builder, signature, args):
        return context.get_constant(types.int64, p)

    # typed as the literal p: the step and the functions it calls compile for this p as a
    # constant, and LLVM unrolls their loops over the parameter vector
    return types.literal(p)(rec), codegen


if numba.config.DISABLE_JIT:

    def record_dimension(rec):
        """The parameter dimension p of the sample record ``rec`` (plain Python)."""
        return rec["theta"].shape[0]

else:
    # the parameter dimension p of a sample record: compiled, the constant of its type
    record_dimension = _record_dimension


@jit
def controller_step(q, st, y, r, u_limit, age, overrun, rec, events, ectl):
    """Advance the monitored controller by one sample; write its record; return u_act.

    q, st: parameter and state records; y: measured output (may be NaN); r: reference;
    u_limit: actuator limit in force (inf when only control_limit applies); age: seconds
    since y was sampled; overrun: 1 when the previous step overran its budget.
    rec: the sample record to fill; events/ectl: the event ring and its [head, tail].
    """
    inp = StepInput(y, r, u_limit, age, overrun)
    return _controller_step(q, st, inp, rec, events, ectl, record_dimension(rec), True, True)


@jit
def supervise_seed(q, st, events, ectl, sig, override):
    """The seed's supervisor (see :func:`_supervise_seed`); sig: :data:`Signals`."""
    if q["p"] == 2:
        _supervise_seed(q, st, events, ectl, sig, override, 2)
    else:
        _supervise_seed(q, st, events, ectl, sig, override, q["p"])


@jit
def supervise_hybrid(q, st, events, ectl, sig, override, valid):
    """The section-7 state machine (see :func:`_supervise_hybrid`); sig: :data:`Signals`."""
    if q["p"] == 2:
        _supervise_hybrid(q, st, events, ectl, sig, override, valid, 2)
    else:
        _supervise_hybrid(q, st, events, ectl, sig, override, valid, q["p"])
