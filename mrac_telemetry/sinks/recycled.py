"""Memory for decoded records that the process keeps and hands out again: :func:`recycled_records`.

Fresh memory is the dearest part of reading a log on a virtual machine: each page is zeroed by
the kernel when first touched, and a page the guest gave back to its host is faulted in again
by the host (measured here: touching 40 MB freed half a second before took 100-800 ms; the
same 40 MB touched again at once, 10 ms). The reader decodes a log's samples into buffers of
this pool instead: a buffer is handed out again only once nothing refers to it any more (no
array, view or memoryview of it is alive), so a log read after another one is decoded into
pages the process already holds. What is handed out is an ordinary numpy array (a view of a
pooled buffer), writable and pickled as any other.

The pool keeps at most :data:`KEPT_BYTES`; a larger request is an ordinary new array. The
decoder writes every byte of the records it returns (:mod:`.mcap_decode`), so the old contents
of a buffer never show.
"""

from __future__ import annotations

import mmap
import os
import sys
import threading
import weakref

import numpy as np

KEPT_BYTES = 256 << 20
SMALL_PAGES_FROM = 4 << 20  # numpy's own threshold for asking for huge pages
_GRAIN = 1 << 16  # buffer sizes are rounded up to this, so a chunk a little larger still fits


def _references(buffers: list[np.ndarray], i: int) -> int:
    return sys.getrefcount(buffers[i])


_UNUSED = _references([np.empty(1, np.uint8)], 0)  # the count of a buffer only the pool refers to


class RecycledMemory:
    """Buffers handed out as record arrays and taken back once nothing refers to them (thread-safe)."""

    def __init__(self, kept_bytes: int = KEPT_BYTES):
        self.kept_bytes = kept_bytes
        self._buffers: list[np.ndarray] = []
        self._lock = threading.Lock()
        alive = weakref.ref(self)  # the fork hook does not keep a pool (and its buffers) alive
        os.register_at_fork(after_in_child=lambda: alive() is not None and alive()._forked())

    def _forked(self) -> None:
        """A forked child starts with an empty pool and a free lock (another thread may have held it)."""
        self._buffers = []
        self._lock = threading.Lock()

    def records(self, n: int, dtype) -> np.ndarray:
        """``n`` records of ``dtype`` with arbitrary contents: in a buffer no longer used when one fits."""
        dtype = np.dtype(dtype)
        size = max(n * dtype.itemsize, 1)
        with self._lock:
            buf = self._free_fit(size)
            if buf is None:
                buf = self._new(size)
        return buf[: n * dtype.itemsize].view(dtype)

    def _free_fit(self, size: int) -> np.ndarray | None:
        """The smallest unused buffer of at least ``size`` bytes and not twice as large (so a small
        request does not hold a large buffer)."""
        best = None
        for i in range(len(self._buffers)):
            length = len(self._buffers[i])
            if size <= length <= 2 * size + _GRAIN and _references(self._buffers, i) <= _UNUSED:
                if best is None or length < len(self._buffers[best]):
                    best = i
        return None if best is None else self._buffers[best]

    def _new(self, size: int) -> np.ndarray:
        size = -(-size // _GRAIN) * _GRAIN
        buf = fresh_bytes(size)
        if size > self.kept_bytes:
            return buf
        while self.held_bytes() + size > self.kept_bytes and self._drop_one_unused():
            pass
        if self.held_bytes() + size <= self.kept_bytes:
            self._buffers.append(buf)
        return buf

    def _drop_one_unused(self) -> bool:
        for i in range(len(self._buffers)):
            if _references(self._buffers, i) <= _UNUSED:
                del self._buffers[i]
                return True
        return False

    def held_bytes(self) -> int:
        """The bytes of every buffer the pool holds, in use or not."""
        return sum(len(buf) for buf in self._buffers)

    def unused_bytes(self) -> int:
        """The bytes of the buffers nothing outside the pool refers to."""
        with self._lock:
            unused = [i for i in range(len(self._buffers)) if _references(self._buffers, i) <= _UNUSED]
            return sum(len(self._buffers[i]) for i in unused)

    def clear(self) -> None:
        """Give the unused buffers back (those in use leave the pool and are freed with their last array)."""
        with self._lock:
            self._buffers.clear()


def fresh_bytes(size: int) -> np.ndarray:
    """``size`` new bytes; from :data:`SMALL_PAGES_FROM` on, in 4 kB pages (numpy asks for 2 MB pages).

    Measured here on the first read of the 40 MB bench log in a fresh process (two series of 12
    and 15 processes): in 2 MB pages 53-1,119 and 38-316 ms, up to 520 ms of it in the kernel
    zeroing huge pages the host had to fault in; in 4 kB pages 73-142 and 37-70 ms. Recycled
    memory faults neither way.
    """
    if size < SMALL_PAGES_FROM or not hasattr(mmap, "MADV_NOHUGEPAGE"):
        return np.empty(size, np.uint8)
    memory = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE)  # private: a forked child does not share it
    memory.madvise(mmap.MADV_NOHUGEPAGE)
    return np.frombuffer(memory, np.uint8)  # views of it have this array as their base (the pool counts them)


POOL = RecycledMemory()


def recycled_records(n: int, dtype) -> np.ndarray:
    """``n`` records of ``dtype`` from the process's pool (:class:`RecycledMemory`); contents arbitrary."""
    return POOL.records(n, dtype)
