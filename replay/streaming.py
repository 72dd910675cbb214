"""Block-wise verify: the recorded samples arrive in blocks, the kernel state carries across
them, and each block is compared as it comes, so memory is one block however long the log.

The decision is :func:`replay.engine.verify`'s for the project's own logs (MCAP, RRD,
memory): every controller field bit for bit over the contiguous prefix, every event bit for
bit, the same notes and status. A seed CSV (forced replay, small) goes to the whole-log
verify. Blocks come from :meth:`RunLog.iter_blocks` or from a chunked reader
(:func:`mrac_telemetry.sinks.mcap_blocks.iter_mcap_blocks`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.kernel.layout import build_params, initial_state
from mrac_telemetry.kernel.loops import replay_block
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE
from mrac_telemetry.rings import EVENT_CONTROL_WORDS
from mrac_telemetry.telemetry.decoded_log import Damage

from .engine import (
    CONTROLLER_FIELDS,
    Divergence,
    VerifyReport,
    first_event_divergence,
    first_sample_divergence,
    _reset_steps,
    verify,
)
from .run_log import RunLog
from .runner import EVENT_RING, ReplayOutput, _concat, _drain

DEFAULT_BLOCK = 1 << 16


class _BlockVerifier:
    """The running comparison: kernel state, first divergence, score deviation, replayed events."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.prm = build_params(cfg)
        self.state = initial_state(cfg, self.prm)
        self.events = np.zeros(EVENT_RING, EVENT_DTYPE)
        self.ectl = np.zeros(EVENT_CONTROL_WORDS, np.int64)
        self.kept: list[np.ndarray] = []
        self.n = 0  # samples replayed (the contiguous prefix so far)
        self.recorded = 0  # samples seen
        self.next_step: int | None = None  # the step of the first sample after the contiguous prefix
        self.divergence: Divergence | None = None
        self.deviation: float | None = None
        self.finite_mismatch = False
        self._out: np.ndarray | None = None

    def feed(self, block: np.ndarray) -> None:
        self.recorded += len(block)
        if self.next_step is not None or not len(block):
            return
        steps = block["step"]
        bad = np.flatnonzero(steps != np.arange(self.n, self.n + len(block)))
        m = int(bad[0]) if len(bad) else len(block)
        if m < len(block):
            self.next_step = int(steps[m])
        if m:
            self._replay(block[:m])

    def _replay(self, rec: np.ndarray) -> None:
        m = len(rec)
        if self._out is None or len(self._out) < m or self._out.dtype != rec.dtype:
            self._out = np.zeros(max(m, DEFAULT_BLOCK), rec.dtype)
        out = self._out[:m]  # every compared field is written by the kernel: no clearing needed
        i = 0
        while i < m:
            i = replay_block(self.prm, self.state, rec, i, m, out, self.events, self.ectl)
            _drain(self.events, self.ectl, self.kept)
        if self.divergence is None and _differs(rec, out):
            d = first_sample_divergence(rec, out, CONTROLLER_FIELDS, m, self.cfg.dt)
            if d is not None:
                k = d.step + self.n
                self.divergence = Divergence(k, k * self.cfg.dt, d.signal, d.recorded, d.replayed)
        rec_j, new_j = rec["J"], out["J"]
        both = np.isfinite(rec_j) & np.isfinite(new_j)
        if both.any():
            dev = float(np.abs(rec_j[both] - new_j[both]).max())
            self.deviation = dev if self.deviation is None else max(self.deviation, dev)
        if (np.isfinite(rec_j) != np.isfinite(new_j)).any():
            self.finite_mismatch = True
        self.n += m


_MASKS: dict[np.dtype, np.ndarray] = {}


def _controller_mask(dtype: np.dtype) -> np.ndarray:
    """32-bit lanes of a record, all ones over the bytes of the compared fields."""
    mask = _MASKS.get(dtype)
    if mask is None:
        raw = np.zeros(dtype.itemsize + (-dtype.itemsize) % 4, np.uint8)
        for name in CONTROLLER_FIELDS:
            field, offset = dtype.fields[name][:2]
            raw[offset : offset + field.itemsize] = 0xFF
        mask = _MASKS[dtype] = raw.view(np.uint32)
    return mask


