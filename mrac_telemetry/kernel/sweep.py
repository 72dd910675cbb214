"""Compiled threshold sweep: many parameter records over one recorded input stream (open
loop: the recorded y, r, u_limit, age and overrun drive every configuration, as in a
shadow replay).

Two drivers, one result (the decisions of every configuration, bit for bit):

* :func:`sweep_block` -- every configuration runs the kernel's step on its own state
  record every step (the reference);
* the shared driver (:func:`shared_blocks`, one compiled call for a whole sweep or a chunk
  of its steps; its host side, which lays out the arrays and runs shards of the
  configurations on several threads, is :mod:`replay.shared_sweep`) -- configurations whose
  controller states coincide share one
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

The arrays that travel together are bundled in named tuples (fields by name, so two
same-typed arrays cannot be swapped silently): :data:`Inputs` (the recorded input
columns), :data:`Configs` (row c per configuration: prms[c] PARAM_DTYPE, states[c]
STATE_DTYPE and both as 64-bit words, scratch[c] sample record, events[c] EVENT_DTYPE ring
(power of two, drained after every step), ectl[c] its [head, tail]), :data:`DecisionRows`
(step/kind/reason[c, j] the j-th decision, count[c] decisions seen: beyond the capacity
counted, not stored), :data:`Groups` (one group base per row), :data:`BlockView` (this
block's active groups and each configuration's place in them), :data:`Units`,
:data:`ClassKeys` and :data:`SortScratch` (the work units of :func:`form_units`).

The reference driver runs in parallel over configurations (a ``prange``); the shared
driver's blocks run one after the other on the calling thread (:func:`shared_blocks`):
its parallelism is the host's shards, never a parallel region per block.

The step is inlined into the loops that run it (:func:`_full_steps`, :func:`advance_group`);
the loops over items call one such compiled function per item, since a step inlined into a
``prange`` body compiles for minutes.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from ..record_layout import DECISION_KIND_BITS, EV_OVERRUN, EV_SENSOR_INVALID
from ._jit import inline_jit, jit, parallel_jit
from .controller import (
    Signals,
    StepInput,
    _controller_step,
    controller_step,
    supervise_hybrid,
    supervise_seed,
)
from .layout import PARAM_DTYPE, SUP_HYBRID
from .monitors import score

# The kernel's own supervisors (the same Python functions, their p-specialized bodies
# already inlining), compiled once more to be inlined into the light step as well.
_supervise_seed = inline_jit(supervise_seed.py_func)
_supervise_hybrid = inline_jit(supervise_hybrid.py_func)


# The step inlined into the sweep's loops on the seed's p = 2 path (the one a sweep runs
# millions of times); other dimensions call the live kernel's compiled controller_step, the
# same state update, rather than compile one more inlined body.


@inline_jit
def _own_step(q, s, inp, rec, ev, ctl):
    """A configuration's own step on ``inp`` (a StepInput; on p = 2, writing only the monitor signals into rec)."""
    if q["p"] == 2:
        _controller_step(q, s, inp, rec, ev, ctl, 2, False, True)
    else:
        controller_step(q, s, inp.y, inp.r, inp.u_limit, inp.age, inp.overrun, rec, ev, ctl)


@inline_jit
def _base_step(q, s, inp, rec, ev, ctl):
    """A group base's step: on p = 2 without the supervisor, which never acts on a base (its
    parameters give score_on = inf), so the supervised step elsewhere is the same update."""
    if q["p"] == 2:
        _controller_step(q, s, inp, rec, ev, ctl, 2, False, False)
    else:
        controller_step(q, s, inp.y, inp.r, inp.u_limit, inp.age, inp.overrun, rec, ev, ctl)


EVENT_RING = 16  # a step emits at most 5 events; the ring is drained after every step
# a group's state is kept every this many steps: a detaching member re-runs at most this many
SNAPSHOT_EVERY = 32

