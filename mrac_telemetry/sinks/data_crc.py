"""The data section's crc32 from its parts, each taken where its bytes are read anyway: :class:`DataCrcParts`.

The reader checks DataEnd's crc32 of every byte before it. On its own thread (the reader's ``_CrcJob``)
that pass maps every page of the file and gives it back, and the chunks' decode then maps the same
pages again: on a 1 h log (817 MB) the crc thread spent 165-190 ms of CPU, half of it in the kernel
mapping and unmapping pages, for 39 ms of crc (``bench.verify_floor``). Here the data section is cut at
each chunk record's offset: the decode worker takes the crc of the part that begins at its chunk (the
chunk and the records after it, up to the next chunk) just before it decompresses that chunk, so its
pages are mapped once and are still in cache for zstd. The parts are combined in file order
(``crc32_combine``) when the result is asked; a part no worker took (a chunk left out of the pass, a
pass stopped early, the bytes before the first chunk) is computed then, on the asking thread.

The result is the crc32 of the same bytes, whoever computed each part: the check, its sentence and
its place among the problems are the reader's as before.
"""

from __future__ import annotations

from isal.isal_zlib import crc32, crc32_combine

from ..errors import ArgumentError


class DataCrcParts:
    """crc32 of buf[:end], as the parts [0, starts[0]), [starts[0], starts[1]), ..., [starts[-1], end);
    ``stated``: DataEnd's crc; ``slot``: where its sentence goes among the problems (as ``_CrcJob``'s)."""

    def __init__(self, buf, end: int, stated: int, slot: int, starts: list[int]):
        bounds = [0, *starts, end]
        if any(b <= a for a, b in zip(bounds, bounds[1:])):
            raise ArgumentError(f"the parts' starts must rise strictly between 0 and {end}")
        self.buf, self.end, self.stated, self.slot = buf, end, stated, slot
        self._bounds = bounds
        self._parts: list[int | None] = [None] * (len(self._bounds) - 1)
        self._index = {start: i for i, start in enumerate(bounds[1:-1], 1)}  # a chunk's offset -> its part

    def take(self, view, start: int) -> None:
        """The crc of the part that begins at ``start`` (a chunk record's offset), read from ``view`` (the file, or a
        memoryview of it); nothing when no part begins there."""
        i = self._index.get(start)
        if i is not None and self._parts[i] is None:
            self._parts[i] = crc32(view[start : self._bounds[i + 1]])

    def result(self) -> int:
        """The crc32 of buf[:end]: the parts in file order, those no worker took computed here."""
        crc = 0
        with memoryview(self.buf) as view:
            for i, part in enumerate(self._parts):
                lo, hi = self._bounds[i], self._bounds[i + 1]
                crc = crc32_combine(crc, crc32(view[lo:hi]) if part is None else part, hi - lo)
        return crc
