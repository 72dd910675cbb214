"""Issue 16: the rig's writer never makes the step wait: a stalled writer costs samples (a stated gap), never
events; a recording killed mid-run leaves a readable prefix; the recorded step allocates nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rig_support import drive
from support import AllocationCounter

from mrac_telemetry.config import builtin
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP
from mrac_telemetry.step_api import StepController
from mrac_telemetry.telemetry.rig import WriterStall
from replay.engine import verify
from replay.loader import load

STALL_STEPS = 6000
STALL_AT = 500
SMALL_RING = {"telemetry.ring_capacity": 1024, "telemetry.block_size": 512}


class _Draining:
    """A StepController without recording whose rings are drained every 256 steps: every event kept."""

    def __init__(self, ctl):
        self.ctl = ctl
        self.events = []

    def step(self, y, r, elapsed):
        u = self.ctl.step(y, r, elapsed)
        if self.ctl.steps % 256 == 0:
            self.events.append(self.ctl.drain()[1])
        return u


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    """(folder, summary, reference events): a paced rig whose writer stalls 1 s at step 500 with a
    1024-sample ring, and the events of the same loop run unrecorded."""
    cfg = builtin("seed").with_overrides(SMALL_RING)
    folder = tmp_path_factory.mktemp("stall") / "run"
    with StepController(cfg, record_to=folder, stall_writer=WriterStall(1.0, at_step=STALL_AT)) as ctl:
        drive(ctl, cfg, STALL_STEPS, pace=0.0002)
    reference = _Draining(StepController(cfg))
    drive(reference, cfg, STALL_STEPS)
    reference.events.append(reference.ctl.drain()[1])
    return folder, ctl.summary, np.concatenate(reference.events)


def test_stalled_writer_drops_samples_in_a_recorded_gap(stalled):
    """The stall drops samples (the step never waited); every dropped sample is in a gap record with its length."""
    folder, summary, _ = stalled
    assert summary.writer_stalled_seconds >= 1.0
    assert summary.samples_dropped > 0, "the stall dropped nothing: the test did not stall the writer"
    assert sum(count for _, count in summary.gaps) == summary.samples_dropped
    assert summary.samples_written + summary.samples_dropped == STALL_STEPS
    log = load(folder)
    assert log.gaps == list(summary.gaps)
    assert log.steps == summary.samples_written and log.damage is None
    first, count = log.gaps[0]
    assert first > STALL_AT and not np.isin(np.arange(first, first + count), log.samples["step"]).any()


def test_stalled_writer_loses_no_event(stalled):
    """Every event of the loop is in the log, bit for bit, beside the gap records."""
    folder, summary, reference = stalled
    log = load(folder)
    decisions = log.events[log.events["kind"] != EV_TELEMETRY_GAP]
    assert summary.events_lost == 0
    assert len(reference) > 0 and decisions.tobytes() == reference.tobytes()


@pytest.mark.parametrize("name", ["run.mcap", "run.rrd"])
def test_stalled_log_verifies_through_the_gap(stalled, name):
    """Both files carry the dropped samples' inputs: verify replays through the gap, REPRODUCED, the gap named."""
    folder, summary, _ = stalled
    report = verify(load(folder / name))
    assert report.status == "reproduced", report.text()
    assert report.steps_checked == STALL_STEPS
    assert any(f"{summary.gaps[0][1]} samples lost from step {summary.gaps[0][0]}" in n for n in report.notes)


def test_stall_is_stated_in_the_log(stalled):
    """The simulated stall (a test hook) is in the run record, and how long it held the writer in the summary."""
    log = load(stalled[0])
    assert log.rig["simulated_writer_stall"] == {"seconds": 1.0, "at_step": STALL_AT}
    assert log.metadata["summary"]["rig"]["writer_stalled_seconds"] >= 1.0


CHILD = """
import sys, time
from mrac_telemetry.config import builtin
from mrac_telemetry.step_api import StepController
sys.path.insert(0, sys.argv[2])
from rig_support import drive
cfg = builtin("seed").with_overrides({"dt": 0.001, "telemetry.mcap_chunk_size": 65536})
ctl = StepController(cfg, record_to=sys.argv[1], rrd=False)  # the MCAP is what is read back
print("recording", flush=True)
drive(ctl, cfg, 600_000, pace=0.0001)
print("finished", flush=True)
"""


def test_sigkill_leaves_a_prefix_that_verifies_incomplete(tmp_path):
    """A rig recording killed with SIGKILL mid-run: its .partial MCAP reads back as a prefix, loss stated, INCOMPLETE."""
    folder = tmp_path / "run"
    partial = folder / "run.mcap.partial"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(folder), str(Path(__file__).parent)],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, CI="1"),
    )
    assert child.stdout.readline().strip() == "recording"
    deadline = time.monotonic() + 60
    while (not partial.exists() or partial.stat().st_size < 150_000) and child.poll() is None:
        assert time.monotonic() < deadline, "the rig wrote too little to be killed mid-run"
        time.sleep(0.01)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL, "the rig finished before it could be killed"
    assert not (folder / "run.mcap").exists()
    log = load(partial)
    assert log.is_rig and log.steps > 0 and log.damage is not None
    report = verify(log)
    assert report.status == "incomplete", report.text()
    assert report.steps_checked == log.steps and report.first_divergence is None


def test_recorded_step_allocates_nothing(tmp_path):
    """100,000 recorded steps (the writer running) make no NRT allocation in the step."""
    cfg = builtin("recommended").with_overrides({"telemetry.ring_capacity": 1 << 17})
    ys = np.sin(np.arange(100_000) * 0.01).tolist()
    with StepController(cfg, record_to=tmp_path / "run") as ctl:
        with AllocationCounter() as c:
            for y in ys:
                ctl.step(y, 0.5, 0.0)
    assert c.allocations == 0
    assert ctl.summary.samples_written == 100_000