# ----------------------------------------------------------------------- field partitions
# parameters that only the supervisor's decision reads
DECISION_FIELDS = (
    "score_on",
    "score_off",
    "release_level",
    "persistence_time",
    "persistence_decrement",
    "dwell_time",
    "n_persist",
    "n_dwell",
    "n_recovery",
    "n_invalid",
)
# parameters that only the composite score (and an event's reason bits) read
SCORE_FIELDS = (
    "error_scale",
    "rate_scale",
    "excitation_floor",
    "w_error",
    "w_boundary",
    "w_rate",
    "w_saturation",
    "w_excitation",
    "near_bound_ratio",
    "near_bound_score",
)
# parameters read only while an event is being carried out
EVENT_ONLY_FIELDS = (
    "supervisor",
    "strategy",
    "reset_fraction",
    "covariance_reset_fraction",
    "n_freeze",
    "bumpless",
    "theta_safe",
    "rls_p0",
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
    "k",
    "x_m",
    "theta",
    "P",
    "E",
    "R",
    "S",
    "G",
    "freeze",
    "last_reset_time",
    "since_reset",
    "since_switch",
    "mode",
    "invalid_run",
    "overrun_run",
    "overflow_run",
    "y_last",
    "u_prev",
    "blend_left",
    "blend_offset",
    "rate_active",
)
# shared state the supervisors read before they act: carried in the base's trace and copied
# into a member every light step (the seed supervisor reads k and last_reset_time, the
# hybrid the others)
SUPERVISOR_SHARED_READS = ("k", "since_reset", "since_switch", "invalid_run", "mode", "freeze", "last_reset_time")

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

# ----------------------------------------------------------------------- bundled arrays
# the recorded input columns that drive every configuration, one entry per step
Inputs = namedtuple("Inputs", ["y", "r", "u_limit", "age", "overrun"])
# per configuration c: parameter and state records (and their rows of 64-bit words), the
# sample record scratch, the event ring and its [head, tail]
Configs = namedtuple("Configs", ["prms", "prm_words", "states", "states_words", "scratch", "events", "ectl"])
# per configuration c: its j-th decision's step, kind and reason; decisions seen
DecisionRows = namedtuple("DecisionRows", ["step", "kind", "reason", "count"])
# per group g: the base's parameters, state (and its words), sample record, event ring, [head, tail]
Groups = namedtuple("Groups", ["prm", "st", "st_words", "rec", "ev", "ectl"])
# this block: the active groups (active[a] = group id), their state snapshots snap[a, j] and
# trace[a, i]; per configuration c: group_slot[c] (index a of its group, -1: detached),
# use_base[c] (1: the base's score is c's own) and detached_at[c] (step c left, -1: it did not)
BlockView = namedtuple("BlockView", ["active", "snap", "trace", "group_slot", "use_base", "detached_at"])
# work unit u: members[first[u] : first[u] + size[u]]; a class's representative parameters
# and state (and their words) in row u, and the step at which it stopped (rep_end[u])
Units = namedtuple(
    "Units", ["first", "size", "members", "rep_prm", "rep_prm_words", "rep_st", "rep_st_words", "rep_end"]
)
# per configuration c: ids equal for configurations that may form a class (see form_units)
ClassKeys = namedtuple("ClassKeys", ["seed_class_id", "alarm_free_id", "seed_supervised"])
# form_units' scratch: slot_start (n + 1), bucket, in_class, key_hi, key_lo (n)
SortScratch = namedtuple("SortScratch", ["slot_start", "bucket", "in_class", "key_hi", "key_lo"])


@jit
def is_decision(kind):
    """Events that act on the loop (recorded); gaps, overruns and sensor flags are not."""
    return 0 <= kind < 64 and (DECISION_KIND_BITS >> kind) & 1 == 1


