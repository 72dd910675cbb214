"""examples/rig_loopback.py: two processes over UDP at 1 kHz, recorded, replayed, audited.

Two 10 s rig runs. ``rig``: no writer stall, 0.2 % of the datagrams dropped: its log must
verify REPRODUCED, show the bias detected and the measured cycle times, and the losses must
be held and counted. ``stalled``: the writer blocked for 2 s in a 1024-sample ring, so
samples are dropped: the gap records and the events are checked there, and its log must
verify REPRODUCED through the gaps (the dropped steps' inputs are journalled). The loop's cycle
times during the stall are compared with the 2 s just before it in the same run (on two
contended cores a comparison across runs would compare the machine's load, not the stall).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import ROOT

EXAMPLE = ROOT / "examples" / "rig_loopback.py"
SECONDS, BIAS_AT, LOSS, DT = 10.0, 4.0, 0.002, 0.001
STALL_AT, STALL_SECONDS = 3.0, 2.0  # the reset after the bias (~0.8 s after it) falls in the stall's drops
SMALL_RING = ["--set", "telemetry.ring_capacity=1024", "--set", "telemetry.block_size=512"]
SUBWINDOW = 250  # cycles: the p99 of each quarter second; a window's figure is their median


def run_example(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, CI="1")
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def _run(out: Path, *args: str) -> dict:
    done = run_example("--seconds", str(SECONDS), "--out", str(out), "--bias-at", str(BIAS_AT), *args, "--json")
    assert done.returncode == 0, f"the rig failed (exit {done.returncode}):\n{done.stderr[-3000:]}"
    summary = json.loads(done.stdout)
    summary["out"] = out
    return summary


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A recorded rig run without a writer stall, with simulated datagram loss (its summary)."""
    return _run(tmp_path_factory.mktemp("rig") / "run", "--no-stall", "--loss", str(LOSS))


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    """A recorded rig run whose writer stalls 2 s at STALL_AT with a ring of ~1 s (its summary)."""
    return _run(tmp_path_factory.mktemp("stalled") / "run", "--stall-at", str(STALL_AT), *SMALL_RING)


@pytest.fixture(scope="module")
def rig_log(rig):
    from replay.loader import load

    return load(rig["out"])


@pytest.fixture(scope="module")
def stalled_log(stalled):
    from replay.loader import load

    return load(stalled["out"])


def test_rig_log_verifies_reproduced(rig):
    """replay verify on the rig log replays every one of its 10,000 steps and says REPRODUCED."""
    verify = rig["checks"]["verify"]
    assert verify["status"] == "reproduced", verify
    assert verify["steps_checked"] == verify["steps_recorded"] == round(SECONDS / DT)


def test_rig_log_resimulates_and_audits(rig):
    """replay resimulate (model-based, with the identified plant's R^2) and audit both finish on the rig log."""
    resim, audit = rig["checks"]["resimulate"], rig["checks"]["audit"]
    assert resim["exit"] == 0 and "MODEL-BASED" in resim["method"], resim
    assert 0.0 < resim["r_squared"] <= 1.0
    assert audit["exit"] == 0 and audit["decisions"] >= 1, audit


def test_injected_bias_is_detected(rig_log):
    """The log holds a reset decided after the bias onset, and none before it."""
    resets = rig_log.reset_events["t"]
    assert resets.size and (resets >= BIAS_AT).any(), f"reset times {resets.tolist()}"
    assert not (resets < BIAS_AT).any(), f"a reset before the bias: {resets.tolist()}"


