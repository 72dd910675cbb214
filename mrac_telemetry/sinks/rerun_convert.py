"""Turns a decoded run (e.g. an MCAP log read back) into a Rerun recording: :func:`write_rrd`."""

from __future__ import annotations

from pathlib import Path

import attrs
import numpy as np

from ..config import Config
from ..errors import LogFormatError
from ..record_layout import sample_dtype
from ..telemetry.decoded_log import DecodedLog
from ..telemetry.events import EventWindow
from ..telemetry.log_checks import carries_window, window_kinds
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
    for record, window in zip(run.events, run.windows):
        if window is None:  # an event of a kind the log keeps no windows for (a rig's overruns)
            windows.append(None)
            continue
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
    the same bytes, memory flat in the log's length.

    As :func:`write_rrd` writes them: every sample first (one pass), then each event with its
    window (another pass, each window cut out as its samples go by and sent once it is whole, so
    only the windows in flight are held, not every event's).
    """
    from .mcap_blocks import open_mcap_blocks, reblock

    meta, config, events = log.metadata, log.config, log.events
    sink = RerunSink(path)
    sink.open(_run_info(meta, log.scenario, config, log.held))
    samples = open_mcap_blocks(log.path)
    try:
        written = 0
        for rows in reblock(_drained(samples), block):
            sink.write_samples(rows)
            written += len(rows)
        _same_as_first_pass(samples, written, log, "its samples")
    finally:
        samples.close()
    windows = _WindowCutter(sink, meta, config, events)
    again = open_mcap_blocks(log.path)
    try:
        seen = 0
        for rows in _drained(again):
            windows.feed(rows)
            seen += len(rows)
        _same_as_first_pass(again, seen, log, "the event windows")
    finally:
        again.close()
    windows.finish()
    _close(sink, meta, config, events, [], log.gaps, log.held, first=len(events))
    return Path(path)


def _same_as_first_pass(source, held: int, log: IntactMcap, what: str) -> None:
    """A later pass over the file saw what the first did (intact, as many samples), or the file changed."""
    if source.damaged or held != log.held:
        found = f"damaged ({source.damage.statement})" if source.damaged else f"holding {held} samples"
        raise LogFormatError(
            f"the log changed while it was converted: the first pass found it intact with {log.held} samples, "
            f"the pass for {what} found it {found}; nothing was written",
            path=str(log.path),
        )


class _WindowCutter:
    """Sends the events in index order, each with its window (the samples of steps [k - pre, k) and
    [k, k + post) the log holds) once the samples have gone past it."""

    def __init__(self, sink: RerunSink, meta, config, events: np.ndarray):
        self.sink, self.config, self.events = sink, config, events
        self.pre, self.post = _window_lengths(meta)
        self.ks = events["step"].astype(np.int64)
        kinds, _ = window_kinds(meta)
        self.windowed = np.array([carries_window(kinds, kind) for kind in events["kind"]], bool)
        self.parts: dict[int, tuple[list, list]] = {}
        self.next = 0  # the next event to send
        self.dtype = sample_dtype(config.adaptation.dimension)

    def feed(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        steps = rows["step"]
        lo, hi = int(steps[0]), int(steps[-1])
        for i in np.flatnonzero(self.windowed & (self.ks - self.pre <= hi) & (self.ks + self.post > lo)):
            k = int(self.ks[i])
            a, b, c = np.searchsorted(steps, [k - self.pre, k, k + self.post], "left")
            pre, post = self.parts.setdefault(int(i), ([], []))
            pre.append(rows[a:b].copy())
            post.append(rows[b:c].copy())
        while self.next < len(self.events) and self.ks[self.next] + self.post - 1 <= hi:
            self._send(self.next)

    def finish(self) -> None:
        while self.next < len(self.events):
            self._send(self.next)

    def _send(self, i: int) -> None:
        from ..telemetry.events import typed_event

        pre, post = self.parts.pop(i, ([], []))
        event = typed_event(i, self.events[i], self.config)
        self.sink.write_event(event)
        self.next += 1
        if not self.windowed[i]:  # an event of a kind the log keeps no windows for (a rig's overruns)
            return
        window = EventWindow(_joined(pre, self.dtype), _joined(post, self.dtype), self.pre, self.post)
        self.sink.write_window(event, window)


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
        # a rig log's statement, and which events carry windows, travel with it
        extra={key: meta[key] for key in ("rig", "window_kinds") if key in meta},
        log_time_origin_ns=int(meta.get("log_time_origin_ns", 0) or 0),
    )


def _close(sink: RerunSink, meta, config, events, windows, gaps, held: int, first: int = 0) -> None:
    """The events from ``first`` on with their windows (``windows[i]`` = (pre, post) of event i, for the
    first ``len(windows)`` events), then the run's summary."""
    from ..telemetry.events import typed_event

    pre, post = _window_lengths(meta)
    for i, record in enumerate(events):
        if i < first:
            continue
        event = typed_event(i, record, config)
        sink.write_event(event)
        if i < len(windows) and windows[i] is not None:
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