@jit
def drain_decisions(c, ev, ctl, dec):
    """Move configuration c's events from its ring into its decision row (dec: :data:`DecisionRows`)."""
    mask = ev.shape[0] - 1
    cap = dec.step.shape[1]
    while ctl[1] < ctl[0]:
        e = ev[ctl[1] & mask]
        kind = e["kind"]
        if is_decision(kind):
            j = dec.count[c]
            if j < cap:
                dec.step[c, j] = e["step"]
                dec.kind[c, j] = kind
                dec.reason[c, j] = e["reason"]
            dec.count[c] = j + 1
        ctl[1] += 1


@inline_jit
def _step_input(inp, k):
    """Step k of the recorded :data:`Inputs` as the controller's StepInput."""
    return StepInput(inp.y[k], inp.r[k], inp.u_limit[k], inp.age[k], inp.overrun[k])


@jit
def _full_steps(q, s, inp, k0, k1, rec, ev, ctl, c, dec):
    """Configuration c's own steps k0..k1-1, its decisions recorded in row c; c = -1 drops them
    (a rebuild re-runs steps whose only events were the base's)."""
    for k in range(k0, k1):
        _own_step(q, s, _step_input(inp, k), rec, ev, ctl)
        if ctl[0] != ctl[1]:
            if c >= 0:
                drain_decisions(c, ev, ctl, dec)
            else:
                ctl[1] = ctl[0]


@parallel_jit
def sweep_block(cfg, inp, k0, k1, dec):
    """Reference driver: every configuration (:data:`Configs`) runs its own full step, k0..k1-1."""
    for c in numba.prange(cfg.prms.shape[0]):
        # prange indices are typed differently in the parallel and the serial version of a loop:
        # one type for the callee, or it compiles twice
        _full_steps(
            cfg.prms[c], cfg.states[c], inp, k0, k1, cfg.scratch[c], cfg.events[c], cfg.ectl[c], np.int64(c), dec
        )


# ----------------------------------------------------------------------- shared trajectories


@inline_jit
def copy_words(dst, src):
    """dst[:] = src for two rows of 64-bit words (a slice assignment would need the runtime)."""
    for b in range(dst.shape[0]):
        dst[b] = src[b]


@inline_jit
def _trace_step(t, k, rec, s, flag):
    """What the members read of the base's step k: its monitor values and shared counters."""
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


