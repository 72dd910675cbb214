"""Externally driven step: for a loop whose plant I/O lives outside the kernel (a test rig).

    ctl = StepController(builtin("recommended"))
    u = ctl.step(y_measured, r, elapsed=last_cycle_seconds)
    samples, events = ctl.drain()   # from a low-priority thread or between cycles

or, recording the rig run as a log that ``replay verify``, ``resimulate`` and ``audit`` take:

    with StepController(cfg, record_to="runs/rig") as ctl:   # runs/rig/run.mcap and run.rrd
        while running:
            u = ctl.step(y, r, elapsed)
    print(ctl.summary.text())     # samples written, dropped, gaps (close() returns it too)

Each call runs :func:`mrac_telemetry.kernel.loops.external_step` (the same controller step
as the simulation and replay) on preallocated state, called through its compiled entry point
with the buffers bound once (no Python-side type dispatch, no NRT allocation, the GIL held:
see :data:`~.kernel._jit.python_entry_jit`); the entry point is cached like the rest of the kernel. ``elapsed`` is the caller's
own measurement of its previous cycle; more than ``monitor.overrun_budget * dt`` flags a
timing overrun for the sample; both are recorded in the sample (``elapsed``, ``overrun``).

With ``record_to`` the same step is recorded by :class:`~.telemetry.rig.RigRecorder`: the
writer thread (lowered in priority where the OS allows) takes the kernel's rings itself, so
``step`` costs what it costs without recording and never waits; a full ring drops and counts
samples in telemetry-gap records. The writer then owns the rings: :meth:`StepController.drain`
refuses.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numba
import numpy as np

from .config import Config
from .errors import ConfigError, TelemetryError
from .kernel.buffers import aligned_zeros
from .kernel.loops import external_step
from .loop import ControlLoop
from .record_layout import INPUT_DTYPE
from .rings import INPUT_JOURNAL_CAPACITY, RING_DROPPED, drain


def _journal_capacity(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1 or value & (value - 1):
        raise ConfigError(f"input_journal must be a power of two >= 1 (entries of 32 bytes; got {value!r})")
    return value


class StepController:
    """The monitored MRAC as a callable step with preallocated state and rings.

    ``record_to``: a run folder to record into (``run.mcap``, and ``run.rrd`` unless ``rrd`` is
    False), written as ``.partial`` files and renamed by :meth:`close`; a folder holding an
    earlier run is refused unless ``force``. ``labels``: ground truth the caller knows (e.g. the
    interval of a fault it injects), recorded for the audit's verdicts. ``stall_writer`` (test
    hook): seconds the writer thread sleeps once, at its first block, as a stalled disk would
    hold it, or a :class:`~.telemetry.rig.WriterStall` (seconds, at_step) to place it later.
    ``input_journal`` (recording only): entries (a power of two, 32 bytes each; default 2^20 = 32 MiB)
    of the journal that keeps the kernel inputs of every step whose sample the ring dropped, so that
    ``replay verify`` re-derives the lost samples; inputs beyond it are counted lost.
    """

    def __init__(
        self,
        cfg: Config,
        record_to: str | Path | None = None,
        *,
        rrd: bool = True,
        stall_writer=0.0,
        force: bool = False,
        name: str = "rig",
        labels=(),
        input_journal: int = INPUT_JOURNAL_CAPACITY,
    ):
        self.cfg = cfg
        self._recorder = None
        self.summary = None
        self._loop = ControlLoop(cfg)
        loop = self._loop
        if record_to is not None:  # 32 bytes per entry: the default 2^20 costs 32 MiB, resident
            loop.inputs = aligned_zeros(_journal_capacity(input_journal), INPUT_DTYPE)
        # every ring written once here so that its pages are mapped now (numpy asks for transparent huge
        # pages: the step's first pass through a fresh sample ring took a fault, 2 MiB zeroed, every ~6,300
        # steps, and one every 128 steps of a stalled writer's journal), not inside the caller's deadline:
        # the bench's recording loop measured 525 ns of CPU per call over a fresh ring, 352 over a written one
        for ring in (loop.ring, loop.events, loop.inputs):
            ring.view(np.uint8)[:] = 0
        buffers = (
            loop.params,
            loop.state,
            loop.ring,
            loop.ring_control,
            loop.events,
            loop.event_control,
            loop.scratch,
            loop.inputs,
            loop.input_control,
        )
        from . import compile_notice

        compile_notice.enable()  # the first StepController of an install compiles the step
        external_step(*buffers, 0.0, 0.0, 0.0)  # compile or load, then start over from the initial state
        signature = tuple(numba.typeof(b) for b in buffers) + (numba.float64,) * 3
        self._step = partial(external_step.overloads[signature].entry_point, *buffers)
        self.reset()
        if record_to is not None:
            from .telemetry.rig import RigRecorder, writer_stall

            self._recorder = RigRecorder(
                loop, record_to, rrd=rrd, stall=writer_stall(stall_writer), force=force, name=name, labels=labels
            )
            self._recorder.open()

    def reset(self) -> None:
        """Back to the initial controller state; rings emptied (not while recording: the log would restart)."""
        from .kernel.layout import initial_state

        if self._recorder is not None:
            raise TelemetryError("reset() while recording would restart the log's steps: close() and start anew")
        self._loop.state[:] = initial_state(self.cfg, self._loop.params)
        self._loop.ring_control[:] = 0
        self._loop.event_control[:] = 0
        self._loop.input_control[:] = 0

    def step(self, y: float, r: float, elapsed: float = 0.0) -> float:
        """Advance one sample with measurement ``y`` and reference ``r``; return the applied u."""
        return self._step(y, r, elapsed)

    @property
    def steps(self) -> int:
        return int(self._loop.state[0]["k"])

    @property
    def dropped(self) -> int:
        """Samples the ring had no room for (written into the event stream as gaps)."""
        return int(self._loop.ring_control[RING_DROPPED])

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples and events recorded since the last drain."""
        if self._recorder is not None:
            raise TelemetryError(
                f"drain(): this StepController records to {self._recorder.out_dir}; its writer thread owns the "
                "rings (read the log after close(), or make a StepController without record_to)"
            )
        loop = self._loop
        return drain(loop.ring, loop.ring_control), drain(loop.events, loop.event_control)

    @property
    def recording(self) -> bool:
        """True while a ``record_to`` recording is open."""
        return self._recorder is not None and self._recorder.is_open

    def close(self, ended_by: BaseException | None = None):
        """Finish the recording: both files closed (summary, footer) and renamed; returns the
        :class:`~.telemetry.rig.RigSummary` (samples written, dropped, gaps). ``ended_by``: the
        exception that ended the loop (stated in the log). Without ``record_to``, or closed, None."""
        if self._recorder is None or not self._recorder.is_open:
            return self.summary
        self.summary = self._recorder.close(ended_by)
        return self.summary

    def __enter__(self) -> StepController:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        self.close(exc)
