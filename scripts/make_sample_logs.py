"""Regenerate sample_logs/: the seed run and two fault runs, each as run.mcap and run.rrd.

    python scripts/make_sample_logs.py            # rewrites sample_logs/{seed,bias,saturation}/

The seed scenario runs under the seed config (the lesson's own supervisor); the fault
scenarios run under the recommended hybrid config, so their logs show resets, holds,
fallbacks and recoveries. Files are made by the tool itself (record_run), nothing else.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("CI", "1")

from mrac_telemetry.config import builtin  # noqa: E402
from mrac_telemetry.scenarios import make_scenario  # noqa: E402
from mrac_telemetry.telemetry.recorder import record_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "sample_logs"
RUNS = [("seed", "seed"), ("bias", "recommended"), ("saturation", "recommended")]
LIMIT = 30_000_000


def main() -> int:
    total = 0
    for scenario_name, config_name in RUNS:
        cfg = builtin(config_name)
        folder = LOGS / scenario_name
        result = record_run(cfg, make_scenario(scenario_name, cfg), folder)
        sizes = {p.name: p.stat().st_size for p in sorted(folder.iterdir())}
        total += sum(sizes.values())
        listed = ", ".join(f"{name} {size / 1e6:.1f} MB" for name, size in sizes.items())
        print(
            f"{folder.relative_to(ROOT)}: config {config_name}, {result.stats.steps} steps, {len(result.events)} events; {listed}"
        )
    print(f"total {total / 1e6:.1f} MB (limit {LIMIT / 1e6:.0f} MB)")
    return 0 if total < LIMIT else 1


if __name__ == "__main__":
    sys.exit(main())