@jit  # one compiled function per item: the block's loops over items stay small
def advance_group(a, groups, block, inp, k0, k1):
    """Active group a's base step k0..k1-1, recording what its members need (see :func:`block_bases`)."""
    g = block.active[a]
    q = groups.prm[g]
    s = groups.st[g]
    rec = groups.rec[g]
    ev = groups.ev[g]
    ctl = groups.ectl[g]
    mask = ev.shape[0] - 1
    for k in range(k0, k1):
        i = k - k0
        if i % SNAPSHOT_EVERY == 0:
            copy_words(block.snap[a, i // SNAPSHOT_EVERY], groups.st_words[g])
        _base_step(q, s, _step_input(inp, k), rec, ev, ctl)
        # an overflow reset (reported or not) acts on the state the way each member's own
        # supervisor settings say: every member rebuilds and takes this step itself
        flag = 1 if s["overflow_run"] > 0 else 0
        while ctl[1] < ctl[0]:
            kind = ev[ctl[1] & mask]["kind"]
            if kind != EV_SENSOR_INVALID and kind != EV_OVERRUN:
                flag = 1
            ctl[1] += 1
        _trace_step(block.trace[a, i], k, rec, s, flag)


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
def _member_steps(c, ks, cfg, groups, block, inp, k0, k1, dec):
    """Configuration c from step ks to k1: light steps while attached, full steps once detached."""
    q = cfg.prms[c]
    s = cfg.states[c]
    rec = cfg.scratch[c]
    ev = cfg.events[c]
    ctl = cfg.ectl[c]
    a = block.group_slot[c]
    k = ks
    if a >= 0:
        k, exceed, alarm, recovery, n_resets = _light_run(
            q, s, block.trace, a, k0, ks, k1, q["supervisor"] == SUP_HYBRID, block.use_base[c] == 1, ev, ctl
        )
        if k == k1:
            return
        # rebuild the exact state entering step k: the base re-run from the last snapshot
        j = (k - k0) // SNAPSHOT_EVERY
        copy_words(cfg.states_words[c], block.snap[a, j])
        _full_steps(groups.prm[block.active[a]], s, inp, k0 + j * SNAPSHOT_EVERY, k, rec, ev, ctl, np.int64(-1), dec)
        s["exceed"] = exceed
        s["alarm"] = alarm
        s["recovery"] = recovery
        s["n_resets"] = n_resets
        block.detached_at[c] = k
    _full_steps(q, s, inp, k, k1, rec, ev, ctl, c, dec)


@jit  # see advance_group
def advance_unit(u, units, cfg, groups, block, inp, k0, k1, dec):
    """Work unit u over k0..k1-1 (see :func:`block_members`)."""
    first = units.first[u]
    size = units.size[u]
    ks = k0
    if size > 1:
        lead = units.members[first]
        copy_words(units.rep_st_words[u], cfg.states_words[lead])
        rs = units.rep_st[u]
        ks, exceed, alarm, _, _ = _light_run(
            units.rep_prm[u],
            rs,
            block.trace,
            block.group_slot[lead],
            k0,
            k0,
            k1,
            False,
            block.use_base[lead] == 1,
            cfg.events[lead],
            cfg.ectl[lead],
        )
        units.rep_end[u] = ks
        if ks == k1:  # nobody acts in this block: the members end as the representative
            exceed = rs["exceed"]
            alarm = rs["alarm"]
        for i in range(first, first + size):
            st = cfg.states[units.members[i]]
            st["exceed"] = exceed
            st["alarm"] = alarm
            st["k"] = rs["k"]
            st["last_reset_time"] = rs["last_reset_time"]
    for i in range(first, first + size):
        c = units.members[i]
        block.detached_at[c] = -1
        if ks < k1:
            _member_steps(c, ks, cfg, groups, block, inp, k0, k1, dec)


# ----------------------------------------------------------------------- work units


@inline_jit
def _key_less(c, d, key_hi, key_lo):
    return key_hi[c] < key_hi[d] or (key_hi[c] == key_hi[d] and key_lo[c] < key_lo[d])


@inline_jit
def _bucket_by_group(block, cfg, keys, sort):
    """The seed-supervised attached members, bucketed by group (a counting sort:
    bucket[slot_start[a] : slot_start[a + 1]] are group slot a's), each with its sort key
    (alarm, score source, parameter class) and exceed."""
    group_slot = block.group_slot
    n = group_slot.shape[0]
    slot_start = sort.slot_start
    in_class = sort.in_class
    slot_start[:] = 0
    for c in range(n):
        a = group_slot[c]
        if a >= 0 and keys.seed_supervised[c]:
            slot_start[a + 1] += 1
            alarm = cfg.states[c]["alarm"]
            # with the alarm down, SEED_ALARM_FIELDS are not read before the member fires
            cid = keys.alarm_free_id[c] if alarm == 0 else keys.seed_class_id[c]
            sort.key_hi[c] = (alarm * 2 + block.use_base[c]) * n + cid  # injective: use_base is 0 or 1, ids are < n
            sort.key_lo[c] = cfg.states[c]["exceed"]
    for a in range(block.active.shape[0]):
        slot_start[a + 1] += slot_start[a]
    for c in range(n):  # in_class serves as each bucket's fill count for now
        in_class[c] = 0
    for c in range(n):
        a = group_slot[c]
        if a >= 0 and keys.seed_supervised[c]:
            sort.bucket[slot_start[a] + in_class[a]] = c
            in_class[a] += 1
    for c in range(n):
        in_class[c] = 0


@inline_jit
def _shell_sort(bucket, lo, hi, key_hi, key_lo):
    """Sort bucket[lo:hi] by key, in place (a first block has every configuration in one group)."""
    gap = 1
    while gap < (hi - lo) // 3:
        gap = 3 * gap + 1
    while gap >= 1:
        for i in range(lo + gap, hi):
            c = bucket[i]
            j = i - gap
            while j >= lo and _key_less(c, bucket[j], key_hi, key_lo):
                bucket[j + gap] = bucket[j]
                j -= gap
            bucket[j + gap] = c
        gap //= 3


@inline_jit
def _add_class(units, u, used, sort, i, j, cfg):
    """bucket[i:j] becomes unit u, its members from units.members[used]; returns the new used.
    The representative's parameters: the first member's with the smallest gate values."""
    bucket = sort.bucket
    units.first[u] = used
    units.size[u] = j - i
    copy_words(units.rep_prm_words[u], cfg.prm_words[bucket[i]])
    rep = units.rep_prm[u]
    for m in range(i, j):
        c = bucket[m]
        units.members[used] = c
        used += 1
        sort.in_class[c] = 1
        q = cfg.prms[c]  # the smallest of each of SEED_GATE_FIELDS (spelled out for numba)
        rep["persistence_time"] = min(rep["persistence_time"], q["persistence_time"])
        rep["dwell_time"] = min(rep["dwell_time"], q["dwell_time"])
        rep["n_persist"] = min(rep["n_persist"], q["n_persist"])
        rep["n_dwell"] = min(rep["n_dwell"], q["n_dwell"])
    return used


@jit
def form_units(block, cfg, keys, units, sort):
    """Split the configurations into this block's work units; returns (units, classes).

    A class gathers seed-supervised members of one group that agree on every parameter but
    SEED_GATE_FIELDS (``keys.seed_class_id``; with the alarm down, but SEED_GATE_FIELDS and
    SEED_ALARM_FIELDS: ``keys.alarm_free_id``), on SEED_COUNTERS and on where their score
    comes from; its representative's parameters (units.rep_prm[u]) are the first member's
    with the smallest gate values of the class. Classes come first; every other
    configuration is a unit of its own. ``sort`` (:data:`SortScratch`) is scratch.
    """
    n = block.group_slot.shape[0]
    _bucket_by_group(block, cfg, keys, sort)
    bucket = sort.bucket
    n_units = 0
    used = 0
    for a in range(block.active.shape[0]):
        lo = sort.slot_start[a]
        hi = sort.slot_start[a + 1]
        _shell_sort(bucket, lo, hi, sort.key_hi, sort.key_lo)
        i = lo
        while i < hi:
            j = i + 1
            while j < hi and not _key_less(bucket[i], bucket[j], sort.key_hi, sort.key_lo):
                j += 1  # bucket[j] is not greater, and the bucket is sorted: an equal key
            if j - i >= 2:
                used = _add_class(units, n_units, used, sort, i, j, cfg)
                n_units += 1
            i = j
    classes = n_units
    for c in range(n):
        if not sort.in_class[c]:
            units.first[n_units] = used
            units.size[n_units] = 1
            units.members[used] = c
            used += 1
            n_units += 1
    return n_units, classes


@jit
def prepare_block(group_of, slot_of_group, score_id, g_score, block):
    """Each configuration's slot in this block's active groups (-1: detached) and whether
    its group's base scores with its own weights (then the member takes the base's J)."""
    for c in range(group_of.shape[0]):
        g = group_of[c]
        if g >= 0:
            block.group_slot[c] = slot_of_group[g]
            block.use_base[c] = 1 if score_id[c] == g_score[g] else 0
        else:
            block.group_slot[c] = -1
            block.use_base[c] = 0


@jit
def finish_block(k0, k1, group_of, block, counts):
    """Detach the members that left their group in this block; add the block's work to
    counts (full, light, rebuild steps) and return how many left."""
    steps = k1 - k0
    left = 0
    for c in range(group_of.shape[0]):
        if block.group_slot[c] < 0:
            counts[0] += steps
        elif block.detached_at[c] >= 0:
            d = block.detached_at[c]
            counts[0] += k1 - d
            counts[1] += d - k0
            counts[2] += (d - k0) % SNAPSHOT_EVERY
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


# ----------------------------------------------------------------------- the block loop
# The shared driver's bookkeeping between blocks, compiled with the blocks so that a sweep
# (a shard of one, a chunk of its steps) is a single compiled call: no Python, GIL or thread
# barrier between its blocks (see replay.shared_sweep).
#
# Sharing -- per configuration c: group_of[c] (its group, -1: detached), action_id[c] and
# score_id[c] (equal for configurations equal on ACTION_FIELDS / SCORE_FIELDS), base_words[c]
# (its parameters as a group base, in 64-bit words); per group g: gprm_words[g] (the base's
# parameter words), g_action[g] and g_score[g] (its template's ids), slot_of_group[g] (its
# slot in this block, -1: none), mark[g] (scratch); live[:state[LIVE]] the live groups in
# ascending order, free[:state[FREE]] the free group ids (a stack); sig: the state words a
# trajectory is shared on (see replay.shared_sweep.signature_words); regroup's scratch rows,
# canon, made (n + g entries) and table, table_hash (a power of two >= 2 (n + g) entries);
# state[DUE]: a member left its group in the last block; tally: the work counts (TALLY).
Sharing = namedtuple(
    "Sharing",
    [
        "group_of",
        "action_id",
        "score_id",
        "base_words",
        "gprm_words",
        "g_action",
        "g_score",
        "slot_of_group",
        "mark",
        "live",
        "free",
        "sig",
        "rows",
        "canon",
        "made",
        "table",
        "table_hash",
        "state",
        "tally",
    ],
)
LIVE, FREE, DUE = 0, 1, 2  # indices into Sharing.state
TALLY = ("full_steps", "light_steps", "rebuild_steps", "class_steps", "base_steps", "groups_formed")
FULL, LIGHT, REBUILD, CLASS, BASE, FORMED = range(len(TALLY))  # indices into Sharing.tally (finish_block: the first 3)
# the block's buffers: snap and trace (one row per group), group_slot, use_base and
# detached_at (one entry per configuration); see BlockView
BlockBuffers = namedtuple("BlockBuffers", ["snap", "trace", "group_slot", "use_base", "detached_at"])
# everything a shared sweep keeps besides the configurations' own rows (Configs, DecisionRows)
SharedWork = namedtuple("SharedWork", ["sharing", "buffers", "groups", "keys", "units", "sort"])


@inline_jit
def _key_word(sh, cfg, groups, r, n_live, j):
    """Word j of regroup's row r's key: the state's sig words, then the action id. Rows below
    n_live are the live groups sh.rows[r], the others the detached configurations sh.rows[r]."""
    i = sh.rows[r]
    if j == sh.sig.shape[0]:
        return np.uint64(sh.g_action[i]) if r < n_live else np.uint64(sh.action_id[i])
    return groups.st_words[i, sh.sig[j]] if r < n_live else cfg.states_words[i, sh.sig[j]]


@inline_jit
def _key_hash(sh, cfg, groups, r, n_live):
    """FNV-1a over row r's key words, then a final mix (the table's slot takes the low bits)."""
    h = np.uint64(14695981039346656037)
    for j in range(sh.sig.shape[0] + 1):
        h = (h ^ _key_word(sh, cfg, groups, r, n_live, j)) * np.uint64(1099511628211)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    return h ^ (h >> np.uint64(33))


@inline_jit
def _keys_equal(sh, cfg, groups, a, b, n_live):
    for j in range(sh.sig.shape[0] + 1):
        if _key_word(sh, cfg, groups, a, n_live, j) != _key_word(sh, cfg, groups, b, n_live, j):
            return False
    return True


@jit
def canonical_keys(sh, cfg, groups, m, n_live):
    """sh.canon[r] = the first of regroup's rows 0..m-1 whose key equals row r's: an
    open-addressing table of the rows seen, keys compared word by word (exact whatever the hash)."""
    table = sh.table
    mask = table.shape[0] - 1
    for i in range(table.shape[0]):
        table[i] = -1
    for r in range(m):
        h = _key_hash(sh, cfg, groups, r, n_live)
        slot = np.int64(h & np.uint64(mask))
        lead = r
        while table[slot] >= 0:
            t = table[slot]
            if sh.table_hash[slot] == h and _keys_equal(sh, cfg, groups, t, r, n_live):
                lead = t
                break
            slot = (slot + 1) & mask
        if lead == r:
            table[slot] = r
            sh.table_hash[slot] = h
        sh.canon[r] = lead


@inline_jit
def _create_group(sh, cfg, groups, c):
    """A free group with configuration c as its template (its base parameters and state)."""
    top = sh.state[FREE] - 1
    g = sh.free[top]
    sh.state[FREE] = top
    copy_words(sh.gprm_words[g], sh.base_words[c])
    copy_words(groups.st_words[g], cfg.states_words[c])
    groups.ectl[g, 0] = 0
    groups.ectl[g, 1] = 0
    sh.g_action[g] = sh.action_id[c]
    sh.g_score[g] = sh.score_id[c]
    sh.tally[FORMED] += 1
    return g


@inline_jit
def _collect_live(sh, n_live_before):
    """The groups that have members become sh.live (ascending); the old ones left empty are freed."""
    mark = sh.mark
    for g in range(mark.shape[0]):
        mark[g] = 0
    for c in range(sh.group_of.shape[0]):
        if sh.group_of[c] >= 0:
            mark[sh.group_of[c]] = 1
    for a in range(n_live_before):
        g = sh.rows[a]
        if mark[g] == 0:
            sh.free[sh.state[FREE]] = g
            sh.state[FREE] += 1
    n_live = 0
    for g in range(mark.shape[0]):
        if mark[g] == 1:
            sh.live[n_live] = g
            n_live += 1
    sh.state[LIVE] = n_live


@jit
def regroup(sh, cfg, groups):
    """Join detached configurations to the live group with their key (its state's sig words
    and its action id), merge live groups that share a key into the first of them (one base
    suffices), and make each set of two or more detached configurations that share a key
    (and no group's) a group, its first member the template, while free groups last.

    Rows (sh.rows) are the live groups, then the detached configurations in ascending order:
    a row's canonical row (see :func:`canonical_keys`) is a group whenever a group has its key.
    """
    n = sh.group_of.shape[0]
    n_live = sh.state[LIVE]
    rows = sh.rows
    m = n_live
    for c in range(n):
        if sh.group_of[c] < 0:
            rows[m] = c
            m += 1
    if m == n_live and n_live < 2:
        return
    for a in range(n_live):
        rows[a] = sh.live[a]
    canonical_keys(sh, cfg, groups, m, n_live)
    canon = sh.canon
    for a in range(n_live):  # mark: the group each live group merges into (itself if none)
        sh.mark[rows[a]] = rows[canon[a]]
    for c in range(n):
        if sh.group_of[c] >= 0:
            sh.group_of[c] = sh.mark[sh.group_of[c]]
    made = sh.made  # per leading detached row: first its set's size, then its new group (-1: none)
    for r in range(n_live, m):
        made[r] = 0
    for r in range(n_live, m):
        if canon[r] >= n_live:
            made[canon[r]] += 1
    for r in range(n_live, m):  # ascending: a set's leader (its first row) comes before its other rows
        lead = canon[r]
        if lead < n_live:
            sh.group_of[rows[r]] = rows[lead]
        elif lead == r:
            made[r] = _create_group(sh, cfg, groups, rows[r]) if made[r] >= 2 and sh.state[FREE] > 0 else -1
            sh.group_of[rows[r]] = made[r]
        else:
            sh.group_of[rows[r]] = made[lead]
    _collect_live(sh, n_live)


@inline_jit
def _block_view(sh, buf, k0, k1):
    n_live = sh.state[LIVE]
    slots = max(1, n_live)
    return BlockView(
        sh.live[:n_live], buf.snap[:slots], buf.trace[:slots, : k1 - k0], buf.group_slot, buf.use_base, buf.detached_at
    )


@jit
def block_bases(work, inp, k0, k1):
    """Open block k0..k1-1 (each configuration's slot in the live groups, see
    :func:`prepare_block`) and run every live group's base over it (:func:`advance_group`).

    block.snap[a, j] receives group slot a's state entering step k0 + j * SNAPSHOT_EVERY, from
    which a detaching member rebuilds the state entering its own step.
    """
    sh = work.sharing
    for g in range(sh.slot_of_group.shape[0]):
        sh.slot_of_group[g] = -1
    for a in range(sh.state[LIVE]):
        sh.slot_of_group[sh.live[a]] = a
    block = _block_view(sh, work.buffers, k0, k1)
    prepare_block(sh.group_of, sh.slot_of_group, sh.score_id, sh.g_score, block)
    for a in range(sh.state[LIVE]):
        advance_group(np.int64(a), work.groups, block, inp, k0, k1)
    sh.tally[BASE] += (k1 - k0) * sh.state[LIVE]


@jit
def block_members(work, cfg, inp, k0, k1, dec):
    """Every configuration over block k0..k1-1 (after :func:`block_bases`): light steps while
    attached to a group, full steps otherwise; then detach those that left (state[DUE]).

    Work comes in :data:`Units` (:func:`form_units`): unit u is units.members[first[u] :
    first[u] + size[u]]. A unit of one is a configuration on its own. A larger unit is a
    *class*: seed-supervised members of one group whose supervisors evolve alike until one
    of them fires. Its representative (units.rep_prm[u], the members' parameters with their
    smallest persistence and dwell times, so it fires no later than any of them) runs the
    light steps for all; at the step where it would act (rep_end[u]) each member takes the
    shared counters and goes on alone.

    block.group_slot[c]: index into block.active (and block.trace, block.snap) of c's group,
    -1 when detached. block.detached_at[c] receives the step at which c left its group in
    this block (-1: it did not).
    """
    sh = work.sharing
    block = _block_view(sh, work.buffers, k0, k1)
    units = work.units
    n_units, n_classes = form_units(block, cfg, work.keys, units, work.sort)
    for u in range(n_units):
        advance_unit(np.int64(u), units, cfg, work.groups, block, inp, k0, k1, dec)
    for u in range(n_classes):
        sh.tally[CLASS] += units.rep_end[u] - k0
    if finish_block(k0, k1, sh.group_of, block, sh.tally):
        sh.state[DUE] = 1


@jit
def shared_blocks(work, cfg, inp, k_begin, k_end, block_len, dec, control):
    """The shared driver over steps k_begin..k_end-1 in blocks of block_len (k_begin a
    multiple of it): regroup when a member left in the last block, then the block's bases
    and members. ``work``: :data:`SharedWork`.

    ``control`` (two int64 words, shared with the host's other threads): each block start
    is written into control[1] (how far the sweep is, for a thread that looks for work to
    take over), and the call returns at the first block start at which control[0] is
    nonzero (set by another thread while this call runs: the host then splits or stops the
    sweep there). Returns the step reached (k_end when control[0] stayed 0)."""
    for k0 in range(k_begin, k_end, block_len):
        control[1] = k0
        if control[0] != 0:
            return k0
        k1 = min(k_end, k0 + block_len)
        if work.sharing.state[DUE] == 1:  # only a detachment creates new chances to share
            regroup(work.sharing, cfg, work.groups)
            work.sharing.state[DUE] = 0
        block_bases(work, inp, k0, k1)
        block_members(work, cfg, inp, k0, k1, dec)
    control[1] = k_end
    return k_end


ACTION_FIELDS = tuple(n for n in PARAM_DTYPE.names if n not in DECISION_FIELDS + SCORE_FIELDS + EVENT_ONLY_FIELDS)
"""Parameters the controller's state update reads (two configurations share a trajectory
only if they agree on them)."""
