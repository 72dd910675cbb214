"""sample_logs/: real, current, small, and readable by every reader."""

from __future__ import annotations

from pathlib import Path

import pytest
from telemetry.telemetry_support import rrd_verify, same_bytes

from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.rerun_reader import read_rrd

LOGS = Path(__file__).resolve().parents[2] / "sample_logs"
RUNS = ["seed", "bias", "saturation"]


def test_sample_logs_are_under_30_mb():
    """All sample logs together stay under 30 MB."""
    files = [p for p in LOGS.rglob("*") if p.suffix in (".mcap", ".rrd")]
    assert len(files) == 2 * len(RUNS)
    assert sum(p.stat().st_size for p in files) < 30_000_000


@pytest.mark.parametrize("name", RUNS)
def test_sample_log_is_what_the_tool_makes_today(name):
    """Each MCAP is intact and holds exactly what the current kernel computes for its recorded config and scenario."""
    run = read_mcap(LOGS / name / "run.mcap")
    scenario = make_scenario(run.scenario["name"], run.config, run.scenario["seed"])
    reference = simulate(run.config, scenario)
    assert run.damage is None
    assert same_bytes(run.samples, reference.samples) and same_bytes(run.events, reference.events)


@pytest.mark.parametrize("name", RUNS)
def test_sample_recording_verifies_and_matches_its_mcap(name):
    """Each .rrd passes `rerun rrd verify` and holds the same samples and events as its MCAP."""
    assert rrd_verify(LOGS / name / "run.rrd").returncode == 0
    mcap, rrd = read_mcap(LOGS / name / "run.mcap"), read_rrd(LOGS / name / "run.rrd")
    assert same_bytes(rrd.samples, mcap.samples) and same_bytes(rrd.events, mcap.events)
