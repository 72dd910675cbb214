"""Placement of the arrays a compiled loop works on, so that its speed does not depend on
where the allocator happened to put them.

numpy only promises 16-byte alignment, and small arrays land anywhere on the heap. The
loop reads and writes the same few records every step (parameters, state, plant state,
scratch, ring control words) while it streams through the exogenous inputs and the sample
ring; for some placements of the plant's delay line relative to those streams, loads wait
on unrelated stores whose addresses agree in their low 12 bits (4K aliasing), and a
process ran the seed ~1.7x slower (105 against 61 ns/step, reproduced by moving the arrays
alone). :func:`place` puts a loop's small arrays in one page-aligned block, each on its own
cache lines, in a fixed order, so every process sees the same placement; large arrays
(:func:`aligned_zeros`) start on a page.
"""

from __future__ import annotations

import numpy as np

PAGE = 4096
LINE = 64


def _aligned_bytes(nbytes: int, align: int) -> np.ndarray:
    raw = np.zeros(nbytes + align, np.uint8)
    start = -raw.ctypes.data % align
    return raw[start : start + nbytes]


def aligned_zeros(shape, dtype, align: int = PAGE) -> np.ndarray:
    """np.zeros(shape, dtype) whose data starts on an ``align``-byte boundary."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape))
    return _aligned_bytes(count * dtype.itemsize, align).view(dtype).reshape(shape)


def place(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Copies of ``arrays`` in one page-aligned block, in order, each starting on a cache line."""
    offsets = []
    end = 0
    for a in arrays:
        offsets.append(end)
        end += -(-a.nbytes // LINE) * LINE
    block = _aligned_bytes(max(end, LINE), PAGE)
    out = []
    for a, offset in zip(arrays, offsets):
        copy = block[offset : offset + a.nbytes].view(a.dtype).reshape(a.shape)
        copy[...] = a
        out.append(copy)
    return tuple(out)
