"""Block-wise verify: the recorded samples arrive in blocks, the kernel state carries across
them, and each block is compared as it comes, so memory is one block however long the log.

The decision is :func:`replay.engine.verify`'s for the project's own logs (MCAP, RRD,
memory): every controller field bit for bit over the contiguous prefix, every event bit for
bit, the plant re-simulated on the recorded inputs (:mod:`replay.streaming_plant`), the
reader's integrity checks; checks, notes and status come from the same builder as the whole
verify's (:func:`replay.engine.verify_report`). A seed CSV (forced replay, small) goes to the
whole-log verify. Blocks come from :meth:`RunLog.iter_blocks` or from a chunked reader
(:func:`mrac_telemetry.sinks.mcap_blocks.open_mcap_blocks`).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.kernel._jit import jit
from mrac_telemetry.kernel.buffers import place
from mrac_telemetry.kernel.controller import StepInput, _controller_step, record_dimension
from mrac_telemetry.kernel.layout import build_params, build_plant, initial_state
from mrac_telemetry.kernel.loops import EVENT_HEADROOM, plant_step, replay_block
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE
from mrac_telemetry.rings import EVENT_CONTROL_WORDS, EVENT_HEAD, EVENT_TAIL
from mrac_telemetry.sinks.mcap_views import views_of
from mrac_telemetry.telemetry.log_checks import first_break

from .block_compare import comparison, first_differing_row, row_differs
from .engine import (
    CONTROLLER_FIELDS,
    OWN_LOG_CRITERION,
    Divergence,
    LogFacts,
    Outcome,
    VerifyReport,
    _check,
    _verify_plant,
    compared_fields,
    first_sample_divergence,
    own_log_event_mismatch,
    scope_notes,
    verify,
    verify_report,
)
from .read_ahead import prefetch_bytes
from .run_log import RunLog
from .runner import EVENT_RING, ReplayOutput, _concat, _drain
from .streaming_plant import PlantCarry, PlantReplay

DEFAULT_BLOCK = 1 << 16


class _BlockVerifier:
    """The running comparison: kernel state, first divergence, score deviation, replayed events."""

    def __init__(
        self,
        cfg: Config,
        plant: PlantCarry | PlantReplay | None = None,
        fields: tuple[str, ...] = CONTROLLER_FIELDS,
        dt: float | None = None,
    ):
        self.cfg = cfg
        self.dt = cfg.dt if dt is None else dt  # the log's step, for the divergence's time
        self.plant = plant
        self.fields = fields
        self.prm = build_params(cfg)
        self.state = initial_state(cfg, self.prm)
        self.events = np.zeros(EVENT_RING, EVENT_DTYPE)
        self.ectl = np.zeros(EVENT_CONTROL_WORDS, np.int64)
        self.kept: list[np.ndarray] = []
        self.n = 0  # samples replayed (the contiguous prefix so far)
        self.recorded = 0  # samples seen
        self.next_step: int | None = None  # the step of the first sample after the contiguous prefix
        self.divergence: Divergence | None = None
        self._score = np.zeros(1, np.float64)  # the score deviation so far (see deviation)
        self._counts = np.zeros(4, np.int64)  # indexed by _BOTH_FINITE, _FINITE_MISMATCH, _EVENTS, _FIRST_DIFFERENCE
        self._out: np.ndarray | None = None
        self._no_plant = place(*build_plant(cfg))
        self._no_plant_control = np.zeros(2, np.int64)  # [on = 0, first row that differs]

    def feed(self, block: np.ndarray, in_sequence: bool = False) -> None:
        """The next recorded block; ``in_sequence``: its source found every block so far, this one included,
        to hold the steps 0, 1, 2, ... in order (their steps are not read again)."""
        self.recorded += len(block)
        if self.next_step is not None or not len(block):
            return
        if in_sequence:  # every block so far contiguous from step 0: this one continues the prefix
            m = len(block)
        else:
            steps = np.ascontiguousarray(block["step"])  # a view's steps are strided
            m = first_break(steps, self.n)
            if m < len(block):
                self.next_step = int(steps[m])
        if m:
            self._replay(block[:m])

    def _replay(self, rec: np.ndarray) -> None:
        m = len(rec)
        views = views_of(rec)  # a fixed-stride view of sample messages: replayed and compared where they lie
        dtype = rec.dtype if views is None else views.sample_dtype
        if self._out is None or len(self._out) < m or self._out.dtype != dtype:
            self._out = np.zeros(max(m, DEFAULT_BLOCK), dtype)
        out = self._out[:m]  # every compared field is written by the kernel: no clearing needed
        compared = comparison(rec, views, out, self.fields)
        # the plant replay's step in the same pass, while each row is in cache (PlantReplay.fused)
        plant = self.plant.fused(rec, views) if compared is not None and isinstance(self.plant, PlantReplay) else None
        if compared is None:
            differs = self._replay_then_compare(rec, out)
        else:
            differs = self._replay_compared(rec, out, compared, plant)
        if plant is not None:
            self.plant.fused_done(rec, views)
        elif self.plant is not None:
            self.plant.submit(rec)
        if differs:
            if views is not None:  # the sentences are first_sample_divergence's, on records of the sample layout
                rec = views.decoded(rec)
            d = first_sample_divergence(rec, out, self.fields, m, self.dt)
            if d is not None:
                k = d.step + self.n
                self.divergence = Divergence(k, k * self.dt, d.signal, d.recorded, d.replayed)
        self._seen(rec, out)
        self.n += m

    def _replay_compared(self, rec: np.ndarray, out: np.ndarray, compared: tuple, plant: tuple | None) -> bool:
        """The block replayed, compared (``compared``: :func:`replay.block_compare.row_differs`'s) and tallied in
        one compiled pass (:func:`_replay_compared`), with ``plant`` (:meth:`PlantReplay.fused`) the plant replay
        too: whether a compared field differs in some row (asked only while no divergence is known)."""
        sums = (self._score, self._counts)
        self._counts[_FIRST_DIFFERENCE] = -1
        compare = self.divergence is None
        if plant is None:  # the same types as a plant's, switched off: one compiled form of the pass
            plant = (*self._no_plant, out[:1], compared, self._no_plant_control)
        i, m = 0, len(rec)
        while i < m:
            i = _replay_compared(
                self.prm, self.state, rec, i, m, out, self.events, self.ectl, compared, compare, sums, plant
            )
            _drain(self.events, self.ectl, self.kept)
        return compare and self._counts[_FIRST_DIFFERENCE] >= 0

    def _replay_then_compare(self, rec: np.ndarray, out: np.ndarray) -> bool:
        """Records that are no whole number of 32-bit lanes: the kernel's replay, then the compare and tally."""
        i, m = 0, len(rec)
        while i < m:
            i = replay_block(self.prm, self.state, rec, i, m, out, self.events, self.ectl)
            _drain(self.events, self.ectl, self.kept)
        dev, both, mismatch, events = _tally(rec["J"], out["J"], rec["events"])
        score, counts = self._score, self._counts
        if both and (not counts[_BOTH_FINITE] or dev > score[0]):
            score[0] = dev
        counts[_BOTH_FINITE] |= both
        counts[_FINITE_MISMATCH] |= mismatch
        counts[_EVENTS] += events
        return self.divergence is None and first_differing_row(rec, out, self.fields) >= 0

    @property
    def deviation(self) -> float | None:
        """max |recorded J - replayed J| over the rows where both are finite (None: no such row yet)."""
        return float(self._score[0]) if self._counts[_BOTH_FINITE] else None

    @property
    def finite_mismatch(self) -> bool:
        """Some row's J is finite in the recording and not in the replay, or the other way round."""
        return bool(self._counts[_FINITE_MISMATCH])

    @property
    def per_step_events(self) -> int:
        """The replayed samples' recorded per-step event counts, summed."""
        return int(self._counts[_EVENTS])

    def _seen(self, rec: np.ndarray, out: np.ndarray) -> None:
        """Each replayed block beside its recording, before ``n`` moves past it (for subclasses)."""


_BOTH_FINITE, _FINITE_MISMATCH, _EVENTS, _FIRST_DIFFERENCE = range(4)


@jit
def _replay_compared(prm, st, rec, i0, m, out, events, ectl, compared, compare, sums, plant):
    """:func:`~mrac_telemetry.kernel.loops.replay_block` over rows i0..m-1 (the kernel's controller step per row,
    the same event headroom: returns the row reached), each row compared with its recording while it is in cache.

    ``compared``: how a row of ``rec`` and of ``out`` are compared (:func:`replay.block_compare.row_differs`: as
    32-bit lanes under masks, or a fixed-stride view's bytes against the records', as permuted 64-byte blocks
    where the host has them: :func:`replay.block_compare.view_compared`); with ``compare``,
    counts[_FIRST_DIFFERENCE] becomes the first row that differs in any bit of the compared fields (it stays -1
    when none does), as :func:`replay.block_compare.first_differing_row` finds it. ``sums``: (score, counts), where
    :func:`_tally`'s running sums are carried (one pass over the records instead of three: the replay, the
    compare, the tally). ``plant``: (plant parameters, plant state, a record, how its plant fields are compared with
    a recorded row, control words [on, first row that differs]): while on, each row also drives
    :func:`~mrac_telemetry.kernel.loops.plant_step` (the plant replay) and is compared; the first row that differs
    turns it off with that row's values left in the record.
    """
    pp, ps, po, plant_compared, plant_control = plant
    score, counts = sums
    q = prm[0]
    s = st[0]
    limit = events.shape[0] - EVENT_HEADROOM
    dev = score[0]
    both = counts[_BOTH_FINITE] != 0
    mismatch = counts[_FINITE_MISMATCH] != 0
    total = counts[_EVENTS]
    first = counts[_FIRST_DIFFERENCE]
    reached = m
    fetched = i0 * rec.strides[0]
    for i in range(i0, m):
        if ectl[EVENT_HEAD] - ectl[EVENT_TAIL] > limit:
            reached = i
            break
        fetched = prefetch_bytes(rec, fetched, i)
        src = rec[i]
        new = out[i]
        inp = StepInput(src["y"], src["r"], src["u_limit"], src["age"], src["overrun"])
        # controller_step's body inlined: its call passed a dozen arguments on the stack and spilled the loop's
        # registers (5-7 ns a sample of the main thread's ~60)
        _controller_step(q, s, inp, new, events, ectl, record_dimension(new), True, True)
        if compare and first < 0 and row_differs(compared, i, i):
            first = i
        if plant_control[0]:
            plant_step(pp[0], ps[0], src, po[0])
            if row_differs(plant_compared, i, 0):
                plant_control[0] = 0
                plant_control[1] = i
        dev, both, mismatch = _score_row(src["J"], new["J"], dev, both, mismatch)
        total += src["events"]
    score[0] = dev
    counts[_BOTH_FINITE] = both
    counts[_FINITE_MISMATCH] = mismatch
    counts[_EVENTS] = total
    counts[_FIRST_DIFFERENCE] = first
    return reached


@jit
def _tally(rec_j, new_j, events):
    """One pass over a replayed block: (max |rec_j - new_j| where both are finite, whether any is,
    whether any row is finite in one and not the other, the recorded per-step event counts summed)."""
    dev = 0.0
    both = False
    mismatch = False
    total = 0
    for i in range(rec_j.shape[0]):
        dev, both, mismatch = _score_row(rec_j[i], new_j[i], dev, both, mismatch)
        total += events[i]
    return dev, both, mismatch, total


@jit
def _score_row(x, y, dev, both, mismatch):
    """One row of the score comparison: (the max |x - y| so far where both are finite, whether any row was,
    whether any row is finite in one and not the other)."""
    fx, fy = np.isfinite(x), np.isfinite(y)
    if fx and fy:
        d = abs(x - y)
        if not both or d > dev:
            dev = d
        both = True
    elif fx != fy:
        mismatch = True
    return dev, both, mismatch


def verify_blocks(
    blocks: Iterable[np.ndarray],
    events: np.ndarray | Callable[[], np.ndarray],
    log_config: Config,
    facts: LogFacts | Callable[[], LogFacts],
    *,
    config: Config | None = None,
    gaps: Sequence[tuple[int, int]] | Callable[[], Sequence[tuple[int, int]]] = (),
    plant: Callable[[int], tuple[Divergence | None, dict[str, Any]]] | PlantCarry | PlantReplay | None = None,
    not_run: tuple[str, ...] = (),
    in_sequence: Callable[[], bool] | None = None,
) -> VerifyReport:
    """Verify an own log given as consecutive sample blocks and its recorded events.

    ``events``, ``gaps`` and ``facts`` may be callables, asked once every block has been seen
    (a chunked reader meets the event records, and runs its integrity checks, on its way
    through the file). ``plant`` makes the plant re-simulation check: ``plant(n)`` on a log in
    memory, or a :class:`PlantCarry` fed block by block; without it the check is reported as not
    run and named among those ``not_run`` (the status cannot be REPRODUCED then). ``in_sequence``,
    asked after each block is drawn: whether every block so far held the steps 0, 1, 2, ... in order
    (a chunked reader's :attr:`~mrac_telemetry.sinks.mcap_blocks.McapBlocks.in_sequence`).
    Status, notes and checks are :func:`replay.engine.verify_report`'s.
    """
    cfg = log_config if config is None else config
    fields = compared_fields(CONTROLLER_FIELDS, log_config, cfg)
    carried = isinstance(plant, (PlantCarry, PlantReplay))
    run = _BlockVerifier(cfg, plant if carried else None, fields)
    for block in blocks:
        run.feed(block, in_sequence is not None and in_sequence())
    if carried:
        plant.settle()
    facts = facts() if callable(facts) else facts
    n = run.n
    events = events() if callable(events) else events
    gaps = gaps() if callable(gaps) else gaps
    notes = _coverage_notes(n, run.recorded, run.next_step, gaps, facts.damage)
    rec_events = events[events["kind"] != EV_TELEMETRY_GAP]
    scope_notes(notes, rec_events, n, facts.config, config)
    dev = float("inf") if run.finite_mismatch else (0.0 if run.deviation is None else run.deviation)
    replayed_events = _concat(run.kept)
    event_mismatch = own_log_event_mismatch(rec_events, replayed_events, n, facts.damage, run.divergence, notes)
    divergence = run.divergence
    if plant is None:  # a check the whole verify makes that this pass did not: stated, and no REPRODUCED
        extra = {"plant_resimulation": _check(False, None, PLANT_NOT_STREAMED)}
        not_run = (*not_run, "plant_resimulation")
    elif carried:
        plant_divergence, extra = _carried_plant(plant, n, run.recorded, gaps, run.divergence)
        if divergence is None and plant_divergence is not None:
            divergence = plant_divergence
    else:
        plant_divergence, extra = plant(n)
        if divergence is None and plant_divergence is not None:
            divergence = plant_divergence
    replayed = ReplayOutput(np.zeros(0, EVENT_DTYPE), replayed_events, n)  # samples are not kept
    outcome = Outcome(replayed, OWN_LOG_CRITERION, divergence, event_mismatch, dev, run.per_step_events, extra, not_run)
    return verify_report(facts, cfg, rec_events, outcome, notes)


def _coverage_notes(n, recorded, next_step, gaps, damage) -> list[str]:
    """The whole-log verify's coverage notes, from what the blocks showed."""
    notes = []
    if n < recorded:
        notes.append(
            f"samples are contiguous only up to step {n - 1}: the next recorded sample is step {next_step} "
            f"(telemetry gap); the {recorded - n} samples after it cannot be replayed (the controller "
            "state across the gap is not in the log)"
        )
    for first, count in gaps:
        notes.append(f"telemetry gap: {count} samples lost from step {first}")
    if damage is not None:
        notes.append(f"damaged log: {damage.statement}")
    return notes


PLANT_NOT_STREAMED = (
    "not run in the streaming pass: re-simulating the plant needs the whole log's recorded inputs "
    "(the whole-log verify runs it)"
)


def verify_streaming(log: RunLog, config: Config | None = None, block_size: int = DEFAULT_BLOCK) -> VerifyReport:
    """:func:`replay.engine.verify`'s report on ``log``, the controller replayed block by block.

    The log is in memory already, so the plant re-simulation runs on it as the whole verify's does.
    """
    if log.forced:
        return verify(log, config)
    cfg = log.config if config is None else config
    return verify_blocks(
        log.iter_blocks(block_size),
        log.events,
        log.config,
        LogFacts.of(log),
        config=config,
        gaps=log.gaps,
        plant=lambda n: _verify_plant(log, cfg, n),
    )


def verify_mcap_streaming(path: str | Path, config: Config | None = None) -> VerifyReport:
    """:func:`replay.engine.verify`'s report on an MCAP log, read and replayed chunk by chunk.

    The reader's integrity checks run on what goes by; the plant check is carried block by block: the plant
    alone on the recorded controller outputs (:class:`replay.streaming_plant.PlantReplay`), which with the
    controller replay reproducing every field is the closed loop reproducing its plant fields; where either
    differs, the file is read again with the closed loop re-simulated (:class:`~replay.streaming_plant.PlantCarry`),
    whose verdict and wording the whole verify's are. A damaged
    file (any integrity check failed, anything lost) is judged by the whole-log verify, whose
    reader says what was lost; so is a rig log with an input journal (its gaps are bridged on the
    whole log, :mod:`replay.journal`: that log is read whole, not chunk by chunk).
    """
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    from .loader import load

    with _older_objects_frozen():
        report, damaged, conclusive = _verified_mcap(open_mcap_blocks(path, views=True), path, config)
        if not damaged and not conclusive:
            report, damaged, _ = _verified_mcap(open_mcap_blocks(path, views=True), path, config, closed_loop=True)
    return verify(load(path), config) if damaged else report


@contextlib.contextmanager
def _older_objects_frozen():
    """The objects alive before the streamed pass left out of the garbage collector's passes until it ends.

    The pass's per-chunk objects trigger collections, and each older-generation one walked every object of
    the process (~116,000 once numba is loaded) holding the GIL: 40-260 ms of a 1.5-3 s pass on the 1 h log,
    the threads that need the GIL waiting. Frozen (:func:`gc.freeze`), those objects are not walked; what the
    pass makes (a cold numba compile's garbage included) is still collected. Process-wide while it lasts; a
    process that froze objects itself (before a fork, say) is left as it is: unfreezing would thaw its objects too.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _verified_mcap(source, path, config: Config | None, closed_loop: bool = False) -> tuple[VerifyReport, bool, bool]:
    """(the streamed pass's report, whether the whole-log verify must judge the log instead, whether its plant check
    is the closed loop's: False when the plant replay's verdict does not stand for it, see :class:`PlantReplay`)."""
    plant = None
    try:
        plant = _mcap_plant(source, config, closed_loop)
        report = verify_blocks(
            source.blocks(),
            lambda: source.events,
            source.config,
            lambda: _mcap_facts(source, path),
            config=config,
            gaps=lambda: source.gaps,
            plant=plant,
            in_sequence=lambda: source.in_sequence,
        )
        damaged = source.damaged or source.journalled
    finally:
        if isinstance(plant, (PlantCarry, PlantReplay)):
            plant.close()
        source.close()
    return report, damaged, not isinstance(plant, PlantReplay) or plant.conclusive


def _carried_plant(
    plant: PlantCarry | PlantReplay, n: int, recorded: int, gaps, controller: Divergence | None
) -> tuple[Divergence | None, dict[str, Any]]:
    """The whole verify's plant check from what was carried (its conditions, its wording); ``controller``: the
    controller replay's first divergence, which a :class:`PlantReplay`'s verdict depends on."""
    if n == 0 or n < recorded or gaps:
        return None, {"plant_resimulation": _check(False, None, "needs every sample, no gap, and the log's own config")}
    return plant.check(controller) if isinstance(plant, PlantReplay) else plant.check()


def _mcap_plant(source, config: Config | None, closed_loop: bool):
    """How the chunked pass makes the plant check: carried block by block (the plant alone, or with ``closed_loop``
    the closed loop), or not run (the whole verify's reasons)."""
    from mrac_telemetry.telemetry.log_checks import declared_steps

    if source.metadata.get("simulated") is not True:
        rig = source.metadata.get("source") == "rig"
        not_simulated = _check(
            False,
            None,
            "a rig log: its plant was real and is not in it" if rig else "not a simulated log: the plant is not in it",
        )
        return lambda n: (None, {"plant_resimulation": not_simulated})
    if config is not None and config.hash != source.config.hash:
        return lambda n: (
            None,
            {"plant_resimulation": _check(False, None, "needs every sample, no gap, and the log's own config")},
        )
    meta = source.metadata
    steps = declared_steps(meta, meta.get("summary") or None) or 0
    scenario = source.scenario
    carry = PlantCarry if closed_loop else PlantReplay
    return carry(source.config, steps, float(scenario.get("actuator_tau", 0.0)), float(scenario.get("sensor_tau", 0.0)))


def _mcap_facts(source, path) -> LogFacts:
    from mrac_telemetry.telemetry.log_checks import declared_steps

    meta = source.metadata
    return LogFacts(
        str(path),
        "mcap",
        source.config,
        source.samples_read,
        declared_steps(meta, meta.get("summary") or None),
        dict(source.checks),
        None,
        source.config.dt,
    )
