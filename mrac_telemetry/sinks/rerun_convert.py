"""Turns a decoded run (e.g. an MCAP log read back) into a Rerun recording: :func:`write_rrd`."""

from __future__ import annotations

from pathlib import Path

import attrs
import numpy as np

from ..config import Config
from ..record_layout import sample_dtype
from ..telemetry.decoded_log import DecodedLog
from ..telemetry.events import EventWindow
from ..telemetry.sink import RunInfo, RunSummary
from .rerun_sink import FLUSH_ROWS, RerunSink


def write_rrd(run: DecodedLog, path: str | Path, *, block: int = FLUSH_ROWS) -> Path:
    """Turn a decoded log (e.g. from :func:`~mrac_telemetry.sinks.mcap_reader.read_mcap`) into an .rrd.

    A damaged source's damage travels with it: the recording holds a ``source_damage``
    property (the source, its damage statement, the source's verdict), which its reader
    reports as damage, so the converted file never verifies cleaner than its source.
    """
    sink = RerunSink(path)
    sink.open(_run_info(run.metadata, run.scenario, run.config, len(run.samples)))
    if run.damage is not None:
        sink.send_source_damage(run.source, run.damage)
    for lo in range(0, len(run.samples), block):
        sink.write_samples(run.samples[lo : lo + block])
    steps = run.samples["step"]
    pre, post = _window_lengths(run.metadata)
    windows = []
    for record in run.events[: len(run.windows)]:
        # re-cut from the samples this recording holds (as its reader does), so that a
        # damaged source's windows never claim samples the recording lacks
        k = int(record["step"])
        a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
        windows.append((run.samples[a:b], run.samples[b:c]))
    _close(sink, run.metadata, run.config, run.events, windows, run.gaps, len(run.samples))
    return Path(path)


@attrs.frozen(eq=False)
class IntactMcap:
    """What a first pass over an intact MCAP log found: all but the samples (:func:`intact_mcap`)."""

    path: Path
    metadata: dict
    scenario: dict
    config: Config
    events: np.ndarray
    gaps: list
    held: int


def intact_mcap(mcap_path: str | Path) -> IntactMcap | None:
    """One pass over an MCAP log chunk by chunk (the reader's checks run, the samples are counted, not
    kept); None when the log is damaged (convert it whole: its reader says what was lost)."""
    from .mcap_blocks import open_mcap_blocks

    first = open_mcap_blocks(mcap_path)
    try:
        held = sum(len(b) for b in _drained(first))
        if first.damaged:
            return None
        return IntactMcap(
            Path(mcap_path), first.metadata, first.recorded_scenario, first.config, first.events, first.gaps, held
        )
    finally:
        first.close()


def write_rrd_streamed(log: IntactMcap, path: str | Path, *, block: int = FLUSH_ROWS) -> Path:
    """:func:`write_rrd` of an intact MCAP log (:func:`intact_mcap`), its samples read chunk by chunk:
    the same bytes, memory flat in the log's length (the event windows are cut out as the samples go by).
    """
    from .mcap_blocks import open_mcap_blocks, reblock

    meta, config, events = log.metadata, log.config, log.events
    pre, post = _window_lengths(meta)
    ks = events["step"].astype(np.int64)
    parts: list[tuple[list, list]] = [([], []) for _ in range(len(events))]
    sink = RerunSink(path)
    sink.open(_run_info(meta, log.scenario, config, log.held))
    second = open_mcap_blocks(log.path)
    try:
        for rows in reblock(_drained(second), block):
            sink.write_samples(rows)
            steps = rows["step"]
            lo, hi = int(steps[0]), int(steps[-1])
            for i in np.flatnonzero((ks - pre <= hi) & (ks + post > lo)):
                k = int(ks[i])
                a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
                parts[i][0].append(rows[a:b].copy())
                parts[i][1].append(rows[b:c].copy())
    finally:
        second.close()
    dtype = sample_dtype(config.adaptation.dimension)
    windows = [(_joined(a, dtype), _joined(b, dtype)) for a, b in parts]
    _close(sink, meta, config, events, windows, log.gaps, log.held)
    return Path(path)


def _drained(source):
    """A reader's sample blocks, its generator closed (decode workers stopped) before the file is."""
    blocks = source.blocks()
    try:
        yield from blocks
    finally:
        blocks.close()


def _joined(parts: list[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0, dtype)


def _window_lengths(meta) -> tuple[int, int]:
    return int(meta.get("pre_window_samples", 0)), int(meta.get("post_window_samples", 0))


def _run_info(meta, scenario, config, held: int) -> RunInfo:
    return RunInfo(
        config=config,
        scenario=scenario,
        steps=_planned_steps(meta, held),
        simulated=bool(meta.get("simulated", False)),
        source=str(meta.get("source", "recording")),
        started_at=str(meta.get("started_at", "")),
        versions=dict(meta.get("versions", {})),
        extra={key: meta[key] for key in ("rig",) if key in meta},  # a rig log's statement travels with it
        log_time_origin_ns=int(meta.get("log_time_origin_ns", 0) or 0),
    )


def _close(sink: RerunSink, meta, config, events, windows, gaps, held: int) -> None:
    """The events with their windows (``windows[i]`` = (pre, post) of event i, for the first
    ``len(windows)`` events), then the run's summary."""
    from ..telemetry.events import typed_event

    pre, post = _window_lengths(meta)
    for i, record in enumerate(events):
        event = typed_event(i, record, config)
        sink.write_event(event)
        if i < len(windows):
            sink.write_window(event, EventWindow(windows[i][0], windows[i][1], pre, post))
    s = meta.get("summary", {})
    sink.close(
        RunSummary(
            samples_written=int(s.get("samples_written", held)),
            samples_dropped=int(s.get("samples_dropped", sum(c for _, c in gaps))),
            events=len(events),
            gaps=len(gaps),
            wall_seconds=None if s.get("wall_seconds") is None else float(s["wall_seconds"]),
            interrupted=s.get("interrupted"),
        )
    )


def _planned_steps(meta, held: int) -> int | None:
    """The run record's planned steps (None for a rig recording, which has no plan)."""
    if "steps" in meta and meta["steps"] is None:
        return None
    return int(meta.get("steps", held))
