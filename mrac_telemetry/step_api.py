"""Externally driven step: for a loop whose plant I/O lives outside the kernel (a test rig).

    ctl = StepController(builtin("recommended"))
    u = ctl.step(y_measured, r, elapsed=last_cycle_seconds)
    samples, events = ctl.drain()   # from a low-priority thread or between cycles

Each call runs :func:`mrac_telemetry.kernel.loops.external_step` (the same controller step
as the simulation and replay) on preallocated state. The controller state and rings are
held by a compiled ``jitclass`` whose method is called through its compiled entry point:
no Python-side type dispatch and no NRT allocation per call. ``elapsed`` is the caller's
own measurement of its previous cycle; more than ``monitor.overrun_budget * dt`` flags a
timing overrun for the sample.
"""

from __future__ import annotations

from functools import cache

import numba
import numpy as np
from numba.experimental import jitclass

from .config import Config
from .kernel.layout import PARAM_DTYPE, STATE_DTYPE
from .kernel.loops import external_step
from .loop import ControlLoop
from .record_layout import EVENT_DTYPE
from .rings import RING_DROPPED, drain


@cache
def _step_class(sample_dtype: np.dtype):
    spec = [
        ("params", numba.from_dtype(PARAM_DTYPE)[::1]),
        ("state", numba.from_dtype(STATE_DTYPE)[::1]),
        ("ring", numba.from_dtype(sample_dtype)[::1]),
        ("ring_control", numba.int64[::1]),
        ("events", numba.from_dtype(EVENT_DTYPE)[::1]),
        ("event_control", numba.int64[::1]),
        ("scratch", numba.from_dtype(sample_dtype)[::1]),
    ]

    @jitclass(spec)
    class StepKernel:
        def __init__(self, params, state, ring, ring_control, events, event_control, scratch):
            self.params = params
            self.state = state
            self.ring = ring
            self.ring_control = ring_control
            self.events = events
            self.event_control = event_control
            self.scratch = scratch

        def step(self, y, r, elapsed):
            return external_step(
                self.params,
                self.state,
                y,
                r,
                elapsed,
                self.ring,
                self.ring_control,
                self.events,
                self.event_control,
                self.scratch,
            )

    return StepKernel


class StepController:
    """The monitored MRAC as a callable step with preallocated state and rings."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self._loop = ControlLoop(cfg)
        loop = self._loop
        klass = _step_class(loop.sample_dtype)
        self._kernel = klass(
            loop.params,
            loop.state,
            loop.ring,
            loop.ring_control,
            loop.events,
            loop.event_control,
            loop.scratch,
        )
        method = klass.class_type.jit_methods["step"]
        from . import compile_notice

        compile_notice.enable()  # the first StepController of an install compiles for ~15 s
        self._kernel.step(0.0, 0.0, 0.0)  # compile, then start over from the initial state
        self._entry = method.overloads[method.signatures[0]].entry_point
        self.reset()

    def reset(self) -> None:
        """Back to the initial controller state; rings emptied."""
        from .kernel.layout import initial_state

        self._loop.state[:] = initial_state(self.cfg, self._loop.params)
        self._loop.ring_control[:] = 0
        self._loop.event_control[:] = 0

    def step(self, y: float, r: float, elapsed: float = 0.0) -> float:
        """Advance one sample with measurement ``y`` and reference ``r``; return the applied u."""
        return self._entry(self._kernel, y, r, elapsed)

    @property
    def steps(self) -> int:
        return int(self._loop.state[0]["k"])

    @property
    def dropped(self) -> int:
        """Samples the ring had no room for (written into the event stream as gaps)."""
        return int(self._loop.ring_control[RING_DROPPED])

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples and events recorded since the last drain."""
        loop = self._loop
        return drain(loop.ring, loop.ring_control), drain(loop.events, loop.event_control)
