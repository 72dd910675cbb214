"""The bounded control loop: preallocated state, sample ring and event ring, driven block
by block through the compiled kernel.

The compiled block runs without the GIL and never waits for a consumer. Between blocks the
driver publishes the new samples to the consumer and drains the event ring. A consumer
either copies at once (:class:`Collector`) or hands the work to its own thread (the
telemetry writer); in both cases it reports how far it has consumed. What happens when the
consumer falls behind is ``telemetry.overflow``: with ``block`` (the default; a simulation
has no deadline) the driver waits between blocks until the next block fits in the ring, so
nothing is lost; with ``drop`` the kernel drops (and counts) samples it has no room for
instead of waiting. A consumer that fails can never make room: the driver then stops
waiting and the run finishes dropping (the failure is the consumer's to report).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import attrs
import numpy as np

from .config import Config
from .errors import ScenarioError
from .exo_window import ExoWindow
from .kernel.buffers import aligned_zeros, place
from .kernel.layout import build_params, build_plant, initial_state
from .kernel.loops import simulate_block
from .record_layout import EVENT_DTYPE, INPUT_DTYPE, RESET_KINDS, sample_dtype
from .rings import (
    EVENT_CONTROL_WORDS,
    EVENT_HEAD,
    INPUT_CONTROL_WORDS,
    RING_CONTROL_WORDS,
    RING_DROPPED,
    RING_HEAD,
    RING_TAIL,
    drain,
)
from .scenarios import Scenario


class SampleConsumer(Protocol):
    """What the loop hands its samples and events to."""

    def publish(self, ring: np.ndarray, start: int, end: int) -> None:
        """Samples with sequence numbers start..end-1 sit in ring[seq % len(ring)]."""

    def consumed(self) -> int:
        """Sequence number up to which ring slots may be reused."""

    def add_events(self, events: np.ndarray) -> None:
        """New event records (a copy the consumer may keep)."""

    # optional: ``wait_consumed(seq) -> bool`` blocks until consumed() >= seq, False if it never
    # will (the consumer failed); without it a blocking loop polls consumed()


def _wait_polling(consumer: SampleConsumer, seq: int) -> bool:
    while consumer.consumed() < seq:
        time.sleep(0.0005)
    return True


class EventKeeper:
    """What the synchronous consumers share: every event kept, consumption reported at once
    (a subclass sets ``_events = []`` and ``_consumed`` as it takes the samples)."""

    _consumed = 0

    def consumed(self) -> int:
        return self._consumed

    def add_events(self, events: np.ndarray) -> None:
        self._events.append(events)

    @property
    def events(self) -> np.ndarray:
        if not self._events:
            return np.zeros(0, EVENT_DTYPE)
        return np.concatenate(self._events)


class Collector(EventKeeper):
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


class SummaryCollector(EventKeeper):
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


@attrs.define
class RunStats:
    steps: int  # steps run (fewer than planned when stopped)
    samples_written: int
    samples_dropped: int
    events: int
    wall_seconds: float
    steps_planned: int | None = None  # None: as many as run
    stopped_by: int | None = None  # the signal number that stopped the run early, else None


class ControlLoop:
    """A monitored MRAC with its preallocated buffers, for one configuration."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.params = build_params(cfg)
        self.p = cfg.adaptation.dimension
        self.sample_dtype = sample_dtype(self.p)
        tel = cfg.telemetry
        # one fixed placement of the kernel's arrays in every process (kernel/buffers.py)
        self.ring = aligned_zeros(tel.ring_capacity, self.sample_dtype)
        self.events = aligned_zeros(tel.event_capacity, EVENT_DTYPE)
        self.params, self.state, self.scratch, self.ring_control, self.event_control = place(
            self.params,
            initial_state(cfg, self.params),
            np.zeros(1, self.sample_dtype),
            np.zeros(RING_CONTROL_WORDS, np.int64),
            np.zeros(EVENT_CONTROL_WORDS, np.int64),
        )
        # the input journal of dropped samples: one entry unless a recording StepController deepens it
        self.inputs = np.zeros(1, INPUT_DTYPE)
        self.input_control = np.zeros(INPUT_CONTROL_WORDS, np.int64)

    def reset(self) -> None:
        self.state[:] = initial_state(self.cfg, self.params)
        self.ring_control[:] = 0
        self.event_control[:] = 0
        self.input_control[:] = 0

    def _drain_events(self, consumer: SampleConsumer) -> None:
        events = drain(self.events, self.event_control)
        if len(events):
            consumer.add_events(events)

    def _publish(self, consumer: SampleConsumer, published: int) -> int:
        head = int(self.ring_control[RING_HEAD])
        if head > published:
            consumer.publish(self.ring, published, head)
        return head

    def run(
        self, scenario: Scenario, consumer: SampleConsumer, *, stop: Callable[[], int | None] | None = None
    ) -> RunStats:
        """Simulate ``scenario`` in closed loop, handing samples and events to ``consumer``.

        ``stop`` is asked between blocks; a signal number from it ends the run at that block boundary.
        """
        if scenario.dt != self.cfg.dt:
            raise ScenarioError(
                f"scenario {scenario.name!r} was built for dt = {scenario.dt!r} but the config has dt = {self.cfg.dt!r}"
            )
        pp, ps = place(*build_plant(self.cfg, scenario.actuator_tau, scenario.sensor_tau))
        block = self.cfg.telemetry.block_size
        blocking = self.cfg.telemetry.overflow == "block"
        wait = getattr(consumer, "wait_consumed", None) or (lambda seq: _wait_polling(consumer, seq))
        capacity = len(self.ring)
        n = scenario.steps
        k = 0
        stopped_by = None
        published = int(self.ring_control[RING_HEAD])
        window = ExoWindow(scenario, block)  # the whole inputs, or a streamed scenario's current rows
        start = time.perf_counter()
        try:
            while k < n:
                if stop is not None and (stopped_by := stop()) is not None:
                    break
                end = min(n, k + block)
                if blocking:  # room for the whole next block, or the kernel would drop
                    room_at = int(self.ring_control[RING_HEAD]) + (end - k) - capacity
                    if consumer.consumed() < room_at and not wait(room_at):
                        blocking = False
                self.ring_control[RING_TAIL] = consumer.consumed()
                k = simulate_block(
                    self.params,
                    self.state,
                    pp,
                    ps,
                    window.cover(k, end),
                    k,
                    end,
                    self.ring,
                    self.ring_control,
                    self.events,
                    self.event_control,
                    self.scratch,
                )
                published = self._publish(consumer, published)
                self._drain_events(consumer)
        finally:
            window.close()
        wall = time.perf_counter() - start
        return RunStats(
            steps=k,
            samples_written=int(self.ring_control[RING_HEAD]),
            samples_dropped=int(self.ring_control[RING_DROPPED]),
            events=int(self.event_control[EVENT_HEAD]),
            wall_seconds=wall,
            steps_planned=n,
            stopped_by=stopped_by,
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
