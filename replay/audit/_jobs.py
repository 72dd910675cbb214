"""Compiled driver for the margin search: many short kernel replays, each from its own state.

A *job* is one configuration's open-loop replay of the recorded inputs from step k0 to k1
(exclusive), started from a given controller state (the recorded run's state at a sync
point, or the initial state). It stops at the first event of the wanted kind whose step lies
in [lo, hi] and reports that step (-1: none). Every step is the kernel's own
step (``kernel.sweep._own_step``: ``controller_step`` writing only the monitor signals); nothing here computes a monitor, a law or a decision.
"""

from __future__ import annotations

import numba
import numpy as np

from mrac_telemetry.kernel._jit import jit, parallel_jit
from mrac_telemetry.kernel.controller import StepInput
from mrac_telemetry.kernel.sweep import Inputs, _own_step
from mrac_telemetry.record_layout import (
    EV_COVARIANCE_RESET,
    EV_FALLBACK,
    EV_FREEZE,
    EV_HARD_RESET,
    EV_SOFT_RESET,
    EVENT_DTYPE,
)

ANY_INTERVENTION = 0  # target kind: any reset, freeze or fallback
EVENT_RING = 16  # a step emits at most 5 events; drained after every step
ECTL_STRIDE = 8  # int64 words per job's [head, tail]: one 64-byte cache line


@jit
def _matches(kind, target):
    if target == ANY_INTERVENTION:
        return (
            kind == EV_SOFT_RESET
            or kind == EV_HARD_RESET
            or kind == EV_COVARIANCE_RESET
            or kind == EV_FREEZE
            or kind == EV_FALLBACK
        )
    return kind == target


@jit
def run_job(q, s, inp, k0, k1, target, lo, hi, rec, ev, ctl):
    """Replay steps k0..k1-1 of ``inp`` (an Inputs) from state s; the step of the first matching
    event in [lo, hi], else -1."""
    mask = ev.shape[0] - 1
    for k in range(k0, k1):
        _own_step(q, s, StepInput(inp.y[k], inp.r[k], inp.u_limit[k], inp.age[k], inp.overrun[k]), rec, ev, ctl)
        while ctl[1] < ctl[0]:
            e = ev[ctl[1] & mask]
            ctl[1] += 1
            if _matches(e["kind"], target) and lo <= e["step"] <= hi:
                ctl[1] = ctl[0]
                return e["step"]
    return -1


@parallel_jit
def run_jobs(prms, states, inp, k0, k1, target, lo, hi, scratch, events, ectl, found):
    for j in numba.prange(prms.shape[0]):
        found[j] = run_job(
            prms[j], states[j], inp, k0[j], k1[j], target[j], lo[j], hi[j], scratch[j], events[j], ectl[j]
        )


def run_batch(prms, states, inputs, k0, k1, target, lo, hi, sample_dtype) -> np.ndarray:
    """Run every job (rows of the arrays) in parallel; the found step per job (-1: none).

    ``states`` is consumed (each row ends in the job's final state)."""
    n = len(prms)
    found = np.full(n, -1, np.int64)
    if n == 0:
        return found
    scratch = np.zeros(n, sample_dtype)
    events = np.zeros((n, EVENT_RING), EVENT_DTYPE)
    ectl = np.zeros((n, ECTL_STRIDE), np.int64)  # a cache line per job: no false sharing between threads
    inp = Inputs(*inputs)
    # longest jobs first: the threads then finish together
    order = np.argsort(-(np.asarray(k1) - np.asarray(k0)), kind="stable")
    ordered = np.ascontiguousarray(states[order])
    with numba.parallel_chunksize(1):
        run_jobs(
            prms[order],
            ordered,
            inp,
            np.ascontiguousarray(k0[order]),
            np.ascontiguousarray(k1[order]),
            np.ascontiguousarray(target[order]),
            np.ascontiguousarray(lo[order]),
            np.ascontiguousarray(hi[order]),
            scratch,
            events,
            ectl,
            found,
        )
    states[order] = ordered
    out = np.empty(n, np.int64)
    out[order] = found
    return out
