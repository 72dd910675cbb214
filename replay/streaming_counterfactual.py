"""shadow and resimulate on an MCAP log read chunk by chunk: memory flat in the log's length.

:func:`shadow_mcap_streaming` replays the recorded measurements block by block under a new
config, the kernel state carried across blocks (:class:`replay.streaming._BlockVerifier`'s
walk); :func:`resimulate_mcap_streaming` re-drives a simulated log's recorded exogenous inputs
through the live loop (:class:`mrac_telemetry.loop.ControlLoop`), its input rows read from the
file as the loop needs them, each resimulated sample compared with its recording as it is
published. Neither keeps a sample: what they aggregate is the events (O(decisions)) and the
first differences found. Their reports are :func:`replay.engine.shadow`'s and
:func:`replay.engine.resimulate`'s (same builder, same wording), with ``samples`` empty.

A log this pass cannot judge alone goes to the whole-log function, as
:func:`replay.streaming.verify_mcap_streaming` does: a damaged file (its reader says what was
lost), and for resimulate a log that is not simulated (the plant fit needs every sample) or does
not state its steps. A log with telemetry gaps is resimulated up to its first gap, as the whole
resimulate does (a first pass, stopping there, finds it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from pathlib import Path

import attrs
import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.loop import ControlLoop, EventKeeper
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, sample_dtype
from mrac_telemetry.scenarios import ExoSource, Label, Scenario
from mrac_telemetry.sinks.read import resolve_log_path

from . import decisions as dec
from .block_compare import first_differing_row
from .engine import (
    CONTROLLER_FIELDS,
    RESIMULATE_EXACT_CRITERION,
    RESIMULATE_EXACT_METHOD,
    SHADOW_CRITERION,
    SHADOW_METHOD,
    SIMULATED_FIELDS,
    CounterfactualReport,
    Divergence,
    _match_window,
    _report,
    compared_fields,
    first_sample_divergence,
    open_loop_note,
    resimulate,
    same_trajectory_note,
    shadow,
)
from .loader import load
from .run_log import EXO_FIELDS, labels_from_metadata
from .runner import _concat
from .streaming import _BlockVerifier, _coverage_notes


@attrs.frozen
class _LogHead:
    """What a counterfactual report names of its log besides the samples."""

    source: str
    config: Config
    dt: float
    labels: tuple[Label, ...]


class _ShadowPass(_BlockVerifier):
    """The open-loop replay block by block, and the first step whose mode, alarm or frozen differ."""

    flag_step: int | None = None

    def _seen(self, rec: np.ndarray, out: np.ndarray) -> None:
        if self.flag_step is None:
            k = dec.first_flag_difference(rec, out, len(rec))
            if k is not None:
                self.flag_step = self.n + k


def shadow_mcap_streaming(path: str | Path, config: Config) -> CounterfactualReport:
    """:func:`replay.engine.shadow`'s report on an MCAP log, read and replayed chunk by chunk."""
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    path = resolve_log_path(path)
    source = open_mcap_blocks(path)
    try:
        log_cfg = source.config
        run = _ShadowPass(config, fields=compared_fields(CONTROLLER_FIELDS, log_cfg, config), dt=log_cfg.dt)
        blocks = source.blocks()
        try:
            for block in blocks:
                run.feed(block)
        finally:
            blocks.close()  # the reader's decode workers stop before its file is closed
        if source.damaged:
            damaged = True
        else:
            damaged = False
            events, gaps, scenario = source.events, source.gaps, source.recorded_scenario
    finally:
        source.close()
    if damaged:
        return shadow(load(path), config)
    head = _LogHead(str(path), log_cfg, log_cfg.dt, labels_from_metadata(scenario.get("labels", ())))
    n = run.n
    rec_events = events[events["kind"] != EV_TELEMETRY_GAP]
    new_events = _concat(run.kept)
    d = dec.diff_of_events(
        rec_events, new_events, n, head.dt, run.flag_step, head.labels, _match_window(log_cfg, config)
    )
    notes = _coverage_notes(n, run.recorded, run.next_step, gaps, None) + [open_loop_note(d)]
    empty = np.zeros(0, sample_dtype(log_cfg.adaptation.dimension))  # samples are not kept
    return _report(
        "shadow",
        SHADOW_METHOD,
        head,
        config,
        rec_events,
        empty,
        new_events,
        n,
        d,
        run.divergence,
        notes,
        trajectory_criterion=SHADOW_CRITERION,
    )


