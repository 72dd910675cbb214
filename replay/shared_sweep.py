"""Host side of the compiled threshold sweep: the per-configuration buffers of both drivers
and :class:`SharedSweep`, which drives the shared-trajectory kernels of
:mod:`mrac_telemetry.kernel.sweep` block by block (grouping, regrouping, work units).

No math here: every step, score and decision is the kernel's; this module only decides
which configurations share a base and hands the kernel's compiled blocks their arrays.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.kernel.layout import PARAM_DTYPE, STATE_DTYPE, SUP_SEED
from mrac_telemetry.kernel.sweep import (
    ACTION_FIELDS,
    DECISION_FIELDS,
    EVENT_RING,
    SCORE_FIELDS,
    SEED_ALARM_FIELDS,
    SEED_GATE_FIELDS,
    SHARED_FIELDS,
    SNAPSHOT_EVERY,
    TRACE_DTYPE,
    BlockView,
    ClassKeys,
    Configs,
    DecisionRows,
    Groups,
    SortScratch,
    Units,
    advance_groups,
    advance_members,
    canonical_rows,
    finish_block,
    form_units,
    prepare_block,
    row_hashes,
)
from mrac_telemetry.record_layout import EVENT_DTYPE

# A sweep on several threads runs independent shards (contiguous runs of configurations),
# each a SharedSweep of its own over the whole log on one thread, taken from a queue: no
# thread ever waits for another before the end. (One sweep with a parallel region per
# block waited for the slowest thread at every region: with another process on one of
# two cores it ran at half the speed of one thread.) Sharding costs sharing (a group split
# across shards runs one base per shard): SHARDS_PER_THREAD trades that for balance, and
# a shard has at least MIN_SHARD configurations.
SHARDS_PER_THREAD = 1
MIN_SHARD = 16
# steps per block (measured on the benchmark grid with two shards: 512 and 1024 ran 1.6x
# and 3x slower in wall time, 128 a little slower)
BLOCK = 256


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
        events=np.zeros((n, EVENT_RING), EVENT_DTYPE),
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
        ev=np.zeros((g, EVENT_RING), EVENT_DTYPE),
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
    :mod:`mrac_telemetry.kernel.sweep`)."""

    def __init__(self, prms: np.ndarray, states: np.ndarray, sample_dtype: np.dtype, capacity: int, block: int = BLOCK):
        n = len(prms)
        self.n = n
        self.block = block
        self.cfg, self.dec = config_rows(prms, states, sample_dtype, capacity)
        self.detached_at = np.full(n, -1, np.int64)
        prm_words = self.cfg.prm_words
        # work units and the class representatives (at most one unit per configuration)
        self.keys = ClassKeys(
            seed_class_id=equal_row_ids(prm_words[:, SEED_CLASS_WORDS]),
            alarm_free_id=equal_row_ids(prm_words[:, ALARM_FREE_WORDS]),
            seed_supervised=prms["supervisor"] == SUP_SEED,
        )
        self.units = _unit_rows(n)
        self.sort = SortScratch(
            slot_start=np.zeros(n + 1, np.int64),
            bucket=np.zeros(n, np.int64),
            in_class=np.zeros(n, np.int64),
            key_hi=np.zeros(n, np.int64),
            key_lo=np.zeros(n, np.int64),
        )
        self.action_id = equal_row_ids(prm_words[:, ACTION_WORDS])
        self.score_id = equal_row_ids(prm_words[:, SCORE_WORDS])
        self.signature_words = signature_words(int(prms["p"].max()))
        # groups: a group has at least two members, so n // 2 of them can exist at once
        g = max(1, n // 2)
        self.base_words = words(base_params(prms))
        self.groups = _group_rows(g, sample_dtype)
        self.gprm_words = words(self.groups.prm)
        self.g_action = np.full(g, -1, np.int64)
        self.g_score = np.full(g, -1, np.int64)
        self.trace = np.empty((g, block), TRACE_DTYPE)  # every field is written before it is read
        snapshots = -(-block // SNAPSHOT_EVERY)
        self.gsnap = np.empty((g, snapshots, STATE_DTYPE.itemsize // 8), np.uint64)
        self.group_of = np.full(n, -1, np.int64)  # group id per configuration, -1: detached
        self.free = list(range(g - 1, -1, -1))
        self.live: list[int] = []
        self.regroup_due = True
        self.stats = {
            "full_steps": 0,
            "light_steps": 0,
            "class_steps": 0,
            "base_steps": 0,
            "rebuild_steps": 0,
            "groups_formed": 0,
        }

    # ----------------------------------------------------------------------- grouping

    def _keys(self, rows: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Rows of 64-bit words that are equal exactly when two controllers can share a trajectory."""
        return np.concatenate([rows[:, self.signature_words], action.astype(np.uint64)[:, None]], axis=1)

    def regroup(self) -> None:
        """Join detached configurations to groups with the same state; merge equal groups."""
        detached = np.flatnonzero(self.group_of < 0)
        live = np.array(self.live, np.int64)
        n_live = len(live)
        if len(detached) == 0 and n_live < 2:
            return
        keys = np.ascontiguousarray(
            np.concatenate(
                [
                    self._keys(self.groups.st_words[live], self.g_action[live]),
                    self._keys(self.cfg.states_words[detached], self.action_id[detached]),
                ]
            )
        )
        canon = equal_row_ids(keys)
        # rows are the live groups, then the detached: a row's canonical row is a group if any
        # group has its key, the first such group
        g_canon, d_canon = canon[:n_live], canon[n_live:]
        merged = np.flatnonzero(g_canon != np.arange(n_live))
        if len(merged):  # two groups on one trajectory: one base suffices
            target = np.arange(len(self.groups.prm))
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
        self.groups.st_words[g] = self.cfg.states_words[c]
        self.groups.ectl[g] = 0
        self.g_action[g] = self.action_id[c]
        self.g_score[g] = self.score_id[c]
        self.stats["groups_formed"] += 1
        return g

    def classes(self, block: BlockView) -> tuple[Units, int]:
        """This block's work units (see :func:`~mrac_telemetry.kernel.sweep.form_units`), their
        arrays cut to the number of units, and the number of classes among them."""
        n_units, n_classes = form_units(block, self.cfg, self.keys, self.units, self.sort)
        units = self.units._replace(first=self.units.first[:n_units], size=self.units.size[:n_units])
        return units, n_classes

    # ----------------------------------------------------------------------- stepping

    def _block_view(self, active: np.ndarray, k0: int, k1: int, group_slot, use_base) -> BlockView:
        slots = max(1, len(active))
        return BlockView(
            active=active,
            snap=self.gsnap[:slots],
            trace=self.trace[:slots, : k1 - k0],
            group_slot=group_slot,
            use_base=use_base,
            detached_at=self.detached_at,
        )

    def run(self, inputs, progress=None) -> None:
        """Sweep every configuration over ``inputs`` (:data:`~mrac_telemetry.kernel.sweep.Inputs`)."""
        n = len(inputs.y)
        slot_of_group = np.full(len(self.groups.prm), -1, np.int64)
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
            block = self._block_view(active, k0, k1, group_slot, use_base)
            prepare_block(self.group_of, slot_of_group, self.score_id, self.g_score, block)
            if len(active):
                advance_groups(self.groups, block, inputs, k0, k1)
            units, n_classes = self.classes(block)
            advance_members(units, self.cfg, self.groups, block, inputs, k0, k1, self.dec)
            self.stats["class_steps"] += int((self.units.rep_end[:n_classes] - k0).sum())
            self.stats["base_steps"] += (k1 - k0) * len(active)
            if finish_block(k0, k1, self.group_of, block, counts):
                self.regroup_due = True
            if progress is not None:
                progress.update((k1 - k0) * self.n)
        for name, count in zip(("full_steps", "light_steps", "rebuild_steps"), counts.tolist()):
            self.stats[name] += count


def shard_bounds(n: int, threads: int) -> list[tuple[int, int]]:
    """Contiguous shards [lo, hi) of n configurations for ``threads`` threads (see SHARDS_PER_THREAD)."""
    shards = max(1, min(threads * SHARDS_PER_THREAD, n // MIN_SHARD))
    cuts = [i * n // shards for i in range(shards + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


class _LockedProgress:
    """One progress object updated from several shard threads."""

    def __init__(self, progress):
        self._progress = progress
        self._lock = threading.Lock()

    def update(self, n: int) -> None:
        with self._lock:
            self._progress.update(n)


def sweep_shared(prms, states, sample_dtype, capacity: int, inputs, progress=None, threads: int | None = None):
    """Every configuration over ``inputs`` by shared trajectories: (DecisionRows, stats).

    On ``threads`` threads (default: numba's thread count) in shards (see SHARDS_PER_THREAD);
    each configuration's decisions are those of a single SharedSweep over all of them (a
    configuration's decisions never depend on whom it shares with). ``states`` is advanced
    in place.
    """
    threads = numba.get_num_threads() if threads is None else threads
    bounds = shard_bounds(len(prms), threads)
    if len(bounds) == 1:
        sweep = SharedSweep(prms, states, sample_dtype, capacity)
        sweep.run(inputs, progress)
        return sweep.dec, sweep.stats
    locked = None if progress is None else _LockedProgress(progress)

    def one(bound):
        sweep = SharedSweep(prms[bound[0] : bound[1]], states[bound[0] : bound[1]], sample_dtype, capacity)
        sweep.run(inputs, locked)
        return sweep

    with ThreadPoolExecutor(min(threads, len(bounds)), thread_name_prefix="sweep-shard") as pool:
        sweeps = list(pool.map(one, bounds))
    dec = DecisionRows(*(np.concatenate([getattr(s.dec, f) for s in sweeps]) for f in DecisionRows._fields))
    stats = {name: sum(s.stats[name] for s in sweeps) for name in sweeps[0].stats}
    return dec, stats
