"""The fleet's results on disk: Parquet datasets of per-run, per-decision, per-label and scan rows.

``RESULTS/runs``, ``RESULTS/decisions``, ``RESULTS/labels`` and ``RESULTS/scan`` are Parquet
datasets partitioned by scenario (``scenario=NAME/part-0.parquet``); ``RESULTS/index.parquet``
is the results index (one row per task: key, log, hashes, status, reason). Read them with
``pandas.read_parquet(RESULTS / "runs")`` or DuckDB's ``read_parquet('RESULTS/runs/**/*.parquet',
hive_partitioning = true)``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

TABLES = ("runs", "decisions", "labels", "scan")


def frames(results: list[dict]) -> dict:
    """The tables of a list of task results, rows in result order."""
    import pandas as pd

    rows = {t: [] for t in TABLES}
    for r in results:
        if r.get("run") is not None:
            rows["runs"].append(r["run"])
        for t in ("decisions", "labels", "scan"):
            rows[t].extend(r.get(t, []))
    return {t: pd.DataFrame(v) for t, v in rows.items()}


def write_table(frame, folder: Path) -> None:
    """Replace ``folder`` by a scenario-partitioned Parquet dataset of ``frame`` (nothing when empty)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if folder.exists():
        shutil.rmtree(folder)
    if frame.empty:
        return
    folder.mkdir(parents=True)
    for scenario, part in frame.groupby("scenario", sort=True):
        sub = folder / f"scenario={scenario}"
        sub.mkdir()
        table = pa.Table.from_pandas(part.drop(columns=["scenario"]).reset_index(drop=True), preserve_index=False)
        pq.write_table(table, sub / "part-0.parquet")


def write_results(results: list[dict], out: Path) -> dict:
    import pandas as pd

    tables = frames(results)
    for name, frame in tables.items():
        write_table(frame, out / name)
    index = pd.DataFrame(
        [
            {
                "key": r["key"],
                "run_id": (r.get("run") or {}).get("run_id"),
                "path": (r.get("run") or {}).get("path"),
                "log_sha256": (r.get("run") or {}).get("log_sha256"),
                "status": r["status"],
                "error": (r.get("run") or {}).get("error"),
            }
            for r in results
        ]
    )
    index.to_parquet(out / "index.parquet", index=False)
    return tables


def read_table(out: Path, name: str):
    """A table back as one DataFrame (scenario restored as a plain string column), rows sorted by run."""
    import pandas as pd

    folder = Path(out) / name
    if not folder.exists():
        return pd.DataFrame()
    frame = pd.read_parquet(folder)
    frame["scenario"] = frame["scenario"].astype(str)
    return frame
