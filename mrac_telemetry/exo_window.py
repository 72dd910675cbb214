"""A sliding window over a scenario's exogenous rows, indexed by absolute step.

The compiled loop reads ``exo[k]`` for the absolute step ``k``. For a scenario whose rows
are generated block by block, the window is a reserved (not committed) address range of
the whole run's size: only the pages of the rows generated for the current chunk are ever
touched, and the pages behind the loop are given back to the system once it has passed
them, so resident memory is one chunk however long the run.
"""

from __future__ import annotations

import mmap

import numpy as np

from .record_layout import EXO_DTYPE
from .scenarios import Scenario

CHUNK_BLOCKS = 32  # loop blocks per generated chunk: generation cost amortized, ~5 MB resident at 2048-step blocks
_MAP_NORESERVE = 0x4000  # Linux: reserve address space without committing swap for it


class ExoWindow:
    """``cover(k0, k1)``: an array whose rows k0..k1-1 (absolute steps) hold the scenario's inputs."""

    def __init__(self, scenario: Scenario, block_size: int):
        self.steps = scenario.steps
        self._whole = scenario.exo if scenario.materialized else None
        if self._whole is not None:
            return
        self._stream = scenario.open()
        self._chunk = block_size * CHUNK_BLOCKS
        size = max(self.steps * EXO_DTYPE.itemsize, 1)
        flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _MAP_NORESERVE
        self._map = mmap.mmap(-1, size, flags=flags, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        self._rows = np.frombuffer(self._map, EXO_DTYPE, count=self.steps)
        self._generated = 0  # rows 0.._generated-1 have been produced
        self._released = 0  # bytes 0.._released-1 have been given back

    def cover(self, k0: int, k1: int) -> np.ndarray:
        if self._whole is not None:
            return self._whole
        while self._generated < k1:
            hi = min(self.steps, self._generated + self._chunk)
            self._stream.fill(self._rows[self._generated : hi])
            self._generated = hi
        self._release_before(k0)
        return self._rows

    def _release_before(self, k: int) -> None:
        page = mmap.PAGESIZE
        end = (k * EXO_DTYPE.itemsize) // page * page
        if end - self._released >= self._chunk * EXO_DTYPE.itemsize:
            self._map.madvise(mmap.MADV_DONTNEED, self._released, end - self._released)
            self._released = end

    def close(self) -> None:
        if self._whole is None:
            del self._rows
            self._map.close()
