"""SIGINT and SIGTERM during a recorded run: ask the loop to stop at its next block, so the files close.

Without this, Ctrl-C raises KeyboardInterrupt wherever the main thread is, and the files are
left without summary or footer. :class:`StopSignals` turns the first SIGINT or SIGTERM into a
request the loop reads between blocks (see ``ControlLoop.run(stop=...)``); the run then
finishes its files and the caller reports the interruption. A second signal while the files
are being closed raises KeyboardInterrupt as usual (the impatient keep their way out).
"""

from __future__ import annotations

import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """Context manager: while inside, SIGINT/SIGTERM set :attr:`received` instead of raising."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, object] = {}

    def __call__(self) -> int | None:
        """The signal received so far, or None (the loop's ``stop`` callable)."""
        return self.received

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():  # handlers can be set there only
            for signum in SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name
