"""Compiled threshold sweep: many parameter records over one recorded input stream, in
parallel over configurations (open loop: the recorded y, r, u_limit, age and overrun
drive every configuration, as in a shadow replay).

Two drivers, one result (the decisions of every configuration, bit for bit):

* :func:`sweep_block` -- every configuration runs the kernel's step on its own state
  record every step (the reference);
* :class:`SharedSweep` -- configurations whose controller states coincide share one
  trajectory. Between two supervisor events, the state of a controller evolves the same
  for every configuration that differs only in decision thresholds, score weights and
  normalizers, and event-only settings (``DECISION_FIELDS``, ``SCORE_FIELDS``,
  ``EVENT_ONLY_FIELDS``): one *base* run of the step per group (its supervisor, which
  never acts on a base, left out) carries the shared state, and each member only scores the base's monitor values with its own
  weights (:func:`score`) and runs its own supervisor (:func:`supervise_seed` /
  :func:`supervise_hybrid`) on its private counters (``PRIVATE_FIELDS``). The moment a
  member's supervisor would act (it writes an event), the member rebuilds the exact state
  entering that step (the base run re-run from its last snapshot), restores its private
  counters and continues with its own full step. At block ends,
  detached members whose full state (``SHARED_FIELDS``) and non-decision parameters
  coincide form a group again. No math is re-implemented: every number comes from the
  kernel's own functions.

Two further shares, each exact by construction and checked against the reference in the
tests:

* *snapshots* -- a base keeps its state every ``SNAPSHOT_EVERY`` steps, so a detaching
  member re-runs at most that many steps to rebuild its state;
* *classes* -- seed-supervised members of one group that differ only in their
  persistence and dwell times (``SEED_GATE_FIELDS``; with their alarm down, also in
  ``SEED_ALARM_FIELDS``) and agree on their counters (``SEED_COUNTERS``) step alike
  until the most eager of them fires, so one representative (their smallest gate values)
  takes the light steps for all of them.

Per-configuration arrays (row c): prms[c] PARAM_DTYPE, states[c] STATE_DTYPE, scratch[c]
sample record, events[c] EVENT_DTYPE ring (power of two, drained after every step),
ectl[c] its [head, tail]; decisions: dec_step/dec_kind/dec_reason[c, j] the j-th
decision, dec_count[c] decisions seen (beyond the capacity: counted, not stored).

The step is inlined into the loops that run it (:func:`_full_steps`, :func:`advance_group`);
each parallel loop calls one such compiled function per item, since a step inlined into a
``prange`` body compiles for minutes.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..records import (
    EV_COVARIANCE_RESET,
    EV_FALLBACK,
    EV_FREEZE,
    EV_HARD_RESET,
    EV_MODE_CHANGE,
    EV_OVERRUN,
    EV_RECOVER,
    EV_SENSOR_INVALID,
    EV_SOFT_RESET,
    EVENT_DTYPE,
)
from ._jit import inline_jit, jit, parallel_jit
from .controller import Signals, StepInput, _controller_step, controller_step, supervise_hybrid, supervise_seed
from .layout import PARAM_DTYPE, STATE_DTYPE, SUP_HYBRID, SUP_SEED
from .monitors import score


# The kernel's own supervisors (the same Python functions, their p-specialized bodies
# already inlining), compiled once more to be inlined into the light step as well.
_supervise_seed = inline_jit(supervise_seed.py_func)
_supervise_hybrid = inline_jit(supervise_hybrid.py_func)


# The step inlined into the sweep's loops on the seed's p = 2 path (the one a sweep runs
# millions of times); other dimensions call the live kernel's compiled controller_step, the
# same state update, rather than compile one more inlined body.


@inline_jit
def _own_step(q, s, y, r, u_limit, age, overrun, rec, ev, ctl):
    """A configuration's own step (on p = 2, writing only the monitor signals into rec)."""
    if q["p"] == 2:
        _controller_step(q, s, StepInput(y, r, u_limit, age, overrun), rec, ev, ctl, 2, False, True)
    else:
        controller_step(q, s, y, r, u_limit, age, overrun, rec, ev, ctl)


@inline_jit
def _base_step(q, s, y, r, u_limit, age, overrun, rec, ev, ctl):
    """A group base's step: on p = 2 without the supervisor, which never acts on a base (its
    parameters give score_on = inf), so the supervised step elsewhere is the same update."""
    if q["p"] == 2:
        _controller_step(q, s, StepInput(y, r, u_limit, age, overrun), rec, ev, ctl, 2, False, False)
    else:
        controller_step(q, s, y, r, u_limit, age, overrun, rec, ev, ctl)


EVENT_RING = 16  # a step emits at most 5 events; the ring is drained after every step
# a group's state is kept every this many steps: a detaching member re-runs at most this many
SNAPSHOT_EVERY = 32
# members are handed to the threads in chunks this large (their costs differ a hundredfold)
MEMBER_CHUNK = 16

