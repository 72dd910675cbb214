"""Start-up cost of ``mrac-telemetry run`` (the seed run) as a user meets it: the first run in a
fresh numba cache folder (``cold_run_s``: the kernel compiles) and the runs after it
(``warm_run_s``: the kernel loads from the cache), each a subprocess timed from the outside;
``cold_compile_s`` is the compile time the cold run itself reports on stderr. ``cold_run_cpu_s`` and
``warm_run_cpu_s`` are the same runs' CPU seconds (user + system): on a machine shared with other
work the wall times grow with the load, the CPU times much less, so they are the figures to compare
across sessions."""

from __future__ import annotations

import math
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
    ("cold_run_cpu_s", None, "s", "lower"),
    ("warm_run_cpu_s", None, "s", "lower"),
]

COMPILED = re.compile(r"the kernel compiled in ([0-9.]+) s")


def _children_cpu() -> float:
    """CPU seconds of this process's finished children (NaN where ``resource`` is missing: Windows)."""
    try:
        import resource
    except ImportError:
        return math.nan
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_run(cache_dir: str) -> tuple[float, float, str]:
    """Wall and CPU seconds of one ``mrac-telemetry run`` with its numba cache in ``cache_dir``, and its stderr."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir, "CI": "1"}
    cpu = _children_cpu()
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", "run"], env=env, capture_output=True, text=True, timeout=900
    )
    seconds = time.perf_counter() - start
    cpu = _children_cpu() - cpu
    if proc.returncode != 0:
        raise RuntimeError(f"mrac-telemetry run failed ({proc.returncode}): {proc.stderr.strip()}")
    return seconds, cpu, proc.stderr


def measure(quick: bool = False) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="mrac-telemetry-bench-cache-") as cache:
        cold, cold_cpu, err = timed_run(cache)
        found = COMPILED.search(err)
        warm_runs = [timed_run(cache) for _ in range(1 if quick else 3)]
    out = {
        "cold_run_s": cold,
        "warm_run_s": min(run[0] for run in warm_runs),
        "cold_run_cpu_s": cold_cpu,
        "warm_run_cpu_s": min(run[1] for run in warm_runs),
    }
    if found:
        out["cold_compile_s"] = float(found.group(1))
    return out


if __name__ == "__main__":
    print(measure())
