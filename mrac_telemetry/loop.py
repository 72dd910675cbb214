"""The bounded control loop: preallocated state, sample ring and event ring, driven block
by block through the compiled kernel.

The compiled block runs without the GIL and never waits for a consumer. Between blocks the
driver publishes the new samples to the consumer and drains the event ring. A consumer
either copies at once (:class:`Collector`) or hands the work to its own thread (the
telemetry writer); in both cases it reports how far it has consumed, and the kernel drops
(and counts) samples it has no room for instead of waiting.
"""

from __future__ import annotations

import time
from typing import Protocol

import attrs
import numpy as np

from .config import Config
from .kernel.layout import build_params, build_plant, initial_state
from .kernel.loops import external_step, simulate_block
from .errors import ScenarioError
from .exo_window import ExoWindow
from .record_layout import EVENT_DTYPE, RESET_KINDS, sample_dtype
from .rings import EVENT_CONTROL_WORDS, EVENT_HEAD, RING_CONTROL_WORDS, RING_DROPPED, RING_HEAD, RING_TAIL, drain
from .scenarios import Scenario


class SampleConsumer(Protocol):
    """What the loop hands its samples and events to."""

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        """Samples with sequence numbers start..end-1 sit in ring[seq % len(ring)]."""

    def consumed(self) -> int:
        """Sequence number up to which ring slots may be reused."""

    def add_events(self, events: np.ndarray) -> None:
        """New event records (a copy the consumer may keep)."""


class Collector:
    """Synchronous consumer that keeps every sample and event in memory."""

    def __init__(self, steps: int, dtype: np.dtype):
        self.samples = np.zeros(steps, dtype)
        self._events: list[np.ndarray] = []
        self._n = 0
        self._consumed = 0

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        cap = len(ring)
        for lo in range(start, end, cap):
            hi = min(end, lo + cap)
            a, b = lo % cap, (hi - 1) % cap + 1
            self.samples[self._n : self._n + (hi - lo)] = ring[a:b]
            self._n += hi - lo
        self._consumed = end

    def consumed(self) -> int:
        return self._consumed

    def add_events(self, events: np.ndarray) -> None:
        self._events.append(events)

    @property
    def events(self) -> np.ndarray:
        if not self._events:
            return np.zeros(0, EVENT_DTYPE)
        return np.concatenate(self._events)


class SummaryCollector:
    """Synchronous consumer for long runs: keeps every event and only the most recent sample."""

    def __init__(self, dtype: np.dtype):
        self.samples = np.zeros(0, dtype)
        self._last = np.zeros(1, dtype)
        self._events: list[np.ndarray] = []
        self._consumed = 0

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        self._last[0] = ring[(end - 1) % len(ring)]
        self.samples = self._last
        self._consumed = end

    def consumed(self) -> int:
        return self._consumed

    def add_events(self, events: np.ndarray) -> None:
        self._events.append(events)

    @property
    def events(self) -> np.ndarray:
        if not self._events:
            return np.zeros(0, EVENT_DTYPE)
        return np.concatenate(self._events)


@attrs.define
class RunStats:
    steps: int
    samples_written: int
    samples_dropped: int
    events: int
    wall_seconds: float


class ControlLoop:
    """A monitored MRAC with its preallocated buffers, for one configuration."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.params = build_params(cfg)
        self.p = cfg.adaptation.dimension
        self.sample_dtype = sample_dtype(self.p)
        tel = cfg.telemetry
        self.ring = np.zeros(tel.ring_capacity, self.sample_dtype)
        self.ring_control = np.zeros(RING_CONTROL_WORDS, np.int64)
        self.events = np.zeros(tel.event_capacity, EVENT_DTYPE)
        self.event_control = np.zeros(EVENT_CONTROL_WORDS, np.int64)
        self.scratch = np.zeros(1, self.sample_dtype)
        self.state = initial_state(cfg, self.params)

    def reset(self) -> None:
        self.state = initial_state(self.cfg, self.params)
        self.ring_control[:] = 0
        self.event_control[:] = 0

    def _drain_events(self, consumer: SampleConsumer) -> None:
        events = drain(self.events, self.event_control)
        if len(events):
            consumer.add_events(events)

    def _publish(self, consumer: SampleConsumer, published: int) -> int:
        head = int(self.ring_control[RING_HEAD])
        if head > published:
            consumer.publish(self.ring, published, head)
        return head

    def run(self, scenario: Scenario, consumer: SampleConsumer) -> RunStats:
        """Simulate ``scenario`` in closed loop, handing samples and events to ``consumer``."""
        if scenario.dt != self.cfg.dt:
            raise ScenarioError(
                f"scenario {scenario.name!r} was built for dt = {scenario.dt!r} but the config has dt = {self.cfg.dt!r}"
            )
        pp, ps = build_plant(self.cfg, scenario.actuator_tau, scenario.sensor_tau)
        block = self.cfg.telemetry.block_size
        n = scenario.steps
        k = 0
        published = int(self.ring_control[RING_HEAD])
        window = ExoWindow(scenario, block)  # the whole inputs, or a streamed scenario's current rows
        start = time.perf_counter()
        try:
            while k < n:
                self.ring_control[RING_TAIL] = consumer.consumed()
                end = min(n, k + block)
                k = simulate_block(
                    self.params, self.state, pp, ps, window.cover(k, end), k, end,
                    self.ring, self.ring_control, self.events, self.event_control, self.scratch,
                )
                published = self._publish(consumer, published)
                self._drain_events(consumer)
        finally:
            window.close()
        wall = time.perf_counter() - start
        return RunStats(
            steps=n,
            samples_written=int(self.ring_control[RING_HEAD]),
            samples_dropped=int(self.ring_control[RING_DROPPED]),
            events=int(self.event_control[EVENT_HEAD]),
            wall_seconds=wall,
        )

    # ------------------------------------------------------------- externally driven step

    def step(self, y: float, r: float, elapsed: float = 0.0) -> float:
        """One externally driven step (see :class:`mrac_telemetry.step_api.StepController`)."""
        return external_step(
            self.params, self.state, y, r, elapsed, self.ring, self.ring_control,
            self.events, self.event_control, self.scratch,
        )


@attrs.define
class RunResult:
    config: Config
    scenario: Scenario
    samples: np.ndarray
    events: np.ndarray
    stats: RunStats

    @property
    def reset_events(self) -> np.ndarray:
        """The parameter actions (soft/hard/covariance reset, freeze) among the events."""
        return self.events[np.isin(self.events["kind"], list(RESET_KINDS))]

    @property
    def final_theta(self) -> np.ndarray:
        return self.samples["theta"][-1].copy()


def simulate(cfg: Config, scenario: Scenario, *, keep_samples: bool = True) -> RunResult:
    """Run ``scenario`` under ``cfg`` and keep every event and every sample in memory.

    Without ``keep_samples`` memory stays bounded: ``result.samples`` holds the last sample only.
    """
    loop = ControlLoop(cfg)
    collector = Collector(scenario.steps, loop.sample_dtype) if keep_samples else SummaryCollector(loop.sample_dtype)
    stats = loop.run(scenario, collector)
    return RunResult(cfg, scenario, collector.samples, collector.events, stats)
