"""The telemetry writer: drains the loop's sample ring on its own thread, in blocks.

It is the loop's :class:`~mrac_telemetry.loop.SampleConsumer`. The loop thread only
stores the new ring head and appends event copies to a queue (no lock, nothing that can
wait); the writer thread turns both into sink calls and reports how far it has consumed.
When the sinks are slower than the loop, a loop with ``telemetry.overflow = block`` waits
for room (:meth:`TelemetryWriter.wait_consumed`); with ``drop`` the kernel finds the ring
full, drops samples, counts them and later writes a telemetry-gap event; a gap still open when the run ends
is closed here, so every dropped sample is accounted for in the log. Events are never
dropped: the kernel reserves room for them and this queue keeps every one.

Memory is bounded: the ring, one block per sink, and the window cutter's history. Keeping
every sample for the caller (``keep``) is optional.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence

import numpy as np

from ..config import Config
from ..errors import TelemetryError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE, R_TELEMETRY, sample_dtype
from ..rings import RING_GAP_COUNT, RING_GAP_START
from .events import TypedEvent, WindowCutter, typed_event, window_lengths
from .sink import RunInfo, RunSummary, Sink


class TelemetryWriter:
    """Consumes the ring on a background thread and feeds every sink."""

    def __init__(self, cfg: Config, sinks: Sequence[Sink], *, keep: int = 0):
        self.cfg = cfg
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
            raise
        self._thread.start()

    def finish(
        self,
        samples_written: int,
        samples_dropped: int,
        ring_control: np.ndarray,
        mode: int,
        wall_seconds: float | None,
        *,
        interrupted: dict | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """After the loop: close an open gap, drain, cut the last windows, close the sinks.

        ``interrupted`` (see :class:`~.sink.RunSummary`) says the loop stopped early on a signal.

        Returns (samples kept for the caller, every event record of the run).
        """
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
        if self._error is not None:
            self.abort()
            raise TelemetryError(f"telemetry writer failed: {self._error}") from self._error
        for index, window in self._cutter.close():
            self._emit_window(index, window)
        events = np.concatenate(self._records) if self._records else np.zeros(0, EVENT_DTYPE)
        gaps = int((events["kind"] == EV_TELEMETRY_GAP).sum())
        summary = RunSummary(samples_written, samples_dropped, len(events), gaps, wall_seconds, interrupted)
        for sink in self.sinks:
            sink.close(summary)
        kept = self._kept[: self._n_kept] if self._kept is not None else self._cutter.recent()
        return kept, events

    def abort(self) -> None:
        """Stop the thread and close every sink without a summary."""
        self._closing = True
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
            while True:
                self._wake.wait(0.05)
                self._wake.clear()
                self._drain()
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
            for sink in self.sinks:
                sink.write_samples(block)
            if self._kept is not None:
                n = min(take, len(self._kept) - self._n_kept)
                self._kept[self._n_kept : self._n_kept + n] = block[:n]
                self._n_kept += n
            for index, window in self._cutter.add_samples(block):
                self._emit_window(index, window)
            self._consumed = seq + take
            with self._progress:
                self._progress.notify_all()

    def _handle_events(self, records: np.ndarray) -> None:
        for record in records:
            event = typed_event(len(self._records), record, self.cfg)
            self._records.append(event.record)
            for sink in self.sinks:
                sink.write_event(event)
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