class _RecordedInputs:
    """The ``fill`` of an :class:`ExoSource` that copies a log's recorded inputs, block by block from its
    reader; every recorded row handed out is queued for :class:`_TrajectoryCompare`."""

    def __init__(self, blocks: Iterator[np.ndarray], pending: deque):
        self.blocks = blocks
        self.pending = pending
        self.carry: np.ndarray | None = None
        self.position = 0
        self.broken = False  # the recorded steps ran out or were not contiguous: the pass cannot judge

    def fill(self, out: np.ndarray, _t, _rng) -> None:
        i = 0
        while i < len(out) and not self.broken:
            if self.carry is None or not len(self.carry):
                self.carry = next(self.blocks, None)
                if self.carry is None:
                    self.broken = True
                    return
            m = min(len(out) - i, len(self.carry))
            rec = self.carry[:m]
            if not np.array_equal(rec["step"], np.arange(self.position, self.position + m)):
                self.broken = True
                return
            for name in EXO_FIELDS:
                out[name][i : i + m] = rec[name]
            self.pending.append(rec)
            self.carry = self.carry[m:]
            self.position += m
            i += m

    def rest(self) -> tuple[int, int | None]:
        """Reads the samples left after the resimulated steps (the reader's checks need the whole pass):
        (their count, the step of the first)."""
        left, first = 0, None
        if self.carry is not None and len(self.carry):
            left, first = len(self.carry), int(self.carry["step"][0])
        for block in self.blocks:
            if first is None and len(block):
                first = int(block["step"][0])
            left += len(block)
        return left, first


class _TrajectoryCompare(EventKeeper):
    """The loop's consumer: each published sample beside its recording (queued by the inputs' fill),
    nothing kept but the events and the first differences."""

    def __init__(self, pending: deque, fields: tuple[str, ...], dt: float):
        self.pending = pending
        self.fields = fields
        self.dt = dt
        self.n = 0
        self.short = False  # a published sample had no recording beside it
        self.divergence: Divergence | None = None
        self.flag_step: int | None = None
        self._events: list[np.ndarray] = []
        self._consumed = 0

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        cap = len(ring)
        k = start
        while k < end:
            a = k % cap
            b = min(cap, a + (end - k))
            self._compare(ring[a:b])
            k += b - a
        self._consumed = end

    def _compare(self, new: np.ndarray) -> None:
        i = 0
        while i < len(new):
            if not self.pending:
                self.short = True
                return
            rec = self.pending[0]
            m = min(len(rec), len(new) - i)
            r, q = rec[:m], new[i : i + m]
            if self.divergence is None and first_differing_row(r, q, self.fields) >= 0:
                d = first_sample_divergence(r, q, self.fields, m, self.dt)
                if d is not None:
                    k = d.step + self.n
                    self.divergence = Divergence(k, k * self.dt, d.signal, d.recorded, d.replayed)
            if self.flag_step is None:
                k = dec.first_flag_difference(r, q, m)
                if k is not None:
                    self.flag_step = self.n + k
            if m == len(rec):
                self.pending.popleft()
            else:
                self.pending[0] = rec[m:]
            i += m
            self.n += m


