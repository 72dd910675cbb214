"""Overload with telemetry.overflow = drop: a stalled sink never stalls the loop; drops counted, logged; events kept."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from telemetry.telemetry_support import same_bytes

from mrac_telemetry.config import builtin
from mrac_telemetry.loop import ControlLoop, simulate
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, RESET_KINDS
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.mcap_sink import McapSink
from mrac_telemetry.telemetry.sink import RunInfo
from mrac_telemetry.telemetry.writer import TelemetryWriter

RING = 1024
BLOCK = 64
GUARD = 60.0  # seconds: only so that a loop that did wait fails instead of hanging


class StalledSink:
    """A sink whose first write blocks until ``release()`` is true (a disk that stops)."""

    def __init__(self, release=lambda: False):
        self.release = release
        self.returned = threading.Event()
        self.timed_out = False

    def open(self, info):
        pass

    def write_samples(self, samples):
        if not self.returned.is_set():
            deadline = time.monotonic() + GUARD
            while not self.release():
                if time.monotonic() > deadline:
                    self.timed_out = True
                    break
                time.sleep(0.001)
            self.returned.set()

    def write_event(self, event):
        pass

    def write_window(self, event, window):
        pass

    def close(self, summary):
        pass


@pytest.fixture(scope="module")
def small_ring():
    cfg = builtin("recommended").with_overrides(
        {"telemetry.ring_capacity": RING, "telemetry.block_size": BLOCK, "telemetry.overflow": "drop"}
    )  # the policy of a loop with a deadline (a rig); simulated runs block by default
    scenario = make_scenario("bias", cfg)
    return cfg, scenario, simulate(cfg, scenario)


class SlackLoop:
    """Between the loop and the writer: after ``after`` blocks the loop idles once, until the
    stalled sink is back and the writer has caught up.

    A real-time loop has slack between its steps; this gives the writer one such moment, in
    the middle of the run, so that room returns to the ring while the run goes on.
    """

    def __init__(self, writer: TelemetryWriter, after: int):
        self.writer = writer
        self.after = after
        self.blocks = 0
        self.idling = threading.Event()

    def publish(self, ring, start, end):
        self.writer.publish(ring, start, end)

    def consumed(self):  # the loop asks once per block
        self.blocks += 1
        if self.blocks == self.after:
            self.idling.set()
            deadline = time.monotonic() + GUARD
            while self.writer.consumed() < self.writer.samples_published and time.monotonic() < deadline:
                time.sleep(0.001)
        return self.writer.consumed()

    def add_events(self, events):
        self.writer.add_events(events)


def run_with(cfg, scenario, path, stalled: StalledSink, slack: SlackLoop | None = None):
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, [McapSink(path), stalled])
    writer.open(RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True))
    if slack is not None:
        slack.writer = writer
    stats = loop.run(scenario, slack if slack is not None else writer)
    sink_still_blocked = not stalled.returned.is_set()
    stalled.release = lambda: True
    samples, events = writer.finish(
        stats.samples_written, stats.samples_dropped, loop.ring_control, int(loop.state["mode"][0]), stats.wall_seconds
    )
    return stats, sink_still_blocked, events


def test_loop_finishes_while_the_sink_is_blocked(small_ring, tmp_path):
    """The loop runs to its last step while the writer is stuck in a sink: it never waits."""
    cfg, scenario, _ = small_ring
    stats, sink_still_blocked, _ = run_with(cfg, scenario, tmp_path / "run.mcap", StalledSink())
    assert sink_still_blocked
    assert stats.steps == scenario.steps


def test_full_ring_drops_and_counts(small_ring, tmp_path):
    """With nothing consumed, exactly one ring of samples is kept and every later one is dropped and counted."""
    cfg, scenario, _ = small_ring
    stats, _, _ = run_with(cfg, scenario, tmp_path / "run.mcap", StalledSink())
    assert (stats.samples_written, stats.samples_dropped) == (RING, scenario.steps - RING)


def test_gap_open_at_the_end_is_logged(small_ring, tmp_path):
    """A gap still open when the run ends is written to the MCAP as a gap record (first step, count)."""
    cfg, scenario, _ = small_ring
    run_with(cfg, scenario, tmp_path / "run.mcap", StalledSink())
    assert read_mcap(tmp_path / "run.mcap").gaps == [(RING, scenario.steps - RING)]


def test_no_event_is_lost_while_samples_are_dropped(small_ring, tmp_path):
    """Every kernel event of the run, resets included, reaches the MCAP though most samples were dropped."""
    cfg, scenario, reference = small_ring
    run_with(cfg, scenario, tmp_path / "run.mcap", StalledSink())
    events = read_mcap(tmp_path / "run.mcap").events
    kernel = events[events["kind"] != EV_TELEMETRY_GAP]
    assert same_bytes(kernel, reference.events)
    assert np.isin(kernel["kind"], list(RESET_KINDS)).sum() >= 2


def stall_then_recover():
    """A sink stalled until the loop, three rings into the run (dropping since one ring), idles once."""
    slack = SlackLoop(None, after=3 * RING // BLOCK)
    return StalledSink(release=slack.idling.is_set), slack


def test_recovered_sink_gaps_tile_the_run(small_ring, tmp_path):
    """A sink that stalls and recovers: logged samples and gap records cover every step exactly once."""
    cfg, scenario, reference = small_ring
    stalled, slack = stall_then_recover()
    stats, _, _ = run_with(cfg, scenario, tmp_path / "run.mcap", stalled, slack)
    assert not stalled.timed_out
    run = read_mcap(tmp_path / "run.mcap")
    assert sum(run.gaps[0]) < scenario.steps  # the kernel closed the first gap when room returned
    covered = np.zeros(scenario.steps, np.int64)
    covered[run.samples["step"]] += 1
    for first, count in run.gaps:
        covered[first : first + count] += 1
    assert (covered == 1).all()
    assert sum(count for _, count in run.gaps) == stats.samples_dropped >= RING
    assert same_bytes(run.samples, reference.samples[run.samples["step"]])


def test_recovered_sink_keeps_every_event(small_ring, tmp_path):
    """After a stall and recovery, the logged kernel events are exactly the undisturbed run's events."""
    cfg, scenario, reference = small_ring
    stalled, slack = stall_then_recover()
    run_with(cfg, scenario, tmp_path / "run.mcap", stalled, slack)
    events = read_mcap(tmp_path / "run.mcap").events
    assert same_bytes(events[events["kind"] != EV_TELEMETRY_GAP], reference.events)


class BrokenSink(StalledSink):
    """A sink that fails on its third block (a full disk)."""

    def __init__(self):
        super().__init__()
        self.blocks = 0

    def write_samples(self, samples):
        self.blocks += 1
        if self.blocks == 3:
            raise OSError(28, "No space left on device")


def test_failing_sink_is_reported_and_the_archive_stays_readable(small_ring, tmp_path):
    """A sink error surfaces after the run as TelemetryError; the MCAP keeps what was written, marked unfinished."""
    from mrac_telemetry.errors import TelemetryError
    from mrac_telemetry.telemetry.recorder import record_run

    cfg, scenario, reference = small_ring
    with pytest.raises(TelemetryError, match=r"^telemetry writer failed: \[Errno 28\] No space left on device; "):
        record_run(cfg, scenario, tmp_path, rrd=False, sinks=[BrokenSink()])
    run = read_mcap(tmp_path / "run.mcap.partial")  # an unfinished file keeps its .partial name
    assert "the writer did not finish" in run.damage.statement
    assert same_bytes(run.samples, reference.samples[: len(run.samples)]) and len(run.samples) == 3 * BLOCK
