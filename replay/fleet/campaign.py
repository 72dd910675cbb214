"""A validation campaign: every library scenario x N seeds recorded through the normal telemetry path.

Each run is ``DIR/runs/<scenario>-s<seed>/run.mcap`` + ``run.rrd``
(:func:`mrac_telemetry.telemetry.recorder.record_run`); ``DIR/manifest.parquet`` holds one row
per run (run id, scenario, seed, config hash, file paths, sizes, sample counts, status) and
``DIR/config.toml`` the config. Runs are independent processes' work (a local process pool).
"""

from __future__ import annotations

import os
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from mrac_telemetry.config import Config
from mrac_telemetry.errors import ConfigError

SEED_BASE = 1  # the seeds of a campaign are 1..N


def scenario_names(spec: str) -> list[str]:
    """``all`` (every library scenario) or a comma-separated list, validated."""
    from mrac_telemetry.scenarios import SCENARIOS

    if spec == "all":
        return list(SCENARIOS)
    names = [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown or not names:
        raise ConfigError(
            f"--scenarios: unknown scenario(s) {unknown or spec!r} (expected all or a list of {', '.join(SCENARIOS)})"
        )
    return names


def run_id(scenario: str, seed: int) -> str:
    return f"{scenario}-s{seed:03d}"


def record_task(spec: dict) -> dict:
    """Record one run; a failure is a row with its reason, not an exception."""
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.telemetry.recorder import record_run

    cfg = Config.from_toml(spec["config_toml"])
    folder = Path(spec["folder"])
    row = {
        "run_id": spec["run_id"],
        "scenario": spec["scenario"],
        "seed": spec["seed"],
        "config_name": cfg.name,
        "config_hash": cfg.hash,
        "folder": str(folder),
        "mcap": str(folder / "run.mcap"),
        "rrd": str(folder / "run.rrd"),
        "mcap_bytes": None,
        "rrd_bytes": None,
        "steps": None,
        "samples_written": None,
        "samples_dropped": None,
        "events": None,
        "status": "failed",
        "error": None,
    }
    try:
        scenario = make_scenario(spec["scenario"], cfg, spec["seed"])
        start = spec.get("start_time")
        result = record_run(cfg, scenario, folder, keep_samples=False, start_time=tuple(start) if start else None)
        row.update(
            mcap_bytes=(folder / "run.mcap").stat().st_size,
            rrd_bytes=(folder / "run.rrd").stat().st_size,
            steps=scenario.steps,
            samples_written=int(result.stats.samples_written),
            samples_dropped=int(result.stats.samples_dropped),
            events=len(result.events),
            status="ok",
        )
    except Exception as exc:
        row["error"] = traceback.format_exception_only(type(exc), exc)[-1].strip()
    return row


def run_campaign(
    cfg: Config,
    scenarios: list[str],
    seeds: int,
    out: Path,
    workers: int | None = None,
    progress: bool = True,
    start_time: tuple[int, str] | None = None,
):
    """Record every scenario x seed into ``out``; returns the manifest DataFrame (also written).

    ``start_time`` (:func:`mrac_telemetry.telemetry.sink.parse_start_time`) anchors every
    run's MCAP log times at that wall-clock start (each run starts at step 0 there).
    """
    import pandas as pd
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(cfg.to_toml(), "utf-8")
    text = cfg.to_toml()
    specs = [
        {
            "run_id": run_id(s, k),
            "scenario": s,
            "seed": k,
            "config_toml": text,
            "folder": str(out / "runs" / run_id(s, k)),
            "start_time": start_time,
        }
        for s in scenarios
        for k in range(SEED_BASE, SEED_BASE + seeds)
    ]
    rows = []
    n = max(1, min(workers or os.cpu_count() or 1, len(specs)))
    bar = tqdm(total=len(specs), unit="run", desc="campaign", disable=not progress, dynamic_ncols=True)
    try:
        if n == 1:
            for spec in specs:
                rows.append(record_task(spec))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=n) as pool:
                for fut in as_completed([pool.submit(record_task, spec) for spec in specs]):
                    rows.append(fut.result())
                    bar.update(1)
    finally:
        bar.close()
    manifest = pd.DataFrame(rows).sort_values(["scenario", "seed"]).reset_index(drop=True)
    manifest.to_parquet(out / "manifest.parquet", index=False)
    return manifest
