"""Streams a run into a Rerun recording (.rrd): plots with a ready layout, and a lossless archive.

Samples go out with ``send_columns``, ``FLUSH_ROWS`` rows per call, as one chunk of
``mrac/samples`` on the one timeline ``t``: the fields no plot shows in one ``record``
column (a struct per row) and each plot's series in a component of its own
(:func:`.rerun_layout.plot_component`, drawn by the blueprint's views). Together they hold
every field of every sample, bit for bit; ``mrac/events`` every field of every event
record; the recording properties hold the config TOML and hash, the scenario and the run
metadata.

Speed: the SDK's file writer (one thread: Arrow IPC, LZ4, write) is the bottleneck, and its
time goes with the bytes it compresses, so a block is one chunk (one set of row ids, times
and offsets, not one per plot) and one struct column, not one column per field; its columns
are gathered straight from the records written into Arrow's own memory (:class:`_Block`)
while the writer is on the previous block. The file has no footer (the SDK's chunk manifest
grows in memory with the run): it is a plain stream, read by scanning, as the reproducible
form always was.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ..config import Config
from ..record_layout import MODE_NAMES, RESET_KINDS, sample_dtype
from ..telemetry.events import EventWindow, TypedEvent
from ..telemetry.sink import RunInfo, RunSummary, interruption_statement, source_date_epoch
from .record_columns import ColumnLayout, gather
from .rerun_layout import (
    APP_ID,
    DIGESTS,
    EVENTS,
    GRAY,
    GREEN,
    INPUTS,
    LIMIT_IN_FORCE,
    LIMIT_IN_FORCE_COLOR,
    LIMIT_IN_FORCE_NAMES,
    MODE_COLORS,
    RECORD,
    RED,
    RESET_COLOR,
    SAMPLES,
    TIMELINE,
    TRUTH_COLORS,
    WINDOWS,
    block_digest,
    blueprint,
    lighter,
    parameter_names,
    plot_component,
    plot_entities,
    plotted_fields,
    theta_colors,
)

#: Rows per send_columns. Two blocks are in memory at once (one queued in the SDK, the next being built):
#: together no more than the one block of 16384 rows the sink held before it overlapped them.
FLUSH_ROWS = 8192
#: Seconds a flush may wait for the SDK's file writer: a writer that died (disk full) must not hang the run.
FLUSH_TIMEOUT = 120.0
ABORT_TIMEOUT = 5.0


def _colors(values) -> np.ndarray:
    return np.array(values, dtype=np.uint32)  # a plain list of 3-4 ints reads as one color


#: Recording streams whose file writer died: never disconnected (that would hang), never collected.
_DEAD: list = []


def _leave_without_rerun_teardown() -> None:
    """After an aborted recording, end the process without the SDK's teardown (it can hang on a dead writer).

    The exit code is the one the command returned (``cli_support.last_exit_code``), else 1.
    """
    import atexit

    def leave() -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        cli = sys.modules.get("mrac_telemetry.cli_support")
        os._exit(getattr(cli, "last_exit_code", None) or 1)

    rr.unregister_shutdown()
    atexit.register(leave)  # runs before the interpreter's teardown collects the streams


_FOOTER_WARNING = b"write_footer=false"
#: File descriptor 2 is process-wide: sinks opened on two threads at once must not interleave their redirections
#: (the second would save the first's temporary file as "stderr" and leave it there).
_STDERR_REDIRECT = threading.Lock()


@contextlib.contextmanager
def _sdk_footer_warning_dropped():
    """Stderr (the file descriptor: the SDK's Rust logger writes there) without the SDK's warning that a file
    without footer has no manifest; anything else written meanwhile is passed on when the block ends.
    Without a file descriptor 2 (a daemon closed it) there is nothing to filter: the block runs as is."""
    with _STDERR_REDIRECT:
        if sys.stderr is not None:
            sys.stderr.flush()
        try:
            saved = os.dup(2)
        except OSError:
            yield
            return
        with tempfile.TemporaryFile() as captured:
            os.dup2(captured.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                captured.seek(0)
                kept = [line for line in captured.read().splitlines(keepends=True) if _FOOTER_WARNING not in line]
                if kept:
                    if sys.stderr is not None:
                        sys.stderr.flush()
                    os.write(2, b"".join(kept))


def _limit_in_force_lines() -> rr.SeriesLines:
    """The limit in force's two lines. It is sent at its breakpoints only: drawn as steps, and never
    averaged with a neighbouring point in one pixel (the viewer's default drew ramps to half-way values)."""
    return rr.SeriesLines(
        names=LIMIT_IN_FORCE_NAMES,
        colors=_colors([LIMIT_IN_FORCE_COLOR] * 2),
        widths=[1.5, 1.5],
        aggregation_policy="off",
        interpolation_mode="stepafter",
    )


class RerunSink:
    """Streams one run into an .rrd file (bounded buffer of ``flush_rows`` samples)."""

    def __init__(self, path: str | Path, *, flush_rows: int = FLUSH_ROWS, defer_events: bool = False):
        """``defer_events`` (a rig's writer thread): events are sent with the next block of samples, in one
        batch, not one by one: an event's columns cost ~1 ms of Python (the GIL held), which made the
        caller's next cycle late, an overrun, whose event cost another; batched, the cost is one per
        flush. The file then holds an event once it holds the samples up to it, as a killed run's does."""
        self.path = Path(path)
        self.flush_rows = flush_rows
        self.defer_events = defer_events
        self._deferred: list[TypedEvent] = []
        self.rec = None

    # ---------------------------------------------------------------- setup

    def open(self, info: RunInfo) -> None:
        self.info = info
        cfg = info.config
        self._p = info.p
        self._dt_ns = info.dt_ns
        self._dtype = sample_dtype(self._p)
        self._mode = None
        self._plots = plot_entities(self._p, info.simulated)
        self._skip = plotted_fields(self._plots)  # the archive holds only what no plot holds
        self._archived = _archived(self._dtype, self._skip)
        self._plot_fields = {entity: fields for entity, (fields, _, _) in self._plots.items()}
        # the block being filled: its columns, gathered straight from the records written (no copy of them)
        self._layout = ColumnLayout(self._dtype, self._archived, self._plot_fields, self.flush_rows)
        self._block, self._fill, self._digest = None, 0, 0
        self._plot_columns = {entity: _plot_descriptor(plot_component(entity)) for entity in self._plots}
        self._record = _any_value_descriptor(RECORD)
        self._digests = {name: _any_value_descriptor(name) for name in ("first_step", "last_step", "count", "crc32")}
        self._state = next(iter(rr.StateChange.columns(state=["0"]))).descriptor
        self._offsets: dict[int, pa.Buffer] = {}  # list offsets of a full block, by values per row
        self._queued = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # the id follows from the run (reproducible with SOURCE_DATE_EPOCH); the SDK's own start-time
        # property is the clock, so it is left out when the log must be reproducible
        self._epoch = source_date_epoch()
        rec = self.rec = rr.RecordingStream(APP_ID, recording_id=info.recording_id, send_properties=self._epoch is None)
        with _sdk_footer_warning_dropped():  # reproducible: close() rewrites the file
            # no footer: the SDK builds it from per-chunk metadata kept for the whole run (RSS grew by ~9 kB
            # per chunk, 68 MB in 12 M samples); the file is a plain stream, as the reproducible form always was
            rec.save(str(self.path), default_blueprint=blueprint(info), write_footer=False)
        self._crc_file = open(self.path, "rb")  # noqa: SIM115 (read as the file grows, closed in close())
        self._crc, self._crc_at, self._crc_block = 0, 0, bytearray(1 << 20)
        scenario = info.scenario
        rec.send_recording_name(f"{scenario.get('name', 'run')} / {cfg.name} {cfg.hash[:8]}")
        toml = cfg.to_toml()
        rec.send_property(
            "mrac",
            rr.AnyValues(
                config_toml=toml,
                config_sha256=cfg.hash,
                scenario_json=json.dumps(scenario, sort_keys=True),
                run_json=json.dumps(info.metadata(), sort_keys=True),
            ),
        )
        numeric = {k: float(v) for k, v in cfg.thresholds().items() if not isinstance(v, str)}
        rec.send_property("thresholds", rr.AnyValues(reset_strategy=cfg.supervisor.reset_strategy, **numeric))
        rec.send_property(
            "config", rr.TextDocument(f"```toml\n{toml}```\n\nsha256 `{cfg.hash}`", media_type="text/markdown")
        )
        self._control_limit = cfg.plant.control_limit
        rec.log(LIMIT_IN_FORCE, _limit_in_force_lines(), static=True)
        if info.steps is not None:  # a rig's length is known at its end: its lines are drawn in close()
            self._constant_lines(cfg, info.steps)
        self._lanes(info)
        rec.log(
            "plots/score/resets",
            rr.SeriesPoints(names="reset", colors=_colors([RESET_COLOR]), markers="cross", marker_sizes=8.0),
            static=True,
        )
        names = parameter_names(self._p)
        rec.log(
            "plots/theta/resets",
            rr.SeriesPoints(
                names=[f"{name} after reset" for name in names],
                colors=_colors([RESET_COLOR] * self._p),
                markers=["cross"] * self._p,
                marker_sizes=[8.0] * self._p,
            ),
            static=True,
        )
        # the run's properties reach the file first: the first block's flush waits for them (written while the
        # block is built), so a file cut after it still says what it holds
        self._queued = True

    def _constant_lines(self, cfg: Config, steps: int) -> None:
        """Thresholds and bounds as two-point lines spanning the run."""
        ends = np.array([0, max(steps - 1, 1)])
        a = cfg.adaptation
        names, colors = parameter_names(self._p), theta_colors(self._p)
        lines = {
            "plots/score/thresholds": (
                [cfg.supervisor.score_on, cfg.supervisor.score_off],
                ["score_on (J_on)", "score_off (J_off)"],
                [RED, GREEN],
            ),
            "plots/theta/bounds": (
                list(a.lower) + list(a.upper),
                [f"{n} lower" for n in names] + [f"{n} upper" for n in names],
                [lighter(c, 0.6) for c in colors] * 2,
            ),
            "plots/theta/safe": (list(cfg.theta_safe), [f"{n} θ_s" for n in names], [lighter(c, 0.4) for c in colors]),
            "plots/control/limits": (
                [cfg.plant.control_limit, -cfg.plant.control_limit],
                ["+control_limit (static)", "-control_limit (static)"],
                [GRAY, GRAY],
            ),
        }
        for entity, (values, names, colors) in lines.items():
            self.rec.log(
                entity, rr.SeriesLines(names=names, colors=_colors(colors), widths=[1.0] * len(values)), static=True
            )
            self.rec.send_columns(
                entity,
                indexes=self._owned_index(ends),
                columns=rr.Scalars.columns(scalars=np.array([values, values], np.float64)),
            )

    def _lanes(self, info: RunInfo) -> None:
        values = [str(k) for k in MODE_NAMES]
        self.rec.log(
            "lanes/mode",
            rr.StateConfiguration(
                values=values, labels=list(MODE_NAMES.values()), colors=_colors([MODE_COLORS[k] for k in MODE_NAMES])
            ),
            static=True,
        )
        labels = info.scenario.get("labels", [])
        for i, label in enumerate(labels):
            entity = f"lanes/truth/{i}_{label['kind']}"
            self.rec.log(
                entity,
                rr.StateConfiguration(
                    values=["on", "off"],
                    labels=[f"{label['kind']} ({label['expect']})", " "],  # blank: an empty label shows the value
                    colors=_colors([TRUTH_COLORS.get(label["expect"], GRAY), 0x00000000]),
                ),
                static=True,
            )
            steps = [round(label["start"] / info.config.dt), round(label["end"] / info.config.dt)]
            self.rec.send_columns(
                entity, indexes=self._owned_index(steps), columns=rr.StateChange.columns(state=["on", "off"])
            )

    # ---------------------------------------------------------------- stream

    def write_samples(self, samples: np.ndarray) -> None:
        if samples.dtype != self._dtype:
            converted = np.zeros(len(samples), self._dtype)
            converted[...] = samples  # by position, as numpy assigns records
            samples = converted
        i = 0
        while i < len(samples):
            take = min(len(samples) - i, self.flush_rows - self._fill)
            piece = samples[i : i + take]
            if self._block is None:
                self._block = _Block(self.flush_rows, self._offsets)
                self._columns_memory = self._block.empty_bytes(self._layout.size)
            self._layout.scatter(piece, self._columns_memory, self._fill)
            self._digest = block_digest(piece, self._digest)
            self._fill += take
            i += take
            if self._fill == self.flush_rows:
                self._flush()

    def _flush(self) -> None:
        # The block is built while the SDK's file writer may still be on the previous one (the other
        # core), and only then is that one waited for: at most one block is queued, and its arrays are
        # Arrow's own memory (released by the writer without the GIL, see _Block). A killed run's file
        # holds every block but the one still queued (read back by scanning: rerun_reader).
        calls = self._columns()
        events, self._deferred = self._deferred, []
        if self._queued:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        self._queue(calls)
        if events:
            self._send_events(events)
        self._queued = bool(calls or events)
        self._crc_written()  # what the writer has written so far, while it writes this block

    def _send(self) -> bool:
        """Queue the buffered rows (False: there were none)."""
        calls = self._columns()
        self._queue(calls)
        return bool(calls)

    def _queue(self, calls: list) -> None:
        for entity, index, columns in calls:
            self.rec.send_columns(entity, indexes=index, columns=columns)

    def _columns(self) -> list:
        """The send_columns calls of the buffered rows, (entity, indexes, columns) in sending order; the buffer
        is then free."""
        if self._fill == 0:
            return []
        n, block = self._fill, self._block
        block.finish(n)
        columns, plots = self._layout.views(self._columns_memory, n)
        steps = columns["step"]
        times = block.empty(n, np.int64)
        np.multiply(steps, self._dt_ns, out=times)  # exact integer ns
        index = [_Index(TIMELINE, block.values(times, pa.duration("ns")))]
        # one chunk: the archive and every plot's series (the blueprint's views draw them from here)
        archive = [_Column(self._record, block.records(columns, self._archived))]
        archive += [_Column(self._plot_columns[entity], block.lists(values)) for entity, values in plots.items()]
        calls = [(SAMPLES, index, archive), self._limit_in_force(steps, columns["u_limit"])]
        mode = columns["mode"]
        change = np.flatnonzero(np.diff(mode)) + 1
        if self._mode is None or mode[0] != self._mode:
            change = np.r_[0, change]
        if len(change):
            states = pa.array([str(int(m)) for m in mode[change]], pa.utf8())
            calls.append(("lanes/mode", self._owned_index(steps[change]), [_owned_column(self._state, states)]))
        self._mode = int(mode[-1])
        digests = {"first_step": steps[0], "last_step": steps[-1], "count": n, "crc32": self._digest}
        calls.append(  # lets the reader find a block whose bytes changed (the .rrd has no checksum)
            (
                DIGESTS,
                self._owned_index(steps[-1:]),
                [_owned_column(self._digests[k], pa.array([int(v)], pa.int64())) for k, v in digests.items()],
            )
        )
        del columns, plots, steps, times, mode  # numpy views of the block's memory: the arrays hold it now
        self._block = self._columns_memory = None
        self._fill, self._digest = 0, 0
        return calls

    def _owned_index(self, steps) -> list[_Index]:
        """The timeline of ``steps`` (t, exact integer ns: step * dt_ns) in Arrow's memory (see _Block: none of a
        block's arrays is numpy's)."""
        steps = np.asarray(steps, np.int64).reshape(-1)  # an event record's step is one row: a list of one
        return [_Index(TIMELINE, _owned(steps * self._dt_ns, pa.duration("ns")))]

    def _limit_in_force(self, steps: np.ndarray, u_limit: np.ndarray) -> tuple:
        """The send_columns call of +/- min(u_limit, control_limit) at its breakpoints: the block's first and
        last rows and both rows around each change. Drawn as lines, they are the very polyline of one
        point per sample (between breakpoints the value is constant), at a few points per block."""
        limit = np.minimum(u_limit, self._control_limit)
        limit = np.where(np.isfinite(limit), limit, np.nan)  # no limit at all: no line
        change = np.flatnonzero(limit[1:].view(np.int64) != limit[:-1].view(np.int64))  # bitwise: NaN too
        keep = np.unique(np.concatenate([[0, len(steps) - 1], change, change + 1]))
        values = _owned(np.column_stack([limit[keep], -limit[keep]]).reshape(-1))
        scalars = _owned_column(_scalars_descriptor(), values, width=2)
        return LIMIT_IN_FORCE, self._owned_index(steps[keep]), [scalars]

    def send_source_damage(self, source: str, damage) -> None:
        """Record that this recording was made from a damaged log (``convert --allow-damaged``)."""
        self.rec.send_property(
            "source_damage",
            rr.AnyValues(
                source=str(source),
                statement=damage.statement,
                samples_lost=-1 if damage.samples_lost is None else int(damage.samples_lost),
                source_verdict="damaged: the source log does not verify as a whole (INCOMPLETE at best)",
            ),
        )

    def write_event(self, event: TypedEvent) -> None:
        if self.defer_events:
            self._deferred.append(event)
        else:
            self._send_events([event])

    def _send_deferred(self) -> bool:
        """Send the deferred events (False: there were none)."""
        if not self._deferred:
            return False
        events, self._deferred = self._deferred, []
        self._send_events(events)
        return True

    def _send_events(self, events: list[TypedEvent]) -> None:
        ev = np.concatenate([event.record for event in events])
        index = self._owned_index(ev["step"])
        self.rec.send_columns(
            "events",
            indexes=index,
            columns=rr.TextLog.columns(
                text=[f"t={event.t_ns / 1e9:.2f} s {event.description}" for event in events],
                level=[event.severity for event in events],
            ),
        )
        extra = {
            "index": np.array([event.index for event in events], np.int64),
            "description": [event.description for event in events],
        }
        self.rec.send_columns(EVENTS, indexes=index, columns=_archive_columns(ev, extra))
        resets = ev[np.isin(ev["kind"], list(RESET_KINDS))]
        if len(resets):
            index = self._owned_index(resets["step"])
            self.rec.send_columns(
                "plots/score/resets",
                indexes=index,
                columns=rr.Scalars.columns(scalars=resets["score"].astype(np.float64)),
            )
            self.rec.send_columns(
                "plots/theta/resets",
                indexes=index,
                columns=rr.Scalars.columns(scalars=resets["theta_after"][:, : self._p]),
            )

    def write_inputs(self, inputs: np.ndarray, lost: int) -> None:
        """A rig's journalled kernel inputs of dropped samples (``record_layout.INPUT_DTYPE``) on ``mrac/inputs``,
        each row with the inputs the full journal had lost by then (a block of none is in the run summary)."""
        if len(inputs):
            extra = {"inputs_lost": np.full(len(inputs), lost, np.int64)}
            self.rec.send_columns(
                INPUTS, indexes=self._owned_index(inputs["step"]), columns=_archive_columns(inputs, extra)
            )

    def write_window(self, event: TypedEvent, window: EventWindow) -> None:
        self.rec.send_columns(
            WINDOWS,
            indexes=self._owned_index(event.record["step"]),
            columns=rr.AnyValues.columns(
                event_index=np.array([event.index], np.int64),
                pre_count=np.array([len(window.pre)], np.int64),
                post_count=np.array([len(window.post)], np.int64),
                pre_expected=np.array([window.pre_expected], np.int64),
                post_expected=np.array([window.post_expected], np.int64),
            ),
        )

    def close(self, summary: RunSummary) -> None:
        if self.rec is None:
            return
        self._flush()
        if self.info.steps is None:
            self._constant_lines(self.info.config, summary.samples_written + summary.samples_dropped)
        if summary.interrupted is not None:  # the closing line of the event log
            index = self._owned_index([int(summary.interrupted["at_step"])])
            text = interruption_statement(summary.interrupted)
            self.rec.send_columns("events", indexes=index, columns=rr.TextLog.columns(text=[text], level=["WARN"]))
        self.rec.send_property("summary", rr.AnyValues(summary_json=json.dumps(summary.to_dict(), sort_keys=True)))
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        self._send_integrity()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        self.rec.disconnect()
        self.rec = None
        if self._epoch is not None:
            from .rrd_stream import canonicalize

            # rewrites the bytes the integrity crc covers: it records the crc of the rewritten ones
            canonicalize(self.path, self._epoch, str(self.info.recording_id))

    def _send_integrity(self) -> None:
        """The crc32 and length of every byte written so far, as a last property (the .rrd format has no checksum).

        The reader recomputes it over the same prefix, so a changed byte anywhere before
        this property (samples, events, properties, row ids) is damage it can state.
        """
        self._crc_written()
        self._crc_file.close()
        self.rec.send_property("integrity", rr.AnyValues(prefix_bytes=self._crc_at, prefix_crc32=self._crc))

    def _crc_written(self) -> None:
        """Extend the crc32 over the bytes the SDK's writer has added to the file since the last call.

        The writer only appends: every byte already in the file is final, whatever it is writing now.
        """
        from isal.isal_zlib import crc32  # zlib's crc32, faster

        f, block = self._crc_file, self._crc_block
        while n := f.readinto(block):  # to the current end, in blocks: memory stays flat
            with memoryview(block)[:n] as view:
                self._crc = crc32(view, self._crc)
            self._crc_at += n

    def abort(self) -> None:
        """Stop without a summary: what was sent is flushed if the SDK's writer still can, briefly."""
        if self.rec is not None:
            rec = self.rec
            # the SDK's file writer may be gone (disk full): then disconnect(), rerun's exit-time
            # shutdown and the stream's finalizer wait for it forever. The file keeps what it had.
            # Only then does the process end without the SDK's teardown: a live writer is closed
            # normally, so a library caller (or a test runner) keeps its own exit code.
            try:
                self._send()
                self._send_deferred()
                rec.flush(timeout_sec=ABORT_TIMEOUT)
            except Exception:
                _leave_without_rerun_teardown()
                _DEAD.append(rec)  # never disconnected, never collected
                return
            finally:
                self.rec = None
                self._crc_file.close()
            rec.disconnect()


class _Index:
    """A timeline column as send_columns takes it, its Arrow array built once per block."""

    __slots__ = ("name", "array")

    def __init__(self, name: str, array: pa.Array):
        self.name, self.array = name, array

    def timeline_name(self) -> str:
        return self.name

    def as_arrow_array(self) -> pa.Array:
        return self.array


class _Column:
    """A component column as send_columns takes it, its list array built once (the SDK's own ComponentColumn
    wraps its values in a new ListArray on every call)."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor, array: pa.Array):
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


_SCALARS = []  # the descriptor of Scalars:scalars, once


def _scalars_descriptor():
    if not _SCALARS:
        _SCALARS.append(next(iter(rr.Scalars.columns(scalars=np.zeros((1, 1))))).descriptor)
    return _SCALARS[0]


def _plot_descriptor(component: str) -> rr.ComponentDescriptor:
    """The descriptor of a plot's series in SAMPLES: ``component`` of the plots archetype (see rerun_layout), as
    rr.DynamicArchetype would make it."""
    return rr.ComponentDescriptor(component, archetype=component.split(":")[0])


def _any_value_descriptor(name: str):
    """The descriptor rr.AnyValues.columns gives a column ``name``."""
    return next(iter(rr.AnyValues.columns(**{name: np.zeros(1)}))).descriptor


def _owned(values: np.ndarray, type=None) -> pa.Array:
    """A copy of the 1-d array ``values`` in Arrow's memory (see _Block)."""
    buffer = pa.allocate_buffer(max(values.nbytes, 1))
    np.frombuffer(buffer, values.dtype, count=len(values))[:] = values
    return pa.Array.from_buffers(type or pa.from_numpy_dtype(values.dtype), len(values), [None, buffer])


def _list_offsets(n: int, width: int) -> pa.Buffer:
    """The int32 offsets, in Arrow's memory, of ``n`` lists of ``width`` values each."""
    return _owned(np.arange(0, (n + 1) * width, width, dtype=np.int32)).buffers()[1]


def _owned_column(descriptor, values: pa.Array, width: int = 1) -> _Column:
    """``values`` as a column of lists of ``width`` values, its offsets in Arrow's memory."""
    n = len(values) // width
    lists = pa.Array.from_buffers(pa.list_(values.type), n, [None, _list_offsets(n, width)], children=[values])
    return _Column(descriptor, lists)


class _Block:
    """One block's columns in memory of Arrow's pool, handed to the SDK as Arrow arrays over it.

    Arrays over numpy memory (pa.array of an ndarray) hold the ndarray: the SDK's writer thread
    releases each one under the GIL, waiting for the loop thread that holds it; over Arrow's own
    buffers the release needs no GIL, so the writer runs beside the next block's building.
    """

    def __init__(self, n: int, offsets: dict[int, pa.Buffer]):
        self.n = n
        self._offsets = offsets  # shared by the blocks of one length (never written after it is made)
        self._buffers: list[tuple[int, pa.Buffer]] = []

    def finish(self, n: int) -> None:
        """The block holds ``n`` rows (fewer than it was made for: its arrays are of their first ``n``)."""
        if n != self.n:
            self.n, self._offsets = n, {}

    def empty_bytes(self, nbytes: int) -> np.ndarray:
        buffer = pa.allocate_buffer(max(nbytes, 1))  # 64-byte aligned
        view = np.frombuffer(buffer, np.uint8)[:nbytes]
        self._buffers.append((view.ctypes.data, buffer))
        return view

    def empty(self, shape, dtype) -> np.ndarray:
        dtype = np.dtype(dtype)
        return self.empty_bytes(int(np.prod(shape)) * dtype.itemsize).view(dtype).reshape(shape)

    def values(self, view: np.ndarray, type=None) -> pa.Array:
        """The Arrow array over a contiguous ``view`` of this block's memory (no copy; a copy of anything else)."""
        at = view.ctypes.data
        for base, buffer in self._buffers:
            if view.flags.c_contiguous and base <= at and at + view.nbytes <= base + buffer.size:
                data = buffer.slice(at - base, view.nbytes)
                return pa.Array.from_buffers(type or pa.from_numpy_dtype(view.dtype), view.size, [None, data])
        return _owned(np.ascontiguousarray(view).reshape(-1), type)

    def lists(self, view: np.ndarray) -> pa.Array:
        """``view`` (n rows of ``width`` values) as an Arrow list array: one list of ``width`` values per row."""
        values = self.values(view)
        offsets = self._offsets_of(view.size // self.n)
        return pa.Array.from_buffers(pa.list_(values.type), self.n, [None, offsets], children=[values])

    def _offsets_of(self, width: int) -> pa.Buffer:
        """List offsets of ``n`` rows of ``width`` values each."""
        offsets = self._offsets.get(width)
        if offsets is None:
            offsets = self._offsets[width] = _list_offsets(self.n, width)
        return offsets

    def records(self, columns: dict[str, np.ndarray], names: list[str]) -> pa.Array:
        """The fields ``names`` of ``columns`` as one Arrow list array, a list of one struct per row (a vector
        field as a fixed-size list): one column and one offsets buffer instead of one per field."""
        children = []
        for name in names:
            column = columns[name]
            values = self.values(column.reshape(-1))
            children.append(values if column.ndim == 1 else pa.FixedSizeListArray.from_arrays(values, column.shape[1]))
        records = pa.StructArray.from_arrays(children, names=names)
        return pa.Array.from_buffers(pa.list_(records.type), self.n, [None, self._offsets_of(1)], children=[records])


def _archived(dtype: np.dtype, skip=frozenset()) -> list[str]:
    """The fields of records of ``dtype`` an archive holds: all but padding and ``skip``."""
    return [name for name in dtype.names if not name.startswith("_") and name not in skip]


def _archive_columns(records: np.ndarray, extra: dict[str, Any] | None = None):
    """The fields of ``records`` as AnyValues columns: one list per row, p long for vectors.

    The lists are built as Arrow arrays from aligned copies of the fields gathered by
    :func:`.record_columns.gather` (Arrow rejects pointers into records; no per-row Python objects).
    """
    n = len(records)
    names = _archived(records.dtype)
    columns, _ = gather(records, names, {})
    arrays: dict[str, Any] = {}
    offsets_of: dict[int, Any] = {}
    for name in names:
        column = columns[name]
        width = column.shape[1] if column.ndim == 2 else 1
        if width not in offsets_of:
            offsets_of[width] = pa.array(np.arange(0, (n + 1) * width, width, dtype=np.int32))
        arrays[name] = pa.ListArray.from_arrays(offsets_of[width], pa.array(column.reshape(-1)))
    for name, value in (extra or {}).items():
        arrays[name] = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32)), pa.array(value))
    return rr.AnyValues.columns(**arrays)