# ----------------------------------------------------------------------- field partitions
# parameters that only the supervisor's decision reads
DECISION_FIELDS = (
    "score_on", "score_off", "release_level", "persistence_time", "persistence_decrement",
    "dwell_time", "n_persist", "n_dwell", "n_recovery", "n_invalid",
)
# parameters that only the composite score (and an event's reason bits) read
SCORE_FIELDS = (
    "error_scale", "rate_scale", "excitation_floor", "w_error", "w_boundary", "w_rate",
    "w_saturation", "w_excitation", "near_bound_ratio", "near_bound_score",
)
# parameters read only while an event is being carried out
EVENT_ONLY_FIELDS = (
    "supervisor", "strategy", "reset_fraction", "covariance_reset_fraction", "n_freeze",
    "bumpless", "theta_safe", "rls_p0",
)
# The seed supervisor reads these only in its firing condition, where a smaller value never
# fires later (exceed*dt >= persistence_time, t - last_reset >= dwell_time), and the counts
# not at all (they are the hybrid's): members that differ only in them evolve alike until
# the one with the smallest values fires, so one representative steps for them all
SEED_GATE_FIELDS = ("persistence_time", "dwell_time", "n_persist", "n_dwell")
# the seed supervisor's counters that change on a step where it does not fire
SEED_COUNTERS = ("exceed", "alarm")
# ... and the parameters it reads only while its alarm is up (the alarm rises only when it
# fires): members whose alarm is down need not agree on them either
SEED_ALARM_FIELDS = ("score_off",)
# state: the supervisor's own counters (each member keeps its own)
PRIVATE_FIELDS = ("exceed", "alarm", "recovery", "n_resets", "blocked_reported")
# state: overwritten every step before it is read (scratch)
SCRATCH_FIELDS = ("terms", "lambda_min", "phi", "m2", "drive", "theta_dot", "work", "work2", "jacobi")
# state: everything else -- equal for every member of a group
SHARED_FIELDS = (
    "k", "x_m", "theta", "P", "E", "R", "S", "G", "freeze", "last_reset_time", "since_reset",
    "since_switch", "mode", "invalid_run", "overrun_run", "overflow_run", "y_last", "u_prev", "blend_left",
    "blend_offset", "rate_active",
)
# shared state the supervisors read before they decide (copied into a member each step)
# k, since_reset, since_switch, invalid_run, mode, freeze, last_reset_time

TRACE_DTYPE = np.dtype(
    [
        ("J", "<f8"),
        ("E", "<f8"),
        ("R", "<f8"),
        ("B", "<f8"),
        ("S", "<f8"),
        ("lambda_min", "<f8"),
        ("last_reset_time", "<f8"),
        ("k", "<i8"),
        ("since_reset", "<i8"),
        ("since_switch", "<i8"),
        ("invalid_run", "<i8"),
        ("mode", "<i8"),
        ("freeze", "<i8"),
        ("valid", "<i8"),
        ("base_event", "<i8"),
    ]
)


@jit
def is_decision(kind):
    """Events that act on the loop (recorded); gaps, overruns and sensor flags are not."""
    return (
        kind == EV_SOFT_RESET
        or kind == EV_HARD_RESET
        or kind == EV_COVARIANCE_RESET
        or kind == EV_FREEZE
        or kind == EV_FALLBACK
        or kind == EV_RECOVER
        or kind == EV_MODE_CHANGE
    )


@jit
def drain_decisions(c, ev, ctl, dec_step, dec_kind, dec_reason, dec_count):
    mask = ev.shape[0] - 1
    cap = dec_step.shape[1]
    while ctl[1] < ctl[0]:
        e = ev[ctl[1] & mask]
        kind = e["kind"]
        if is_decision(kind):
            j = dec_count[c]
            if j < cap:
                dec_step[c, j] = e["step"]
                dec_kind[c, j] = kind
                dec_reason[c, j] = e["reason"]
            dec_count[c] = j + 1
        ctl[1] += 1


@jit
def _full_steps(q, s, y, r, u_limit, age, overrun, k0, k1, rec, ev, ctl, c, dec_step, dec_kind, dec_reason, dec_count):
    """Configuration c's own steps k0..k1-1, its decisions recorded in row c; c = -1 drops them
    (a rebuild re-runs steps whose only events were the base's)."""
    for k in range(k0, k1):
        _own_step(q, s, y[k], r[k], u_limit[k], age[k], overrun[k], rec, ev, ctl)
        if ctl[0] != ctl[1]:
            if c >= 0:
                drain_decisions(c, ev, ctl, dec_step, dec_kind, dec_reason, dec_count)
            else:
                ctl[1] = ctl[0]


