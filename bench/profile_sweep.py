"""Where a shared sweep's time goes: ``python -m bench.profile_sweep [--threads N] [--repeats N]``.

Times the benchmark grid's sweep (see :mod:`bench.bench_sweep`) by phase -- base
trajectories (``advance_groups``), members (``advance_members``), regrouping, and the rest
(Python between blocks) -- best of the repeats, and prints the kernel's work counts.
"""

from __future__ import annotations

import argparse
import time


def profile(threads: int | None = None, repeats: int = 10) -> tuple[dict[str, float], dict[str, int]]:
    import numba

    import replay.shared_sweep as kernel_sweep  # the driver's names for the compiled blocks
    from replay.sweep import parameter_records, run_kernel

    from .bench_sweep import seed_inputs, threshold_grid

    if threads:
        numba.set_num_threads(threads)
    cfg, dtype, inputs = seed_inputs()
    prms, states = parameter_records(threshold_grid(cfg))
    run_kernel(prms[:4], states[:4].copy(), tuple(a[:64] for a in inputs), dtype)  # compile
    spent = {"groups": 0.0, "members": 0.0, "regroup": 0.0}

    def timed(name, fn):
        def wrapper(*args):
            t0 = time.perf_counter()
            out = fn(*args)
            spent[name] += time.perf_counter() - t0
            return out

        return wrapper

    originals = (kernel_sweep.advance_groups, kernel_sweep.advance_members, kernel_sweep.SharedSweep.regroup)
    kernel_sweep.advance_groups = timed("groups", originals[0])
    kernel_sweep.advance_members = timed("members", originals[1])
    kernel_sweep.SharedSweep.regroup = timed("regroup", originals[2])
    best = {name: float("inf") for name in (*spent, "total")}
    try:
        for _ in range(repeats):
            for name in spent:
                spent[name] = 0.0
            t0 = time.perf_counter()
            dec = run_kernel(prms, states.copy(), inputs, dtype)
            total = time.perf_counter() - t0
            for name in spent:
                best[name] = min(best[name], spent[name])
            best["total"] = min(best["total"], total)
    finally:
        kernel_sweep.advance_groups, kernel_sweep.advance_members, kernel_sweep.SharedSweep.regroup = originals
    return best, dec.stats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.profile_sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="numba threads (default: all cores)")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    best, stats = profile(args.threads, args.repeats)
    for name, seconds in best.items():
        print(f"{name:10s} {seconds * 1e3:8.1f} ms (best of {args.repeats})")
    print(f"{'python':10s} {(best['total'] - best['groups'] - best['members'] - best['regroup']) * 1e3:8.1f} ms")
    print(f"base step  {best['groups'] / max(1, stats['base_steps']) * 1e9:8.1f} ns wall")
    for name, count in stats.items():
        print(f"{name:20s} {count:12,d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
