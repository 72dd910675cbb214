"""Start-up cost of ``mrac-telemetry run`` (the seed run) as a user meets it: the first run in a
fresh numba cache folder (``cold_run_s``: the kernel compiles) and the runs after it
(``warm_run_s``: the kernel loads from the cache), each a subprocess timed from the outside;
``cold_compile_s`` is the compile time the cold run itself reports on stderr."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time

FIGURES = [
    ("cold_run_s", None, "s", "lower"),
    ("cold_compile_s", None, "s", "lower"),
    ("warm_run_s", None, "s", "lower"),
]

COMPILED = re.compile(r"the kernel compiled in ([0-9.]+) s")


def timed_run(cache_dir: str) -> tuple[float, str]:
    """Wall seconds of one ``mrac-telemetry run`` with its numba cache in ``cache_dir``, and its stderr."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir, "CI": "1"}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", "run"], env=env, capture_output=True, text=True, timeout=900
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"mrac-telemetry run failed ({proc.returncode}): {proc.stderr.strip()}")
    return seconds, proc.stderr


def measure(quick: bool = False) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="mrac-telemetry-bench-cache-") as cache:
        cold, err = timed_run(cache)
        found = COMPILED.search(err)
        warm = min(timed_run(cache)[0] for _ in range(1 if quick else 3))
    out = {"cold_run_s": cold, "warm_run_s": warm}
    if found:
        out["cold_compile_s"] = float(found.group(1))
    return out


if __name__ == "__main__":
    print(measure())
