"""examples/rig_loopback.py: two processes over UDP at 1 kHz, recorded with a stalled writer, replayed.

One 10 s rig run serves every check: on two contended cores a second (unstalled) run would
double the time, and its load could differ from the first run's anyway. The loop's cycle
times during the 2 s writer stall are compared against the 2 s just before it in the same run.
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
SECONDS, BIAS_AT, STALL_AT, STALL_SECONDS, LOSS = 10.0, 4.0, 4.5, 2.0, 0.002
DT = 0.001


def run_example(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, CI="1")
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """One recorded rig run with the writer stalled at STALL_AT and a bias at BIAS_AT (its summary)."""
    out = tmp_path_factory.mktemp("rig") / "run"
    args = ["--seconds", str(SECONDS), "--out", str(out), "--bias-at", str(BIAS_AT), "--stall-at", str(STALL_AT)]
    done = run_example(*args, "--loss", str(LOSS), "--json")
    assert done.returncode == 0, f"the rig failed (exit {done.returncode}):\n{done.stderr[-3000:]}"
    summary = json.loads(done.stdout)
    summary["out"] = out
    return summary


@pytest.fixture(scope="module")
def rig_log(rig):
    from replay.loader import load

    return load(rig["out"])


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


def test_stalled_writer_does_not_slow_the_loop(rig):
    """The cycle-time p99 during the 2 s writer stall is within 2x of the 2 s before it in the same run."""
    timing = np.load(rig["out"] / "rig_timing.npz")
    cycles = np.diff(timing["start_ns"]) / 1e3  # cycles[k - 1]: start of cycle k minus start of cycle k - 1
    first, last = round(STALL_AT / DT), round((STALL_AT + STALL_SECONDS) / DT)
    stalled = np.percentile(cycles[first - 1 : last - 1], 99)
    before = np.percentile(cycles[2 * first - last - 1 : first - 1], 99)
    assert stalled <= 2.0 * before, f"p99 {stalled:.0f} us in the stall, {before:.0f} us before it"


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


def test_writer_stall_gap_is_recorded_with_its_length(rig, rig_log):
    """The writer's 2 s stall is in the log with its length."""
    stalls = rig_log.metadata.get("writer_stalls")
    assert stalls, f"no writer stall in the log's metadata (keys {sorted(rig_log.metadata)})"
    assert any(abs(s["seconds"] - STALL_SECONDS) < 0.1 for s in stalls), stalls


def test_no_event_is_lost_during_the_stall(rig, rig_log):
    """Every event the loop emitted is in the log, those decided while the writer was stalled included."""
    from mrac_telemetry.record_layout import EV_TELEMETRY_GAP
    from replay.runner import replay

    recorded = rig_log.events[rig_log.events["kind"] != EV_TELEMETRY_GAP]  # the writer's own records aside
    replayed = replay(rig_log, rig_log.config).events
    assert recorded["step"].tolist() == replayed["step"].tolist()
    assert recorded["kind"].tolist() == replayed["kind"].tolist()
    inside = (recorded["t"] >= STALL_AT) & (recorded["t"] < STALL_AT + STALL_SECONDS)
    assert inside.any(), f"no event inside the stall window: {recorded['t'].tolist()}"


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
