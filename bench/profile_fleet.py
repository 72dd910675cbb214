"""Where a fleet audit task's time goes: ``python -m bench.profile_fleet LOG... [--threads N]``.

Runs the fleet's task function (:func:`replay.fleet.tasks.audit_task`, as a worker does: numba on
one thread by default) on each log and times its phases by wrapping the functions it calls:
reading the file's bytes, decoding them (``replay.loader.load`` minus the read), the audit's
margin search (kernel replays, ``MarginSearch.run``), the rest of the audit analysis,
``replay verify`` (a kernel replay with the recorded config), the score_on scan (the compiled
sweep), the per-run report files, and the Parquet write of the rows. With ``--dask`` it also
times Dask's own cost per task on a one-worker LocalCluster: tasks that only return a real task's
rows (read from a JSON file on the worker), so scheduling and shipping the rows back, nothing
else (``bench_fleet``'s ``fleet_overhead_ms_per_log`` is the whole difference on a shared machine).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

PHASES = ("read", "decode", "margins", "audit_rest", "verify", "scan", "reports", "parquet", "other")


def profile(logs: list[Path], threads: int = 1) -> dict[str, float]:
    """Seconds per phase summed over ``logs`` (after one warm-up task), plus ``total``."""
    import numba

    import replay.audit.analysis as analysis
    import replay.audit.command as audit_command
    import replay.audit.margins as mg
    import replay.engine as engine
    import replay.fleet.tasks as tasks
    import replay.loader as loader
    from replay.fleet.dataset import write_results

    numba.set_num_threads(threads)
    spent = dict.fromkeys(PHASES, 0.0)

    def timed(owner, name, phase):
        original = getattr(owner, name)

        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[phase] += time.perf_counter() - t0

        setattr(owner, name, wrapper)
        return owner, name, original

    def spec(path: Path, out: Path) -> dict:
        run_id = path.parent.name
        reports = str(out / "reports" / run_id)
        return {"path": str(path), "run_id": run_id, "key": "k", "log_hash": "h", "scan": True, "reports": reports}

    with tempfile.TemporaryDirectory(prefix="profile-fleet-") as tmp:
        out = Path(tmp)
        tasks.audit_task(spec(logs[0], out))  # warm: imports, numba caches
        patched = [
            timed(loader, "load", "decode"),
            timed(mg.MarginSearch, "run", "margins"),
            timed(analysis, "audit", "audit_rest"),
            timed(engine, "verify", "verify"),
            timed(tasks, "_scan_rows", "scan"),
            timed(audit_command, "write_report", "reports"),
        ]
        try:
            results, t0 = [], time.perf_counter()
            for path in logs:
                r0 = time.perf_counter()
                Path(path).read_bytes()  # the read alone (then from the page cache for the decode)
                spent["read"] += time.perf_counter() - r0
                results.append(tasks.audit_task(spec(path, out)))
            p0 = time.perf_counter()
            write_results(results, out / "results")
            spent["parquet"] += time.perf_counter() - p0
            total = time.perf_counter() - t0
        finally:
            for owner, name, original in patched:
                setattr(owner, name, original)
    spent["audit_rest"] -= spent["margins"]  # the margin search runs inside audit()
    spent["other"] = total - sum(v for k, v in spent.items() if k != "other")
    return {**spent, "total": total}


def _rows_from(path: str) -> dict:
    import json

    return json.loads(Path(path).read_text("utf-8"))


def dask_roundtrip_ms(logs: list[Path], repeats: int = 5) -> dict[str, float]:
    """Per-task milliseconds of a one-worker LocalCluster running tasks that return real rows."""
    import json
    import logging

    from distributed import Client, LocalCluster, wait

    from replay.fleet.tasks import audit_task

    with tempfile.TemporaryDirectory(prefix="profile-dask-") as tmp:
        files = []
        for i, path in enumerate(logs):
            spec = {"path": str(path), "run_id": path.parent.name, "key": "k", "log_hash": "h", "scan": True}
            files.append(Path(tmp) / f"{i}.json")
            files[-1].write_text(json.dumps(audit_task({**spec, "reports": None})), "utf-8")
        t0 = time.perf_counter()
        for f in files:
            _rows_from(str(f))
        read_ms = (time.perf_counter() - t0) / len(files) * 1000.0
        cluster = LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
        )
        try:
            with Client(cluster) as client:
                wait(client.map(_rows_from, [str(f) for f in files], pure=False))  # warm
                best = float("inf")
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    for fut in client.map(_rows_from, [str(f) for f in files], pure=False):
                        fut.result()
                    best = min(best, time.perf_counter() - t0)
        finally:
            cluster.close()
    return {"dask_task_ms": best / len(files) * 1000.0 - read_ms, "json_read_ms": read_ms}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.profile_fleet", description=__doc__)
    parser.add_argument("logs", nargs="+", help="run.mcap files or run folders")
    parser.add_argument("--threads", type=int, default=1, help="numba threads (a worker process has 1)")
    parser.add_argument("--dask", action="store_true", help="also time Dask's own cost per task")
    args = parser.parse_args(argv)
    logs = [Path(p) / "run.mcap" if Path(p).is_dir() else Path(p) for p in args.logs]
    spent = profile(logs, args.threads)
    total = spent.pop("total")
    n = len(logs)
    print(f"{n} log(s), numba threads {args.threads}: {total:.2f} s, {total / n * 1000:.0f} ms per log")
    for phase in PHASES:
        print(
            f"  {phase:11s} {spent[phase]:8.2f} s  {spent[phase] / total:6.1%}  {spent[phase] / n * 1000:7.0f} ms/log"
        )
    if args.dask:
        d = dask_roundtrip_ms(logs)
        print(
            f"  dask: {d['dask_task_ms']:.1f} ms per task to schedule it and ship its rows back (best of 5; the "
            f"rows' JSON read on the worker, {d['json_read_ms']:.1f} ms, taken off)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
