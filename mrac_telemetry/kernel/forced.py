"""Forced replay: :func:`controller_step` over recorded inputs, with the recorded parameter
estimate and freeze counter injected into the state before each step.

A log that does not carry the controller's full state (the seed's 15-column CSV, written
with as few as 12 significant digits) cannot be replayed free-running to 1e-9: the
estimate would integrate the rounding of every row. Injecting the recorded estimate
entering each step (the previous row's theta) keeps every step anchored to the recording,
so the recomputed monitors and score differ from the recorded ones only by the rounding
of the file. The step itself is the unchanged kernel step.

What is injected and how forcing ends travel together in a :data:`Forcing`: theta[i] the
estimate entering step i; freeze[i] the freeze counter entering step i (injected only when
``force_freeze``); alarm[i], frozen[i] the recorded flags; ``ctl`` (int64): [0] 1 while
forcing, 0 once stopped; [1] the step at which forcing stopped (-1 while forcing). With
``stop_on_divergence`` forcing stops after the first step whose alarm or frozen flag
differs from the recording: from there the replayed decisions differ, so the recorded
estimate no longer describes the replayed controller.
"""

from __future__ import annotations

from collections import namedtuple

from ..rings import EVENT_HEAD, EVENT_TAIL
from ._jit import jit
from .controller import controller_step
from .loops import EVENT_HEADROOM

Forcing = namedtuple("Forcing", ["theta", "freeze", "force_freeze", "alarm", "frozen", "stop_on_divergence", "ctl"])


@jit
def forced_replay_block(prm, st, inputs, forcing, k0, k1, out, events, ectl):
    """Replay steps k0..k1-1 of ``inputs`` into ``out`` with ``forcing`` (a :data:`Forcing`);
    return the index reached (< k1 when the event ring must drain first)."""
    q = prm[0]
    s = st[0]
    p = q["p"]
    ctl = forcing.ctl
    limit = events.shape[0] - EVENT_HEADROOM
    for i in range(k0, k1):
        if ectl[EVENT_HEAD] - ectl[EVENT_TAIL] > limit:
            return i
        if ctl[0] == 1:
            theta = s["theta"]
            for j in range(p):
                theta[j] = forcing.theta[i, j]
            if forcing.force_freeze:
                s["freeze"] = forcing.freeze[i]
        src = inputs[i]
        rec = out[i]
        controller_step(q, s, src["y"], src["r"], src["u_limit"], src["age"], src["overrun"], rec, events, ectl)
        if ctl[0] == 1 and forcing.stop_on_divergence:
            if rec["alarm"] != forcing.alarm[i] or rec["frozen"] != forcing.frozen[i]:
                ctl[0] = 0
                ctl[1] = i
    return k1
