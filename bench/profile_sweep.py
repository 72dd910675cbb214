"""Where a shared sweep's time goes: ``python -m bench.profile_sweep [--repeats N]``.

Times the benchmark grid's sweep (see :mod:`bench.bench_sweep`) on one thread (one shard),
best of the repeats, in wall and CPU time, as the production run does it (one compiled call of
:func:`~mrac_telemetry.kernel.sweep.shared_blocks`), then by phase: the same compiled
pieces called block by block from here -- regrouping (``regroup``), base trajectories
(``block_bases``) and members (``block_members``) -- and prints the kernel's work counts
with the cost per base step and per configuration-sample.

Then the threads: the production call (:func:`replay.sweep.run_kernel`) on one thread and
on all of numba's, alternating, each thread's CPU time over the shards it took. The
largest is the *CPU makespan*, the wall time the sweep would take with a core per thread:
on a machine other work keeps busy, wall time says more about the others than the sweep.
"""

from __future__ import annotations

import argparse
import time


def _phased_run(sweep, inputs) -> dict[str, float]:
    """``sweep``'s run (a :class:`replay.shared_sweep.SharedSweep`), block by block, with each
    phase's CPU time (this thread's: the machine is shared, wall time is not the kernel's)."""
    from mrac_telemetry.kernel.sweep import DUE, block_bases, block_members, regroup

    work, cfg, dec = sweep.work, sweep.cfg, sweep.dec
    spent = {"regroup": 0.0, "groups": 0.0, "members": 0.0}
    n = len(inputs.y)
    for k0 in range(0, n, sweep.block):
        k1 = min(n, k0 + sweep.block)
        t0 = time.thread_time()
        if work.sharing.state[DUE] == 1:
            regroup(work.sharing, cfg, work.groups)
            work.sharing.state[DUE] = 0
        t1 = time.thread_time()
        block_bases(work, inputs, k0, k1)
        t2 = time.thread_time()
        block_members(work, cfg, inputs, k0, k1, dec)
        t3 = time.thread_time()
        spent["regroup"] += t1 - t0
        spent["groups"] += t2 - t1
        spent["members"] += t3 - t2
    return spent


def profile(repeats: int = 10) -> tuple[dict[str, float], dict[str, int]]:
    from mrac_telemetry.kernel.sweep import Inputs
    from replay.shared_sweep import SharedSweep
    from replay.sweep import DECISION_CAPACITY, parameter_records

    from .bench_sweep import seed_inputs, threshold_grid

    cfg, dtype, inputs = seed_inputs()
    inputs = Inputs(*inputs)
    prms, states = parameter_records(threshold_grid(cfg))
    best = {name: float("inf") for name in ("run", "run_cpu", "setup", "regroup", "groups", "members")}
    # wall for the run; CPU (this thread's) for the run and the phases
    for _ in range(repeats + 1):  # the first compiles (or loads) the pieces
        t0 = time.perf_counter()
        sweep = SharedSweep(prms, states.copy(), dtype, DECISION_CAPACITY)
        t1, c1 = time.perf_counter(), time.thread_time()
        sweep.run(inputs)
        t2, c2 = time.perf_counter(), time.thread_time()
        stats = sweep.stats
        phased = _phased_run(SharedSweep(prms, states.copy(), dtype, DECISION_CAPACITY), inputs)
        for name, seconds in {"setup": t1 - t0, "run": t2 - t1, "run_cpu": c2 - c1, **phased}.items():
            best[name] = min(best[name], seconds)
    return best, stats


def thread_cpu(repeats: int = 10) -> dict[int, tuple[float, list[float]]]:
    """Per thread count (1, numba's): the best CPU makespan and that run's CPU per thread."""
    import threading

    import numba

    import replay.shared_sweep as host
    from replay.sweep import parameter_records, run_kernel

    from .bench_sweep import seed_inputs, threshold_grid

    cfg, dtype, inputs = seed_inputs()
    prms, states = parameter_records(threshold_grid(cfg))
    spent: dict[str, float] = {}
    original = host.SharedSweep.run

    def run(sweep, *args):
        t0 = time.thread_time()
        done = original(sweep, *args)
        name = threading.current_thread().name
        spent[name] = spent.get(name, 0.0) + time.thread_time() - t0
        return done

    counts = sorted({1, numba.config.NUMBA_NUM_THREADS})
    best: dict[int, tuple[float, list[float]]] = {t: (float("inf"), []) for t in counts}
    host.SharedSweep.run = run
    try:
        for _ in range(repeats):
            for threads in counts:
                numba.set_num_threads(threads)
                spent.clear()
                run_kernel(prms, states.copy(), inputs, dtype)
                if max(spent.values()) < best[threads][0]:
                    best[threads] = (max(spent.values()), sorted(spent.values(), reverse=True))
    finally:
        host.SharedSweep.run = original
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.profile_sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    best, stats = profile(args.repeats)
    for name, seconds in best.items():
        print(f"{name:10s} {seconds * 1e3:8.1f} ms (best of {args.repeats})")
    cfg_samples = stats["full_steps"] + stats["light_steps"]
    print(f"base step  {best['groups'] / max(1, stats['base_steps']) * 1e9:8.1f} ns CPU")
    print(f"cfg-sample {best['run_cpu'] / max(1, cfg_samples) * 1e9:8.2f} ns CPU (whole run)")
    for name, count in stats.items():
        print(f"{name:20s} {count:12,d}")
    for threads, (makespan, per_thread) in thread_cpu(args.repeats).items():
        rate = cfg_samples / makespan
        cpus = " + ".join(f"{t * 1e3:.1f}" for t in per_thread)
        print(
            f"{threads} thread(s): CPU makespan {makespan * 1e3:6.1f} ms ({rate:.3g} cfg-samples/s), threads {cpus} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