def _typical_p99(cycles: np.ndarray) -> float:
    """The median of the quarter-second p99s: one burst of the machine's other load does not move it."""
    return float(np.median([np.percentile(part, 99) for part in np.split(cycles, len(cycles) // SUBWINDOW)]))


def test_stalled_writer_does_not_slow_the_loop(stalled):
    """The cycle-time p99 while the writer is stalled is within 2x of the 2 s before the stall."""
    timing = np.load(stalled["out"] / "rig_timing.npz")
    cycles = np.diff(timing["start_ns"]) / 1e3  # cycles[k - 1]: start of cycle k minus start of cycle k - 1
    first, last = round(STALL_AT / DT), round((STALL_AT + STALL_SECONDS) / DT)
    during = _typical_p99(cycles[first - 1 : last - 1])
    before = _typical_p99(cycles[2 * first - last - 1 : first - 1])
    assert during <= 2.0 * before, f"p99 {during:.0f} us during the stall, {before:.0f} us before it"


def test_stalled_writer_never_holds_the_loop(stalled):
    """No cycle during the stall starts 0.5 s after its time: a step that waited for room in the ~1 s ring would.

    (The machine's own load has made cycles up to ~0.16 s late on two cores shared with a dozen processes.)
    """
    timing = np.load(stalled["out"] / "rig_timing.npz")
    period = int(timing["period_ns"])
    late = timing["start_ns"] - np.arange(len(timing["start_ns"]), dtype=np.int64) * period
    first, last = round(STALL_AT / DT), round((STALL_AT + STALL_SECONDS) / DT)
    assert late[first:last].max() < 0.5e9, f"a cycle started {late[first:last].max() / 1e6:.0f} ms late"


def test_log_records_the_measured_cycle_times(rig, rig_log):
    """Each sample's elapsed is the rig's own measurement of the previous cycle (scheduled start to u sent)."""
    timing = np.load(rig["out"] / "rig_timing.npz")
    k = np.arange(len(timing["end_ns"]), dtype=np.int64)
    measured = (timing["end_ns"] - k * int(timing["period_ns"])) * 1e-9
    elapsed = rig_log.samples["elapsed"]
    assert elapsed[0] == 0.0
    np.testing.assert_array_equal(elapsed[1:], measured[:-1])
    overrun = rig_log.samples["overrun"].astype(bool)
    budget = rig_log.config.monitor.overrun_budget * DT
    np.testing.assert_array_equal(overrun, elapsed > budget)


def test_stalled_rig_log_verifies_reproduced_through_its_gaps(stalled):
    """The stalled run dropped samples, and its log still verifies REPRODUCED, each gap named with its length."""
    verify, gaps = stalled["checks"]["verify"], stalled["recorder"]["gaps"]
    assert gaps and verify["status"] == "reproduced", verify
    for first, count in gaps:
        assert any(f"gap at step {first}, length {count}" in note for note in verify["notes"]), verify["notes"]


def test_writer_stall_gap_is_recorded_with_its_length(stalled, stalled_log):
    """Every telemetry gap of the stalled run names its first step and how many samples it lost, exactly."""
    from mrac_telemetry.record_layout import EV_TELEMETRY_GAP

    steps = stalled_log.samples["step"]
    missing = np.setdiff1d(np.arange(round(SECONDS / DT)), steps)
    runs = np.split(missing, np.flatnonzero(np.diff(missing) != 1) + 1) if missing.size else []
    actual = [(int(run[0]), len(run)) for run in runs]
    gaps = stalled_log.events[stalled_log.events["kind"] == EV_TELEMETRY_GAP]
    recorded = [(int(g["step"]), int(g["count"])) for g in gaps]
    assert actual and recorded == actual
    assert sum(count for _, count in recorded) == stalled["recorder"]["samples_dropped"]
    stall = (round(STALL_AT / DT), round((STALL_AT + STALL_SECONDS) / DT))
    assert any(first < stall[1] and first + count > stall[0] for first, count in recorded), recorded
    assert stalled_log.metadata["summary"]["rig"]["writer_stalled_seconds"] == pytest.approx(STALL_SECONDS, abs=0.05)


def test_no_event_is_lost_while_the_writer_is_stalled(stalled, stalled_log):
    """Every event is in the stalled run's log, the reset decided while its samples were being dropped included."""
    from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, RESET_KINDS

    rec = stalled["recorder"]
    assert rec["events_lost"] == 0
    assert len(stalled_log.events) == rec["events"]
    dropped = set(np.setdiff1d(np.arange(round(SECONDS / DT)), stalled_log.samples["step"]).tolist())
    decided = stalled_log.events[np.isin(stalled_log.events["kind"], list(RESET_KINDS))]
    assert any(int(step) in dropped for step in decided["step"]), (decided["step"].tolist(), rec["gaps"])
    kernel_events = stalled_log.events[stalled_log.events["kind"] != EV_TELEMETRY_GAP]
    assert (np.diff(kernel_events["step"]) >= 0).all()  # in the order the loop emitted them


def test_lost_datagrams_are_held_and_counted(rig):
    """Lost u's make the plant hold its last u, lost y's make the controller hold its last y; both counted."""
    plant, controller = rig["plant"], rig["controller"]
    assert plant["u_lost_simulated"] > 0 and plant["y_lost_simulated"] > 0, plant
    assert plant["u_held"] == plant["u_lost_simulated"]
    assert plant["steps"] == controller["steps"] == round(SECONDS / DT)
    assert controller["y_missed"] >= plant["y_lost_simulated"] + plant["u_lost_simulated"]


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to find the child")
def test_ctrl_c_ends_the_plant_process(tmp_path):
    """SIGINT to the controller ends it with 130 and ends the plant process it started."""
    env = dict(os.environ, CI="1")
    argv = [sys.executable, str(EXAMPLE), "--no-record", "--seconds", "60", "--out", str(tmp_path / "rig")]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while not _children(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        children = _children(proc.pid)
        assert children, "the plant process never started"
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert not any(Path(f"/proc/{c}").exists() for c in children), "the plant process outlived the controller"
