"""The telemetry writer: drains the loop's sample ring on its own thread, in blocks.

It is the loop's :class:`~mrac_telemetry.loop.SampleConsumer`. The loop thread only
stores the new ring head and appends event copies to a queue (no lock, nothing that can
wait); the writer thread turns both into sink calls and reports how far it has consumed.
When the sinks are slower than the loop, a loop with ``telemetry.overflow = block`` waits
for room (:meth:`TelemetryWriter.wait_consumed`); with ``drop`` the kernel finds the ring
full, drops samples, counts them and later writes a telemetry-gap event; a gap still open when the run ends
is closed here, so every dropped sample is accounted for in the log. Events are never
dropped: the kernel reserves room for them and this queue keeps every one.

A rig's input journal (the kernel inputs of the samples it dropped) is drained with the events
and written to the sinks that take it (the MCAP's ``/mrac/inputs``), so verify re-derives them.

Memory is bounded: the ring, one block per sink, and the window cutter's history. Keeping
every sample for the caller (``keep``) is optional.

A rig's externally driven step (:mod:`.rig`) has no driver between blocks: after
:meth:`TelemetryWriter.follow` the writer thread itself reads the kernel's ring heads every
``poll`` to ``latency`` seconds (about when a batch waits, at the rate it sees), drains the event
ring, and releases ring slots by moving the ring's tail.
The step never waits for it (a full ring drops and counts, as above). The sample encoders
(compiled, ``nogil``) and zstd run without the GIL; between sink calls the thread gives the
GIL back at once (``sleep(0)``); inside a sink call's own Python code (the Rerun sink's
column building, about every 16,384 samples) the caller may still wait for it up to the
interpreter's switch interval (``sys.getswitchinterval()``, 5 ms by default).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from ..config import Config
from ..errors import TelemetryError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE, R_TELEMETRY, sample_dtype
from ..rings import (
    EVENT_HEAD,
    EVENT_TAIL,
    INPUT_HEAD,
    INPUT_LOST,
    INPUT_TAIL,
    RING_DROPPED,
    RING_GAP_COUNT,
    RING_GAP_START,
    RING_HEAD,
    RING_TAIL,
    drain,
)
from .events import TypedEvent, WindowCutter, typed_event, window_lengths
from .sink import RunInfo, RunSummary, Sink


class TelemetryWriter:
    """Consumes the ring on a background thread and feeds every sink."""

    def __init__(
        self, cfg: Config, sinks: Sequence[Sink], *, keep: int = 0, window_kinds: frozenset[int] | None = None
    ):
        """``window_kinds``: the event kinds whose pre/post windows are cut and written (None: every event's);
        the run record must say so (``window_kinds``, :func:`.log_checks.window_kinds`) for the readers."""
        self.cfg = cfg
        self.window_kinds = window_kinds
        self.sinks = list(sinks)
        self.block = cfg.telemetry.block_size
        dtype = sample_dtype(cfg.adaptation.dimension)
        pre, post = window_lengths(cfg)
        self._cutter = WindowCutter(dtype, pre, post, self.block)
        self._kept = np.zeros(keep, dtype) if keep else None
        self._n_kept = 0
        self._ring: np.ndarray | None = None
        self._published = 0  # written by the loop thread only
        self._consumed = 0  # written by the writer thread only
        self._queue: deque[tuple[int, np.ndarray]] = deque()  # (ring head when drained, events)
        self._wake = threading.Event()
        self._progress = threading.Condition()  # notified whenever _consumed moves or the thread ends
        self._closing = False
        self._error: BaseException | None = None
        self._records: list[np.ndarray] = []
        self._pending: dict[int, TypedEvent] = {}
        self._thread = threading.Thread(target=self._run, name="mrac-telemetry-writer", daemon=True)
        self._opened = threading.Event()  # the thread starts its work once the sinks are open
        self._live: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._poll = 0.05
        self._batch = 1  # live mode: samples worth a round of sink calls ...
        self._latency = 0.0  # ... or seconds since the last round
        self._last_round = 0.0
        self._rate_mark = (0.0, 0)  # live mode: (monotonic time, ring head) at the last wake
        self._stall = None
        self.events_lost = 0  # live mode: events overwritten in the kernel's ring before the writer took them
        self.stalled_seconds = 0.0  # live mode: how long the stall hook held the thread
        self._journal = None  # live mode: the kernel's input journal (inputs, control)
        self._journal_queue: deque[tuple[np.ndarray, int]] = deque()  # (inputs taken, lost so far)
        self.inputs_journalled = 0  # live mode: inputs of dropped samples written to the sinks
        self.inputs_lost = 0  # live mode: inputs the full journal had no room for

    # ---------------------------------------------------------------- live mode (a rig)

    def follow(
        self,
        ring,
        ring_control,
        events,
        event_control,
        *,
        poll: float = 0.005,
        batch: int = 256,
        latency: float = 0.25,
        stall=None,
        inputs=None,
        input_control=None,
    ) -> None:
        """Take samples and events from the kernel's rings on the writer thread (before :meth:`open`).

        ``stall`` (test hook, :class:`.rig.WriterStall` or None): the thread sleeps ``stall.seconds`` once,
        in its sink path, when it first takes a block holding step ``stall.at_step`` or later, as a
        stalled disk would hold it. The sinks are fed once ``batch`` samples wait or ``latency``
        seconds have passed: fewer, larger sink calls cost the caller's loop less GIL time.
        ``inputs``/``input_control``: the kernel's input journal of dropped samples; what it holds goes to
        every sink that takes it (``write_inputs(block, lost)``, ``lost``: inputs the full journal dropped).
        """
        self._live = (ring, ring_control, events, event_control)
        self._journal = None if inputs is None else (inputs, input_control)
        self._ring = ring
        self._poll = poll
        self._batch = batch
        self._latency = latency
        self._stall = stall

    def start(self) -> None:
        """Start the thread (it waits for :meth:`open`), so its id is known before the sinks open."""
        if not self._thread.is_alive():
            self._thread.start()

    @property
    def native_id(self) -> int | None:
        return self._thread.native_id

    def _take_live(self) -> None:
        """The kernel's new samples and events (under the GIL the step is atomic, so they agree)."""
        ring, rctl, events, ectl = self._live
        backlog = int(ectl[EVENT_HEAD]) - int(ectl[EVENT_TAIL])
        if backlog > len(events):  # overwritten before this thread came: counted, the rest kept
            self.events_lost += backlog - len(events)
            ectl[EVENT_TAIL] = int(ectl[EVENT_HEAD]) - len(events)
        taken = drain(events, ectl) if backlog else None
        if self._journal is not None:
            inputs, ictl = self._journal
            if ictl[INPUT_HEAD] > ictl[INPUT_TAIL] or ictl[INPUT_LOST] > self.inputs_lost:
                self.inputs_lost = int(ictl[INPUT_LOST])
                self._journal_queue.append((drain(inputs, ictl), self.inputs_lost))
        self._published = int(rctl[RING_HEAD])
        if taken is not None and len(taken):
            # handled once the samples before the first event's step are in: its windows are cut from
            # the stream as it passes (a take after a long stall holds events of many blocks ago)
            at = int(taken["step"][0]) - int(rctl[RING_DROPPED])  # its sample's sequence number, or less
            self._queue.append((min(self._published, max(self._consumed, at)), taken))

    # ---------------------------------------------------------------- lifecycle

    def open(self, info: RunInfo) -> None:
        opened = []
        try:
            for sink in self.sinks:
                sink.open(info)
                opened.append(sink)
        except BaseException:
            for sink in opened:
                _abort(sink)
            self._closing = True
            self._opened.set()
            raise
        self._opened.set()
        self.start()

    def finish(
        self,
        samples_written: int,
        samples_dropped: int,
        ring_control: np.ndarray,
        mode: int,
        wall_seconds: float | None,
        *,
        interrupted: dict | None = None,
        rig=None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """After the loop: close an open gap, drain, cut the last windows, close the sinks.

        ``interrupted`` (see :class:`~.sink.RunSummary`) says the loop stopped early on a signal;
        ``rig`` (a callable, asked once the thread has ended) gives a rig recording's closing facts.

        Returns (samples kept for the caller, every event record of the run).
        """
        if self._live is not None:  # the thread takes what is left, then the open gap closes after it
            self._closing = True
            self._wake.set()
            self._thread.join()
            if self._error is None:
                self._take_live()
        if ring_control[RING_GAP_COUNT] > 0:  # the run ended while samples were being dropped
            gap = np.zeros(1, EVENT_DTYPE)
            gap["step"] = ring_control[RING_GAP_START]
            gap["t"] = ring_control[RING_GAP_START] * self.cfg.dt
            gap["kind"] = EV_TELEMETRY_GAP
            gap["strategy"] = -1
            gap["reason"] = R_TELEMETRY
            gap["mode_before"] = gap["mode_after"] = mode
            gap["count"] = ring_control[RING_GAP_COUNT]
            self._queue.append((self._published, gap))
        self._closing = True
        self._wake.set()
        self._thread.join()
        if self._live is not None and self._error is None:
            try:
                self._drain()
                self._write_journal()
            except BaseException as exc:  # reported below, as a failure on the thread would be
                self._error = exc
        if self._error is not None:
            self.abort()
            raise TelemetryError(f"telemetry writer failed: {self._error}") from self._error
        for index, window in self._cutter.close():
            self._emit_window(index, window)
        events = np.concatenate(self._records) if self._records else np.zeros(0, EVENT_DTYPE)
        gaps = int((events["kind"] == EV_TELEMETRY_GAP).sum())
        summary = RunSummary(
            samples_written,
            samples_dropped,
            len(events),
            gaps,
            wall_seconds,
            interrupted,
            None if rig is None else rig(),
        )
        for sink in self.sinks:
            sink.close(summary)
        kept = self._kept[: self._n_kept] if self._kept is not None else self._cutter.recent()
        return kept, events

    def abort(self) -> None:
        """Stop the thread and close every sink without a summary."""
        self._closing = True
        self._opened.set()
        self._wake.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join()
        for sink in self.sinks:
            _abort(sink)

    # ---------------------------------------------------------------- SampleConsumer (loop thread)

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        self._ring = ring
        self._published = end
        self._wake.set()

    def consumed(self) -> int:
        return self._consumed

    def wait_consumed(self, seq: int) -> bool:
        """Block until the sinks have taken every sample before ``seq``; False if they never will (failed)."""
        with self._progress:
            while self._consumed < seq:
                if self._error is not None or not self._thread.is_alive():
                    return self._consumed >= seq
                self._progress.wait(0.05)  # bounded: a signal handler in the loop thread gets its turn
        return True

    @property
    def samples_published(self) -> int:
        """Sequence number up to which the loop has handed samples over."""
        return self._published

    def add_events(self, events: np.ndarray) -> None:
        self._queue.append((self._published, events))
        self._wake.set()

    # ---------------------------------------------------------------- writer thread

    def _run(self) -> None:
        try:
            self._opened.wait()
            while True:
                self._wake.wait(self._poll if self._live is None else self._live_sleep())
                self._wake.clear()
                if self._live is not None:
                    self._take_live()
                    if not self._round_due():
                        continue
                self._drain()
                self._write_journal()
                if self._closing and self._consumed >= self._published and not self._queue:
                    return
        except BaseException as exc:  # reported by finish(); the loop keeps running and drops
            self._error = exc
        finally:
            with self._progress:
                self._progress.notify_all()

    def _drain(self) -> None:
        while True:
            limit = self._published
            if self._queue:
                limit = min(limit, self._queue[0][0])  # samples up to the events' block first
            if self._consumed < limit:
                self._consume(limit)
            elif self._queue and self._consumed >= self._queue[0][0]:
                self._handle_events(self._queue.popleft()[1])
            else:
                return

    def _consume(self, limit: int) -> None:
        ring = self._ring
        mask = len(ring) - 1
        while self._consumed < limit:
            seq = self._consumed
            slot = seq & mask
            take = min(limit - seq, len(ring) - slot, self.block)
            block = ring[slot : slot + take]  # slots stay ours until _consumed moves past them
            if self._stall is not None and block["step"][-1] >= self._stall.at_step:
                self._stall_once()
            for sink in self.sinks:
                sink.write_samples(block)
                self._yield_gil()
            if self._kept is not None:
                n = min(take, len(self._kept) - self._n_kept)
                self._kept[self._n_kept : self._n_kept + n] = block[:n]
                self._n_kept += n
            for index, window in self._cutter.add_samples(block):
                self._emit_window(index, window)
            self._consumed = seq + take
            if self._live is not None:
                self._live[1][RING_TAIL] = self._consumed  # the kernel may reuse these slots now
            with self._progress:
                self._progress.notify_all()

    def _write_journal(self) -> None:
        while self._journal_queue:
            inputs, lost = self._journal_queue.popleft()
            for sink in self.sinks:
                write = getattr(sink, "write_inputs", None)
                if write is not None:
                    write(inputs, lost)
            self.inputs_journalled += len(inputs)

    def _round_due(self) -> bool:
        now = time.monotonic()
        waiting = self._published - self._consumed
        if (
            self._closing
            or waiting >= self._batch
            or (waiting or self._queue)
            and now - self._last_round >= self._latency
        ):
            self._last_round = now
            return True
        return False

    def _live_sleep(self) -> float:
        """Live mode: seconds until about a batch of samples waits (at the rate seen since the last wake),
        within [poll, latency], and no longer than it takes to fill a quarter of the event ring.

        Every wake takes the GIL: from a caller's loop that is running, a turn costs it the writer's
        Python time plus two thread switches. Polling every ``poll`` (5 ms) took 200 turns a second
        from a 1 kHz rig for a round every quarter of a second."""
        now = time.monotonic()
        then, seen = self._rate_mark
        self._rate_mark = (now, self._published)
        rate = (self._published - seen) / (now - then) if now > then else 0.0
        if rate <= 0.0:
            return min(self._latency, 10 * self._poll)
        room = min(self._batch - (self._published - self._consumed), len(self._live[2]) // 4)
        return min(self._latency, max(self._poll, room / rate))

    def _stall_once(self) -> None:
        stall, self._stall = self._stall, None
        start = time.monotonic()
        time.sleep(stall.seconds)
        self.stalled_seconds = time.monotonic() - start

    def _yield_gil(self) -> None:
        """Live mode: let a caller waiting for the GIL in (sleep(0) releases it; a switch interval is 5 ms)."""
        if self._live is not None:
            time.sleep(0)

    def _handle_events(self, records: np.ndarray) -> None:
        for record in records:
            event = typed_event(len(self._records), record, self.cfg)
            self._records.append(event.record)
            for sink in self.sinks:
                sink.write_event(event)
            if self.window_kinds is not None and event.kind not in self.window_kinds:
                continue
            self._pending[event.index] = event
            for index, window in self._cutter.add_event(event.index, event.step):
                self._emit_window(index, window)

    def _emit_window(self, index: int, window) -> None:
        event = self._pending.pop(index)
        for sink in self.sinks:
            sink.write_window(event, window)


def _abort(sink) -> None:
    abort = getattr(sink, "abort", None)
    if abort is not None:
        try:
            abort()
        except Exception:  # already failing; the first error is the one reported
            pass
