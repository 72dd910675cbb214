"""The audit's reads of a log: passes over its samples in blocks, keeping only what the report needs.

Memory is one block plus what the report is made of (decisions, their windows, the margin
replays' inputs, the run's statistics), however long the log:

1. :class:`Scan` (needs only the config and the labels): sample count, step structure (gaps,
   contiguous prefix), per-label sums, dropout tallies, peak scores in the labels, the candidate
   near misses;
2. :class:`Evidence` (needs the events and the scan): the timeline's envelopes, the sums outside
   every label, the samples around each decision, and what the margin search asks for
   (:meth:`replay.audit.margins.MarginSearch.plan`);
3. :func:`snapshot_states`: the recorded config's controller state after given steps (one
   sequential replay carried across blocks).

Every figure has the bits of the whole-array computation it replaces: minima, maxima and counts
are exact in any order; cumulative sums are carried sequentially, as ``np.cumsum`` adds; a plain
sum is numpy's pairwise sum (:mod:`replay.audit.pairwise`); a timeline bucket is reduced whole.
:class:`AuditLog` gives the passes over an in-memory :class:`~replay.run_log.RunLog` or, chunk by
chunk, over an MCAP file (:func:`mrac_telemetry.sinks.mcap_blocks.open_mcap_blocks`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.recfunctions import repack_fields

from mrac_telemetry.config import Config
from mrac_telemetry.errors import MracTelemetryError
from mrac_telemetry.record_layout import MODE_NORMAL
from mrac_telemetry.scenarios import Label

from ..run_log import RunLog, labels_from_metadata
from .fault_response import SAMPLE_LEVEL_KINDS, DropoutTally, label_steps
from .pairwise import PairwiseSum

BLOCK = 1 << 16  # rows per block of an in-memory log
NEAR_MISS_FRACTION = 0.95
TIMELINE_POINTS = 2000
INPUT_FIELDS = ("y", "r", "u_limit", "age", "overrun")  # the kernel's recorded inputs (kernel.sweep.Inputs)
WINDOW_FIELDS = ("step", "t", "e", "u_cmd", "u_act", "u_limit", "J", "theta")  # a decision's plotted window
INPUT_MEMORY_ROWS = 1 << 20  # margin replay inputs held in memory up to this many rows (~35 MB), else on disk
INPUT_SEGMENT = 1 << 18  # rows of inputs per replay segment read back from disk (~9 MB)


# ----------------------------------------------------------------------------- the log


class AuditLog:
    """What the audit reads: a recorded run's head (config, events, labels, ...) and passes over its samples.

    ``whole`` is the :class:`RunLog` when the log is in memory (the seed CSV's forced replay, a rig
    log's plant fit and timing, and a new config's shadow and resimulate read it whole), else None."""

    def __init__(self, head: dict[str, Any], passes: Callable[[], Iterator[np.ndarray]], whole: RunLog | None):
        self.__dict__.update(head)
        self._passes = passes
        self.whole = whole

    @classmethod
    def of(cls, log: RunLog, block: int = BLOCK) -> AuditLog:
        windows = log.windows
        head = {
            "source": log.source,
            "format": log.format,
            "config": log.config,
            "scenario": log.scenario,
            "metadata": log.metadata,
            "labels": tuple(log.labels),
            "simulated": log.simulated,
            "is_rig": log.is_rig,
            "forced": log.forced,
            "damage": log.damage,
            "gaps": list(log.gaps),
            "events": log.events,
            "name": log.name,
            "p": log.p,
            "partial": [w is not None and bool(w[2]) for w in windows],
        }
        return cls(head, lambda: log.iter_blocks(block), log)

    @classmethod
    def of_mcap(cls, path: str | Path) -> tuple[AuditLog, Scan] | None:
        """A simulated MCAP log audited chunk by chunk, with its first pass (the scan) done; None when the
        log is not for a streamed audit (not simulated, damaged, or with an input journal): read it whole."""
        from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

        source = open_mcap_blocks(path, window_flags=True)
        try:
            meta = source.metadata
            if meta.get("simulated") is not True or meta.get("source") == "rig":
                return None
            labels = labels_from_metadata(source.scenario.get("labels", ()))
            scan = Scan(source.config, labels)
            for block in source.blocks():
                scan.feed(block)
            if source.damaged or source.journalled or not scan.monotone or not scan.n:
                return None
            events = source.events
            flags = source.window_partial
            head = {
                "source": str(path),
                "format": "mcap",
                "config": source.config,
                "scenario": dict(source.scenario),
                "metadata": dict(meta),
                "labels": labels,
                "simulated": True,
                "is_rig": False,
                "forced": False,
                "damage": None,
                "gaps": source.gaps,
                "events": events,
                "name": Path(path).name,
                "p": scan.p,
                "partial": flags,
            }
        finally:
            source.close()

        def passes():
            blocks = open_mcap_blocks(path)
            try:
                yield from blocks.blocks()
            finally:
                blocks.close()

        return cls(head, passes, None), scan

    @property
    def dt(self) -> float:
        return self.config.dt

    def blocks(self) -> Iterator[np.ndarray]:
        """One pass over the samples, in step order."""
        return self._passes()

    def window_partial(self, index: int) -> bool:
        """The recorded window of event ``index`` is cut short."""
        return index < len(self.partial) and bool(self.partial[index])


# ----------------------------------------------------------------------------- pass 1: the scan


def label_intervals(labels: Sequence[Label], dt: float) -> list[tuple[int, int]]:
    """[first, end) in steps of each label (the audit's step rule)."""
    out = []
    for label in labels:
        first, last = label_steps(label.start, label.end, dt)
        out.append((first, last + 1))
    return out


def performance_columns(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|e| and u_act^2 of each sample, non-finite as 0 (the performance section's integrands)."""
    e = np.nan_to_num(np.abs(np.asarray(block["e"], np.float64)), nan=0.0, posinf=0.0)
    u = np.asarray(block["u_act"], np.float64)
    return e, np.nan_to_num(u * u, nan=0.0, posinf=0.0)


def inside_labels(steps: np.ndarray, intervals: Sequence[tuple[int, int]]) -> np.ndarray:
    inside = np.zeros(len(steps), bool)
    for first, end in intervals:
        inside |= (steps >= first) & (steps < end)
    return inside


class Scan:
    """Pass 1: what needs only the config and the labels."""

    def __init__(self, cfg: Config, labels: Sequence[Label], dtype: np.dtype | None = None):
        self.cfg = cfg
        self.dt = cfg.dt
        self.labels = tuple(labels)
        self.intervals = label_intervals(self.labels, self.dt)
        self.n = 0
        self.contiguous = 0
        self.last_step: int | None = None
        self.monotone = True
        self.not_increasing: tuple[int, int] | None = None  # the first step not above the one before it
        self.jumps: list[tuple[int, int]] = []  # (first, last) missing steps between recorded samples
        self.dtype = dtype  # the samples' (from the first block when not given)
        self.first_step: int | None = None
        self._jump_arrays = None
        self.inside = 0
        # performance: the carried cumulative sums at each label's first and end rows
        self._ce = self._cu = 0.0
        self._bounds: dict[int, tuple[float, float] | None] = {s: None for iv in self.intervals for s in iv}
        self.dropouts = {
            j: DropoutTally(label.start, label.end, self.dt)
            for j, label in enumerate(self.labels)
            if label.expect == "intervene" and label.kind in SAMPLE_LEVEL_KINDS
        }
        self.peak_J: dict[int, list] = {
            j: [0, False, None] for j, x in enumerate(self.labels) if x.expect == "intervene"
        }
        sup = cfg.supervisor
        self._high_level = NEAR_MISS_FRACTION * sup.score_on
        self.near_min_len = max(1, int(math.ceil(0.5 * sup.persistence_time / self.dt - 1e-9)))
        self.runs: list[tuple[int, int, float]] = []  # (first step, last step, peak J) of long high runs
        self._run: list | None = None  # the open run: [first step, last step, length, peak]

    def feed(self, block: np.ndarray) -> None:
        m = len(block)
        if not m:
            return
        if self.dtype is None:
            self.dtype = block.dtype
        if self.first_step is None:
            self.first_step = int(block["step"][0])
        steps = np.asarray(block["step"], np.int64)
        prev = self.last_step
        full = steps if prev is None else np.concatenate(([prev], steps))
        d = np.diff(full)
        back = np.flatnonzero(d <= 0)
        if len(back) and self.monotone:
            self.monotone = False
            self.not_increasing = (int(full[back[0]]), int(full[back[0] + 1]))
        for j in np.flatnonzero(d > 1):
            self.jumps.append((int(full[j]) + 1, int(full[j + 1]) - 1))
        if self.contiguous == self.n:
            bad = np.flatnonzero(steps != np.arange(self.n, self.n + m))
            self.contiguous += int(bad[0]) if len(bad) else m
        self._performance(block, steps)
        for tally in self.dropouts.values():
            tally.feed(block)
        self._peaks(block, steps)
        self._near_misses(block, steps, prev)
        self.n += m
        self.last_step = int(steps[-1])

    def _performance(self, block, steps) -> None:
        e, u2 = performance_columns(block)
        ce = np.cumsum(np.concatenate(([self._ce], e)))  # carried: the whole log's np.cumsum, bit for bit
        cu = np.cumsum(np.concatenate(([self._cu], u2)))
        last = steps[-1]
        for bound, value in self._bounds.items():
            if value is None and bound <= last:
                i = int(np.searchsorted(steps, bound))
                self._bounds[bound] = (float(ce[i]), float(cu[i]))
        self._ce, self._cu = float(ce[-1]), float(cu[-1])
        self.inside += int(inside_labels(steps, self.intervals).sum())

    def _peaks(self, block, steps) -> None:
        for j, peak in self.peak_J.items():
            first, end = self.intervals[j]
            J = np.asarray(block["J"][(steps >= first) & (steps < end)], np.float64)
            if not len(J):
                continue
            peak[0] += len(J)
            peak[1] = peak[1] or bool(np.isfinite(J).any())
            if not np.isnan(J).all():
                top = float(np.nanmax(J))
                peak[2] = top if peak[2] is None else max(peak[2], top)

    def _near_misses(self, block, steps, prev) -> None:
        J = np.asarray(block["J"], np.float64)
        high = (J > self._high_level) & (block["mode"] == MODE_NORMAL)
        joined = np.empty(len(steps), bool)  # a run does not bridge a gap
        joined[0] = prev is None or steps[0] - prev == 1
        joined[1:] = np.diff(steps) == 1
        high &= joined
        edges = np.diff(np.concatenate(([0], high.astype(np.int8), [0])))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        if self._run is not None and not (len(starts) and starts[0] == 0):
            self._close_run()
        for a, b in zip(starts, ends):
            peak = float(np.max(J[a:b]))
            if a == 0 and self._run is not None:
                run = self._run
                run[1], run[2], run[3] = int(steps[b - 1]), run[2] + b - a, max(run[3], peak)
            else:
                self._run = [int(steps[a]), int(steps[b - 1]), b - a, peak]
            if b < len(steps):
                self._close_run()

    def _close_run(self) -> None:
        run, self._run = self._run, None
        if run[2] >= self.near_min_len:
            self.runs.append((run[0], run[1], run[3]))

    def present(self, a: int, b: int) -> int:
        """How many recorded samples have steps in [a, b] (the steps between the first and last
        recorded ones, less those missing between recorded samples)."""
        if self.n == 0:
            return 0
        a, b = max(a, self.first_step), min(b, self.last_step)
        if b < a:
            return 0
        if self._jump_arrays is None or len(self._jump_arrays[0]) != len(self.jumps):
            starts = np.array([j[0] for j in self.jumps], np.int64)
            ends = np.array([j[1] for j in self.jumps], np.int64)
            self._jump_arrays = (starts, ends, np.concatenate(([0], np.cumsum(ends - starts + 1))))
        starts, ends, cum = self._jump_arrays
        i0 = int(np.searchsorted(ends, a))  # the first jump ending at or after a
        i1 = int(np.searchsorted(starts, b, side="right")) - 1  # the last starting at or before b
        missing = 0
        if i1 >= i0:
            missing = int(cum[i1 + 1] - cum[i0]) - max(0, a - int(starts[i0])) - max(0, int(ends[i1]) - b)
        return b - a + 1 - missing

    @property
    def p(self) -> int:
        return 0 if self.dtype is None else self.dtype["theta"].shape[0]

    def finish(self) -> Scan:
        if self._run is not None:
            self._close_run()
        for bound, value in self._bounds.items():
            if value is None:
                self._bounds[bound] = (self._ce, self._cu)
        return self

    def label_sums(self, j: int) -> tuple[float, float]:
        """(sum |e|, sum u_act^2) over label j's rows, as differences of the carried cumulative sums."""
        first, end = self.intervals[j]
        (ea, ua), (eb, ub) = self._bounds[first], self._bounds[end]
        return eb - ea, ub - ua

    def peak(self, j: int) -> float | None:
        """The largest score in label j's rows (NaN ignored), None when none is finite."""
        count, finite, top = self.peak_J[j]
        return top if count and finite else None


# ----------------------------------------------------------------------------- pass 2: the evidence


class RangeRows:
    """Collects the samples (or some fields) whose steps lie in given closed ranges, from blocks in step order.

    ``thin``: key -> (stride, anchor): of a range's rows keep only those whose position in the range
    is anchor modulo stride (a decision's plotted window)."""

    def __init__(
        self,
        ranges: dict[Any, tuple[int, int]],
        fields: Sequence[str] | None = None,
        thin: dict[Any, tuple[int, int]] | None = None,
    ):
        self.order = sorted(ranges, key=lambda k: ranges[k])
        self.ranges = ranges
        self.fields = None if fields is None else list(fields)
        self.thin = thin or {}
        self.parts: dict[Any, list[np.ndarray]] = {k: [] for k in ranges}
        self.seen: dict[Any, int] = {k: 0 for k in ranges}
        self._next = 0
        self._open: list = []

    def feed(self, block: np.ndarray, steps: np.ndarray) -> None:
        first, last = int(steps[0]), int(steps[-1])
        while self._next < len(self.order) and self.ranges[self.order[self._next]][0] <= last:
            self._open.append(self.order[self._next])
            self._next += 1
        still = []
        for key in self._open:
            lo, hi = self.ranges[key]
            if hi >= first:
                a, b = np.searchsorted(steps, lo), np.searchsorted(steps, hi, side="right")
                if b > a:
                    rows = block[a:b] if self.fields is None else block[a:b][self.fields]
                    if key in self.thin:
                        stride, anchor = self.thin[key]
                        at = self.seen[key] + np.arange(b - a)
                        rows = rows[(at - anchor) % stride == 0]
                    self.seen[key] += b - a
                    self.parts[key].append(rows.copy() if self.fields is None else repack_fields(rows))
            if hi > last:
                still.append(key)
        self._open = still

    def rows(self, key, dtype) -> np.ndarray:
        """The rows collected for ``key`` (``dtype``: the blocks' sample dtype, for an empty range)."""
        parts = self.parts[key]
        if not parts:
            return np.zeros(0, dtype if self.fields is None else repack_fields(dtype[self.fields]))
        return np.concatenate(parts)


class TopValues:
    """The ``k`` largest finite values seen in a closed step range, and how many finite values it held."""

    def __init__(self, lo: int, hi: int, k: int):
        self.lo, self.hi, self.k = lo, hi, k
        self.count = 0
        self.top = np.zeros(0, np.float64)

    def feed(self, values: np.ndarray) -> None:
        v = values[np.isfinite(values)]
        self.count += len(v)
        top = np.concatenate((self.top, v))
        if len(top) > self.k:
            top = np.partition(top, len(top) - self.k)[len(top) - self.k :]
        self.top = top

    @property
    def kth_largest(self) -> float | None:
        """The k-th largest finite value (``np.partition``'s), None when fewer than k."""
        return float(self.top.min()) if self.count >= self.k else None


class InputStore:
    """The recorded kernel inputs of given disjoint [a, b) step ranges, in memory, or past ``memory_rows``
    rows in a temporary file read back segment by segment (the margin replays' inputs then cost a
    segment of memory, however much of the log they cover)."""

    def __init__(self, ranges: Sequence[tuple[int, int]], dtype: np.dtype, memory_rows: int, segment: int):
        self.ranges = [(int(a), int(b)) for a, b in ranges]
        self.dtype = np.dtype([(name, dtype[name]) for name in INPUT_FIELDS])
        self.segment = segment
        offsets = np.cumsum([0] + [b - a for a, b in self.ranges])
        self.offsets = [int(o) for o in offsets[:-1]]
        self.rows = int(offsets[-1])
        self.file = None
        if self.rows > memory_rows:
            import tempfile

            self.file = tempfile.TemporaryFile(prefix="mrac-audit-inputs-")
            self.data = None
        else:
            self.data = np.zeros(self.rows, self.dtype)
        self._written = 0
        self._buf = None  # one segment read back from the file

    def feed(self, rows: np.ndarray, first: int) -> None:
        """The contiguous prefix's rows ``rows`` (steps first, first+1, ...), in step order."""
        last = first + len(rows)
        for (a, b), off in zip(self.ranges, self.offsets):
            lo, hi = max(a, first), min(b, last)
            if lo >= hi:
                continue
            part = np.zeros(hi - lo, self.dtype)
            for name in INPUT_FIELDS:
                part[name] = rows[name][lo - first : hi - first]
            if self.file is None:
                self.data[off + lo - a : off + hi - a] = part
            else:  # ranges and rows both come in step order: the file is written front to back
                assert self._written == off + lo - a
                self.file.write(part.tobytes())
            self._written = off + hi - a

    def segments(self, start: int, stop: int) -> Iterator[tuple[int, tuple[np.ndarray, ...]]]:
        """(first step, the inputs as Inputs' column tuple) of consecutive segments covering the stored steps in
        [start, stop), in step order."""
        for (a, b), off in zip(self.ranges, self.offsets):
            lo, hi = max(a, start), min(b, stop)
            k = lo
            while k < hi:
                m = min(self.segment, hi - k)
                at = off + k - a
                if self.file is None:
                    part = self.data[at : at + m]
                else:
                    if self._buf is None:
                        self._buf = np.empty(self.segment, self.dtype)
                    part = self._buf[:m]
                    self.file.seek(at * self.dtype.itemsize)
                    if self.file.readinto(part.view(np.uint8)) != part.nbytes:
                        raise MracTelemetryError("the audit's temporary file of replay inputs was cut short")
                yield k, tuple(np.ascontiguousarray(part[name]) for name in INPUT_FIELDS)
                k += m

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


class Timeline:
    """The timeline's min/max envelopes per bucket of ``bucket`` rows, each bucket reduced whole."""

    def __init__(self, bucket: int, p: int, control_limit: float):
        self.bucket = bucket
        self.p = p
        self.control_limit = control_limit
        self.names = ["x", "x_m", "y", "e", "u_cmd", "u_act", "u_limit", "J", *[f"theta_{i}" for i in range(p)], "mode"]
        self.lo: dict[str, list] = {k: [] for k in self.names}
        self.hi: dict[str, list] = {k: [] for k in self.names}
        self.t_steps: list[np.ndarray] = []
        self._carry: dict[str, np.ndarray] | None = None
        self._carry_steps = np.zeros(0, np.int64)

    def _columns(self, block: np.ndarray) -> dict[str, np.ndarray]:
        cols = {name: np.asarray(block[name], np.float64) for name in ("x", "x_m", "y", "e", "u_cmd", "u_act", "J")}
        cols["u_limit"] = np.asarray(np.minimum(block["u_limit"], self.control_limit), np.float64)
        for i in range(self.p):
            cols[f"theta_{i}"] = np.asarray(block["theta"][:, i], np.float64)
        cols["mode"] = block["mode"].astype(np.float64)
        return cols

    def feed(self, block: np.ndarray) -> None:
        cols = self._columns(block)
        steps = np.asarray(block["step"], np.int64)
        if self._carry is not None:
            cols = {k: np.concatenate((self._carry[k], v)) for k, v in cols.items()}
            steps = np.concatenate((self._carry_steps, steps))
        full = len(steps) // self.bucket * self.bucket
        self._reduce(cols, steps, full)
        self._carry = {k: v[full:].copy() for k, v in cols.items()}
        self._carry_steps = steps[full:].copy()

    def _reduce(self, cols, steps, upto: int) -> None:
        if not upto:
            return
        starts = np.arange(0, upto, self.bucket)
        for name in self.names:
            col = np.ascontiguousarray(cols[name][:upto])
            self.lo[name].append(np.fmin.reduceat(col, starts))  # NaN-ignoring
            self.hi[name].append(np.fmax.reduceat(col, starts))
        self.t_steps.append(steps[starts])

    def finish(self) -> None:
        if self._carry is not None and len(self._carry_steps):
            self._reduce(self._carry, self._carry_steps, len(self._carry_steps))
            self._carry = None

    def envelope(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)  # noqa: E731
        return cat(self.lo[name]), cat(self.hi[name])

    def steps(self) -> np.ndarray:
        return np.concatenate(self.t_steps) if self.t_steps else np.zeros(0, np.int64)


class Evidence:
    """Pass 2: the timeline, the sums outside every label, the samples at and around each decision
    (its own and the previous step's whole, its window's plotted rows), and what the margin search
    asks for (its replays' inputs, the recorded persistence zeros, the score levels)."""

    def __init__(
        self,
        scan: Scan,
        p: int,
        control_limit: float,
        windows: dict[Any, tuple[int, int, int, int]],
        plan: dict[str, Any] | None = None,
        memory_rows: int = INPUT_MEMORY_ROWS,
        segment: int = INPUT_SEGMENT,
    ):
        """``windows``: key -> (decision step, first and last step of its window, plotted points at most)."""
        self.scan = scan
        self.n_contig = scan.contiguous
        self.intervals = scan.intervals
        outside = scan.n - scan.inside
        self.iae_out = PairwiseSum(outside)
        self.effort_out = PairwiseSum(outside)
        self.timeline = Timeline(max(1, -(-scan.n // TIMELINE_POINTS)), p, control_limit)
        self.own = RangeRows({k: (step - 1, step) for k, (step, _, _, _) in windows.items()})
        self.strides: dict[Any, int] = {}
        thin = {}
        for key, (step, lo, hi, points) in windows.items():
            stride = max(1, -(-scan.present(lo, hi) // points))
            self.strides[key] = stride
            thin[key] = (stride, scan.present(lo, step - 1))  # the decision's own sample is plotted
        self.windows = RangeRows({k: (lo, hi) for k, (_, lo, hi, _) in windows.items()}, WINDOW_FIELDS, thin)
        plan = plan or {}
        k = plan.get("score_rank", 1)
        self.levels = {key: TopValues(lo, hi, k) for key, (lo, hi) in plan.get("score_windows", {}).items()}
        self._levels = RangeRows(plan.get("score_windows", {}), ["J"])
        self.zero_at = sorted(set(plan.get("zero_at", ())))
        self.last_zero: dict[int, int] = {}
        self._zero = -1
        self._zi = 0
        self.inputs = InputStore(plan.get("input_ranges", []), scan.dtype, memory_rows, segment)

    def feed(self, block: np.ndarray) -> None:
        if not len(block):
            return
        steps = np.asarray(block["step"], np.int64)
        out = ~inside_labels(steps, self.intervals)
        e, u2 = performance_columns(block)
        self.iae_out.feed(e[out])
        self.effort_out.feed(u2[out])
        self.timeline.feed(block)
        self.own.feed(block, steps)
        self.windows.feed(block, steps)
        self._levels.feed(block, steps)
        for key, parts in self._levels.parts.items():  # fold each block's scores into the top values at once
            for part in parts:
                self.levels[key].feed(np.asarray(part["J"], np.float64))
            parts.clear()
        first = int(steps[0])
        if first < self.n_contig:  # the contiguous prefix: row = step
            m = min(len(block), self.n_contig - first)
            self._prefix(block[:m], first)

    def _prefix(self, rows: np.ndarray, first: int) -> None:
        last = first + len(rows) - 1
        if self._zi < len(self.zero_at):
            lz = np.where(rows["persistence"] == 0, np.arange(first, last + 1), -1)
            lz = np.maximum.accumulate(np.concatenate(([self._zero], lz)))[1:]
            while self._zi < len(self.zero_at) and self.zero_at[self._zi] <= last:
                k = self.zero_at[self._zi]
                self.last_zero[k] = int(lz[k - first])
                self._zi += 1
            self._zero = int(lz[-1])
        self.inputs.feed(rows, first)

    def finish(self) -> Evidence:
        self.timeline.finish()
        return self


# ----------------------------------------------------------------------------- pass 3: controller states


def snapshot_states(blocks: Iterator[np.ndarray], cfg: Config, steps: Sequence[int], n: int) -> np.ndarray:
    """The recorded config's controller state after each of ``steps`` (sorted, < n), from one sequential
    replay of the contiguous prefix's inputs, carried across blocks (as
    :meth:`replay.audit.margins.MarginSearch` replays them)."""
    from mrac_telemetry.kernel.layout import build_params, initial_state

    from ._jobs import run_batch

    base = build_params(cfg)
    st = initial_state(cfg, base)
    states = np.zeros(len(steps), st.dtype)
    if not len(steps):
        return states
    rows = states.view(np.uint8).reshape(len(states), states.dtype.itemsize)
    one = np.ones(1, np.int64)
    never = np.full(1, -99, np.int32)
    i = 0
    for block in blocks:
        first = int(block["step"][0]) if len(block) else 0
        if first >= n:
            break
        part = block[: min(len(block), n - first)]
        inputs = tuple(np.ascontiguousarray(part[name]) for name in INPUT_FIELDS)
        k = 0
        while k < len(part):
            stop = len(part)
            if i < len(steps) and steps[i] - first + 1 <= len(part):
                stop = steps[i] - first + 1
            run_batch(base, st, inputs, one * k, one * stop, never, one * 0, one * 0, part.dtype)
            k = stop
            if i < len(steps) and steps[i] == first + stop - 1:
                rows[i] = st.view(np.uint8)
                i += 1
        if i == len(steps):
            break
    if i < len(steps):
        raise MracTelemetryError(f"snapshot step {steps[i]} is beyond the {n} replayable samples")
    return states