@parallel_jit
def sweep_block(prms, states, y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                dec_step, dec_kind, dec_reason, dec_count):
    """Reference driver: every configuration runs its own full step, k0..k1-1."""
    for c in numba.prange(prms.shape[0]):
        # prange indices are typed differently in the parallel and the serial version of a loop:
        # one type for the callee, or it compiles twice
        _full_steps(prms[c], states[c], y, r, u_limit, age, overrun, k0, k1, scratch[c], events[c], ectl[c],
                    np.int64(c), dec_step, dec_kind, dec_reason, dec_count)


# ----------------------------------------------------------------------- shared trajectories


@inline_jit
def copy_words(dst, src):
    """dst[:] = src for two rows of 64-bit words (a slice assignment would need the runtime)."""
    for b in range(dst.shape[0]):
        dst[b] = src[b]


@parallel_jit
def advance_groups(active, gprm, gst, gsnap, gst_words, grec, gev, gectl, y, r, u_limit, age, overrun, k0, k1, trace):
    """Run each active group's base step k0..k1-1 and record what its members need.

    gsnap[a, j] receives the group's state entering step k0 + j * SNAPSHOT_EVERY, from
    which a detaching member rebuilds the state entering its own step.
    """
    for a in numba.prange(active.shape[0]):
        advance_group(np.int64(a), active[a], gprm, gst, gsnap, gst_words, grec, gev, gectl, y, r, u_limit, age, overrun, k0, k1,
                      trace)


