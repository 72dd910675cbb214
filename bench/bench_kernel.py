"""Kernel cost per step: the seed scenario through the compiled kernel, the same kernel
functions run as plain Python (NUMBA_DISABLE_JIT=1 in a subprocess) beside it, the seed's
own C++ loop without its I/O compiled with -O2 (:mod:`bench.cpp_seed`; what each of the two
includes is listed there), and the externally driven step API per call, without and with
recording (``record_to``: the same call while the writer thread takes the ring into MCAP and
RRD files; the step itself only writes the ring)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FIGURES = [
    ("kernel_ns_per_step", "kernel_python_ns_per_step", "ns/step", "lower"),
    ("cpp_seed_ns_per_step", None, "ns/step", "lower"),
    ("kernel_over_cpp_seed", None, "ratio", "lower"),
    ("step_api_ns_per_step", None, "ns/call", "lower"),
    ("rig_step_record_ns_per_step", "step_api_ns_per_step", "ns/call", "lower"),
]

GOLDEN_CPP = Path(__file__).resolve().parent.parent / "tests" / "golden" / "seed_cpp.csv"


def _seed_loop():
    from mrac_telemetry.config import builtin
    from mrac_telemetry.kernel.layout import build_plant
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.scenarios import make_scenario

    cfg = builtin("seed")
    scenario = make_scenario("seed", cfg)
    loop = ControlLoop(cfg)
    return cfg, scenario, loop, build_plant


def kernel_ns_per_step(steps: int | None = None, repeats: int = 15) -> float:
    """Median ns/step of the closed-loop seed run through ``simulate_block``."""
    from mrac_telemetry.kernel.buffers import aligned_zeros, place
    from mrac_telemetry.kernel.loops import simulate_block

    cfg, scenario, loop, build_plant = _seed_loop()
    n = scenario.steps if steps is None else min(steps, scenario.steps)
    # placed as ControlLoop places its own; touched once below, reused: no page faults timed
    ring = aligned_zeros(16384, loop.sample_dtype)
    times = []
    for _ in range(repeats + 1):
        loop.reset()
        pp, ps = place(*build_plant(cfg))
        t0 = time.perf_counter()
        simulate_block(
            loop.params,
            loop.state,
            pp,
            ps,
            scenario.exo,
            0,
            n,
            ring,
            loop.ring_control,
            loop.events,
            loop.event_control,
            loop.scratch,
        )
        times.append((time.perf_counter() - t0) / n * 1e9)
    return statistics.median(times[1:])


def _python_ns_per_step(steps: int) -> float:
    code = f"import json, bench.bench_kernel as b;print(json.dumps(b.kernel_ns_per_step(steps={steps}, repeats=1)))"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


def cpp_seed_ns_per_step(exe: Path, repeats: int) -> float:
    """ns/step of the seed's C++ loop built by :func:`bench.cpp_seed.build`.

    The program must end on the seed C++ program's final gains (its golden CSV), or it is
    not the seed's loop and its time means nothing."""
    from bench import cpp_seed

    out = cpp_seed.time_program(exe, repeats=repeats)
    if GOLDEN_CPP.exists():
        last = GOLDEN_CPP.read_text().strip().splitlines()[-1].split(",")
        kx, kr = float(last[6]), float(last[7])
        if abs(out["kx"] - kx) > 1e-9 or abs(out["kr"] - kr) > 1e-9:
            raise AssertionError(f"the C++ baseline ends on ({out['kx']}, {out['kr']}), the seed's C++ on ({kx}, {kr})")
    return out["ns_per_step"]


def measure(quick: bool = False) -> dict[str, float]:
    # the two timed side by side, alternating, best of each: the machine is shared
    from bench import cpp_seed

    kernel, cpp = [], []
    with tempfile.TemporaryDirectory(prefix="mrac-cpp-seed-") as tmp:
        exe = None
        if cpp_seed.compiler() is None:
            print("cpp_seed_ns_per_step skipped: no C++ compiler (c++, g++ or clang++) on PATH", file=sys.stderr)
        else:
            exe = cpp_seed.build(Path(tmp))
        for _ in range(2 if quick else 4):
            kernel.append(kernel_ns_per_step(repeats=5 if quick else 15))
            if exe is not None:
                cpp.append(cpp_seed_ns_per_step(exe, repeats=10 if quick else 40))
    out = {"kernel_ns_per_step": min(kernel)}
    if cpp:
        out["cpp_seed_ns_per_step"] = min(cpp)
        out["kernel_over_cpp_seed"] = out["kernel_ns_per_step"] / out["cpp_seed_ns_per_step"]
    out["kernel_python_ns_per_step"] = _python_ns_per_step(600 if quick else 3000)
    out["step_api_ns_per_step"] = step_api_ns_per_call(calls=50_000 if quick else 200_000)
    out["rig_step_record_ns_per_step"] = rig_step_record_ns_per_call(calls=50_000 if quick else 200_000)
    return out


def step_api_ns_per_call(calls: int = 200_000, repeats: int = 5) -> float:
    """Median ns per call of the externally driven step through its compiled entry point."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.step_api import StepController

    ctl = StepController(builtin("recommended"))
    ys = np.sin(np.arange(calls) * 0.01).tolist()
    step = ctl.step
    times = []
    for _ in range(repeats):
        ctl.reset()
        t0 = time.perf_counter()
        for y in ys:
            step(y, 0.5)
        times.append((time.perf_counter() - t0) / calls * 1e9)
    return statistics.median(times)


def rig_step_record_ns_per_call(calls: int = 200_000, repeats: int = 5) -> float:
    """Median ns per call of the externally driven step recording to MCAP + RRD (the writer running).

    Each repeat is one recording of ``calls`` steps into a fresh folder; the ring is larger
    than a repeat (nothing dropped), so the figure is the step plus its ring write, with the
    writer thread taking the GIL from the caller between sink calls as it would on a rig.
    """
    from mrac_telemetry.config import builtin
    from mrac_telemetry.step_api import StepController

    cfg = builtin("recommended").with_overrides({"telemetry.ring_capacity": 1 << 18})
    ys = np.sin(np.arange(calls) * 0.01).tolist()
    times = []
    with tempfile.TemporaryDirectory(prefix="mrac-rig-bench-") as tmp:
        for i in range(repeats):
            with StepController(cfg, record_to=Path(tmp) / str(i)) as ctl:
                step = ctl.step
                t0 = time.perf_counter()
                for y in ys:
                    step(y, 0.5, 0.0)
                times.append((time.perf_counter() - t0) / calls * 1e9)
            if ctl.summary.samples_dropped:
                raise RuntimeError(
                    f"the bench dropped {ctl.summary.samples_dropped} samples: the figure would be wrong"
                )
    return statistics.median(times)
