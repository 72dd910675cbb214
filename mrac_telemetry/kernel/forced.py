"""Forced replay: :func:`controller_step` over recorded inputs, with the recorded parameter
estimate and freeze counter injected into the state before each step.

A log that does not carry the controller's full state (the seed's 15-column CSV, written
with as few as 12 significant digits) cannot be replayed free-running to 1e-9: the
estimate would integrate the rounding of every row. Injecting the recorded estimate
entering each step (the previous row's theta) keeps every step anchored to the recording,
so the recomputed monitors and score differ from the recorded ones only by the rounding
of the file. The step itself is the unchanged kernel step.

``ctl`` (int64): [0] 1 while forcing, 0 once stopped; [1] the step at which forcing
stopped (-1 while forcing). With ``stop_on_divergence`` forcing stops after the first
step whose alarm or frozen flag differs from the recording: from there the replayed
decisions differ, so the recorded estimate no longer describes the replayed controller.
"""

from __future__ import annotations

from ..rings import EVENT_HEAD, EVENT_TAIL
from ._jit import jit
from .controller import controller_step
from .loops import EVENT_HEADROOM


@jit
def forced_replay_block(
    prm, st, inputs, theta_in, freeze_in, force_freeze, rec_alarm, rec_frozen,
    stop_on_divergence, k0, k1, out, events, ectl, ctl,
):
    """Replay steps k0..k1-1 of ``inputs`` into ``out``; return the index reached.

    theta_in[i]: the estimate entering step i; freeze_in[i]: the freeze counter entering
    step i (injected only when ``force_freeze``); rec_alarm/rec_frozen: the recorded flags.
    Returns < k1 when the event ring must drain first.
    """
    q = prm[0]
    s = st[0]
    p = q["p"]
    limit = events.shape[0] - EVENT_HEADROOM
    for i in range(k0, k1):
        if ectl[EVENT_HEAD] - ectl[EVENT_TAIL] > limit:
            return i
        if ctl[0] == 1:
            theta = s["theta"]
            for j in range(p):
                theta[j] = theta_in[i, j]
            if force_freeze:
                s["freeze"] = freeze_in[i]
        src = inputs[i]
        rec = out[i]
        controller_step(q, s, src["y"], src["r"], src["u_limit"], src["age"], src["overrun"], rec, events, ectl)
        if ctl[0] == 1 and stop_on_divergence:
            if rec["alarm"] != rec_alarm[i] or rec["frozen"] != rec_frozen[i]:
                ctl[0] = 0
                ctl[1] = i
    return k1