def _differs(rec: np.ndarray, new: np.ndarray) -> bool:
    """True when any compared field differs in any bit (a screen: the exact search follows)."""
    mask = _controller_mask(rec.dtype)
    if rec.dtype.itemsize % 4 or not (rec.flags.c_contiguous and new.flags.c_contiguous):
        return True
    a = rec.view(np.uint32).reshape(len(rec), -1)
    b = new.view(np.uint32).reshape(len(new), -1)
    return bool(((a ^ b) & mask).any())


def verify_blocks(
    blocks: Iterable[np.ndarray],
    events: np.ndarray | Callable[[], np.ndarray],
    log_config: Config,
    *,
    config: Config | None = None,
    source: str = "",
    format: str = "memory",
    gaps: Sequence[tuple[int, int]] | Callable[[], Sequence[tuple[int, int]]] = (),
    damage: Damage | None = None,
) -> VerifyReport:
    """Verify an own log given as consecutive sample blocks and its recorded events.

    ``events`` and ``gaps`` may be callables, asked once every block has been seen (a
    chunked reader meets the event records on its way through the file).
    """
    cfg = log_config if config is None else config
    run = _BlockVerifier(cfg)
    for block in blocks:
        run.feed(block)
    n = run.n
    events = events() if callable(events) else events
    gaps = gaps() if callable(gaps) else gaps
    notes = _coverage_notes(n, run.recorded, run.next_step, gaps, damage)
    rec_events = events[events["kind"] != EV_TELEMETRY_GAP]
    unverifiable = int((rec_events["step"] >= n).sum())
    if unverifiable:
        notes.append(f"{unverifiable} recorded events lie beyond the replayable samples")
    if config is not None and config.hash != log_config.hash:
        notes.append(f"config {config.name} ({config.hash[:12]}) is not the log's recorded config ({log_config.hash[:12]})")
    dev = float("inf") if run.finite_mismatch else (0.0 if run.deviation is None else run.deviation)
    replayed_events = _concat(run.kept)
    in_range = rec_events[rec_events["step"] < n]
    event_mismatch = first_event_divergence(in_range, replayed_events)
    lost_tail = len(replayed_events) - len(in_range)
    if event_mismatch is not None and damage is not None and lost_tail > 0 and run.divergence is None:
        # as the whole-log verify: a cut file can keep samples whose event chunks were lost
        if first_event_divergence(in_range, replayed_events[: len(in_range)]) is None:
            last = int(in_range["step"][-1]) if len(in_range) else -1
            notes.append(
                f"{lost_tail} replayed event(s) after step {last} have no record in the damaged log "
                "(lost with its tail); the intact samples' per-step event counts match them"
            )
            event_mismatch = None
    ok = run.divergence is None and event_mismatch is None
    if not ok:
        status = "diverged"
    elif n < run.recorded or unverifiable or damage is not None:
        status = "incomplete"
    else:
        status = "reproduced"
    return VerifyReport(
        source=source,
        format=format,
        config_name=cfg.name,
        config_hash=cfg.hash,
        criterion="own log: every monitor signal and decision bit-identical, every event bit-identical",
        status=status,
        steps_checked=n,
        steps_recorded=run.recorded,
        reset_steps=_reset_steps(replayed_events),
        recorded_reset_steps=_reset_steps(rec_events, n),
        max_score_deviation=dev,
        first_divergence=run.divergence,
        event_mismatch=event_mismatch,
        notes=notes,
        replayed=ReplayOutput(np.zeros(0, EVENT_DTYPE), replayed_events, n),  # samples are not kept
    )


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


def verify_streaming(log: RunLog, config: Config | None = None, block_size: int = DEFAULT_BLOCK) -> VerifyReport:
    """:func:`replay.engine.verify`'s decision on ``log``, computed block by block."""
    if log.forced:
        return verify(log, config)
    return verify_blocks(
        log.iter_blocks(block_size), log.events, log.config, config=config, source=log.source,
        format=log.format, gaps=log.gaps, damage=log.damage,
    )


def verify_mcap_streaming(path: str | Path, config: Config | None = None) -> VerifyReport:
    """:func:`replay.engine.verify`'s decision on an MCAP log, read and replayed chunk by chunk.

    A damaged file (anything lost, or counts that do not add up) is judged by the whole-log
    verify, whose reader says what was lost.
    """
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    from .loader import load

    source = open_mcap_blocks(path)
    try:
        report = verify_blocks(
            source.blocks(), lambda: source.events, source.config, config=config,
            source=str(path), format="mcap", gaps=lambda: source.gaps,
        )
        damaged = source.damaged
    finally:
        source.close()
    return verify(load(path), config) if damaged else report