@jit  # the parallel loops call one compiled function per item: their own bodies stay small
def advance_group(a, g, gprm, gst, gsnap, gst_words, grec, gev, gectl, y, r, u_limit, age, overrun, k0, k1, trace):
    """One group's base over k0..k1-1 (see :func:`advance_groups`)."""
    q = gprm[g]
    s = gst[g]
    rec = grec[g]
    ev = gev[g]
    ctl = gectl[g]
    mask = ev.shape[0] - 1
    for k in range(k0, k1):
        i = k - k0
        if i % SNAPSHOT_EVERY == 0:
            copy_words(gsnap[a, i // SNAPSHOT_EVERY], gst_words[g])
        _base_step(q, s, y[k], r[k], u_limit[k], age[k], overrun[k], rec, ev, ctl)
        t = trace[a, i]
        # an overflow reset (reported or not) acts on the state the way each member's own
        # supervisor settings say: every member rebuilds and takes this step itself
        flag = 1 if s["overflow_run"] > 0 else 0
        while ctl[1] < ctl[0]:
            kind = ev[ctl[1] & mask]["kind"]
            if kind != EV_SENSOR_INVALID and kind != EV_OVERRUN:
                flag = 1
            ctl[1] += 1
        t["base_event"] = flag
        t["J"] = rec["J"]
        t["E"] = rec["E"]
        t["R"] = rec["R"]
        t["B"] = rec["B"]
        t["S"] = rec["S"]
        t["lambda_min"] = rec["lambda_min"]
        t["valid"] = 1 - rec["sensor_invalid"]
        t["k"] = k
        t["since_reset"] = s["since_reset"]
        t["since_switch"] = s["since_switch"]
        t["invalid_run"] = s["invalid_run"]
        t["mode"] = s["mode"]
        t["freeze"] = s["freeze"]
        t["last_reset_time"] = s["last_reset_time"]


@inline_jit
def _light_step(q, s, t, hybrid, use_base_score, ev, ctl):
    """The member's own score and supervisor on the base's values; True when it would act."""
    s["k"] = t["k"]
    if hybrid:
        s["since_reset"] = t["since_reset"]
        s["since_switch"] = t["since_switch"]
        s["invalid_run"] = t["invalid_run"]
        s["mode"] = t["mode"]
        s["freeze"] = t["freeze"]
    else:
        s["last_reset_time"] = t["last_reset_time"]
    if use_base_score:
        J = t["J"]
    else:
        J, _ = score(q, t["E"], t["R"], t["B"], t["S"], t["lambda_min"], s["terms"])
        if not math.isfinite(J):
            return True
    head = ctl[0]
    if hybrid:
        _supervise_hybrid(q, s, ev, ctl, Signals(J, t["B"], 0.0, 0.0, 0.0), 0, t["valid"] == 1)
    else:
        _supervise_seed(q, s, ev, ctl, Signals(J, t["B"], 0.0, 0.0, 0.0), 0)
    if ctl[0] != head:
        ctl[0] = head  # the event belongs to the full step that replaces this one
        ctl[1] = head
        return True
    return False


@inline_jit
def _light_run(q, s, trace, a, k0, ks, k1, hybrid, use_base_score, ev, ctl):
    """Light steps from ks (in the block that starts at k0) until a step at which the member
    would act.

    Returns (that step or k1, and the member's private counters entering it).
    """
    for k in range(ks, k1):
        t = trace[a, k - k0]
        exceed = s["exceed"]
        alarm = s["alarm"]
        recovery = s["recovery"]
        n_resets = s["n_resets"]
        if t["base_event"] == 1 or _light_step(q, s, t, hybrid, use_base_score, ev, ctl):
            return k, exceed, alarm, recovery, n_resets
    return k1, 0, 0, 0, 0


@inline_jit
def _member_steps(c, ks, prms, states, states_words, group_slot, use_base_score, gprm, active, gsnap, trace,
                  y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                  dec_step, dec_kind, dec_reason, dec_count, detached_at):
    """Configuration c from step ks to k1: light steps while attached, full steps once detached."""
    q = prms[c]
    s = states[c]
    rec = scratch[c]
    ev = events[c]
    ctl = ectl[c]
    a = group_slot[c]
    k = ks
    if a >= 0:
        k, exceed, alarm, recovery, n_resets = _light_run(
            q, s, trace, a, k0, ks, k1, q["supervisor"] == SUP_HYBRID, use_base_score[c] == 1, ev, ctl
        )
        if k == k1:
            return
        # rebuild the exact state entering step k: the base re-run from the last snapshot
        j = (k - k0) // SNAPSHOT_EVERY
        copy_words(states_words[c], gsnap[a, j])
        _full_steps(gprm[active[a]], s, y, r, u_limit, age, overrun, k0 + j * SNAPSHOT_EVERY, k, rec, ev, ctl, np.int64(-1),
                    dec_step, dec_kind, dec_reason, dec_count)
        s["exceed"] = exceed
        s["alarm"] = alarm
        s["recovery"] = recovery
        s["n_resets"] = n_resets
        detached_at[c] = k
    _full_steps(q, s, y, r, u_limit, age, overrun, k, k1, rec, ev, ctl, c, dec_step, dec_kind, dec_reason, dec_count)


@parallel_jit
def advance_members(unit_first, unit_size, unit_members, rep_prm, rep_st, rep_words, rep_end,
                    prms, states, states_words, group_slot, use_base_score, gprm, active, gsnap, trace,
                    y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                    dec_step, dec_kind, dec_reason, dec_count, detached_at):
    """Every configuration over k0..k1-1: light steps while attached to a group, full steps otherwise.

    Work comes in units: unit u is unit_members[unit_first[u] : unit_first[u] + unit_size[u]].
    A unit of one is a configuration on its own. A larger unit is a *class* (see
    :meth:`SharedSweep.classes`): seed-supervised members of one group whose supervisors
    evolve alike until one of them fires. Its representative (rep_prm[u], the members'
    parameters with their smallest persistence and dwell times, so it fires no later than
    any of them) runs the light steps for all; at the step where it would act (rep_end[u])
    each member takes the shared counters and goes on alone.

    group_slot[c]: index into ``active`` (and ``trace``, ``gsnap``) of c's group, -1 when
    detached. detached_at[c] receives the step at which c left its group in this block
    (-1: it did not).
    """
    for u in numba.prange(unit_first.shape[0]):
        advance_unit(np.int64(u), unit_first, unit_size, unit_members, rep_prm, rep_st, rep_words, rep_end,
                     prms, states, states_words, group_slot, use_base_score, gprm, active, gsnap, trace,
                     y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                     dec_step, dec_kind, dec_reason, dec_count, detached_at)


@jit  # called from the parallel loop (see advance_group)
def advance_unit(u, unit_first, unit_size, unit_members, rep_prm, rep_st, rep_words, rep_end,
                 prms, states, states_words, group_slot, use_base_score, gprm, active, gsnap, trace,
                 y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                 dec_step, dec_kind, dec_reason, dec_count, detached_at):
    """Work unit u over k0..k1-1 (see :func:`advance_members`)."""
    first = unit_first[u]
    size = unit_size[u]
    ks = k0
    if size > 1:
        lead = unit_members[first]
        copy_words(rep_words[u], states_words[lead])
        rs = rep_st[u]
        ks, exceed, alarm, _, _ = _light_run(
            rep_prm[u], rs, trace, group_slot[lead], k0, k0, k1, False, use_base_score[lead] == 1,
            events[lead], ectl[lead]
        )
        rep_end[u] = ks
        if ks == k1:  # nobody acts in this block: the members end as the representative
            exceed = rs["exceed"]
            alarm = rs["alarm"]
        for i in range(first, first + size):
            c = unit_members[i]
            st = states[c]
            st["exceed"] = exceed
            st["alarm"] = alarm
            st["k"] = rs["k"]
            st["last_reset_time"] = rs["last_reset_time"]
    for i in range(first, first + size):
        c = unit_members[i]
        detached_at[c] = -1
        if ks < k1:
            _member_steps(c, ks, prms, states, states_words, group_slot, use_base_score, gprm, active, gsnap,
                          trace, y, r, u_limit, age, overrun, k0, k1, scratch, events, ectl,
                          dec_step, dec_kind, dec_reason, dec_count, detached_at)


@inline_jit
def _key_less(c, d, key_hi, key_lo):
    return key_hi[c] < key_hi[d] or (key_hi[c] == key_hi[d] and key_lo[c] < key_lo[d])


@jit
def form_units(group_slot, n_slots, use_base, seed_class_id, alarm_free_id, seed_supervised, states, prms, prm_words,
               rep_prm, rep_words, unit_first, unit_size, unit_members, slot_start, bucket, in_class, key_hi, key_lo):
    """Split the configurations into this block's work units; returns (units, classes).

    A class gathers seed-supervised members of one group that agree on every parameter but
    SEED_GATE_FIELDS (``seed_class_id``; with the alarm down, but SEED_GATE_FIELDS and
    SEED_ALARM_FIELDS: ``alarm_free_id``), on SEED_COUNTERS and on where their score comes
    from; its representative's parameters (rep_prm[u]) are the first member's with the
    smallest gate values of the class. Classes come first; every other configuration is a
    unit of its own. slot_start (n + 1), bucket, in_class, key_hi and key_lo (n) are scratch.
    """
    n = group_slot.shape[0]
    # the seed-supervised attached members, bucketed by group (a counting sort); each one's
    # sort key: (alarm, score source, parameter class) and exceed
    slot_start[:] = 0
    for c in range(n):
        a = group_slot[c]
        if a >= 0 and seed_supervised[c]:
            slot_start[a + 1] += 1
            alarm = states[c]["alarm"]
            # with the alarm down, SEED_ALARM_FIELDS are not read before the member fires
            cid = alarm_free_id[c] if alarm == 0 else seed_class_id[c]
            key_hi[c] = (alarm * 2 + use_base[c]) * n + cid  # injective: use_base is 0 or 1, ids are < n
            key_lo[c] = states[c]["exceed"]
    for a in range(n_slots):
        slot_start[a + 1] += slot_start[a]
    for c in range(n):  # in_class serves as each bucket's fill count for now
        in_class[c] = 0
    for c in range(n):
        a = group_slot[c]
        if a >= 0 and seed_supervised[c]:
            bucket[slot_start[a] + in_class[a]] = c
            in_class[a] += 1
    for c in range(n):
        in_class[c] = 0
    units = 0
    used = 0
    for a in range(n_slots):
        lo = slot_start[a]
        hi = slot_start[a + 1]
        gap = 1
        while gap < (hi - lo) // 3:
            gap = 3 * gap + 1
        while gap >= 1:  # Shell sort (in place; a first block has every configuration in one group)
            for i in range(lo + gap, hi):
                c = bucket[i]
                j = i - gap
                while j >= lo and _key_less(c, bucket[j], key_hi, key_lo):
                    bucket[j + gap] = bucket[j]
                    j -= gap
                bucket[j + gap] = c
            gap //= 3
        i = lo
        while i < hi:
            j = i + 1
            while j < hi and not _key_less(bucket[i], bucket[j], key_hi, key_lo):
                j += 1  # bucket[j] is not greater, and the bucket is sorted: an equal key
            if j - i >= 2:
                lead = bucket[i]
                unit_first[units] = used
                unit_size[units] = j - i
                copy_words(rep_words[units], prm_words[lead])
                rep = rep_prm[units]
                for m in range(i, j):
                    c = bucket[m]
                    unit_members[used] = c
                    used += 1
                    in_class[c] = 1
                    q = prms[c]  # the smallest of each of SEED_GATE_FIELDS (spelled out for numba)
                    rep["persistence_time"] = min(rep["persistence_time"], q["persistence_time"])
                    rep["dwell_time"] = min(rep["dwell_time"], q["dwell_time"])
                    rep["n_persist"] = min(rep["n_persist"], q["n_persist"])
                    rep["n_dwell"] = min(rep["n_dwell"], q["n_dwell"])
                units += 1
            i = j
    classes = units
    for c in range(n):
        if not in_class[c]:
            unit_first[units] = used
            unit_size[units] = 1
            unit_members[used] = c
            used += 1
            units += 1
    return units, classes


@jit
def prepare_block(group_of, slot_of_group, score_id, g_score, group_slot, use_base):
    """Each configuration's slot in this block's active groups (-1: detached) and whether
    its group's base scores with its own weights (then the member takes the base's J)."""
    for c in range(group_of.shape[0]):
        g = group_of[c]
        if g >= 0:
            group_slot[c] = slot_of_group[g]
            use_base[c] = 1 if score_id[c] == g_score[g] else 0
        else:
            group_slot[c] = -1
            use_base[c] = 0


@jit
def finish_block(k0, k1, group_of, group_slot, detached_at, counts):
    """Detach the members that left their group in this block; add the block's work to
    counts (full, light, rebuild steps) and return how many left."""
    steps = k1 - k0
    left = 0
    for c in range(group_of.shape[0]):
        if group_slot[c] < 0:
            counts[0] += steps
        elif detached_at[c] >= 0:
            counts[0] += k1 - detached_at[c]
            counts[1] += detached_at[c] - k0
            counts[2] += (detached_at[c] - k0) % SNAPSHOT_EVERY
            group_of[c] = -1
            left += 1
        else:
            counts[1] += steps
    return left


@jit
def row_hashes(words, hashes):
    """FNV-1a over each row's 64-bit words."""
    for i in range(words.shape[0]):
        h = np.uint64(14695981039346656037)
        for j in range(words.shape[1]):
            h = (h ^ words[i, j]) * np.uint64(1099511628211)
        hashes[i] = h


@jit
def canonical_rows(words, hashes, order, canon):
    """canon[i] = the first row equal to row i, given the rows' hashes and their stable
    order by hash (exact: the hash only orders the comparisons)."""
    m = words.shape[0]
    i = 0
    while i < m:
        j = i
        while j < m and hashes[order[j]] == hashes[order[i]]:
            j += 1
        for a in range(i, j):  # a run of equal hashes (almost always equal rows)
            ra = order[a]
            canon[ra] = ra
            for b in range(i, a):
                rb = order[b]
                if canon[rb] == rb and _rows_equal(words, ra, rb):
                    canon[ra] = rb
                    break
        i = j


@jit
def _rows_equal(words, a, b):
    for j in range(words.shape[1]):
        if words[a, j] != words[b, j]:
            return False
    return True


def _word_index(dtype: np.dtype, names, p: int | None = None) -> np.ndarray:
    """Indices of the named fields' 64-bit words in a record; with ``p``, only the first p
    (p x p) entries of vectors (matrices). Rows then compare and hash word by word."""
    idx = []
    for name in names:
        sub, offset = dtype.fields[name][:2]
        if sub.base.itemsize != 8 or offset % 8:
            raise TypeError(f"field {name!r} is not made of aligned 64-bit words")
        first = offset // 8
        shape = sub.shape
        if p is None or not shape:
            idx.extend(range(first, first + sub.itemsize // 8))
        elif len(shape) == 1:
            idx.extend(first + i for i in range(p))
        else:
            idx.extend(first + int(np.ravel_multi_index((i, j), shape)) for i in range(p) for j in range(p))
    return np.array(sorted(idx), np.int64)


def signature_words(p: int) -> np.ndarray:
    """The state words that must agree for two controllers to share a trajectory (entries
    beyond p are never written by the kernel and are left out)."""
    return _word_index(STATE_DTYPE, SHARED_FIELDS, p)


ACTION_FIELDS = tuple(
    n for n in PARAM_DTYPE.names if n not in DECISION_FIELDS + SCORE_FIELDS + EVENT_ONLY_FIELDS
)
ACTION_WORDS = _word_index(PARAM_DTYPE, ACTION_FIELDS)
SEED_CLASS_WORDS = _word_index(
    PARAM_DTYPE, tuple(f for f in DECISION_FIELDS + SCORE_FIELDS if f not in SEED_GATE_FIELDS)
)
ALARM_FREE_WORDS = _word_index(
    PARAM_DTYPE,
    tuple(f for f in DECISION_FIELDS + SCORE_FIELDS if f not in SEED_GATE_FIELDS + SEED_ALARM_FIELDS),
)
SCORE_WORDS = _word_index(PARAM_DTYPE, SCORE_FIELDS)


def equal_row_ids(words: np.ndarray) -> np.ndarray:
    """Equal rows (of 64-bit words) get equal ids: each row's id is the first row equal to it."""
    words = np.ascontiguousarray(words)
    hashes = np.empty(len(words), np.uint64)
    row_hashes(words, hashes)
    canon = np.empty(len(words), np.int64)
    canonical_rows(words, hashes, np.argsort(hashes, kind="stable"), canon)
    return canon


def config_buffers(n: int, sample_dtype: np.dtype, capacity: int) -> tuple[np.ndarray, ...]:
    """Per-configuration arrays of both drivers (see the module doc): scratch, events, ectl,
    dec_step, dec_kind, dec_reason, dec_count."""
    return (
        np.zeros(n, sample_dtype),
        np.zeros((n, EVENT_RING), EVENT_DTYPE),
        np.zeros((n, 2), np.int64),
        np.full((n, capacity), -1, np.int64),
        np.zeros((n, capacity), np.int32),
        np.zeros((n, capacity), np.uint32),
        np.zeros(n, np.int64),
    )


def base_params(prms: np.ndarray) -> np.ndarray:
    """Each row's group base parameters: its own, with a supervisor that never acts."""
    base = prms.copy()
    base["supervisor"] = SUP_SEED
    base["score_on"] = math.inf
    base["release_level"] = -math.inf
    base["score_off"] = -math.inf
    base["persistence_time"] = math.inf
    return base


class SharedSweep:
    """Shared-trajectory sweep of many configurations over one input stream (see module doc)."""

    def __init__(self, prms: np.ndarray, states: np.ndarray, sample_dtype: np.dtype, capacity: int, block: int = 256):
        n = len(prms)
        self.n = n
        self.block = block
        self.prms = prms
        self.states = states
        self.states_words = states.view(np.uint64).reshape(n, STATE_DTYPE.itemsize // 8)
        (self.scratch, self.events, self.ectl,
         self.dec_step, self.dec_kind, self.dec_reason, self.dec_count) = config_buffers(n, sample_dtype, capacity)
        self.detached_at = np.full(n, -1, np.int64)
        self.prm_words = prms.view(np.uint64).reshape(n, PARAM_DTYPE.itemsize // 8)
        # work units and the class representatives (at most one unit per configuration)
        prm_words = prms.view(np.uint64).reshape(n, PARAM_DTYPE.itemsize // 8)
        self.seed_class_id = equal_row_ids(prm_words[:, SEED_CLASS_WORDS])
        self.alarm_free_id = equal_row_ids(prm_words[:, ALARM_FREE_WORDS])
        self.seed_supervised = prms["supervisor"] == SUP_SEED
        self.rep_prm = np.zeros(n, PARAM_DTYPE)
        self.rep_prm_words = self.rep_prm.view(np.uint64).reshape(n, PARAM_DTYPE.itemsize // 8)
        self.rep_st = np.zeros(n, STATE_DTYPE)
        self.rep_words = self.rep_st.view(np.uint64).reshape(n, STATE_DTYPE.itemsize // 8)
        self.rep_end = np.zeros(n, np.int64)
        self.unit_first = np.zeros(n, np.int64)
        self.unit_size = np.zeros(n, np.int64)
        self.unit_members = np.zeros(n, np.int64)
        self.slot_start = np.zeros(n + 1, np.int64)
        self.bucket = np.zeros(n, np.int64)
        self.in_class = np.zeros(n, np.int64)
        self.key_hi = np.zeros(n, np.int64)
        self.key_lo = np.zeros(n, np.int64)
        self.action_id = equal_row_ids(prm_words[:, ACTION_WORDS])
        self.score_id = equal_row_ids(prm_words[:, SCORE_WORDS])
        self.signature_words = signature_words(int(prms["p"].max()))
        # groups: a group has at least two members, so n // 2 of them can exist at once
        g = max(1, n // 2)
        self.base_words = base_params(prms).view(np.uint64).reshape(n, PARAM_DTYPE.itemsize // 8)
        self.gprm = np.zeros(g, PARAM_DTYPE)
        self.gprm_words = self.gprm.view(np.uint64).reshape(g, PARAM_DTYPE.itemsize // 8)
        self.gst = np.zeros(g, STATE_DTYPE)
        self.gst_words = self.gst.view(np.uint64).reshape(g, STATE_DTYPE.itemsize // 8)
        self.grec = np.zeros(g, sample_dtype)
        self.gev = np.zeros((g, EVENT_RING), EVENT_DTYPE)
        self.gectl = np.zeros((g, 2), np.int64)
        self.g_action = np.full(g, -1, np.int64)
        self.g_score = np.full(g, -1, np.int64)
        self.trace = np.empty((g, block), TRACE_DTYPE)  # every field is written before it is read
        snapshots = -(-block // SNAPSHOT_EVERY)
        self.gsnap = np.empty((g, snapshots, STATE_DTYPE.itemsize // 8), np.uint64)
        self.group_of = np.full(n, -1, np.int64)  # group id per configuration, -1: detached
        self.free = list(range(g - 1, -1, -1))
        self.live: list[int] = []
        self.regroup_due = True
        self.stats = {"full_steps": 0, "light_steps": 0, "class_steps": 0, "base_steps": 0, "rebuild_steps": 0,
                      "groups_formed": 0}

    # ----------------------------------------------------------------------- grouping

    def _keys(self, words: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Rows of 64-bit words that are equal exactly when two controllers can share a trajectory."""
        return np.concatenate([words[:, self.signature_words], action.astype(np.uint64)[:, None]], axis=1)

    def regroup(self) -> None:
        """Join detached configurations to groups with the same state; merge equal groups."""
        detached = np.flatnonzero(self.group_of < 0)
        live = np.array(self.live, np.int64)
        n_live = len(live)
        if len(detached) == 0 and n_live < 2:
            return
        words = np.ascontiguousarray(np.concatenate([
            self._keys(self.gst_words[live], self.g_action[live]),
            self._keys(self.states_words[detached], self.action_id[detached]),
        ]))
        canon = equal_row_ids(words)
        # rows are the live groups, then the detached: a row's canonical row is a group if any
        # group has its key, the first such group
        g_canon, d_canon = canon[:n_live], canon[n_live:]
        merged = np.flatnonzero(g_canon != np.arange(n_live))
        if len(merged):  # two groups on one trajectory: one base suffices
            target = np.arange(len(self.gprm))
            target[live[merged]] = live[g_canon[merged]]
            attached = self.group_of >= 0
            self.group_of[attached] = target[self.group_of[attached]]
        joins = d_canon < n_live
        self.group_of[detached[joins]] = live[d_canon[joins]]
        rest, rest_keys = detached[~joins], d_canon[~joins]
        if len(rest):
            order = np.argsort(rest_keys, kind="stable")
            keys_sorted = rest_keys[order]
            bounds = np.flatnonzero(np.diff(keys_sorted)) + 1
            for members in np.split(rest[order], bounds):
                if len(members) >= 2 and self.free:
                    self.group_of[members] = self._create(int(members[0]))
        live_now = set(np.unique(self.group_of[self.group_of >= 0]).tolist())
        for g in set(self.live) - live_now:
            self.free.append(g)
        self.live = sorted(live_now)

    def _create(self, c: int) -> int:
        g = self.free.pop()
        self.gprm_words[g] = self.base_words[c]
        self.gst_words[g] = self.states_words[c]
        self.gectl[g] = 0
        self.g_action[g] = self.action_id[c]
        self.g_score[g] = self.score_id[c]
        self.stats["groups_formed"] += 1
        return g

    def classes(self, group_slot: np.ndarray, use_base: np.ndarray, n_slots: int):
        """This block's work units (see :func:`form_units`); returns (unit_first, unit_size,
        unit_members, number of classes), the representatives' parameters in rep_prm."""
        n_units, n_classes = form_units(
            group_slot, n_slots, use_base, self.seed_class_id, self.alarm_free_id, self.seed_supervised, self.states,
            self.prms, self.prm_words, self.rep_prm, self.rep_prm_words, self.unit_first, self.unit_size,
            self.unit_members, self.slot_start, self.bucket, self.in_class, self.key_hi, self.key_lo,
        )
        return self.unit_first[:n_units], self.unit_size[:n_units], self.unit_members, n_classes

    # ----------------------------------------------------------------------- stepping

    def run(self, inputs, progress=None) -> None:
        y, r, u_limit, age, overrun = inputs
        n = len(y)
        slot_of_group = np.full(len(self.gprm), -1, np.int64)
        group_slot = np.empty(self.n, np.int64)
        use_base = np.empty(self.n, np.uint8)
        counts = np.zeros(3, np.int64)  # full, light, rebuild steps
        for k0 in range(0, n, self.block):
            k1 = min(n, k0 + self.block)
            if self.regroup_due:  # only a detachment creates new chances to share
                self.regroup()
                self.regroup_due = False
            active = np.array(self.live, np.int64)
            slot_of_group[:] = -1
            slot_of_group[active] = np.arange(len(active))
            prepare_block(self.group_of, slot_of_group, self.score_id, self.g_score, group_slot, use_base)
            trace = self.trace[: max(1, len(active)), : k1 - k0]
            gsnap = self.gsnap[: max(1, len(active))]
            if len(active):
                advance_groups(active, self.gprm, self.gst, gsnap, self.gst_words, self.grec, self.gev, self.gectl,
                               y, r, u_limit, age, overrun, k0, k1, trace)
            unit_first, unit_size, unit_members, n_classes = self.classes(group_slot, use_base, len(active))
            with numba.parallel_chunksize(MEMBER_CHUNK):
                advance_members(unit_first, unit_size, unit_members, self.rep_prm, self.rep_st, self.rep_words,
                                self.rep_end, self.prms, self.states, self.states_words, group_slot, use_base,
                                self.gprm, active, gsnap, trace, y, r, u_limit, age, overrun, k0, k1,
                                self.scratch, self.events, self.ectl,
                                self.dec_step, self.dec_kind, self.dec_reason, self.dec_count, self.detached_at)
            self.stats["class_steps"] += int((self.rep_end[:n_classes] - k0).sum())
            self.stats["base_steps"] += (k1 - k0) * len(active)
            if finish_block(k0, k1, self.group_of, group_slot, self.detached_at, counts):
                self.regroup_due = True
            if progress is not None:
                progress.update((k1 - k0) * self.n)
        for name, count in zip(("full_steps", "light_steps", "rebuild_steps"), counts.tolist()):
            self.stats[name] += count
