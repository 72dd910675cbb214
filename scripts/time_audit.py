"""Wall time of ``replay.audit.audit`` (margins included) on a simulated hour, and its kernel work.

    python scripts/time_audit.py --dt 0.01 --dt 0.001 [--repeats 3]

The hour is scripts/make_long_run.py's: 36 back-to-back bias episodes under the recommended
config, in memory (no MCAP: the reader's time is not the audit's). The first repeat also loads
what numba caches; the best repeat is printed with the machine's load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("CI", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from make_long_run import long_bias_log  # noqa: E402

from replay.audit.analysis import audit  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, action="append", help="sample time(s) of the hour (default 0.01 and 0.001)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    for dt in args.dt or [0.01, 0.001]:
        log = long_bias_log(1.0, dt)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            report = audit(log)
            times.append(time.perf_counter() - t0)
        margins = next(c["detail"] for c in report["checks"] if c["name"] == "margins")
        print(
            f"dt = {dt:g} s, {log.steps} samples, {len(report['decisions'])} decisions: "
            f"best {min(times):.2f} s of {', '.join(f'{t:.2f}' for t in times)} "
            f"(load average {os.getloadavg()[0]:.1f}); margins: {margins}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
