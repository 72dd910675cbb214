"""Compiled loops around :func:`controller_step`: simulation into the sample ring, replay
over recorded inputs, and the externally driven single step.

Ring protocol (``rctl``, int64): [0] head = samples written, [1] tail = samples consumed
(set by the driver between blocks), [2] first step of the open gap, [3] samples in the
open gap, [4] samples dropped in all. A full ring never blocks the loop: the sample is
dropped and counted, and when room returns a telemetry-gap event (first step, count) is
written. Events are never dropped: a block returns early when the event ring is nearly
full, and the driver drains it. ``ectl`` (int64): [0] head, [1] tail.

The externally driven step also keeps an input journal (``inputs``, ``record_layout.INPUT_DTYPE``;
``ictl``: [0] head, [1] tail, [2] lost): the kernel inputs (step, y, r, elapsed) of every step
whose sample it drops, so the lost samples can be re-derived. A full journal counts the input as
lost instead (that gap is then unrecoverable). A step whose sample is kept writes nothing there.
"""

from __future__ import annotations

import math

import numpy as np

from ..record_layout import EV_TELEMETRY_GAP, R_TELEMETRY
from ..rings import (
    EVENT_HEAD,
    EVENT_TAIL,
    INPUT_HEAD,
    INPUT_LOST,
    INPUT_TAIL,
    RING_DROPPED,
    RING_GAP_COUNT,
    RING_GAP_START,
    RING_HEAD,
    RING_TAIL,
)
from ._jit import helper_jit, jit, python_entry_jit
from .controller import Signals, StepInput, _code, _controller_step, begin_event, controller_step, record_dimension
from .plant import advance, measure

EVENT_HEADROOM = 16


@helper_jit
def _claim_slot(ring, rctl):
    """Ring index for the next sample, or -1 when the ring is full (the sample is dropped)."""
    head = rctl[RING_HEAD]
    if head - rctl[RING_TAIL] < ring.shape[0]:
        return head & (ring.shape[0] - 1)  # capacities are powers of two
    return -1


@helper_jit
def _commit(q, st, ring, rctl, events, ectl, kept, k):
    if kept:
        if rctl[RING_GAP_COUNT] > 0:
            # the same claim-and-fill as every other event (every field written, so a
            # wrapped ring slot keeps nothing of its old event); the loop's signals at
            # the gap's close stand in, the score being unknown for the lost samples
            unknown = Signals(math.nan, math.nan, math.nan, math.nan, math.nan)
            slot = begin_event(q, st, events, ectl, _code(EV_TELEMETRY_GAP), _code(R_TELEMETRY), unknown, _code(q["p"]))
            ev = events[slot]
            ev["step"] = rctl[RING_GAP_START]
            ev["t"] = rctl[RING_GAP_START] * q["dt"]
            ev["strategy"] = -1
            ev["count"] = rctl[RING_GAP_COUNT]
            rctl[RING_GAP_COUNT] = 0
        rctl[RING_HEAD] += 1
    else:
        if rctl[RING_GAP_COUNT] == 0:
            rctl[RING_GAP_START] = k
        rctl[RING_GAP_COUNT] += 1
        rctl[RING_DROPPED] += 1


@jit
def simulate_block(prm, st, pp, ps, exo, k0, k1, ring, rctl, events, ectl, scratch):
    """Run the closed loop for steps k0..k1-1; return the step reached (< k1 if events must drain)."""
    q = prm[0]
    s = st[0]
    plant_p = pp[0]
    plant_s = ps[0]
    limit = events.shape[0] - EVENT_HEADROOM
    for k in range(k0, k1):
        if ectl[EVENT_HEAD] - ectl[EVENT_TAIL] > limit:
            return k
        ex = exo[np.uint64(k)]  # k >= 0: an unsigned index takes no negative-index wraparound
        slot = _claim_slot(ring, rctl)
        kept = slot >= 0
        rec = ring[slot] if kept else scratch[0]
        # exogenous inputs first, true state after the plant step: this order measured
        # ~25% faster than writing all of them after the step (store scheduling)
        rec["a_p"] = ex["a_p"]
        rec["b_p"] = ex["b_p"]
        rec["bias"] = ex["bias"]
        rec["noise"] = ex["noise"]
        rec["disturbance"] = ex["disturbance"]
        rec["dropout"] = ex["dropout"]
        rec["delay"] = ex["delay"]
        rec["elapsed"] = math.nan  # a simulated step has no measured cycle time
        y = measure(plant_p, plant_s, ex)
        inp = StepInput(y, ex["r"], ex["u_limit"], ex["age"], ex["overrun"])
        u = _controller_step(q, s, inp, rec, events, ectl, record_dimension(rec), True, True)
        advance(plant_p, plant_s, u, ex)
        rec["x"] = plant_s["x"]
        rec["x_actuator"] = plant_s["x_actuator"]
        rec["x_sensor"] = plant_s["x_sensor"]
        _commit(q, s, ring, rctl, events, ectl, kept, k)
    return k1


