"""An mrac-telemetry MCAP log as consecutive sample blocks, chunk by chunk: memory is one
chunk (plus the events), however long the log. :func:`open_mcap_blocks`.

The scan of the data section, the records' meaning and the config are the reader's
(:mod:`.mcap_reader`): this module only replaces where decoded samples go (handed out per
chunk instead of gathered) and skips the event windows (verify does not need them). The
file's pages behind the pass are given back as it goes. A file with any damage is not for
this pass (``damaged``): read it whole with :func:`.mcap_reader.read_mcap`, which says what
was lost.
"""

from __future__ import annotations

import mmap
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import numpy as np
import zstandard

from ..errors import ChunkError, LogFormatError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE
from mcap.opcode import Opcode

from .mcap_format import MAGIC, chunk_head, chunk_payload, iter_records, read_footer
from .mcap_reader import _decode_fixed, _Reader
from .mcap_sink import LOG_TOPIC


AHEAD = 4  # chunks decoded ahead of the consumer (~1 MB each uncompressed)
RELEASE_BYTES = 16 << 20


def release_pages(buf: mmap.mmap, released: int, upto: int, at_least: int = RELEASE_BYTES) -> int:
    """Give back the mapped pages of ``buf`` in [released, upto) once they span ``at_least`` bytes."""
    end = upto // mmap.PAGESIZE * mmap.PAGESIZE
    if end - released > at_least or (at_least == 0 and end > released):
        buf.madvise(mmap.MADV_DONTNEED, released, end - released)
        return end
    return released


class _BlockReader(_Reader):
    def __init__(self, path: Path, buf):
        super().__init__(path, buf)
        self._pending: list[np.ndarray] = []
        self.samples_read = 0
        self.windows_read = 0

    def scan(self) -> None:
        """The reader's scan of the data section, giving back the file's pages behind it.

        Each record header read maps the pages around it (the kernel's fault-around): over a
        long log that is about 90 kB per chunk resident, 1.5 GB for 10 h, unless released.
        """
        if self.size < len(MAGIC) or bytes(self.buf[: len(MAGIC)]) != MAGIC:
            self.fail("not an MCAP file (the first 8 bytes are not the MCAP magic)", 0)
        end = len(MAGIC)
        released = 0
        for op, offset, length in iter_records(self.buf, len(MAGIC)):
            end = offset + 9 + length
            if op == Opcode.CHUNK:
                self.chunks.append(chunk_head(self.buf, offset))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.HEADER):
                self._register(op, self.buf[offset + 9 : end], offset)
            elif op == Opcode.DATA_END:
                self.complete = True
                break
            elif op == Opcode.FOOTER:
                break
            released = release_pages(self.buf, released, offset)
        release_pages(self.buf, released, end, 0)
        footer = read_footer(self.buf)
        if footer is not None and footer.summary_start:
            self._read_summary(footer, end)
        if not self.complete:
            if footer is None:
                self._truncated(end)
            else:
                self._interrupted(end, footer)

    def _append(self, records: np.ndarray) -> None:
        self._pending.append(records)
        self.samples_read += len(records)

    def _window(self, payload, head) -> None:
        self.windows_read += 1


class McapBlocks:
    """``blocks()`` yields sample arrays in file order; after it, ``events`` and ``gaps``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise LogFormatError(f"cannot open: {exc.strerror}", path=str(self.path)) from exc
        if self.path.stat().st_size == 0:
            self._file.close()
            raise LogFormatError("the file is empty", path=str(self.path))
        self._buf = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        self._reader = _BlockReader(self.path, self._buf)
        self._reader.scan()
        self.metadata = self._reader._run_metadata()
        self.config = self._reader._config()
        self.scenario = self._reader._scenario()
        self._done = False
        self._released = 0

    def blocks(self) -> Iterator[np.ndarray]:
        """Samples chunk by chunk; two workers decompress and decode a few chunks ahead (GIL released)."""
        reader = self._reader
        layout = reader._sample_message_layout()
        local = threading.local()

        def inflate(head):
            if not hasattr(local, "dctx"):  # a decompressor is not shared between threads
                local.dctx = zstandard.ZstdDecompressor()
            try:
                raw = chunk_payload(self._buf, head, local.dctx, check_crc=False)
            except ChunkError as exc:
                return exc, None
            return raw, _decode_fixed(raw, layout)

        with ThreadPoolExecutor(max_workers=2) as pool:
            pending: deque = deque()
            for head in reader.chunks:
                pending.append((head, pool.submit(inflate, head)))
                if len(pending) > AHEAD:
                    yield from self._take(*pending.popleft())
            while pending:
                yield from self._take(*pending.popleft())
        self._done = True

    def _take(self, head, future) -> Iterator[np.ndarray]:
        reader = self._reader
        raw, records = future.result()
        if isinstance(raw, ChunkError):
            reader.chunks_lost += 1
            reader._lost(head.offset, f"the chunk at offset {head.offset} is damaged ({raw})")
            return
        if records is not None:
            reader._append(records)
        else:
            reader._walk(raw, head)
        yield from reader._pending
        reader._pending.clear()
        self._released = release_pages(self._buf, self._released, head.offset)  # decoded: not needed again

    @property
    def events(self) -> np.ndarray:
        self._require_done()
        indices = sorted(self._reader.events)
        return np.concatenate([self._reader.events[i] for i in indices]) if indices else np.zeros(0, EVENT_DTYPE)

    @property
    def gaps(self) -> list[tuple[int, int]]:
        return [(int(ev["step"]), int(ev["count"])) for ev in self.events if ev["kind"] == EV_TELEMETRY_GAP]

    @property
    def damaged(self) -> bool:
        """True when anything was lost or does not add up (the whole-file reader must judge it)."""
        self._require_done()
        r = self._reader
        if r.problems or not r.complete:
            return True
        indices = sorted(r.events)
        if indices and indices != list(range(indices[-1] + 1)):
            return True
        if r.stats is not None:
            got = r.samples_read + len(r.events) + r.windows_read
            log_channel = [c.id for c in r.channels.values() if c.topic == LOG_TOPIC]
            got += sum(r.stats.channel_message_counts.get(c, 0) for c in log_channel)
            return got != r.stats.message_count
        return False

    def _require_done(self) -> None:
        if not self._done:
            raise LogFormatError("the samples have not all been read yet", path=str(self.path))

    def close(self) -> None:
        self._buf.close()
        self._file.close()


def open_mcap_blocks(path: str | Path) -> McapBlocks:
    """The log at ``path`` ready for one pass of :meth:`McapBlocks.blocks`."""
    return McapBlocks(path)
