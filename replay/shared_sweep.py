"""Host side of the compiled threshold sweep: the per-configuration buffers of both drivers,
:class:`SharedSweep`, which lays out the arrays of the shared-trajectory kernel of
:mod:`mrac_telemetry.kernel.sweep` and runs it, and :func:`sweep_shared`, which runs
independent shards of the configurations on several threads.

No math here: every step, score and decision is the kernel's; this module only builds the
ids that say which configurations may share a base and hands the compiled loop its arrays.

Threads. The shared driver's blocks are short (a few hundred steps, about a millisecond of
work), and each depends on the one before. Run as parallel regions, every block ended on a
barrier: with another process on one of two cores each block waited for the thread that
process had preempted, and two threads swept slower than one. Now each thread runs whole
shards (contiguous runs of configurations, taken from a :class:`ShardQueue`), each in
compiled calls of CHUNK_STEPS steps, nogil, with no barrier but the end. A thread that
finds the queue empty halts the running shard with the most work left at its next block
start and takes half its configurations (their states settled from their group bases,
:meth:`SharedSweep.settle`), so the threads end together whatever the configurations cost
and whatever CPU each thread gets. Decisions are unchanged (a configuration's decisions
never depend on whom it shares a base with, nor on where its shard was split); the cost
is sharing across shards (a trajectory two shards both follow runs once in each).
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from mrac_telemetry.errors import ArgumentError, SchemaError
from mrac_telemetry.kernel.layout import PARAM_DTYPE, STATE_DTYPE, SUP_SEED
from mrac_telemetry.kernel.sweep import (
    ACTION_FIELDS,
    DECISION_FIELDS,
    DUE,
    EVENT_RING,
    SCORE_FIELDS,
    SEED_ALARM_FIELDS,
    SEED_GATE_FIELDS,
    SHARED_FIELDS,
    SNAPSHOT_EVERY,
    TALLY,
    TRACE_DTYPE,
    BlockBuffers,
    ClassKeys,
    Configs,
    DecisionRows,
    Groups,
    SharedWork,
    Sharing,
    SortScratch,
    Units,
    canonical_rows,
    row_hashes,
    shared_blocks,
)
from mrac_telemetry.record_layout import EVENT_DTYPE

# steps per block: members that detach run full steps until their block ends, and a block
# end is where detached members regroup (longer blocks: more full steps; shorter: more
# regroupings and base snapshots; 256 measured best on the benchmark grid)
BLOCK = 256
# Shards per thread to begin with. More shards cost sharing: measured on the benchmark grid
# (one thread, best of 7), 2, 4, 8 and 16 shards cost 1.02, 1.15, 1.25 and 1.5 times the
# CPU of one sweep. Configurations differ a lot in cost (there, the half with the lower
# score_on costs 3.5x the other) and threads in the CPU they get (another process on a
# core), so the threads end together by splitting running shards (ShardQueue), not by
# cutting many shards up front: one per thread keeps the most sharing, and a split late in
# the sweep loses sharing only over the steps left.
SHARDS_PER_THREAD = 1
# a shard has at least this many configuration-samples of work (~5 ms at the sweep's
# speed: a shard's setup and the sharing lost across shards are then small against it)
MIN_SHARD_WORK = 1_000_000
# the compiled loop returns to the host every this many steps (a progress bar moves, an
# interrupt stops every shard; the call's own cost, ~0.1 ms, is then under 1 % of the work
# from about 20 configurations on)
CHUNK_STEPS = 64 * BLOCK
# a running shard is split for an idle thread while it has at least this many
# configuration-samples left (about a millisecond of one thread's work: below it, the
# split's own cost and the sharing it loses outweigh the idle time it saves)
MIN_SPLIT_WORK = 100_000
# a thread this many blocks from the end of its shard asks for the next split ahead
# (ShardQueue.ask_ahead): the shard it halts answers at its next block start, by when
# the asking thread is about to need the work
AHEAD_BLOCKS = 2


def _word_index(dtype: np.dtype, names, p: int | None = None) -> np.ndarray:
    """Indices of the named fields' 64-bit words in a record; with ``p``, only the first p
    (p x p) entries of vectors (matrices). Rows then compare and hash word by word."""
    idx = []
    for name in names:
        sub, offset = dtype.fields[name][:2]
        if sub.base.itemsize != 8 or offset % 8:
            raise SchemaError(f"field {name!r} is not made of aligned 64-bit words")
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


ACTION_WORDS = _word_index(PARAM_DTYPE, ACTION_FIELDS)
SEED_CLASS_WORDS = _word_index(
    PARAM_DTYPE, tuple(f for f in DECISION_FIELDS + SCORE_FIELDS if f not in SEED_GATE_FIELDS)
)
ALARM_FREE_WORDS = _word_index(
    PARAM_DTYPE,
    tuple(f for f in DECISION_FIELDS + SCORE_FIELDS if f not in SEED_GATE_FIELDS + SEED_ALARM_FIELDS),
)
SCORE_WORDS = _word_index(PARAM_DTYPE, SCORE_FIELDS)


def words(records: np.ndarray) -> np.ndarray:
    """A record array's rows as 64-bit words (a view)."""
    return records.view(np.uint64).reshape(len(records), records.dtype.itemsize // 8)


def equal_row_ids(rows: np.ndarray) -> np.ndarray:
    """Equal rows (of 64-bit words) get equal ids: each row's id is the first row equal to it."""
    rows = np.ascontiguousarray(rows)
    hashes = np.empty(len(rows), np.uint64)
    row_hashes(rows, hashes)
    canon = np.empty(len(rows), np.int64)
    canonical_rows(rows, hashes, np.argsort(hashes, kind="stable"), canon)
    return canon


def config_rows(
    prms: np.ndarray, states: np.ndarray, sample_dtype: np.dtype, capacity: int
) -> tuple[Configs, DecisionRows]:
    """The per-configuration arrays of both drivers (see :mod:`mrac_telemetry.kernel.sweep`)."""
    n = len(prms)
    cfg = Configs(
        prms=prms,
        prm_words=words(prms),
        states=states,
        states_words=words(states),
        scratch=np.zeros(n, sample_dtype),
        events=np.empty((n, EVENT_RING), EVENT_DTYPE),  # a slot is read only after begin_event filled it
        ectl=np.zeros((n, 2), np.int64),
    )
    dec = DecisionRows(
        step=np.full((n, capacity), -1, np.int64),
        kind=np.zeros((n, capacity), np.int32),
        reason=np.zeros((n, capacity), np.uint32),
        count=np.zeros(n, np.int64),
    )
    return cfg, dec


def base_params(prms: np.ndarray) -> np.ndarray:
    """Each row's group base parameters: its own, with a supervisor that never acts."""
    base = prms.copy()
    base["supervisor"] = SUP_SEED
    base["score_on"] = math.inf
    base["release_level"] = -math.inf
    base["score_off"] = -math.inf
    base["persistence_time"] = math.inf
    return base


def _group_rows(g: int, sample_dtype: np.dtype) -> Groups:
    gprm = np.zeros(g, PARAM_DTYPE)
    gst = np.zeros(g, STATE_DTYPE)
    return Groups(
        prm=gprm,
        st=gst,
        st_words=words(gst),
        rec=np.zeros(g, sample_dtype),
        ev=np.empty((g, EVENT_RING), EVENT_DTYPE),  # as Configs.events
        ectl=np.zeros((g, 2), np.int64),
    )


def _unit_rows(n: int) -> Units:
    rep_prm = np.zeros(n, PARAM_DTYPE)
    rep_st = np.zeros(n, STATE_DTYPE)
    return Units(
        first=np.zeros(n, np.int64),
        size=np.zeros(n, np.int64),
        members=np.zeros(n, np.int64),
        rep_prm=rep_prm,
        rep_prm_words=words(rep_prm),
        rep_st=rep_st,
        rep_st_words=words(rep_st),
        rep_end=np.zeros(n, np.int64),
    )


class SharedSweep:
    """Shared-trajectory sweep of many configurations over one input stream (see
    :mod:`mrac_telemetry.kernel.sweep`): the kernel's arrays for them, and :meth:`run`."""

    def __init__(
        self,
        prms: np.ndarray,
        states: np.ndarray,
        sample_dtype: np.dtype,
        capacity: int,
        block: int = BLOCK,
        sig: np.ndarray | None = None,
        dec: DecisionRows | None = None,
        start: int = 0,
    ):
        """``sig``: the signature words (default: from these records); ``dec``: decision rows
        to fill (default: new ones of ``capacity``), as the shards of one sweep fill slices of one;
        ``start``: the first step to run (a block start; ``states`` then hold every
        configuration's whole state entering it, see :meth:`settle`)."""
        n = len(prms)
        self.n = n
        self.block = block
        if start % block:
            raise ArgumentError(f"a sweep starts at a block start, not at step {start} (block {block})")
        # [halt request, step reached]: see kernel.sweep.shared_blocks
        self.control = np.array([0, start], np.int64)
        self.cfg, own_dec = config_rows(prms, states, sample_dtype, capacity)
        self.dec = own_dec if dec is None else dec
        prm_words = self.cfg.prm_words
        keys = ClassKeys(
            seed_class_id=equal_row_ids(prm_words[:, SEED_CLASS_WORDS]),
            alarm_free_id=equal_row_ids(prm_words[:, ALARM_FREE_WORDS]),
            seed_supervised=prms["supervisor"] == SUP_SEED,
        )
        sort = SortScratch(
            slot_start=np.zeros(n + 1, np.int64),
            bucket=np.zeros(n, np.int64),
            in_class=np.zeros(n, np.int64),
            key_hi=np.zeros(n, np.int64),
            key_lo=np.zeros(n, np.int64),
        )
        g = max(1, n // 2)  # a group has at least two members, so n // 2 of them can exist at once
        groups = _group_rows(g, sample_dtype)
        buffers = BlockBuffers(
            snap=np.empty((g, -(-block // SNAPSHOT_EVERY), STATE_DTYPE.itemsize // 8), np.uint64),
            trace=np.empty((g, block), TRACE_DTYPE),  # every field is written before it is read
            group_slot=np.empty(n, np.int64),
            use_base=np.empty(n, np.uint8),
            detached_at=np.full(n, -1, np.int64),
        )
        sharing = _sharing_rows(prms, groups, signature_words(int(prms["p"].max())) if sig is None else sig)
        self.work = SharedWork(sharing, buffers, groups, keys, _unit_rows(n), sort)

    @property
    def stats(self) -> dict[str, int]:
        """The work done so far: steps by kind (full, light, rebuild, class, base) and groups formed."""
        return dict(zip(TALLY, self.work.sharing.tally.tolist()))

    @property
    def k(self) -> int:
        """The next step to run (another thread may read it while this sweep runs)."""
        return int(self.control[1])

    def halt(self) -> None:
        """Make the running sweep return at its next block start (from any thread)."""
        self.control[0] = 1

    def run(self, inputs, progress=None, stop: threading.Event | None = None, until: int | None = None) -> bool:
        """Sweep every configuration from step :attr:`k` to step ``until`` (default: the end of
        ``inputs``, :data:`~mrac_telemetry.kernel.sweep.Inputs`), CHUNK_STEPS steps per
        compiled call. Returns True there; False when ``stop`` was set (checked at each chunk's
        start) or :meth:`halt` was called (the sweep then stands at a block start, halt cleared)."""
        end = len(inputs.y) if until is None else until
        if end % self.block and end != len(inputs.y):
            raise ArgumentError(f"a sweep stops at a block start or at the end, not at step {end} (block {self.block})")
        chunk = CHUNK_STEPS - CHUNK_STEPS % self.block
        while self.k < end:
            if stop is not None and stop.is_set():
                return False
            k0 = self.k
            k1 = shared_blocks(
                self.work, self.cfg, inputs, k0, min(end, k0 + chunk), self.block, self.dec, self.control
            )
            if progress is not None and k1 > k0:
                progress.update((k1 - k0) * self.n)
            if self.control[0] != 0:
                self.control[0] = 0
                if k1 < end:
                    return False
        return True

    def settle(self, first: int = 0) -> None:
        """Give configurations first.. their whole state in their own rows (at a block start):
        an attached member's shared fields (SHARED_FIELDS, the signature words) are its group
        base's; its private counters are its own already. The rows then hold what the
        reference driver's would (scratch fields aside, which every step writes before it
        reads), so a new sweep of them goes on with the same decisions."""
        group_of = self.work.sharing.group_of
        attached = first + np.flatnonzero(group_of[first:] >= 0)
        sig = self.work.sharing.sig
        self.cfg.states_words[np.ix_(attached, sig)] = self.work.groups.st_words[np.ix_(group_of[attached], sig)]

    def keep(self, m: int) -> None:
        """Go on with the first m configurations only (at a block start; :meth:`settle` the
        others first if they go on elsewhere). Their groups, bases and counts stay as they
        are; the regroup this forces at the next block frees the groups left without members.
        The first m keep their ids (each is the first row equal to it, so below m)."""

        def head(rows):
            return type(rows)(*(a[:m] for a in rows))

        work = self.work
        sh = work.sharing._replace(
            group_of=work.sharing.group_of[:m],
            action_id=work.sharing.action_id[:m],
            score_id=work.sharing.score_id[:m],
            base_words=work.sharing.base_words[:m],
        )
        sh.state[DUE] = 1
        buffers = work.buffers._replace(
            group_slot=work.buffers.group_slot[:m],
            use_base=work.buffers.use_base[:m],
            detached_at=work.buffers.detached_at[:m],
        )
        self.work = work._replace(sharing=sh, buffers=buffers, keys=head(work.keys))
        self.cfg, self.dec, self.n = head(self.cfg), head(self.dec), m


def _sharing_rows(prms: np.ndarray, groups: Groups, sig: np.ndarray) -> Sharing:
    n, g = len(prms), len(groups.prm)
    table = 1 << max(4, int(2 * (n + g) - 1).bit_length())  # a power of two >= 2 (n + g)
    prm_words = words(prms)
    return Sharing(
        group_of=np.full(n, -1, np.int64),
        action_id=equal_row_ids(prm_words[:, ACTION_WORDS]),
        score_id=equal_row_ids(prm_words[:, SCORE_WORDS]),
        base_words=words(base_params(prms)),
        gprm_words=words(groups.prm),
        g_action=np.full(g, -1, np.int64),
        g_score=np.full(g, -1, np.int64),
        slot_of_group=np.full(g, -1, np.int64),
        mark=np.zeros(g, np.int64),
        live=np.zeros(g, np.int64),
        free=np.arange(g - 1, -1, -1, dtype=np.int64),  # popped from the end: group 0 first
        sig=np.ascontiguousarray(sig, np.int64),
        rows=np.zeros(n + g, np.int64),
        canon=np.zeros(n + g, np.int64),
        made=np.zeros(n + g, np.int64),
        table=np.full(table, -1, np.int64),
        table_hash=np.zeros(table, np.uint64),
        state=np.array([0, g, 1], np.int64),  # LIVE, FREE, DUE: nothing grouped yet
        tally=np.zeros(len(TALLY), np.int64),
    )


def shard_bounds(n: int, samples: int, threads: int) -> list[tuple[int, int]]:
    """Contiguous shards [lo, hi) of n configurations: SHARDS_PER_THREAD per thread on several
    threads, fewer when a shard would hold less than MIN_SHARD_WORK configuration-samples (the
    work decides, not only the cores), one on one thread (all the sharing there is)."""
    shards = 1 if threads <= 1 else max(1, min(threads * SHARDS_PER_THREAD, n, n * samples // MIN_SHARD_WORK))
    cuts = [i * n // shards for i in range(shards + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def split_point(group_of: np.ndarray) -> int:
    """Where to cut a shard of n configurations (``group_of``: each one's group, -1: none)
    in two, [0, m) and [m, n): in the middle third, where the fewest groups of two or more
    members have members on both sides (such a group runs its base in both halves, or leaves
    a lone member to full steps); of equal cuts, the nearest the middle. Groups follow the
    trajectories, not the configurations' order: on the benchmark grid, cutting at n // 2
    broke about half of a shard's groups."""
    n = len(group_of)
    lo = max(1, n // 3)
    hi = max(lo, min(n - 1, n - n // 3))
    broken = np.zeros(n + 2, np.int64)  # broken[m]: groups cut at m, from +1 at first + 1 and -1 at last + 1
    members = np.flatnonzero(group_of >= 0)
    if len(members):
        groups = group_of[members]
        order = np.lexsort((members, groups))
        members, groups = members[order], groups[order]
        starts = np.flatnonzero(np.r_[True, groups[1:] != groups[:-1]])
        ends = np.r_[starts[1:], len(members)] - 1
        several = ends > starts
        np.add.at(broken, members[starts[several]] + 1, 1)
        np.add.at(broken, members[ends[several]] + 1, -1)
    cuts = np.arange(lo, hi + 1)
    cost = np.cumsum(broken)[cuts]
    return int(cuts[np.lexsort((np.abs(cuts - n // 2), cost))[0]])


class _LockedProgress:
    """One progress object updated from several shard threads."""

    def __init__(self, progress):
        self._progress = progress
        self._lock = threading.Lock()

    def update(self, n: int) -> None:
        with self._lock:
            self._progress.update(n)


class _Shard:
    """Configurations [lo, hi) of a sweep from step ``start``; ``sweep`` once a thread has
    built it (None while it builds)."""

    __slots__ = ("lo", "hi", "start", "sweep")

    def __init__(self, lo: int, hi: int, start: int):
        self.lo, self.hi, self.start = lo, hi, start
        self.sweep: SharedSweep | None = None


class ShardQueue:
    """The shards of one sweep, for several threads (work stealing).

    Each thread takes shards (:meth:`take`) until none is left. Then a thread that asks for
    work halts the running shard with the most work left (at its next block start, within
    about a millisecond) and its owner hands half of that shard's configurations back
    (:meth:`split`): the threads end together, however unequally the configurations cost
    and however much CPU each thread gets (another process on its core). A thread near the
    end of its shard asks for that split ahead (:meth:`ask_ahead`), so that the half waits
    in the queue when the thread gets there. A split settles the leaving half's states
    (:meth:`SharedSweep.settle`), so decisions do not depend on where or whether shards split.
    """

    def __init__(self, build, bounds, samples: int, block: int):
        """``build(lo, hi, start)``: the :class:`SharedSweep` of configurations [lo, hi) from
        step start; ``bounds``: the first shards; ``samples``: the steps of the sweep."""
        self._build = build
        self._cond = threading.Condition()
        self._pending = [_Shard(lo, hi, 0) for lo, hi in reversed(bounds)]  # popped from the end
        self._running: list[_Shard] = []
        self._samples = samples
        self._block = block
        self.sweeps: list[SharedSweep] = []  # every sweep built (their work counts add up)
        self.stop = threading.Event()

    def _splittable(self, shard: _Shard) -> bool:
        if shard.sweep is None or shard.hi - shard.lo < 2:
            return False
        left = self._samples - shard.sweep.k
        return left >= 2 * self._block and left * (shard.hi - shard.lo) >= MIN_SPLIT_WORK

    def _halt_busiest(self, besides: _Shard | None = None) -> bool:
        """Halt the running shard (but ``besides``) with the most configuration-samples left that is
        worth splitting; False when there is none. Called with the lock held."""
        victims = [s for s in self._running if s is not besides and self._splittable(s)]
        if victims:
            max(victims, key=lambda s: (self._samples - s.sweep.k) * (s.hi - s.lo)).sweep.halt()
        return bool(victims)

    def take(self) -> _Shard | None:
        """The next shard for the calling thread, built (None: the sweep is done or stopped)."""
        with self._cond:
            while not self._pending:
                if self.stop.is_set():
                    return None
                if not self._halt_busiest() and all(s.sweep is not None for s in self._running):
                    return None  # what runs is too little to split: this thread is done
                self._cond.wait()  # a split, a shard built, or a shard finished
            shard = self._pending.pop()
            self._running.append(shard)
        return self._built(shard)

    def _built(self, shard: _Shard) -> _Shard:
        sweep = self._build(shard.lo, shard.hi, shard.start)  # outside the lock: threads build at once
        with self._cond:
            shard.sweep = sweep
            self.sweeps.append(sweep)
            self._cond.notify_all()
        return shard

    def split(self, shard: _Shard) -> _Shard:
        """For the thread whose shard halted: the shard to go on with, its first half when
        the shard was still worth splitting (the second then waits in the queue)."""
        with self._cond:
            if self.stop.is_set() or not self._splittable(shard):
                self._cond.notify_all()  # whoever asked looks again
                return shard
            sweep = shard.sweep
            m = split_point(sweep.work.sharing.group_of)
            sweep.settle(m)
            sweep.keep(m)  # the owner goes on at once: no rebuild, its half's groups intact
            self._pending.append(_Shard(shard.lo + m, shard.hi, sweep.k))
            shard.hi = shard.lo + m
            self._cond.notify_all()
        return shard

    def finished(self, shard: _Shard) -> None:
        with self._cond:
            self._running.remove(shard)
            self._cond.notify_all()

    def abort(self) -> None:
        """Stop every thread: the running shards halt at their next block start."""
        with self._cond:
            self.stop.set()
            for shard in self._running:
                if shard.sweep is not None:
                    shard.sweep.halt()
            self._cond.notify_all()

    def ask_ahead(self, shard: _Shard) -> None:
        """For the thread of ``shard``, near its end: when no shard waits, halt the running one
        with the most work left now, so that its second half waits in the queue by the time
        this thread asks for work (the split's latency, a block of that shard, is hidden)."""
        with self._cond:
            if not self._pending:
                self._halt_busiest(besides=shard)

    def _run(self, shard: _Shard, inputs, progress) -> _Shard | None:
        """Run ``shard`` to the end, splitting it when halted; the shard as it ended (None: stopped)."""
        # the block start AHEAD_BLOCKS blocks from the end: from there on, ask ahead once
        ahead = self._block * max(0, (self._samples - 1) // self._block + 1 - AHEAD_BLOCKS)
        asked = False
        while True:
            until = ahead if not asked and shard.sweep.k < ahead else self._samples
            if shard.sweep.run(inputs, progress, self.stop, until):
                if until == self._samples:
                    return shard
                self.ask_ahead(shard)
                asked = True
            elif self.stop.is_set():
                return None
            else:
                shard = self.split(shard)

    def work(self, inputs, progress=None) -> None:
        """One thread's part: shards until none is left (an error stops every thread)."""
        try:
            while (shard := self.take()) is not None:
                if (shard := self._run(shard, inputs, progress)) is None:
                    return
                self.finished(shard)
        except BaseException:
            self.abort()
            raise


def shard_builder(prms, states, sample_dtype, capacity: int):
    """The decision rows of a sharded sweep of these configurations, and ``build(lo, hi,
    start)``: the :class:`SharedSweep` of configurations [lo, hi) from step start, on rows
    [lo, hi) of ``states`` (advanced in place) and of the decision rows."""
    n = len(prms)
    sig = signature_words(int(prms["p"].max()))
    dec = DecisionRows(
        step=np.full((n, capacity), -1, np.int64),
        kind=np.zeros((n, capacity), np.int32),
        reason=np.zeros((n, capacity), np.uint32),
        count=np.zeros(n, np.int64),
    )

    def build(lo: int, hi: int, start: int) -> SharedSweep:
        rows = DecisionRows(*(a[lo:hi] for a in dec))
        return SharedSweep(prms[lo:hi], states[lo:hi], sample_dtype, 0, sig=sig, dec=rows, start=start)

    return dec, build


PIN_ENV = "MRAC_SWEEP_PIN"  # "0": leave the sweep's threads where the scheduler puts them


def thread_cpus(threads: int) -> list[int] | None:
    """A CPU of its own for each of ``threads`` sweep threads, when the process may use exactly as many
    CPUs (Linux), else None (and with ``MRAC_SWEEP_PIN=0``).

    Why: beside a CPU-bound process, the scheduler may stack both threads of a 2-CPU sweep on one
    CPU and leave the other process the other: 2 tasks against 1 either way, so its balancer sees
    nothing to move, and the sweep gets one CPU of two, worse than one thread alone. With a CPU
    each, the thread beside the other process gets half a CPU and the shard queue hands its work
    to the thread that has a whole one.
    """
    if os.environ.get(PIN_ENV, "1") == "0" or not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    return allowed if threads > 1 and len(allowed) == threads else None


def _on_cpu(cpu: int | None, work, *args) -> None:
    """``work(*args)`` with the calling thread on ``cpu`` (None: where it is), its CPU mask restored after."""
    if cpu is None:
        return work(*args)
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})  # pid 0: the calling thread only
    except OSError:  # a CPU taken away meanwhile (cpusets): run unpinned
        return work(*args)
    try:
        return work(*args)
    finally:
        os.sched_setaffinity(0, before)


def sweep_shared(
    prms, states, sample_dtype, capacity: int, inputs, progress=None, shards: int | None = None
) -> tuple[DecisionRows, dict[str, int]]:
    """Every configuration over ``inputs`` by shared trajectories: (decision rows, work counts).

    The configurations are cut into independent shards (contiguous runs, each a
    :class:`SharedSweep` of its own, compiled and nogil between its chunks), which
    numba's thread count of threads (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``; the
    calling thread one of them) take from a :class:`ShardQueue`, splitting running shards
    when none is left. ``shards``: how many to begin with (default: :func:`shard_bounds`).
    Decisions depend on neither. ``states`` is advanced in place (an attached member's
    shared fields are left in its group's base unless its shard was split).
    """
    n = len(prms)
    threads = numba.get_num_threads()
    if shards is None:
        bounds = shard_bounds(n, len(inputs.y), threads)
    else:
        count = max(1, min(shards, n))
        bounds = [(i * n // count, (i + 1) * n // count) for i in range(count)]
    dec, build = shard_builder(prms, states, sample_dtype, capacity)
    queue = ShardQueue(build, bounds, len(inputs.y), BLOCK)
    # a thread more than there are shards finds work only by splitting: none for a sweep too small to split
    helpers = min(threads, n, max(len(bounds), n * len(inputs.y) // MIN_SPLIT_WORK)) - 1
    if helpers <= 0:
        queue.work(inputs, progress)  # one thread: the shards one after the other, nobody to split for
    else:
        locked = None if progress is None else _LockedProgress(progress)
        cpus = thread_cpus(helpers + 1) or [None] * (helpers + 1)
        with ThreadPoolExecutor(helpers, thread_name_prefix="sweep-shard") as pool:
            others = [pool.submit(_on_cpu, cpus[i + 1], queue.work, inputs, locked) for i in range(helpers)]
            _on_cpu(cpus[0], queue.work, inputs, locked)  # the calling thread is one of the threads
            for f in others:
                f.result()
    stats = {name: sum(s.stats[name] for s in queue.sweeps) for name in TALLY}
    return dec, stats
