"""Helpers shared by the test modules (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"

# snapshot: the seed run's soft-reset steps (t = 43.30 s and 58.40 s at dt = 0.01), as in every reference
# CSV under tests/golden/; regenerate with `python -m mrac_telemetry.cli replay verify
# tests/golden/seed_python.csv --json` (field reset_steps).
SNAPSHOT_SEED_RESET_STEPS = [4330, 5840]
# snapshot: the seed scenario's length in steps (duration / dt of the seed config); regenerate with
# `python -c "from mrac_telemetry.config import builtin; c = builtin('seed'); print(round(c.duration / c.dt))"`.
SNAPSHOT_SEED_STEPS = 12000


def ulp_distance(a, b) -> np.ndarray:
    """Distance in units in the last place between float64 arrays."""
    ia = np.asarray(a, np.float64).view(np.int64)
    ib = np.asarray(b, np.float64).view(np.int64)
    ia = np.where(ia < 0, np.int64(-(2**63)) - ia, ia)
    ib = np.where(ib < 0, np.int64(-(2**63)) - ib, ib)
    return np.abs(ia - ib)


class AllocationCounter:
    """Counts numba NRT allocations inside a ``with`` block (``.allocations``)."""

    def __init__(self):
        from numba.core.runtime import _nrt_python

        self._nrt = _nrt_python
        self.allocations = 0

    def _now(self) -> int:
        return self._nrt.memsys_get_stats_alloc() + self._nrt.memsys_get_stats_mi_alloc()

    def __enter__(self):
        self._nrt.memsys_enable_stats()
        self._before = self._now()
        return self

    def __exit__(self, *exc):
        self.allocations = self._now() - self._before
        return False
