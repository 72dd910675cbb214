"""Fleet audit throughput: one and two Dask worker processes beside the serial in-process audit.

Data: a recommended campaign (bias, saturation, dropout, delay, nominal, combined; seeds 1..k),
recorded once. Each measurement audits every log with the fleet's task function (audit with
margins, verify, the score_on scan, report.json/html/md), into a fresh results folder (no reuse):

* ``fleet_serial_logs_per_s`` -- the serial in-process loop (``--scheduler serial``), numba's
  parallel kernels on all cores; ``fleet_serial_1t_logs_per_s`` -- the same with numba on one
  thread (``numba.set_num_threads(1)``), which is what a single-threaded worker process amounts to
  (on a loaded machine the multi-threaded kernels lose more to waiting than they gain);
* ``fleet_logs_per_s_1w`` / ``fleet_logs_per_s_2w`` -- a LocalCluster of 1 / 2 single-threaded
  worker processes, started and warmed (imports, numba caches loaded: one task per worker) before
  the clock starts; the ratio 2w/1w is the scaling on this 2-core machine;
* ``fleet_overhead_ms_per_log`` -- (1-worker wall time - one-thread serial wall time) / logs: what
  Dask costs per task over calling the task function in-process (scheduling, pickling the rows back);
* ``fleet_cluster_start_s`` -- LocalCluster start + warm-up of two workers (paid once per command).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

FIGURES = [
    ("fleet_logs_per_s_1w", "fleet_serial_1t_logs_per_s", "logs/s", "higher"),
    ("fleet_logs_per_s_2w", "fleet_logs_per_s_1w", "logs/s", "higher"),
    ("fleet_serial_logs_per_s", None, "logs/s", "higher"),
    ("fleet_serial_1t_logs_per_s", "fleet_serial_logs_per_s", "logs/s", "higher"),
    ("fleet_overhead_ms_per_log", None, "ms", "lower"),
    ("fleet_cluster_start_s", None, "s", "lower"),
]

SCENARIOS = ["bias", "saturation", "dropout", "delay", "nominal", "combined"]


def _specs(logs: list[Path], results: Path) -> list[dict]:
    from replay.fleet.logs import content_hash, run_ids
    from replay.fleet.tasks import task_key

    specs = []
    for path, rid in zip(logs, run_ids(logs), strict=True):
        digest = content_hash(path)
        specs.append(
            {
                "path": str(path),
                "run_id": rid,
                "log_hash": digest,
                "config_toml": None,
                "config_hash": None,
                "reports": str(results / "reports" / rid),
                "scan": True,
                "key": task_key("audit", digest, None, {"bench": str(results)}),
            }
        )
    return specs


def _timed(logs, root: Path, tag: str, scheduler) -> float:
    from replay.fleet.execute import run_tasks
    from replay.fleet.tasks import audit_task

    results = root / tag
    specs = _specs(logs, results)
    t0 = time.perf_counter()
    out, summary = run_tasks(audit_task, specs, results, scheduler=scheduler, progress=False)
    wall = time.perf_counter() - t0
    if summary["failed"] or summary["ran"] != len(logs):
        raise RuntimeError(f"bench fleet {tag}: {summary}")
    return wall


def _cluster(n: int, warm_log: Path):
    import logging

    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
    )
    with Client(cluster) as client:
        client.run(_warm, str(warm_log))
    return cluster


def _warm(path: str) -> None:
    from replay.fleet.tasks import audit_task

    audit_task({"path": path, "run_id": "warm", "log_hash": "", "key": "warm", "scan": True, "reports": None})


def measure(quick: bool = False) -> dict[str, float]:
    os.environ.setdefault("CI", "1")
    from mrac_telemetry.config import builtin
    from replay.fleet.campaign import run_campaign

    seeds = 2 if quick else 4
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        root = Path(tmp)
        run_campaign(builtin("recommended"), SCENARIOS, seeds, root / "camp", progress=False)
        logs = sorted((root / "camp" / "runs").glob("*/run.mcap"))
        _warm(str(logs[0]))  # numba caches in this process, as the workers get theirs
        import numba

        out = {"fleet_serial_logs_per_s": len(logs) / _timed(logs, root, "serial", "serial")}
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            serial = _timed(logs, root, "serial-1t", "serial")
        finally:
            numba.set_num_threads(threads)
        out["fleet_serial_1t_logs_per_s"] = len(logs) / serial
        for n in (1, 2):
            t0 = time.perf_counter()
            cluster = _cluster(n, logs[0])
            start = time.perf_counter() - t0
            try:
                wall = _timed(logs, root, f"{n}w", cluster.scheduler_address)
            finally:
                cluster.close()
            out[f"fleet_logs_per_s_{n}w"] = len(logs) / wall
            if n == 1:
                out["fleet_overhead_ms_per_log"] = (wall - serial) / len(logs) * 1000.0
            else:
                out["fleet_cluster_start_s"] = start
    return out
