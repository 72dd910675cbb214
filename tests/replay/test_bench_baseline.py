"""The sweep benchmark's numpy baseline computes what the kernel computes (else its figure means nothing)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from support import ROOT


@pytest.fixture(scope="module")
def bench_sweep():
    spec = importlib.util.spec_from_file_location("bench_sweep", ROOT / "bench" / "bench_sweep.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_numpy_baseline_matches_kernel_resets(bench_sweep):
    """For grid configurations with 0, 1 and 2 resets the numpy baseline gives the kernel's reset steps."""
    cfg, dtype, inputs = bench_sweep.seed_inputs()
    grid = bench_sweep.threshold_grid(cfg)
    picks = (0, 137, 512, 999, 455)
    bench_sweep.check_numpy_baseline(grid, dtype, inputs, picks)  # raises on a mismatch
    from replay.sweep import parameter_records, run_kernel

    prms, states = parameter_records([grid[i] for i in picks])
    counts = sorted({len(run_kernel(prms, states, inputs, dtype).reset_steps(c)) for c in range(len(picks))})
    assert len(counts) >= 2  # the picks differ in their decisions: the check is not vacuous


def test_numpy_baseline_refuses_other_families(bench_sweep):
    """The baseline covers the seed family only and says so."""
    from mrac_telemetry.config import builtin
    from replay.sweep import parameter_records

    prms, _ = parameter_records([builtin("recommended")])
    y = np.zeros(3)
    with pytest.raises(ValueError, match="seed family only"):
        bench_sweep.numpy_sweep(prms, (y, y, np.full(3, np.inf), y, np.zeros(3, np.uint8)))
