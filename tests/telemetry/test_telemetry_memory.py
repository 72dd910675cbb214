"""Bounded: the loop allocates nothing per step with telemetry on, and the writer's memory is flat."""

from __future__ import annotations

import tracemalloc

import attrs
import numpy as np
from support import AllocationCounter
from telemetry.telemetry_support import truncated

from mrac_telemetry.config import builtin
from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.telemetry.recorder import record_run

HYBRID = builtin("recommended")


def nrt_allocations(steps: int, folder) -> int:
    scenario = truncated(make_scenario("bias", HYBRID), steps)
    with AllocationCounter() as counter:
        record_run(HYBRID, scenario, folder)
    return counter.allocations


def test_nrt_allocations_do_not_grow_with_steps(tmp_path):
    """A 5x longer recorded run makes exactly as many NRT allocations (none per step)."""
    nrt_allocations(500, tmp_path / "warm")  # compilation and first-use caches
    short = nrt_allocations(2_000, tmp_path / "short")
    long = nrt_allocations(10_000, tmp_path / "long")
    assert short == long == 0


def traced_peak(cfg, scenario, folder) -> int:
    tracemalloc.start()
    try:
        record_run(cfg, scenario, folder, keep_samples=False)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_writer_memory_is_flat_in_run_length(tmp_path):
    """Without keeping samples, a 5x longer run peaks higher by at most the MCAP writer's chunks in flight (keeping
    the 120,000 more samples would add 39 MB).

    The writer holds up to IN_FLIGHT + 1 chunks, each raw and compressed, while its threads compress; how deep
    that queue gets depends on how the threads are scheduled, and a longer run has more chances to reach it
    (a fixed 5 MB failed at 6.4 MB on a CI run)."""
    from mrac_telemetry.sinks.mcap_format import IN_FLIGHT

    cfg = HYBRID.with_overrides({"dt": 0.001, "telemetry.pre_window": 0.1, "telemetry.post_window": 0.1})
    base = make_scenario("nominal", cfg)
    exo = np.tile(base.exo, 2)
    traced_peak(cfg, attrs.evolve(base, exo=exo[:1_000].copy()), tmp_path / "warm")
    short = traced_peak(cfg, attrs.evolve(base, exo=exo[:30_000].copy()), tmp_path / "short")
    long = traced_peak(cfg, attrs.evolve(base, exo=exo[:150_000].copy()), tmp_path / "long")
    in_flight = (IN_FLIGHT + 1) * 2 * cfg.telemetry.mcap_chunk_size
    kept = (150_000 - 30_000) * sample_dtype(cfg.adaptation.dimension).itemsize
    assert in_flight < kept / 3  # the bound still tells a writer that keeps its samples from one that does not
    assert long - short < in_flight


def test_rerun_sink_frees_each_block_once_written(tmp_path, monkeypatch):
    """The block columns RerunSink hands the SDK live in Arrow's memory (tracemalloc does not see it): after
    each block of a 12-block run, Arrow holds only the block just queued (the one before is written, freed)."""
    import pyarrow as pa

    from mrac_telemetry.record_layout import sample_dtype
    from mrac_telemetry.sinks import rerun_sink

    held = []
    flush = rerun_sink.RerunSink._flush

    def watched(self):
        flush(self)
        held.append(pa.total_allocated_bytes())

    monkeypatch.setattr(rerun_sink.RerunSink, "_flush", watched)
    cfg = HYBRID.with_overrides({"dt": 0.001, "telemetry.pre_window": 0.1, "telemetry.post_window": 0.1})
    base = make_scenario("nominal", cfg)
    steps = 12 * rerun_sink.FLUSH_ROWS
    record_run(cfg, attrs.evolve(base, exo=np.tile(base.exo, 2)[:steps].copy()), tmp_path, keep_samples=False)
    block = rerun_sink.FLUSH_ROWS * sample_dtype(2).itemsize
    assert len(held) >= 12 and max(held) < 1.5 * block, [round(h / block, 2) for h in held]
