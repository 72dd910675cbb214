"""Issue 11, the writer side beyond test_command_safety: resource limits, overflow, SIGTERM, SIGKILL, disk full."""

from __future__ import annotations

import importlib.util
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from reliability import corpus as c
from reliability.contract import foreign_samples

from mrac_telemetry.config import builtin
from mrac_telemetry.errors import ConfigError

MEMORY_BUDGET = 4 << 30  # mrac_telemetry.resources.MEMORY_BUDGET, the documented budget (checked below)

# ---------------------------------------------------------------------------- class 6: the resource check

BUDGET_BREAKERS = [
    ("telemetry.ring_capacity", {"telemetry.ring_capacity": 1 << 40}),
    ("telemetry.event_capacity", {"telemetry.event_capacity": 1 << 40}),
    ("telemetry.pre_window", {"telemetry.pre_window": 1e9}),
    ("telemetry.post_window", {"telemetry.post_window": 1e9}),
    ("telemetry.mcap_chunk_size", {"telemetry.mcap_chunk_size": MEMORY_BUDGET}),
]


@pytest.mark.parametrize("field, overrides", BUDGET_BREAKERS, ids=[f for f, _ in BUDGET_BREAKERS])
def test_buffer_beyond_the_budget_is_a_config_error_naming_the_field(field, overrides):
    """A config whose buffers exceed the memory budget fails validation, naming field, rule and value."""
    with pytest.raises(ConfigError, match=rf"^{field} must keep .* within the memory budget of 4\.0 GiB .*\(got "):
        builtin("seed").with_overrides(overrides)


def test_budget_is_the_documented_four_gib():
    """The budget the README documents is the one the check applies."""
    from mrac_telemetry.resources import MEMORY_BUDGET as applied

    assert applied == MEMORY_BUDGET


def test_buffers_each_within_but_together_beyond_the_budget_name_the_largest():
    """Buffers each under the budget but summing over it are refused, naming the largest one."""
    with pytest.raises(ConfigError, match=r"together must fit .* the largest is telemetry.mcap_chunk_size"):
        builtin("seed").with_overrides({"telemetry.mcap_chunk_size": MEMORY_BUDGET // 4, "telemetry.pre_window": 2.4e4})


@pytest.mark.parametrize("dt, rule", [(1e6, "at least one step"), (1e-9, "at most")], ids=["no-step", "too-many-steps"])
def test_dt_giving_an_absurd_step_count_is_refused_before_allocation(dt, rule):
    """make_scenario refuses a dt that gives a scenario no step, or more steps than fit, naming dt."""
    from mrac_telemetry.scenarios import make_scenario

    cfg = builtin("seed").with_overrides({"dt": dt, "telemetry.pre_window": 0.0, "telemetry.post_window": 0.0})
    with pytest.raises(ConfigError, match=rf"^dt must give .*{rule}"):
        make_scenario("seed", cfg)


def test_integer_literal_too_large_for_a_double_is_a_config_error():
    """An integer beyond the largest double for a float field is a ConfigError naming the field."""
    with pytest.raises(ConfigError, match=r"^plant\.a_p must be a number a double can hold"):
        builtin("seed").with_overrides({"plant.a_p": 10**400})


def test_new_overflow_key_leaves_recorded_hashes_unchanged():
    """The seed config hashes as it did when the sample logs were recorded (overflow omitted at its default)."""
    from mrac_telemetry.sinks.read import read_log

    recorded = read_log(c.SAMPLE_LOGS / "seed").metadata["config_hash"]
    assert builtin("seed").hash == recorded
    assert builtin("seed").with_overrides({"telemetry.overflow": "drop"}).hash != recorded


# ---------------------------------------------------------------------------- class 9: overflow policy


class SlowSink:
    """A sink that takes its time over every block (a slow disk)."""

    def __init__(self):
        self.samples = 0

    def open(self, info):
        pass

    def write_samples(self, samples):
        time.sleep(0.002)
        self.samples += len(samples)

    def write_event(self, event):
        pass

    def write_window(self, event, window):
        pass

    def close(self, summary):
        pass


def _run_slow(policy: str):
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.telemetry.sink import RunInfo
    from mrac_telemetry.telemetry.writer import TelemetryWriter

    cfg = builtin("seed").with_overrides(
        {"telemetry.ring_capacity": 1024, "telemetry.block_size": 512, "telemetry.overflow": policy}
    )
    scenario = make_scenario("seed", cfg)
    sink = SlowSink()
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, [sink])
    writer.open(RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True))
    stats = loop.run(scenario, writer)
    writer.finish(stats.samples_written, stats.samples_dropped, loop.ring_control, int(loop.state["mode"][0]), 0.0)
    return stats, sink, scenario


