"""numpy's ``sum`` of a float64 array, fed block by block: the same bits as ``np.sum`` of the whole array.

``np.add.reduce`` of a contiguous float64 array sums pairwise: a run of at most 128 values with
eight interleaved accumulators, longer ones split in two halves (the first a multiple of 8 long)
summed recursively. Its bits depend on the array's length, so a block-wise sum of the same
values is not the whole sum; this one is, given the length in advance. The recursion is walked
with an explicit stack; one partial run of at most 128 values is carried between blocks.
A test pins it against ``np.sum`` on many lengths.
"""

from __future__ import annotations

import numpy as np

from mrac_telemetry.errors import ArgumentError
from mrac_telemetry.kernel._jit import jit

LEAF = 128  # numpy's PW_BLOCKSIZE
STACK = 64
# ctl words
_DEPTH, _FILL, _LEAF_N, _DONE = 0, 1, 2, 3


@jit
def _split(n):
    n2 = n // 2
    return n2 - n2 % 8


@jit
def _leaf_sum(a, n):
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    m = n - n % 8
    for i in range(8, m, 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(m, n):
        res += a[i]
    return res


@jit
def _descend(n, sizes, phase, ctl):
    """Push the internal nodes from a node of size n down its left edge; the leaf's size."""
    while n > LEAF:
        d = ctl[_DEPTH]
        sizes[d] = n
        phase[d] = 0
        ctl[_DEPTH] = d + 1
        n = _split(n)
    return n


@jit
def _feed(values, buf, sizes, phase, left, ctl, result):
    for v in values:
        f = ctl[_FILL]
        buf[f] = v
        f += 1
        if f < ctl[_LEAF_N]:
            ctl[_FILL] = f
            continue
        ctl[_FILL] = 0
        val = _leaf_sum(buf, f)
        while True:
            d = ctl[_DEPTH]
            if d == 0:
                result[0] = val
                ctl[_DONE] = 1
                break
            top = d - 1
            if phase[top] == 0:
                left[top] = val
                phase[top] = 1
                ctl[_LEAF_N] = _descend(sizes[top] - _split(sizes[top]), sizes, phase, ctl)
                break
            val = left[top] + val
            ctl[_DEPTH] = top


class PairwiseSum:
    """The pairwise sum of ``total`` float64 values given in consecutive blocks (``feed``), as ``np.sum``."""

    def __init__(self, total: int):
        self.total = int(total)
        self.seen = 0
        self._buf = np.zeros(LEAF, np.float64)
        self._sizes = np.zeros(STACK, np.int64)
        self._phase = np.zeros(STACK, np.int8)
        self._left = np.zeros(STACK, np.float64)
        self._ctl = np.zeros(4, np.int64)
        self._result = np.zeros(1, np.float64)
        if self.total:
            self._ctl[_LEAF_N] = _descend(self.total, self._sizes, self._phase, self._ctl)

    def feed(self, values) -> None:
        values = np.ascontiguousarray(values, np.float64)
        self.seen += len(values)
        if self.seen > self.total:
            raise ArgumentError(f"{self.seen} values fed to a pairwise sum of {self.total}")
        if len(values):
            _feed(values, self._buf, self._sizes, self._phase, self._left, self._ctl, self._result)

    @property
    def value(self) -> float:
        if self.seen != self.total:
            raise ArgumentError(f"{self.seen} of {self.total} values fed")
        return 0.0 + float(self._result[0]) if self.total else 0.0
