"""Turns a decoded run (e.g. an MCAP log read back) into a Rerun recording: :func:`write_rrd`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
    from ..telemetry.events import typed_event

    meta = run.metadata
    info = RunInfo(
        config=run.config,
        scenario=run.scenario,
        steps=_planned_steps(meta, len(run.samples)),
        simulated=bool(meta.get("simulated", False)),
        source=str(meta.get("source", "recording")),
        started_at=str(meta.get("started_at", "")),
        versions=dict(meta.get("versions", {})),
        # a rig log's statement, and which events carry windows, travel with it
        extra={key: meta[key] for key in ("rig", "window_kinds") if key in meta},
        log_time_origin_ns=int(meta.get("log_time_origin_ns", 0) or 0),
    )
    sink = RerunSink(path)
    sink.open(info)
    if run.damage is not None:
        sink.send_source_damage(run.source, run.damage)
    for lo in range(0, len(run.samples), block):
        sink.write_samples(run.samples[lo : lo + block])
    pre, post = int(meta.get("pre_window_samples", 0)), int(meta.get("post_window_samples", 0))
    steps = run.samples["step"]
    for i, record in enumerate(run.events):
        event = typed_event(i, record, run.config)
        sink.write_event(event)
        if i < len(run.windows) and run.windows[i] is not None:
            # re-cut from the samples this recording holds (as its reader does), so that a
            # damaged source's windows never claim samples the recording lacks
            k = int(record["step"])
            a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
            sink.write_window(event, EventWindow(run.samples[a:b], run.samples[b:c], pre, post))
    s = meta.get("summary", {})
    sink.close(
        RunSummary(
            samples_written=int(s.get("samples_written", len(run.samples))),
            samples_dropped=int(s.get("samples_dropped", sum(c for _, c in run.gaps))),
            events=len(run.events),
            gaps=len(run.gaps),
            wall_seconds=None if s.get("wall_seconds") is None else float(s["wall_seconds"]),
            interrupted=s.get("interrupted"),
        )
    )
    return Path(path)


def _planned_steps(meta, held: int) -> int | None:
    """The run record's planned steps (None for a rig recording, which has no plan)."""
    if "steps" in meta and meta["steps"] is None:
        return None
    return int(meta.get("steps", held))
