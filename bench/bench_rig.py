"""The rig loop's timing with recording on and off, side by side.

One process runs the paced 1 kHz loop of ``examples/rig_loopback.py`` (its :class:`Pacer`,
its plant on the kernel's plant step, in-process instead of behind UDP so that only the
loop and the recording are timed): ``StepController(cfg)`` (off) and
``StepController(cfg, record_to=DIR)`` (recording ``run.mcap`` and ``run.rrd``), in
alternating segments of a few seconds each. A cycle's time is start to start of
consecutive cycles; per segment the p99 and the largest deviation from the 1000 us
period; the figure of each mode is the median over its segments (the machine is shared:
alternation exposes both modes to the same load). A recording segment starts one second
after the recording opened; that first second (the writer thread opening its sinks) has its
own figure, ``rig_cycle_max_dev_us_rec_opening``. Where the OS allows, the loop's thread runs
at SCHED_FIFO during a segment (``rig_loop_sched_fifo`` = 1; the writer thread keeps its normal
policy): the machine's other load then stays out of the figures. Target (issue 16): recording
adds at most 100 us at p99.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

FIGURES = [
    ("rig_cycle_p99_us_recording", "rig_cycle_p99_us_off", "us", "lower"),
    ("rig_cycle_p99_us_off", None, "us", "lower"),
    ("rig_cycle_max_dev_us_recording", "rig_cycle_max_dev_us_off", "us", "lower"),
    ("rig_cycle_max_dev_us_off", None, "us", "lower"),
    ("rig_recording_adds_p99_us", None, "us", "lower"),
    ("rig_cycle_max_dev_us_rec_opening", None, "us", "lower"),
    ("rig_loop_sched_fifo", None, "1 = granted", "higher"),
]

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "rig_loopback.py"


def rig_example():
    """examples/rig_loopback.py as a module (its loop pieces are what is timed)."""
    spec = importlib.util.spec_from_file_location("rig_loopback", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("rig_loopback", module)
    spec.loader.exec_module(module)
    return module


def paced_segment(rig, ctl, cfg, seconds: float) -> np.ndarray:
    """Run the paced loop for ``seconds``; each cycle's start (ns after the first scheduled start)."""
    from mrac_telemetry.scenarios import seed_reference

    steps = round(seconds / cfg.dt)
    period_ns = round(cfg.dt * 1e9)
    plant = rig.Plant(cfg, types.SimpleNamespace(plant="seed", bias_at=0.0, bias=0.0, seed=4))
    pacer = rig.Pacer(period_ns)
    starts = np.zeros(steps, np.int64)
    step, clock, dt = ctl.step, time.perf_counter_ns, cfg.dt
    elapsed = 0.0
    k0 = ctl.steps  # a recording controller keeps counting across segments: rig time is its k
    with rig.RealtimeThread() as realtime:
        pacer.start()
        t0 = pacer.t0
        for i in range(steps):
            due = pacer.wait(i)
            begun = clock()
            y = plant.measure(i)
            u = step(y, seed_reference((k0 + i) * dt), elapsed)
            plant.advance(u)
            starts[i] = begun - t0
            elapsed = (clock() - due) * 1e-9
    paced_segment.realtime = realtime.granted
    return starts


def cycle_figures(starts: np.ndarray, period_ns: int) -> tuple[float, float]:
    """(p99 of the start-to-start cycle time, largest |cycle time - period|), in us."""
    cycles = np.diff(starts) / 1e3
    return float(np.percentile(cycles, 99)), float(np.abs(cycles - period_ns / 1e3).max())


def measure(quick: bool = False) -> dict[str, float]:
    from mrac_telemetry.config import builtin
    from mrac_telemetry.step_api import StepController

    rig = rig_example()
    rig.prepare_realtime()  # as the example does, where the OS allows
    cfg = builtin("recommended").with_overrides({"dt": 1.0 / rig.RATE_HZ})
    seconds, rounds = (1.0, 2) if quick else (3.0, 4)
    period_ns = round(cfg.dt * 1e9)
    results: dict[str, list[tuple[float, float]]] = {"off": [], "recording": []}
    opening: list[float] = []
    with tempfile.TemporaryDirectory(prefix="mrac-bench-rig-") as tmp:
        off = StepController(cfg)
        paced_segment(rig, off, cfg, 0.2)  # warm: first calls, first pages
        for i in range(rounds):
            off.reset()
            results["off"].append(cycle_figures(paced_segment(rig, off, cfg, seconds), period_ns))
            with StepController(cfg, record_to=Path(tmp) / f"rec{i}") as recording:
                # the first second after the recording opens (the writer thread starting its sinks), apart
                opening.append(cycle_figures(paced_segment(rig, recording, cfg, 1.0), period_ns)[1])
                results["recording"].append(cycle_figures(paced_segment(rig, recording, cfg, seconds), period_ns))
    out = {}
    for mode, figures in results.items():
        out[f"rig_cycle_p99_us_{mode}"] = statistics.median(p99 for p99, _ in figures)
        out[f"rig_cycle_max_dev_us_{mode}"] = statistics.median(dev for _, dev in figures)
    out["rig_recording_adds_p99_us"] = out["rig_cycle_p99_us_recording"] - out["rig_cycle_p99_us_off"]
    out["rig_cycle_max_dev_us_rec_opening"] = statistics.median(opening)
    out["rig_loop_sched_fifo"] = 1.0 if paced_segment.realtime else 0.0
    return out
