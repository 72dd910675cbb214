"""A CI-sized long run: two hours at 100 Hz through ``run --out`` with every sample recorded, verified
and audited chunk by chunk; and peak memory of the run and of the streaming verify flat in the duration
(fresh processes).

The run is the CLI's default: a simulated run blocks the loop while the writer catches up
(telemetry.overflow=block), so the default sample ring records all 720,000 samples although the
writer falls behind the loop (bench/bench_longrun.py runs the same command for 10 h at 1 kHz).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from replay.streaming import verify_mcap_streaming

ROOT = Path(__file__).resolve().parents[2]
RUN = ["run", "--scenario", "bias", "--config", "recommended", "--no-rrd"]
MEMORY_BOUND_MB = 100.0


def _env():
    env = dict(os.environ, CI="1")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", *args], capture_output=True, text=True, env=_env()
    )


@pytest.fixture(scope="module")
def two_hour_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("two-hours")
    proc = _cli(*RUN, "--duration", "2h", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    return out / "run.mcap", json.loads(proc.stdout)


def test_two_hours_every_sample_recorded(two_hour_log):
    """A 2-h run at 100 Hz records all 720,000 samples."""
    _, summary = two_hour_log
    assert summary["steps"] == 720_000
    assert summary["samples_dropped"] == 0


def test_two_hours_verify_reproduced(two_hour_log):
    """The 2-h log verifies REPRODUCED through the CLI (whole log)."""
    path, _ = two_hour_log
    proc = _cli("replay", "verify", str(path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "REPRODUCED" in proc.stdout and "steps checked: 720000 of 720000" in proc.stdout


def test_two_hours_streaming_verify_reproduced(two_hour_log):
    """The 2-h log verifies REPRODUCED chunk by chunk, every sample checked."""
    path, _ = two_hour_log
    report = verify_mcap_streaming(path)
    assert report.status == "reproduced"
    assert report.steps_checked == report.steps_recorded == 720_000
    assert report.recorded_reset_steps and report.reset_steps == report.recorded_reset_steps


def test_two_hours_audit_read_chunk_by_chunk(two_hour_log, monkeypatch):
    """The audit of the 2-h log reads it chunk by chunk (never whole) and explains every recorded decision."""
    import replay.loader
    from mrac_telemetry.record_layout import EVENT_KIND_NAMES
    from replay.audit.analysis import DECISION_KINDS, audit_file

    path, summary = two_hour_log
    monkeypatch.setattr(replay.loader, "load", lambda *a, **k: pytest.fail("the audit loaded the log whole"))
    report = audit_file(path, margins=False)
    assert report["log"]["samples"] == 720_000 and report["log"]["damage"]["intact"]
    names = {EVENT_KIND_NAMES[k] for k in DECISION_KINDS}
    assert [d["step"] for d in report["decisions"]] == [e["step"] for e in summary["events"] if e["kind"] in names]


_PEAK = """
import contextlib, io, json, resource, sys
with contextlib.redirect_stdout(io.StringIO()):
    if sys.argv[1] == "verify":
        from replay.streaming import verify_mcap_streaming
        status = verify_mcap_streaming(sys.argv[2]).status
    else:
        from mrac_telemetry.cli import main
        status = main(sys.argv[2:])
print(json.dumps({"status": status, "mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _peak_mb(*args) -> dict:
    proc = subprocess.run([sys.executable, "-c", _PEAK, *args], capture_output=True, text=True, env=_env())
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_run_memory_flat_in_duration(tmp_path):
    """run --out for 2 h peaks within 100 MB of the same run for 5 min (fresh processes)."""
    short = _peak_mb("run", *RUN, "--duration", "5min", "--out", str(tmp_path / "short"))
    long = _peak_mb("run", *RUN, "--duration", "2h", "--out", str(tmp_path / "long"))
    assert short["status"] == long["status"] == 0
    assert long["mb"] - short["mb"] < MEMORY_BOUND_MB, (short, long)


def test_streaming_verify_memory_flat_in_length(two_hour_log, tmp_path):
    """The streaming verify of the 2-h log peaks within 100 MB of a 5-min log's."""
    path, _ = two_hour_log
    proc = _cli(*RUN, "--duration", "5min", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    short = _peak_mb("verify", str(tmp_path / "run.mcap"))
    long = _peak_mb("verify", str(path))
    assert short["status"] == long["status"] == "reproduced"
    assert long["mb"] - short["mb"] < MEMORY_BOUND_MB, (short, long)