def resimulate_mcap_streaming(path: str | Path, config: Config, residuals: bool = True) -> CounterfactualReport:
    """:func:`replay.engine.resimulate`'s report on a simulated MCAP log, its inputs read chunk by chunk.

    Any other log (model-based: the fit needs every sample; gaps; damage) is resimulated whole.
    """
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks
    from mrac_telemetry.telemetry.log_checks import declared_steps

    path = resolve_log_path(path)
    source = open_mcap_blocks(path)
    whole = True
    try:
        meta, summary = source.metadata, source.declared_summary
        steps = declared_steps(meta, summary or None)
        if meta.get("simulated") is True and steps:
            # the inputs of the contiguous prefix re-drive the loop: all of them, or up to the first gap
            n = steps if summary.get("samples_dropped", 0) == 0 else _contiguous_prefix(path)
            if n:
                whole, report_parts = _resimulated(source, config, n)
    finally:
        source.close()
    if whole:
        return resimulate(load(path), config, residuals=residuals)
    compare, scenario, events, log_cfg, gaps, recorded, next_step = report_parts
    head = _LogHead(str(path), log_cfg, log_cfg.dt, labels_from_metadata(scenario.get("labels", ())))
    n = compare.n
    rec_events = events[events["kind"] != EV_TELEMETRY_GAP]
    new_events = compare.events
    d = dec.diff_of_events(
        rec_events, new_events, n, head.dt, compare.flag_step, head.labels, _match_window(log_cfg, config)
    )
    notes = _coverage_notes(n, recorded, next_step, gaps, None)
    if compare.divergence is None:
        notes.append(same_trajectory_note(None))
    return _report(
        "resimulate",
        RESIMULATE_EXACT_METHOD,
        head,
        config,
        rec_events,
        np.zeros(0, sample_dtype(config.adaptation.dimension)),  # samples are not kept
        new_events,
        n,
        d,
        compare.divergence,
        notes,
        fit=None,
        reproduction=None,
        trajectory_criterion=RESIMULATE_EXACT_CRITERION,
    )


def _resimulated(source, config: Config, steps: int):
    """(needs the whole log, (comparison, scenario record, recorded events, log config)) for one pass."""
    pending: deque = deque()
    blocks = source.blocks()
    try:
        return _resimulated_from(source, config, steps, blocks, pending)
    finally:
        blocks.close()  # the reader's decode workers stop before its file is closed


def _resimulated_from(source, config: Config, steps: int, blocks, pending: deque):
    log_cfg = source.config
    meta = source.scenario
    inputs = _RecordedInputs(blocks, pending)
    scenario = Scenario(
        name=str(meta.get("name", "recorded")),
        seed=int(meta.get("seed", 0)),
        dt=log_cfg.dt,
        exo=None,
        labels=(),
        description=f"replayed from {source.path}",
        actuator_tau=float(meta.get("actuator_tau", 0.0)),
        sensor_tau=float(meta.get("sensor_tau", 0.0)),
        source=ExoSource(steps, log_cfg.dt, (0.0, 0.0), inputs.fill, lambda: None),
    )
    compare = _TrajectoryCompare(pending, compared_fields(SIMULATED_FIELDS, log_cfg, config), log_cfg.dt)
    stats = ControlLoop(config).run(scenario, compare)
    left, next_step = inputs.rest()
    if inputs.broken or compare.short or source.damaged or stats.steps != steps or compare.n != steps:
        return True, None
    if left and not source.gaps:  # samples beyond the steps the log declares: not a log this pass can judge
        return True, None
    parts = (compare, source.recorded_scenario, source.events, log_cfg, source.gaps, steps + left, next_step)
    return False, parts


def _contiguous_prefix(path: Path) -> int:
    """The samples before the first telemetry gap (a pass that stops there)."""
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    source = open_mcap_blocks(path)
    n = 0
    try:
        blocks = source.blocks()
        try:
            for block in blocks:
                bad = np.flatnonzero(block["step"] != np.arange(n, n + len(block)))
                if len(bad):
                    return n + int(bad[0])
                n += len(block)
        finally:
            blocks.close()  # the reader's decode workers stop before its file is closed
    finally:
        source.close()
    return n
