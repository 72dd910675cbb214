"""fleet audit on a real Dask cluster (scheduler + 2 worker processes on loopback) equals the serial run."""

from __future__ import annotations

import subprocess
import sys
import time

import pandas as pd
import pytest
from fleet.fleet_support import DaskCluster, table

TABLES = ("runs", "decisions", "labels", "scan")


@pytest.fixture(scope="module")
def cluster():
    c = DaskCluster(workers=2)
    yield c
    c.close()


def _fleet_audit(logs, out, address) -> subprocess.Popen:
    code = "import sys; from mrac_telemetry.cli import main; sys.exit(main())"
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            "fleet",
            "audit",
            *logs,
            "--out",
            str(out),
            "--scheduler",
            address,
            "--no-reports",
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _assert_same_rows(a, b) -> None:
    for name in TABLES:
        pd.testing.assert_frame_equal(table(a, name), table(b, name), check_exact=True)


def test_dask_rows_equal_serial_rows(cluster, fleet_logs, serial_results, tmp_path):
    """Two dask worker processes give the serial run's rows, row for row, in every table."""
    proc = _fleet_audit(fleet_logs[0], tmp_path, cluster.address)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 1, stderr  # the unreadable copy is one failed task
    assert "on 2 worker(s)" in stdout
    _assert_same_rows(tmp_path, serial_results)


def test_damaged_logs_reported_rest_complete(serial_results):
    """Of 50 logs the truncated copy is 'damaged' (audited over its prefix), the unreadable one 'failed'."""
    runs = table(serial_results, "runs").set_index("run_id")
    assert len(runs) == 50
    assert runs.loc["damaged-truncated", "status"] == "damaged"
    assert "the writer did not finish" in runs.loc["damaged-truncated", "error"]
    assert runs.loc["damaged-header", "status"] == "failed"
    assert "not an MCAP file" in runs.loc["damaged-header", "error"]
    rest = runs.drop(index=["damaged-truncated", "damaged-header"])
    assert (rest["status"] == "ok").all() and rest["replay_reproduced"].all()
    assert set(table(serial_results, "scan")["run_id"]) >= set(rest.index)


def test_killed_worker_fleet_completes(cluster, fleet_logs, serial_results, tmp_path):
    """Killing one worker mid-run: Dask reschedules its tasks and the fleet ends with the same rows."""
    proc = _fleet_audit(fleet_logs[0], tmp_path, cluster.address)
    tasks = tmp_path / ".tasks"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if tasks.exists() and len(list(tasks.glob("*.json"))) >= 4:
            break
        time.sleep(0.2)
    done_before = len(list(tasks.glob("*.json")))
    assert proc.poll() is None and done_before < 40, "the fleet finished before a worker could be killed"
    cluster.kill_worker(0)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 1, stderr
    assert "50 log(s)" in stdout and "1 failed" in stdout  # only the unreadable copy
    _assert_same_rows(tmp_path, serial_results)