def test_block_policy_waits_for_a_slow_sink_and_loses_nothing():
    """overflow=block: a sink slower than the loop still receives every sample, none dropped."""
    stats, sink, scenario = _run_slow("block")
    assert (stats.samples_dropped, sink.samples) == (0, scenario.steps)


def test_drop_policy_drops_and_counts_for_a_slow_sink():
    """overflow=drop: the loop never waits; a slow sink misses samples and every one is counted."""
    stats, sink, scenario = _run_slow("drop")
    assert stats.samples_dropped > 0
    assert sink.samples + stats.samples_dropped == scenario.steps


def test_block_is_the_default():
    """A config that does not say otherwise blocks (simulated runs lose nothing)."""
    assert builtin("seed").telemetry.overflow == builtin("recommended").telemetry.overflow == "block"


# ---------------------------------------------------------------------------- class 8: SIGTERM, SIGKILL


@pytest.fixture(scope="module")
def sigkill_script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "sigkill_trials.py"
    spec = importlib.util.spec_from_file_location("sigkill_trials", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def long_reference(sigkill_script):
    return sigkill_script.reference()


def test_sigterm_closes_both_files_and_exits_143(tmp_path, long_reference, sigkill_script):
    """SIGTERM mid-run: exit 143 with one line, both files closed and renamed, the interruption stated in each."""
    folder = tmp_path / "run"
    env = dict(os.environ, CI="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mrac_telemetry.cli", *sigkill_script.RUN, "--out", str(folder)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    partial = folder / "run.mcap.partial"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.exists() and partial.stat().st_size > 2 << 20:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, f"exit {proc.returncode}: {err[-400:]}"
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err[-800:]
    assert "interrupted by SIGTERM at step" in err
    assert not list(folder.glob("*.partial"))
    for name in ("run.mcap", "run.rrd"):
        log = c.loader()(folder / name)
        assert 0 < log.steps < long_reference.steps
        assert foreign_samples(log, long_reference) is None
        assert "interrupted by SIGTERM at step" in log.damage.statement


def test_sigkill_trials_give_prefixes_back(sigkill_script, long_reference):
    """Three SIGKILLs at random points (scripts/sigkill_trials.py runs 20+): every file a prefix, its loss stated."""
    rows = sigkill_script.run_trials(3, seed=11, ref=long_reference)
    bad = [r for r in rows if r["problems"]]
    assert not bad, json.dumps(bad, indent=1)[:2000]
    assert all(r["verdict"] != "reproduced" for r in rows)


# ---------------------------------------------------------------------------- disk full


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing
    resource.setrlimit(resource.RLIMIT_FSIZE, (2 << 20, 2 << 20))


def test_disk_full_is_reported_and_what_was_written_reads_back(tmp_path, long_reference):
    """With a 2 MiB file-size limit the run ends with one error line, and both files read back with the loss stated."""
    folder = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", "run", "--set", "dt=0.001", "--out", str(folder)],
        capture_output=True,
        text=True,
        env=dict(os.environ, CI="1"),
        preexec_fn=_limit_file_size,
        timeout=300,
        check=False,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("mrac-telemetry")]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-800:]
    assert len(errors) == 1 and "File too large" in errors[0] and "run went on to step 120000" in errors[0], errors
    assert not (folder / "run.mcap").exists()
    mcap = c.loader()(folder / "run.mcap.partial")
    assert 0 < mcap.steps < long_reference.steps and mcap.damage is not None
    assert foreign_samples(mcap, long_reference) is None
    rrd = c.loader()(folder / "run.rrd.partial")
    assert rrd.damage is not None and "never written" in rrd.damage.statement
    assert foreign_samples(rrd, long_reference) is None


def test_partial_files_of_a_folder_are_read_when_no_finished_file_exists(tmp_path):
    """read_log on a folder holding only a killed run's .partial files reads them."""
    from mrac_telemetry.sinks.read import read_log

    folder = tmp_path / "killed"
    folder.mkdir()
    data = (c.SAMPLE_LOGS / "seed" / "run.mcap").read_bytes()
    (folder / "run.mcap.partial").write_bytes(data[: len(data) // 2])
    log = read_log(folder)
    assert log.source.endswith("run.mcap.partial") and log.damage is not None and len(log.samples) > 0
    assert np.all(np.diff(log.samples["step"]) == 1)