@jit
def plant_block(pp, ps, inputs, k0, k1, out):
    """Run the simulated plant alone over rows k0..k1-1 of recorded samples, driven by their recorded ``u_act``.

    :func:`simulate_block`'s step is ``measure`` (the plant gives y), the controller (y and the exogenous
    inputs give u_act), ``advance`` (u_act moves the plant); the controller's only input from the plant is y,
    the plant's only input from the controller is u_act. This is the plant's half of that step, the same two
    calls in the same order: out[i - k0] receives the y it measures from inputs[i]'s exogenous inputs and the
    state (x, x_actuator, x_sensor) after inputs[i]'s u_act is applied; no other field of ``out`` is written.
    Where it reproduces every recorded y and state, and :func:`replay_block` (the controller's half, driven by
    the recorded y) every controller field with u_act among them, the closed loop on the recorded inputs
    reproduces them too, step by step: each half receives at every step what it would receive from the other.
    """
    plant_p = pp[0]
    plant_s = ps[0]
    for i in range(k0, k1):
        plant_step(plant_p, plant_s, inputs[i], out[i - k0])


@helper_jit
def plant_step(plant_p, plant_s, ex, rec):
    """:func:`plant_block`'s step: rec's y measured from the recorded sample ``ex``, then ex's u_act applied and
    the state written to rec (x, x_actuator, x_sensor)."""
    rec["y"] = measure(plant_p, plant_s, ex)
    advance(plant_p, plant_s, ex["u_act"], ex)
    rec["x"] = plant_s["x"]
    rec["x_actuator"] = plant_s["x_actuator"]
    rec["x_sensor"] = plant_s["x_sensor"]


@jit
def replay_block(prm, st, inputs, k0, k1, out, events, ectl):
    """Re-run the controller over recorded inputs (y, r, u_limit, age, overrun) into ``out``.

    Samples i in k0..k1-1 of ``inputs`` drive the controller; out[i] receives the new
    record. Returns the index reached (< k1 if the event ring must drain first).
    """
    q = prm[0]
    s = st[0]
    limit = events.shape[0] - EVENT_HEADROOM
    for i in range(k0, k1):
        if ectl[EVENT_HEAD] - ectl[EVENT_TAIL] > limit:
            return i
        src = inputs[i]
        controller_step(q, s, src["y"], src["r"], src["u_limit"], src["age"], src["overrun"], out[i], events, ectl)
    return k1


@jit
def _journal_input(inputs, ictl, k, y, r, elapsed):
    """The inputs of step k, whose sample is dropped, into the journal (or counted lost when it is full)."""
    head = ictl[INPUT_HEAD]
    if head - ictl[INPUT_TAIL] < inputs.shape[0]:
        entry = inputs[head & (inputs.shape[0] - 1)]  # capacities are powers of two
        entry["step"] = k
        entry["y"] = y
        entry["r"] = r
        entry["elapsed"] = elapsed
        ictl[INPUT_HEAD] = head + 1
    else:
        ictl[INPUT_LOST] += 1


@python_entry_jit
def external_step(prm, st, ring, rctl, events, ectl, scratch, inputs, ictl, y, r, elapsed):
    """One externally driven step (a rig's own I/O): returns u_act.

    ``elapsed`` is the caller's measured duration of the previous cycle in seconds; more
    than overrun_budget * dt flags a timing overrun for this sample. A dropped sample's
    inputs go to the journal ``inputs`` (see the module doc). The buffers come first and the
    step's inputs last, so that Python binds the buffers once (``functools.partial``) and
    calls this entry point itself: no jitclass, whose method passed the nine arrays on at
    ~90 ns per call (a reference count taken and released on each) and compiled in every process.
    """
    q = prm[0]
    s = st[0]
    overrun = 1 if elapsed > q["overrun_budget"] * q["dt"] else 0
    slot = _claim_slot(ring, rctl)
    kept = slot >= 0
    if not kept:
        _journal_input(inputs, ictl, s["k"], y, r, elapsed)
    rec = ring[slot] if kept else scratch[0]
    rec["elapsed"] = elapsed  # the overrun flag's evidence: replay derives nothing else from it
    inp = StepInput(y, r, math.inf, 0.0, overrun)
    u = _controller_step(q, s, inp, rec, events, ectl, record_dimension(rec), True, True)
    _commit(q, s, ring, rctl, events, ectl, kept, s["k"] - 1)
    return u
