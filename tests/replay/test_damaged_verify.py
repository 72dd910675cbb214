"""verify on a cut-short MCAP: everything intact is checked, nothing is called a divergence."""

from __future__ import annotations

from pathlib import Path

from mrac_telemetry.config import builtin
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.telemetry.recorder import record_run
from replay.engine import verify
from replay.loader import load


def test_truncated_log_verifies_as_incomplete(tmp_path: Path):
    """A log cut inside its tail keeps bit-identical samples; events lost with the tail are not a divergence."""
    cfg = builtin("recommended")
    record_run(cfg, make_scenario("combined", cfg, 0), tmp_path, rrd=False)
    data = (tmp_path / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    log = load(cut)
    assert log.damage is not None
    report = verify(log)
    assert report.first_divergence is None
    assert report.event_mismatch is None
    assert report.status == "incomplete"
    assert report.steps_checked == len(log.samples) < 16000
    assert report.reset_steps == report.recorded_reset_steps
    assert any("no record in the damaged log" in note for note in report.notes)
