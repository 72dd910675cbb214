"""Run fleet tasks serially (in this process) or on Dask distributed, skipping unchanged work.

The same task function runs either way. On Dask every task is one future: the spec (paths and
config text, never log bytes) goes through the scheduler, the worker reads the log. The default
cluster is an embedded :class:`distributed.LocalCluster` of one single-threaded worker process
per core; ``scheduler="tcp://HOST:PORT"`` uses an existing cluster unchanged.

A task that raises or whose worker is lost for good (Dask reschedules a lost worker's tasks; a
task that kills ``allowed-failures`` workers is given up) becomes a ``failed`` result with the
reason; the rest go on. Results are kept in ``RESULTS/.tasks/<key>.json``, the key hashing the
log's content, the config, the tool version and the task options: a rerun reuses every result
whose key is unchanged (failed ones are run again).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mrac_telemetry.errors import ConfigError

from .tasks import failed_rows

SERIAL = "serial"
CACHE_DIR = ".tasks"


def _cache_path(results: Path, key: str) -> Path:
    return results / CACHE_DIR / f"{key}.json"


def cached(results: Path, key: str) -> dict | None:
    """A stored result for ``key`` unless it failed (a failure is retried)."""
    path = _cache_path(results, key)
    if not path.exists():
        return None
    try:
        value = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return None if value.get("status") == "failed" else value


def store(results: Path, value: dict) -> None:
    path = _cache_path(results, value["key"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(value, allow_nan=False), "utf-8")
    tmp.replace(path)


def _bar(total: int, initial: int, desc: str, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="log", desc=desc, disable=not progress, dynamic_ncols=True)


def run_tasks(
    fn: Callable[[dict], dict],
    specs: list[dict],
    results: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    desc: str = "fleet",
) -> tuple[list[dict], dict]:
    """Every spec's result, in spec order, and a summary ``{ran, reused, failed, workers}``."""
    out: list[dict | None] = [None] * len(specs)
    todo = []
    for i, spec in enumerate(specs):
        hit = cached(results, spec["key"])
        if hit is not None:
            out[i] = hit
        else:
            todo.append(i)
    reused = len(specs) - len(todo)
    bar = _bar(len(specs), reused, desc, progress)
    summary: dict[str, Any] = {"ran": len(todo), "reused": reused, "failed": 0, "workers": 0}

    def done(i: int, value: dict) -> None:
        out[i] = value
        if value["status"] == "failed":
            summary["failed"] += 1
        else:
            store(results, value)
        bar.update(1)
        bar.set_postfix(failed=summary["failed"], refresh=False)

    try:
        if not todo:
            pass
        elif scheduler == SERIAL:
            summary["workers"] = 1
            for i in todo:
                done(i, fn(specs[i]))
        else:
            _run_dask(fn, specs, todo, scheduler, workers, done, summary)
    finally:
        bar.close()
    return [v for v in out if v is not None], summary


def _run_dask(fn, specs, todo, scheduler, workers, done, summary) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect to the Dask scheduler ({exc})") from None
    try:
        summary["workers"] = len(client.scheduler_info()["workers"])
        futures = {}
        for i in todo:
            fut = client.submit(fn, specs[i], key=f"fleet-{i}-{specs[i]['key']}", pure=False)
            futures[fut] = i
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                value = fut.result()
            except Exception as exc:  # the worker died too often (KilledWorker), or the task raised
                value = failed_rows(specs[i], f"task lost on the cluster: {type(exc).__name__}: {exc}")
            done(i, value)
            fut.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
