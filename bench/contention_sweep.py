"""The sweep under contention, in one process: ``python -m bench.contention_sweep [--rounds N] [--repeats R]``.

A check of ``sweep_cfg_samples_per_s_contended`` against ``_1thread`` (see :mod:`bench.bench_sweep`)
that does not depend on when each figure was taken: each round times the benchmark grid's
production sweep (:func:`replay.sweep.run_kernel`, best of R) on one thread, on all of numba's
threads, and on all of them while a CPU-bound process of this session spins, once free to run
on any core and once pinned to core 0 (the sweep's threads free). A machine other sessions keep
busy caps the contended ratio below 2/3 whatever the sweep does (see ``busy_core``): read the
ratios of a round together, with the load average printed beside them.

Beside each rate: the process CPU per sweep (every thread's, median) and the idle tail, the
time from the first thread's end to the last's over the sweep's wall time (median), which work
stealing (:class:`replay.shared_sweep.ShardQueue`) keeps small.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from contextlib import contextmanager


@contextmanager
def spinner(core: int | None):
    """A CPU-bound process of this session for the duration; ``core``: pinned there (None: free)."""
    proc = subprocess.Popen([sys.executable, "-c", "while True:\n    pass"])
    try:
        if core is not None:
            os.sched_setaffinity(proc.pid, {core})
        time.sleep(0.3)  # let it start spinning
        yield
    finally:
        proc.kill()
        proc.wait()


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class _Ends:
    """Each thread's end of its part of a sweep (ShardQueue.work wrapped)."""

    def __init__(self):
        from replay import shared_sweep

        self.times: list[float] = []
        original = shared_sweep.ShardQueue.work

        def work(queue, *args):
            try:
                return original(queue, *args)
            finally:
                self.times.append(time.perf_counter())

        shared_sweep.ShardQueue.work = work


def measure(rounds: int, repeats: int) -> list[dict[str, float]]:
    import numba
    import numpy as np

    from replay.sweep import parameter_records, run_kernel

    from .bench_sweep import seed_inputs, threshold_grid

    cfg, dtype, inputs = seed_inputs()
    prms, states = parameter_records(threshold_grid(cfg))
    work = len(prms) * len(inputs[0])
    run_kernel(prms[:4], states[:4].copy(), tuple(a[:64] for a in inputs), dtype)  # compile
    ends = _Ends()
    threads = numba.config.NUMBA_NUM_THREADS

    def timed(n_threads: int) -> dict[str, float]:
        numba.set_num_threads(n_threads)
        walls, cpus, tails = [], [], []
        for _ in range(repeats):
            ends.times.clear()
            st = states.copy()
            c0, t0 = _cpu(), time.perf_counter()
            run_kernel(prms, st, inputs, dtype)
            wall = time.perf_counter() - t0
            walls.append(wall)
            cpus.append(_cpu() - c0)
            tails.append((max(ends.times) - min(ends.times)) / wall if len(ends.times) > 1 else 0.0)
        return {"rate": work / min(walls), "cpu_ms": 1e3 * float(np.median(cpus)), "tail": float(np.median(tails))}

    out = []
    try:
        for _ in range(rounds):
            row = {"one": timed(1), "quiet": timed(threads)}
            with spinner(None):
                row["spinner free"] = timed(threads)
            with spinner(0):
                row["spinner on core 0"] = timed(threads)
            row["load"] = os.getloadavg()[0]
            out.append(row)
    finally:
        numba.set_num_threads(threads)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.contention_sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    for row in measure(args.rounds, args.repeats):
        one = row["one"]["rate"]
        cells = [f"1 thread {one:.3g} cfg-samples/s, {row['one']['cpu_ms']:.1f} ms CPU"]
        for mode in ("quiet", "spinner free", "spinner on core 0"):
            r = row[mode]
            cells.append(f"{mode} x{r['rate'] / one:.2f} ({r['cpu_ms']:.1f} ms CPU, tail {100 * r['tail']:.1f} %)")
        print(" | ".join(cells) + f" | load {row['load']:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
