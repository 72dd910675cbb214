"""A long recorded run for timing the audit: back-to-back bias episodes under the recommended config.

    python scripts/make_long_run.py --hours 1 --dt 0.001 --out runs/bias-1h-1khz   # run.mcap (+ run.rrd with --rrd)

The library scenarios last 100 s (``scenarios.LIBRARY_DURATION``) and the CLI cannot lengthen
them, so an hour is built from ``make_scenario("bias", cfg, seed)`` for seeds 0, 1, 2, ...: their
exogenous inputs concatenated, their labels shifted by each episode's start. The true plant is
the nominal one throughout, so the episodes join without a jump.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("CI", "1")

import numpy as np

from mrac_telemetry.config import builtin
from mrac_telemetry.scenarios import Label, Scenario, make_scenario


def long_bias_scenario(cfg, hours: float = 1.0, seed: int = 0) -> Scenario:
    """``hours`` of back-to-back 100-s bias episodes (seeds seed, seed+1, ...)."""
    episode = make_scenario("bias", cfg, seed)
    count = int(math.ceil(hours * 3600.0 / episode.duration))
    exos, labels = [], []
    for i in range(count):
        sc = episode if i == 0 else make_scenario("bias", cfg, seed + i)
        offset = i * sc.steps * cfg.dt
        exos.append(sc.exo)
        labels.extend(Label(lb.start + offset, lb.end + offset, lb.kind, lb.expect) for lb in sc.labels)
    steps = int(round(hours * 3600.0 / cfg.dt))
    exo = np.concatenate(exos)[:steps]
    end = steps * cfg.dt
    labels = [Label(lb.start, min(lb.end, end), lb.kind, lb.expect) for lb in labels if lb.start < end]
    return Scenario(
        "bias-long",
        seed,
        cfg.dt,
        exo,
        tuple(labels),
        f"{count} back-to-back bias episodes ({hours:g} h at dt = {cfg.dt:g} s)",
    )


def long_bias_log(hours: float = 1.0, dt: float = 0.01, seed: int = 0):
    """The simulated long run as an in-memory RunLog (recommended config at ``dt``)."""
    from mrac_telemetry.loop import simulate
    from replay.run_log import RunLog

    cfg = builtin("recommended").with_overrides({"dt": dt})
    return RunLog.from_result(simulate(cfg, long_bias_scenario(cfg, hours, seed)), name=f"bias-{hours:g}h-dt{dt:g}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="folder for run.mcap (and run.rrd with --rrd)")
    ap.add_argument("--rrd", action="store_true")
    ap.add_argument(
        "--ring",
        type=int,
        default=None,
        help="telemetry.ring_capacity (a power of two; large enough for the whole run means no "
        "samples dropped however slow the writer)",
    )
    args = ap.parse_args(argv)
    from mrac_telemetry.telemetry.recorder import record_run

    cfg = builtin("recommended").with_overrides({"dt": args.dt})
    if args.ring:
        cfg = cfg.with_overrides({"telemetry.ring_capacity": args.ring})
    result = record_run(cfg, long_bias_scenario(cfg, args.hours, args.seed), Path(args.out), rrd=args.rrd, mcap=True)
    print(f"{args.out}: {result.stats.steps} steps, {len(result.events)} events")
    return 0


if __name__ == "__main__":
    sys.exit(main())
