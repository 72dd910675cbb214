"""Reads an mrac-telemetry MCAP log into numpy, crash-tolerant: :func:`read_mcap`.

:func:`read_mcap` walks the data section record by record, so a file without summary or
footer (a crashed writer) reads like a complete one up to its last intact chunk, and the
returned :class:`~mrac_telemetry.telemetry.decoded_log.DecodedLog` says what was lost. The
channels and metadata it reads are the ones :mod:`.mcap_sink` writes.
"""

from __future__ import annotations

import json
import mmap
import struct
import threading
from collections import deque
from concurrent.futures import wait as wait_all
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from isal.isal_zlib import crc32
from mcap.opcode import Opcode

from ..config import Config
from ..errors import ChunkError, ConfigError, LogFormatError, MalformedDataError, RecordError
from ..record_layout import (
    EV_TELEMETRY_GAP,
    EVENT_DTYPE,
    INPUT_DTYPE,
    check_schema_version,
    sample_dtype,
    widened_samples,
)
from ..telemetry.decoded_log import Damage, DecodedLog
from ..telemetry.log_checks import (
    StepWatch,
    carries_window,
    checked_labels,
    declared_problems,
    first_break,
    metadata_problems,
    step_problems,
    window_kinds,
)
from ..telemetry.schema_upgrade import upgraded_samples
from ..telemetry.sink import LOG_FORMAT, interruption_statement
from . import protobuf as pb
from .data_crc import DataCrcParts
from .mcap_decode import ChunkDecoder
from .mcap_format import (
    _RECORD_HEAD,
    MAGIC,
    MESSAGE_HEADER,
    ChunkHead,
    chunk_head,
    chunk_payload,
    iter_records,
    kept_pool,
    message_layout,
    opcode_name,
    parse,
    read_footer,
    self_checked,
    split_message,
)
from .mcap_sink import EVENT_TOPIC, INPUTS_TOPIC, SAMPLE_TOPIC, WINDOW_TOPIC
from .mcap_views import WireViews, wire_views
from .recycled import recycled_records
from .zstd_into import decompressed_into, decompressed_into_scratch

_FOOTER = struct.Struct("<BQQQI")
_CHANNEL_ID = struct.Struct("<H")  # a MessageIndex record begins with its channel id
_DATA_SECTION_OPS = frozenset(
    (
        Opcode.HEADER,
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.MESSAGE,
        Opcode.CHUNK,
        Opcode.MESSAGE_INDEX,
        Opcode.ATTACHMENT,
        Opcode.METADATA,
        Opcode.DATA_END,
        Opcode.FOOTER,
    )
)
_RESYNC_OPS = frozenset(
    (
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.CHUNK,
        Opcode.MESSAGE_INDEX,
        Opcode.ATTACHMENT,
        Opcode.METADATA,
        Opcode.DATA_END,
    )
)
_RESYNC_WINDOW = 1 << 20  # bytes searched for the next record after bytes that are none


def _fits(buf, offset: int, size: int) -> int | None:
    """End of the record at ``offset`` when its length fits the file, else None."""
    (length,) = struct.unpack_from("<Q", buf, offset + 1)
    end = offset + 9 + length
    return end if end <= size else None


_CRC_BLOCK = 1 << 24


_KEPT_MAPPED = 256 << 20  # a whole read of a file up to this size keeps the pages the crc mapped (see _CrcJob)


class _CrcJob:
    """crc32 of buf[:end] on the process's crc thread (:func:`~.mcap_format.kept_pool`); ``slot``: where its
    sentence goes among the problems.

    With ``release`` the pages it has read are given back as it goes: resident memory stays one
    block however long the file (the chunks' decode maps them again). A whole read of a smaller
    file keeps them (its samples take more memory than the file): the workers then find the
    chunks mapped instead of faulting every page in a second time (measured: 2.5 ms of 48 a read).
    """

    def __init__(self, buf, end: int, stated: int, slot: int, release: bool = True):
        self.end, self.stated, self.slot, self.release = end, stated, slot, release
        self._future = kept_pool("mcap-data-crc", 1).submit(self._run, buf)

    def _run(self, buf) -> int:
        crc = 0
        with memoryview(buf) as view:
            for lo in range(0, self.end, _CRC_BLOCK):
                hi = min(self.end, lo + _CRC_BLOCK)
                crc = crc32(view[lo:hi], crc)
                if self.release and hi - lo >= mmap.PAGESIZE and isinstance(buf, mmap.mmap):
                    buf.madvise(mmap.MADV_DONTNEED, lo, (hi - lo) // mmap.PAGESIZE * mmap.PAGESIZE)
        return crc

    def result(self) -> int:
        return self._future.result()

    def matched(self) -> bool:
        """The crc is computed and is the one stated (False while it runs)."""
        future = self._future
        return (
            future.done() and not future.cancelled() and future.exception() is None and future.result() == self.stated
        )


_DECODING = 2  # threads that decompress and decode chunks
_DECOMPRESSORS = threading.local()  # a zstd decompressor is not shared between threads; each worker keeps its own


class _Reader:
    """One pass over an MCAP file: data section records, chunks, then the run."""

    def __init__(self, path: Path, buf):
        self.path = path
        self.buf = buf
        self.size = len(buf)
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.chunks: list[ChunkHead] = []
        # each chunk's channels as its MessageIndex records (or the summary's ChunkIndex) name them: a chunk whose
        # index names no sample channel gets no room in the shared sample array (samples it does hold still count)
        self.indexed_channels: dict[int, set[int]] = {}
        self._indexing: int | None = None  # the offset of the last Chunk record walked: its MessageIndex follow
        self.library = ""
        self.problems: list[str] = []
        self.bytes_lost = 0
        self.chunks_lost = 0
        self.events_missing = 0  # event records whose index is absent below the last one read
        self.first_bad: int | None = None
        self.complete = False  # the data section ended with DataEnd
        self.data_end: int | None = None  # offset of the DataEnd record
        self._data_crc_ok: bool | None = None  # None: not checked (no DataEnd, or crc 0)
        self._crc_pending: _CrcJob | None = None
        self.release_crc_pages = True  # the data crc's pass gives the file's pages back (see _CrcJob)
        # the data crc from parts the decode workers take as they go (data_crc.DataCrcParts), not on its own thread
        self.crc_by_parts = False
        self.stats = None
        self.summary_ok = False  # a summary section was found and its crc matched (or was 0)
        self.chunk_index_offsets: list[int] | None = None
        self.attachments: list[tuple[str, bytes, int]] = []  # name, data, offset (crc checked)
        self.checks: dict[str, dict[str, Any]] = {}
        self.footer_at: int | None = None
        self._out: np.ndarray | None = None  # samples, decoded in place
        self._n = 0
        self._shared: np.ndarray | None = None  # the sample array the workers decode into (read_chunks)
        self._limit: int | None = None  # samples may be written below this index (the current chunk's slot end)
        self._messages_read = 0
        self._next_step: int | None = 0  # the step after the samples so far when they are 0, 1, 2, ... (else None)
        self.events: dict[int, np.ndarray] = {}
        self.journal: list[np.ndarray] | None = None  # a rig's /mrac/inputs blocks, None without the channel
        self.journal_lost = 0
        self.windows: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}
        # iter_sample_blocks: samples handed out, not gathered, each with its steps' span (_step_span)
        self.streamed: list[tuple[np.ndarray, tuple[int, int] | None]] | None = None
        self.samples_streamed = 0
        self.keep_windows = True
        self.windows_skipped = 0
        self.window_flags: dict[int, bool] | None = None  # a streaming pass: event index -> window partial
        self.checked_scenario: dict[str, Any] | None = None  # streamed_checks: the scenario as run() returns it
        self.scanned = None  # called with each data-section record's offset as the scan passes it

    def fail(self, message: str, offset: int | None = None, cause: BaseException | None = None):
        raise LogFormatError(message, path=str(self.path), offset=offset) from cause

    def _lost(self, offset: int, sentence: str) -> None:
        self.problems.append(sentence)
        if self.first_bad is None or offset < self.first_bad:
            self.first_bad = offset

    def _check(self, name: str, passed: bool | None, detail: str) -> None:
        """Record one integrity check: ran (passed True/False) or did not run (passed None)."""
        self.checks[name] = {"ran": passed is not None, "passed": passed, "detail": detail}

    # ---------------------------------------------------------------- data section

    def scan(self) -> None:
        if self.size < len(MAGIC) or bytes(self.buf[: len(MAGIC)]) != MAGIC:
            self.fail("not an MCAP file (the first 8 bytes are not the MCAP magic)", 0)
        end = self._walk_data_section()
        if self.complete:
            footer = self._closing(end)
        else:
            footer = read_footer(self.buf)
            self._check("data_section_crc", None, "no DataEnd record: the data section's crc cannot be checked")
        if footer is not None and footer.summary_start:
            self._read_summary(footer, end)
        elif self.complete and footer is not None:
            self._lost(end, "the footer says the file has no summary section (a writer always writes one)")
            self._check("summary", False, "no summary section")
        if not self.complete:
            if footer is None:
                self._truncated(end)
            else:
                self._interrupted(end, footer)

    def _walk_data_section(self) -> int:
        """Every record of the data section; where bytes that are no record interrupt it, resynchronize."""
        p = len(MAGIC)
        while True:
            end = p
            foreign = False
            for op, offset, length in iter_records(self.buf, p):
                if op not in _DATA_SECTION_OPS:
                    foreign = True  # not a record a data section holds: inserted or damaged bytes
                    break
                end = offset + 9 + length
                if self.scanned is not None:
                    self.scanned(offset)
                if self._data_record(op, offset, length):
                    return end
            # a record whose length runs past the end is a cut, or a damaged length the summary bridges
            resumed = self._resync(end) if foreign else None
            if resumed is None:
                return end
            self.bytes_lost += resumed - end
            self._lost(
                end, f"{resumed - end} bytes at offset {end} are not MCAP records: skipped to the record at {resumed}"
            )
            p = resumed

    def _resync(self, start: int) -> int | None:
        """The first offset after ``start`` where two records a data section holds follow each other, each whole."""
        stop = min(self.size - 9, start + _RESYNC_WINDOW)
        if stop <= start + 1:
            return None
        window = np.frombuffer(self.buf[start + 1 : stop], np.uint8)
        for i in np.flatnonzero(np.isin(window, list(_RESYNC_OPS))):
            q = start + 1 + int(i)
            after = self._whole_record(q)
            if after is None:
                continue
            if self.buf[q] == Opcode.DATA_END or (after < self.size - 9 and self._whole_record(after) is not None):
                return q
        return None

    def _whole_record(self, q: int) -> int | None:
        """End of the record at ``q`` when its fields check out by their own structure, else None."""
        op = self.buf[q]
        end = _fits(self.buf, q, self.size)
        if end is None or op not in _RESYNC_OPS:
            return None
        length = end - q - 9
        if op == Opcode.DATA_END:
            return end if length == 4 else None
        if op == Opcode.CHUNK:
            try:
                chunk_head(self.buf, q)
            except ChunkError:
                return None
            return end
        if op == Opcode.MESSAGE_INDEX:
            if length < 6:
                return None
            (records,) = struct.unpack_from("<I", self.buf, q + 11)
            return end if records == length - 6 and records % 16 == 0 else None
        try:
            parse(op, self.buf[q + 9 : end])
        except RecordError:
            return None
        return end

    def _data_record(self, op: int, offset: int, length: int) -> bool:
        """Take one data-section record; True when it ends the data section."""
        end = offset + 9 + length
        if op == Opcode.CHUNK:
            self._indexing = offset
            try:
                self.chunks.append(chunk_head(self.buf, offset))
            except ChunkError as exc:
                self.chunks_lost += 1
                self.bytes_lost += 9 + length
                self._lost(offset, f"{exc}: the chunk is not read")
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.HEADER):
            self._register(op, self.buf[offset + 9 : end], offset)
        elif op == Opcode.MESSAGE_INDEX and self._indexing is not None and length >= 2:
            self.indexed_channels.setdefault(self._indexing, set()).add(
                _CHANNEL_ID.unpack_from(self.buf, offset + 9)[0]
            )
        elif op == Opcode.ATTACHMENT:
            self._attachment(self.buf[offset + 9 : end], offset)
        elif op == Opcode.DATA_END:
            self.complete = True
            self.data_end = offset
            self._check_data_crc(offset, self.buf[offset + 9 : end])
            return True
        elif op == Opcode.FOOTER:
            return True
        return False

    def _check_data_crc(self, offset: int, body) -> None:
        """DataEnd's crc32 of every byte before it (0: not computed, as the specification allows)."""
        if len(body) < 4:
            self._lost(offset, f"the DataEnd record at offset {offset} is too short to hold its crc")
            self._data_crc_ok = False
            self._check("data_section_crc", False, "DataEnd too short")
            return
        (stated,) = struct.unpack_from("<I", body, 0)
        if stated == 0:
            self._check("data_section_crc", None, "DataEnd states no crc (0)")
            return
        # the crc of the whole data section runs beside the chunks' decoding (ISA-L's crc32 releases the GIL);
        # its check and sentence keep the places they would have had here (see _settle_crc)
        self._check("data_section_crc", None, "pending")
        starts = [head.offset for head in self.chunks]
        if self.crc_by_parts and not self.problems and all(a < b for a, b in zip([0, *starts], [*starts, offset])):
            self._crc_pending = DataCrcParts(self.buf, offset, stated, len(self.problems), starts)
        else:
            self._crc_pending = _CrcJob(self.buf, offset, stated, len(self.problems), self.release_crc_pages)

    @property
    def data_crc_ok(self) -> bool | None:
        """The data section's crc matched (None: not checked); waits for the crc when it is still running."""
        self._settle_crc()
        return self._data_crc_ok

    def _settle_crc(self) -> None:
        job, self._crc_pending = self._crc_pending, None
        if job is None:
            return
        crc = job.result()
        self._data_crc_ok = crc == job.stated
        if not self._data_crc_ok:  # it cannot say where: the first bad offset stays what a local check found
            self.problems.insert(
                job.slot,
                f"the data section's crc32 is 0x{crc:08x}, DataEnd (offset {job.end}) says 0x{job.stated:08x}: "
                "bytes before it differ from what was written",
            )
        self._check("data_section_crc", self._data_crc_ok, f"crc32 0x{crc:08x}, DataEnd says 0x{job.stated:08x}")

    def close(self) -> None:
        """Wait for the crc still running (it reads the mapping) before the mapping is closed."""
        if isinstance(self._crc_pending, _CrcJob):  # parts not combined yet are nobody's work in progress
            self._crc_pending.result()

    def _closing(self, summary_start: int):
        """Summary, Footer and closing magic after DataEnd, walked record by record (nothing may follow)."""
        footer_at = None
        for op, offset, _length in iter_records(self.buf, summary_start):
            if op == Opcode.FOOTER:
                footer_at = offset
                break
        if footer_at is None:
            self._lost(
                summary_start,
                f"no Footer record after DataEnd (offset {summary_start}): the summary and footer are missing",
            )
            self._check("summary", False, "no footer")
            return None
        self.footer_at = footer_at
        if footer_at + _FOOTER.size > self.size:
            self._lost(footer_at, f"the Footer at offset {footer_at} runs past the end of the file")
            return None
        _, length, start, offsets_start, crc = _FOOTER.unpack_from(self.buf, footer_at)
        end = footer_at + 9 + length
        if length != 20:
            self._lost(footer_at, f"the Footer at offset {footer_at} has length {length}, not 20")
            return None
        if bytes(self.buf[end : end + 8]) != MAGIC:
            self._lost(end, f"the closing magic after the Footer (offset {end}) is missing or damaged")
        elif end + 8 != self.size:
            extra = self.size - end - 8
            self.bytes_lost += 0
            self._lost(end + 8, f"{extra} bytes of trailing garbage follow the closing magic (offset {end + 8})")
        detail = f"the file ends {self.size - end - 8} bytes after the closing magic"
        self._check("trailing_bytes", end + 8 == self.size, detail)
        if start and start != summary_start:
            self._lost(
                footer_at,
                f"the Footer says the summary starts at {start}, it starts after DataEnd at {summary_start}",
            )
            self._check("summary", False, "summary_start does not follow DataEnd")
            return None
        if start and crc:
            actual = crc32(self.buf[start : footer_at + 25])
            if actual != crc:
                self._lost(
                    start,
                    f"the summary section's crc32 is 0x{actual:08x}, the Footer says 0x{crc:08x}: "
                    "the summary is not used",
                )
                self._check("summary", False, "summary crc mismatch")
                return None
        from .mcap_format import Footer

        return Footer(start, offsets_start, crc)

    def _attachment(self, body, offset: int) -> None:
        """An Attachment record with its crc32 checked (fields per the MCAP specification)."""
        try:
            p = 16
            (n,) = struct.unpack_from("<I", body, p)
            name = bytes(body[p + 4 : p + 4 + n]).decode("utf-8")
            p += 4 + n
            (n,) = struct.unpack_from("<I", body, p)
            p += 4 + n
            (size,) = struct.unpack_from("<Q", body, p)
            p += 8
            if p + size + 4 != len(body):
                raise MalformedDataError(f"its data length {size} does not fill the record")
            data = bytes(body[p : p + size])
            (crc,) = struct.unpack_from("<I", body, p + size)
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            self._lost(offset, f"the Attachment record at offset {offset} is malformed ({exc})")
            return
        if crc and crc32(body[: p + size]) != crc:
            self._lost(offset, f"the attachment {name!r} at offset {offset} fails its crc32: its bytes were altered")
            return
        self.attachments.append((name, data, offset))

    def _register(self, op: int, body, offset: int) -> None:
        try:
            record = parse(op, body)
        except RecordError as exc:  # a record whose body does not parse: the file is damaged here
            if op == Opcode.METADATA:  # the metadata named in the run's own checks: say which is gone
                self._lost(offset, f"the Metadata record at offset {offset} is malformed ({exc}): it is not read")
                return
            self.fail(f"malformed {opcode_name(op)} record: {exc}", offset, exc)
        if op == Opcode.SCHEMA:
            self.schemas[record.id] = record
        elif op == Opcode.CHANNEL:
            self.channels[record.id] = record
        elif op == Opcode.METADATA:
            self.metadata[record.name] = dict(record.metadata)
        else:
            self.library = record.library

    def _truncated(self, end: int) -> None:
        rest = self.size - end
        if rest <= 0:
            where = f"the file ends at offset {end} after a complete record, without summary or footer: the writer did not finish"
        elif rest < 9:
            where = f"the file ends inside a record header at offset {end}: the writer did not finish (no summary or footer); the last {rest} bytes were not read"
        else:
            op, length = self.buf[end], int.from_bytes(self.buf[end + 1 : end + 9], "little")
            where = (
                f"the file ends inside a {opcode_name(op)} record at offset {end} (it needs {9 + length} bytes, {rest} are present): "
                f"the writer did not finish (no summary or footer); the {rest} bytes of that record were not read"
            )
            if op == Opcode.CHUNK:
                self.chunks_lost += 1
        self.bytes_lost += max(rest, 0)
        self._lost(end, where)

    def _interrupted(self, end: int, footer) -> None:
        """A complete file whose data section breaks off: the summary located what follows."""
        resumed = min([c.offset for c in self.chunks if c.offset > end] + [footer.summary_start])
        self.bytes_lost += resumed - end
        self._lost(
            end,
            f"the record at offset {end} is damaged (its length runs past the data section): "
            f"{resumed - end} bytes up to offset {resumed} were not read; later chunks were found through the summary",
        )

    def _read_summary(self, footer, data_end: int) -> None:
        """Statistics; and when the data section broke off, the chunks and metadata after the break."""
        if footer.summary_start >= self.size:
            self._lost(
                self.size,
                f"the Footer says the summary starts at {footer.summary_start}, past the end of the file",
            )
            return
        offsets: list[int] = []
        try:
            limit = self.footer_at if self.footer_at is not None else self.size - 8 - 29
            for op, offset, length in iter_records(self.buf, footer.summary_start, limit):
                body = self.buf[offset + 9 : offset + 9 + length]
                if op == Opcode.STATISTICS:
                    self.stats = parse(op, body)
                elif op == Opcode.CHUNK_INDEX:
                    chunk_start, channels = _chunk_index(body)
                    offsets.append(chunk_start)
                    self.indexed_channels.setdefault(chunk_start, set()).update(channels)
                    if not self.complete and data_end < chunk_start:
                        try:
                            self.chunks.append(chunk_head(self.buf, chunk_start))
                        except ChunkError as exc:
                            self.chunks_lost += 1
                            self._lost(data_end, f"the summary's chunk index points at a bad chunk: {exc}")
                elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                    # the data section lost its own copy (broken before it, or damaged): the summary repeats it
                    record = parse(op, body)
                    known = self.schemas if op == Opcode.SCHEMA else self.channels
                    if record.id not in known:
                        known[record.id] = record
                elif op == Opcode.METADATA_INDEX:
                    index = parse(op, body)
                    if index.name in self.metadata:
                        continue
                    # a record the data-section walk lost (broken there, or skipped): the index still knows it
                    if index.offset + index.length <= self.size and index.length >= 9 and index.offset >= len(MAGIC):
                        body = self.buf[index.offset + 9 : index.offset + index.length]
                        self._register(Opcode.METADATA, body, index.offset)
                    else:
                        self._lost(
                            data_end,
                            f"the summary's metadata index for {index.name!r} points past the end of the file",
                        )
        except RecordError as exc:
            self.stats = None
            self._lost(footer.summary_start, f"the summary section is malformed ({exc}): it is not used")
            self._check("summary", False, "malformed")
            return
        self.chunk_index_offsets = offsets
        self.summary_ok = True
        stats = "present" if self.stats else "absent"
        self._check("summary", True, f"{len(offsets)} chunk index entries, statistics {stats}")

    # ---------------------------------------------------------------- chunks

    def read_chunks(self) -> None:
        """Decode every chunk in file order into one sample array (see :meth:`_inflated`).

        Each chunk has a slot in that array as large as its bytes can hold samples; the
        workers decode a clean chunk straight into its slot, and the main thread only moves
        a chunk's samples down when the slots before it were not filled (event chunks).
        The workers read the compressed bytes through a view of the file, not a copy; the
        pass is closed (its workers done) before the view is released, whatever happens.
        """
        with memoryview(self.buf) as view:
            chunks = self._inflated(in_place=True, view=view)
            try:
                for head, future in chunks:
                    self._take_chunk(head, future)
            finally:
                chunks.close()

    def iter_sample_blocks(self, after_chunk=None, views: bool = False):
        """Public block iteration: (the samples of each chunk, their steps' span) in file order, handed out,
        not gathered. The span is (first, last) step when the steps run one by one, as the worker that decoded
        the chunk found them while they were in its cache (:func:`_step_span`); None when they do not, or
        when the chunk was not decoded by the compiled walk (then nothing is known of its steps).

        With ``views``, a chunk of sample messages only (the recorder's) is handed out as a view of its
        uncompressed bytes, not decoded (:mod:`.mcap_views`: rows of :attr:`~.mcap_views.WireViews.dtype`,
        not of the sample layout); the other chunks as without.

        Events are gathered as :meth:`read_chunks` gathers them, windows only counted.
        ``after_chunk(head)`` is called once a chunk is consumed (to give its pages back).
        After the pass, :meth:`streamed_checks` runs the integrity checks on what went by.
        """
        self.streamed, self.keep_windows = [], False
        # the workers read the compressed bytes through a view of the mapping: a slice of the mapping itself is a
        # copy, made holding the GIL, its page faults too (the main thread waited for them); the pass is closed
        # (its workers done) before the view is released, as in read_chunks
        with memoryview(self.buf) as view:
            chunks = self._inflated(view=view, views=views)
            try:
                for head, future in chunks:
                    self._take_chunk(head, future)
                    yield from self.streamed
                    self.streamed.clear()
                    if after_chunk is not None:
                        after_chunk(head)
            finally:
                chunks.close()

    def _inflated(self, in_place: bool = False, view: memoryview | None = None, views: bool = False):
        """(chunk head, future of (raw, decoded samples or None, their start in the shared array or None,
        their steps' span)) in file order; two workers decompress and decode ahead.

        zstd and the compiled decoder release the GIL, so the workers run in parallel; the
        main thread only moves decoded blocks into place and walks the event chunks. With
        ``in_place`` (and samples in the current layout) each chunk decodes into its slot of
        the sample array (see :meth:`read_chunks`). Either way the workers also say whether its
        steps run one by one (:func:`_step_span`). ``view``: the file as the workers read it (default
        the mapping itself). ``views``: see :meth:`iter_sample_blocks`.
        """
        decoder = self._sample_decoder()
        source = self.buf if view is None else view
        if not all(self_checked(self.buf, head) for head in self.chunks) and self.data_crc_ok is False:
            self._drop_unverified()
        current = decoder is not None and decoder.record.dtype == sample_dtype(decoder.record.dtype["theta"].shape[0])
        slots = self._slots(decoder, in_place, current)
        shared = self._shared
        in_view, parts = self._viewing_plan(decoder if views and current and not in_place else None)
        # kept: the main thread lets go of it once it has the crc (_settle_crc); the crc taken in parts proves no
        # chunk before its decompression, so then every chunk's own checksum is checked
        crc_job = self._crc_pending if isinstance(self._crc_pending, _CrcJob) else None

        def inflate(head: ChunkHead, slot, raw=None):
            # a clean chunk decompresses into this thread's scratch (see zstd_into), which the main thread never
            # sees: what it reads of the chunk's bytes is a copy; the ordinary way says what is wrong with another
            if raw is None and decoder is not None:
                raw = decompressed_into_scratch(source, head, self._data_proven(crc_job))
            scratch = raw is not None
            if raw is None:
                dctx = getattr(_DECOMPRESSORS, "dctx", None)
                if dctx is None:
                    dctx = _DECOMPRESSORS.dctx = zstandard.ZstdDecompressor()
                try:
                    raw = chunk_payload(source, head, dctx, check_crc=False)
                except ChunkError as exc:
                    return exc, None, None, None
            if decoder is None:
                return raw, None, None, None
            out, slot = _decode_target(decoder, head, slot, shared)
            decoded = decoder.decode(raw, out)
            if decoded is None:
                return bytes(raw) if scratch else raw, None, None, None
            if not len(decoded[1]):  # nothing left for the main thread to read in the chunk's bytes: freed here,
                # so this thread's next chunk reuses the memory; held until the main thread took the chunk, the
                # freed buffers were given back to the kernel and ~2,000 pages a read were faulted in and zeroed anew
                raw = b""
            elif scratch:
                raw = bytes(raw)
            return raw, decoded, None if slot is None else slot[0], _step_span(decoded[0])

        work = inflate if in_view is None else _viewing(inflate, in_view, source, parts)
        pool = kept_pool("mcap-decode", _DECODING)
        pending: deque = deque()
        # the futures that may still be running; a finished one is let go of: it holds its chunk's samples,
        # and a list of every future had held every block of a streamed pass (memory as long as the log)
        submitted: deque = deque()
        try:
            for head, slot in zip(self.chunks, slots):
                submitted.append(pool.submit(work, head, slot))
                pending.append((head, submitted[-1], slot))
                if len(pending) > 4:
                    yield self._entering(*pending.popleft())
                    while submitted and submitted[0].done():
                        submitted.popleft()
            while pending:
                yield self._entering(*pending.popleft())
        finally:  # a pass left early: no chunk of it may still be read (the view is released) or written (the array)
            for future in submitted:
                future.cancel()
            wait_all(submitted)

    def _slots(self, decoder: ChunkDecoder | None, in_place: bool, current: bool) -> list:
        """Each chunk's (start, end) in the shared sample array when its samples decode in place, else None."""
        slots = [None] * len(self.chunks)
        self._shared = None
        if in_place and current:
            capacities = [self._sample_room(decoder, head) for head in self.chunks]
            # the workers write every byte of the samples they decode: the array need not be zeroed, and a
            # log read after another is decoded into memory the process holds (fresh pages cost more, see recycled)
            self._out = self._shared = recycled_records(sum(capacities), decoder.record.dtype)
            start = 0
            for i, capacity in enumerate(capacities):
                slots[i] = (start, start + capacity)
                start += capacity
        elif in_place:
            self._reserve(self._estimate())
        return slots

    def _viewing_plan(self, decoder: ChunkDecoder | None) -> tuple[WireViews | None, DataCrcParts | None]:
        """(the views of ``decoder``'s chunks, None without one; the data crc's parts for the decode workers to take,
        :mod:`.data_crc`, None when it is not computed so). When it is but the pass has no views (whose workers
        take the parts), the crc runs on its own thread after all."""
        views = None if decoder is None else wire_views(decoder)
        parts = self._crc_pending if isinstance(self._crc_pending, DataCrcParts) else None
        if parts is not None and views is None:
            self._crc_pending = _CrcJob(self.buf, parts.end, parts.stated, parts.slot, self.release_crc_pages)
            return None, None
        return views, parts

    def _data_proven(self, crc_job: _CrcJob | None) -> bool:
        """The data section's crc32 matched: its chunks' compressed bytes are the ones written (see zstd_into)."""
        return crc_job.matched() if crc_job is not None else self._data_crc_ok is True

    def _sample_room(self, decoder: ChunkDecoder, head: ChunkHead) -> int:
        """The sample records a chunk's slot in the shared array holds: none when its index names other channels
        only (an event chunk), else as many as its bytes can hold."""
        channels = self.indexed_channels.get(head.offset)
        if channels is not None and decoder.channel_id not in channels:
            return 0
        return decoder.capacity(head.uncompressed_size)

    def _entering(self, head: ChunkHead, future, slot):
        """A chunk handed to the main thread: while the workers fill later slots, its samples
        may only be written below the end of its own slot."""
        self._limit = slot[1] if slot is not None and self._out is self._shared else None
        return head, future

    def _drop_unverified(self) -> None:
        """The data section's crc failed: a chunk without a checksum of its own cannot be vouched for."""
        unverified = [head for head in self.chunks if not self_checked(self.buf, head)]
        if not unverified:
            return
        self.chunks = [head for head in self.chunks if self_checked(self.buf, head)]
        self.chunks_lost += len(unverified)
        self.bytes_lost += sum(head.length for head in unverified)
        self._lost(
            unverified[0].offset,
            f"{len(unverified)} chunk(s) carry no checksum of their own "
            f"(crc 0, first at offset {unverified[0].offset}) "
            "and the data section's crc fails: their messages are not returned",
        )

    def _take_chunk(self, head: ChunkHead, future) -> None:
        raw, decoded, start, span = future.result()
        if isinstance(raw, ChunkError):
            self.chunks_lost += 1
            self.bytes_lost += head.length
            self._lost(
                head.offset,
                f"the chunk at offset {head.offset} is damaged ({raw}): its messages from log time {head.start_time} to {head.end_time} ns are lost",
            )
        elif decoded is not None:  # the compiled walk found a clean chunk: only its other records are left
            records, others = decoded
            if len(records):
                self._append(records, start, span)
            for offset in others.tolist():
                op, length = _RECORD_HEAD.unpack_from(raw, offset)
                self._record(raw, op, offset, length, head)
        else:
            self._walk(raw, head)

    def _sample_decoder(self) -> ChunkDecoder | None:
        """The compiled chunk walk for the sample channel, or None when there is no sample channel."""
        channel = self._sample_channel()
        if channel is None:
            return None
        return _chunk_decoder(self._p(channel), self.version(), channel.id)

    def _estimate(self) -> int:
        """An upper bound of the sample count: every chunk byte as sample messages."""
        channel = self._sample_channel()
        if channel is None:
            return 0
        size = pb.sample_layout(self._p(channel), self.version()).size + MESSAGE_HEADER
        return sum(head.uncompressed_size for head in self.chunks) // size

    def _reserve(self, extra: int) -> None:
        channel = self._sample_channel()
        if channel is None:
            return
        dtype = sample_dtype(self._p(channel))
        if self._out is None:
            self._out = np.zeros(max(extra, 0), dtype)
        elif self._n + extra > len(self._out):  # only for files written by other writers
            grown = np.zeros(max(2 * len(self._out), self._n + extra), dtype)
            grown[: self._n] = self._out[: self._n]
            self._out = grown

    def _append(self, records: np.ndarray, start: int | None = None, span: tuple[int, int] | None = None) -> None:
        """Samples of a chunk, in file order; ``start``: where the workers decoded them in the shared array;
        ``span``: their first and last step when they run one by one (None: not known, see :attr:`_counted`)."""
        self._next_step = span[1] + 1 if span is not None and span[0] == self._next_step else None
        records = widened_samples(records, self.version())  # one buffer layout; meanings converted in run()
        self._messages_read += len(records)
        if self.streamed is not None:
            self.streamed.append((records, span))
            self.samples_streamed += len(records)
            return
        n = len(records)
        if self._limit is not None and self._n + n > self._limit:
            # more samples than the chunk's slot holds (another writer's smaller messages): the
            # workers still write the later slots of this array, so the samples move to a new one
            grown = np.zeros(self._n + n + self._estimate(), self._out.dtype)
            grown[: self._n] = self._out[: self._n]
            self._out, self._limit = grown, None
        if start == self._n and self._out is self._shared:
            self._n += n  # decoded in place
            return
        self._reserve(n)
        self._out[self._n : self._n + n] = records  # numpy copies overlapping ranges as if through a buffer
        self._n += n

    def _sample_channel(self):
        for channel in self.channels.values():
            if channel.topic == SAMPLE_TOPIC:
                return channel
        return None

    def version(self) -> int:
        """The sample schema version of the log's channels (channel metadata, else the run record).

        LogFormatError when it is not one this reader knows; 1 for a file that names none
        (the first format did not always say it).
        """
        raw = None
        for channel in self.channels.values():
            if channel.topic in (SAMPLE_TOPIC, EVENT_TOPIC, WINDOW_TOPIC):
                raw = channel.metadata.get("sample_schema_version")
                if raw is not None:
                    break
        if raw is None:
            raw = self.metadata.get("mrac.run", {}).get("sample_schema_version", "1")
        try:
            version = int(raw)
        except ValueError:
            self.fail(f"the sample schema version {raw!r} is not an integer")
        return check_schema_version(version, str(self.path))

    def _p(self, channel) -> int:
        try:
            return int(channel.metadata.get("p") or json.loads(self.metadata["mrac.run"]["p"]))
        except (KeyError, ValueError):
            self.fail(f"channel {channel.topic} does not say its parameter dimension p")

    def _walk(self, raw: bytes, head: ChunkHead) -> None:
        """A chunk record by record in Python: any chunk the compiled walk does not take as clean."""
        channel = self._sample_channel()
        batch: list[memoryview] = []
        end = 0
        for op, offset, length in iter_records(raw):
            end = offset + 9 + length
            if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._register(op, raw[offset + 9 : end], head.offset)
                channel = self._sample_channel()
                continue
            if op == Opcode.MESSAGE and channel is not None:
                cid, _seq, _log_time, payload = split_message(raw, offset, length)
                if cid == channel.id:
                    batch.append(payload)
                    continue
            self._record(raw, op, offset, length, head)
        if end != len(raw):
            self._lost(
                head.offset,
                f"the chunk at offset {head.offset} ends inside a record: its last {len(raw) - end} bytes are lost",
            )
        if batch:
            self._samples_from_payloads(batch, self._p(channel), head)

    def _record(self, raw, op: int, offset: int, length: int, head: ChunkHead) -> None:
        """A record of a chunk that is neither a sample message nor a Schema or Channel."""
        if op != Opcode.MESSAGE:
            return
        cid, _seq, _log_time, payload = split_message(raw, offset, length)
        topic = self.channels[cid].topic if cid in self.channels else None
        if topic == EVENT_TOPIC:
            self._messages_read += 1
            self._event(payload, head)
        elif topic == WINDOW_TOPIC:
            self._messages_read += 1
            self._window(payload, head)
        elif topic == INPUTS_TOPIC:
            self._messages_read += 1
            self._inputs(payload, head)
        elif topic is not None:
            self._messages_read += 1

    def _samples_from_payloads(self, payloads: list[memoryview], p: int, head: ChunkHead) -> None:
        version = self.version()
        layout = pb.sample_layout(p, version)
        fixed = [m for m in payloads if len(m) == layout.size]
        if len(fixed) == len(payloads):
            rows = np.frombuffer(b"".join(fixed), np.uint8).reshape(-1, layout.size)
            records, bad = layout.decode(rows)
            if bad < 0:
                self._append(records)
                return
        # some writer serialized mrac.Sample differently: decode message by message
        cls = pb.message_class(pb.SAMPLE_MESSAGE, version=version)
        out = np.zeros(len(payloads), sample_dtype(p, version))
        specs = pb.sample_specs(p, version)
        for i, payload in enumerate(payloads):
            try:
                msg = cls.FromString(bytes(payload))
            except Exception as exc:
                self.fail(f"a {SAMPLE_TOPIC} message does not decode as {pb.SAMPLE_MESSAGE}: {exc}", head.offset, exc)
            for spec in specs:
                value = getattr(msg, spec.name)
                out[spec.name][i] = np.array(value, np.float64) if spec.repeated else value
        self._append(out)

    def _event(self, payload, head: ChunkHead) -> None:
        try:
            version = self.version()
            msg = pb.message_class(pb.EVENT_MESSAGE, version=version).FromString(bytes(payload))
            record = pb.message_to_event(msg, version)
        except Exception as exc:
            self.fail(f"an {EVENT_TOPIC} message does not decode as {pb.EVENT_MESSAGE}: {exc}", head.offset, exc)
        self.events[int(msg.index)] = record

    def _window(self, payload, head: ChunkHead) -> None:
        if not self.keep_windows:  # a streaming pass: the windows are not needed, only counted
            self.windows_skipped += 1
            if self.window_flags is None:
                return
        channel = self._sample_channel()
        try:
            version = self.version()
            layout = pb.sample_layout(self._p(channel), version)
            fields, pre, post = pb.decode_window(payload, layout, version)  # read where it lies, not copied
        except Exception as exc:
            self.fail(f"an {WINDOW_TOPIC} message does not decode as {pb.WINDOW_MESSAGE}: {exc}", head.offset, exc)
        if not self.keep_windows:  # the streaming pass that lists events keeps only each window's partial flag
            self.window_flags[int(fields["event_index"])] = bool(fields["partial"])
            return
        self.windows[int(fields["event_index"])] = (pre, post, bool(fields["partial"]))

    def _inputs(self, payload, head: ChunkHead) -> None:
        try:
            inputs, lost = pb.decode_input_block(payload)
        except Exception as exc:
            self.fail(f"an {INPUTS_TOPIC} message does not decode as {pb.INPUT_BLOCK_MESSAGE}: {exc}", head.offset, exc)
        self.journal = [] if self.journal is None else self.journal
        self.journal.append(inputs)
        self.journal_lost = max(self.journal_lost, lost)

    def _journal(self) -> np.ndarray | None:
        if self.journal is None:
            return None
        inputs = np.concatenate(self.journal) if self.journal else np.zeros(0, INPUT_DTYPE)
        return inputs[np.argsort(inputs["step"], kind="stable")]

    # ---------------------------------------------------------------- the run

    def run(self) -> DecodedLog:
        self._settle_crc()
        meta = self._run_metadata()
        config = self._config(meta)
        p = config.adaptation.dimension
        samples = self._samples(p)
        if samples.dtype != sample_dtype(p):
            self.fail(f"samples have parameter dimension {samples.dtype['theta'].shape[0]}, the config has {p}")
        gaps_seen = [
            (int(r["step"]), int(r["count"]))
            for block in self.events.values()
            for r in block
            if r["kind"] == EV_TELEMETRY_GAP
        ]
        if self._counted(len(samples)):  # steps 0, 1, ..., n-1 as the workers found them: nothing to say
            self._step_check([], len(samples))
        else:
            self._step_check(step_problems(samples["step"], gaps_seen), len(samples))
        if len(samples) > 1 and not self._counted(len(samples)) and not (np.diff(samples["step"]) > 0).all():
            samples, conflicting = _one_per_step(samples)
            if conflicting:
                self.problems.append(
                    f"{conflicting} steps were read twice with different bytes: neither copy is returned"
                )
        samples = upgraded_samples(samples, self.version(), config, str(self.path))
        indices = sorted(self.events)
        events = np.concatenate([self.events[i] for i in indices]) if indices else np.zeros(0, EVENT_DTYPE)
        missing = [i for i in range(indices[-1] + 1) if i not in self.events] if indices else []
        if missing:
            self.events_missing = len(missing)
            self.problems.append(f"events {_ranges(missing)} are missing")
        windows = []
        absent = []
        kinds, _ = window_kinds(meta)
        for i in indices:
            if not carries_window(kinds, self.events[i]["kind"][0]):
                if i in self.windows:
                    self.problems.append(f"event {i} (a kind the log records no windows for) has windows")
                windows.append(None)  # by design: the log records no windows for this kind (a rig's overruns)
            elif i in self.windows:
                pre, post, partial = self.windows[i]
                windows.append(
                    (
                        upgraded_samples(pre, self.version(), config),
                        upgraded_samples(post, self.version(), config),
                        partial,
                    )
                )
            else:
                absent.append(i)
                windows.append((np.zeros(0, samples.dtype), np.zeros(0, samples.dtype), True))
        if absent:
            self.problems.append(
                f"the windows of events {_ranges(absent)} were not written (they are returned empty and partial)"
            )
        gaps = [(int(ev["step"]), int(ev["count"])) for ev in events if ev["kind"] == EV_TELEMETRY_GAP]
        summary, scenario = self._closing_checks(meta, config, len(samples), gaps)
        meta["checks"] = dict(self.checks)
        if isinstance((summary or {}).get("interrupted"), dict):  # closed cleanly, but short of its planned steps
            self.problems.append(interruption_statement(summary["interrupted"]))
        span = (int(samples["step"][0]), int(samples["step"][-1])) if len(samples) else None
        damage = self.damage(len(samples), span, gaps, meta, summary or {})
        return DecodedLog(
            source=str(self.path),
            samples=samples,
            events=events,
            config=config,
            scenario=scenario,
            metadata=meta,
            windows=windows,
            gaps=gaps,
            damage=damage,
            journal=self._journal(),
            journal_lost=self.journal_lost,
        )

    def _counted(self, held: int) -> bool:
        """The ``held`` samples gathered have steps 0, 1, ..., held - 1 in order, by the chunks' spans alone.

        Every chunk appended said its steps run one by one from the step after the previous
        chunk's last (:func:`_step_span`), the first from 0: then the whole array's steps are
        exactly that range, which :func:`step_problems` accepts without a sentence, and the
        main thread need not walk 120k strided steps again after the workers have.
        """
        return self._next_step is not None and self._next_step == held

    def _step_check(self, order: list[str], held: int) -> None:
        self.problems += order
        self._check("step_continuity", not order, "; ".join(order) or f"{held} samples, steps unique and in order")

    def _closing_checks(self, meta, config: Config, held: int, gaps) -> tuple[dict[str, Any] | None, dict[str, Any]]:
        """The checks on the run record, summary, attachment, declared counts and statistics:
        (summary, scenario). They need only the count of samples ``held``, not the samples."""
        summary = self._summary()
        scenario = self._scenario()
        meta["summary"] = summary or {}
        meta["library"] = self.library
        meta["file"] = str(self.path)
        found = metadata_problems(meta, summary, config, scenario)
        if scenario:
            scenario["labels"], bad_labels = checked_labels(scenario)
            found += bad_labels
        if summary is None:
            found.append("the file holds no mrac.summary record: the writer did not close the run")
        self._check("metadata", not found, "; ".join(found) or "run record, summary, config and scenario agree")
        self.problems += found
        self._check_attachment(config)
        dropped = sum(count for _, count in gaps)
        short = declared_problems(held, dropped, meta, summary)
        self._check("declared_counts", not short, "; ".join(short) or f"{held} samples as declared")
        self.problems += short
        self._check_statistics(held)
        return summary, scenario

    def streamed_checks(self, meta: dict[str, Any], config: Config, steps: StepWatch) -> dict[str, Any]:
        """After :meth:`iter_sample_blocks`: every integrity check :meth:`run` makes, on what went by.

        ``steps`` watched the steps block by block (the same sentences as :func:`step_problems`
        for a file in order; a file out of order is damaged and read whole). Returns the checks;
        ``problems`` holds every sentence, so a damaged file is known.
        """
        self._settle_crc()
        gaps = [
            (int(r["step"]), int(r["count"]))
            for block in self.events.values()
            for r in block
            if r["kind"] == EV_TELEMETRY_GAP
        ]
        self._step_check(steps.problems(gaps), self.samples_streamed)
        indices = sorted(self.events)
        if indices and indices != list(range(indices[-1] + 1)):
            missing = [i for i in range(indices[-1] + 1) if i not in self.events]
            self.events_missing = len(missing)
            self.problems.append(f"events {_ranges(missing)} are missing")
        kinds, _ = window_kinds(meta)
        windowed = sum(carries_window(kinds, self.events[i]["kind"][0]) for i in indices)
        if self.windows_skipped != windowed:
            self.problems.append(f"{self.windows_skipped} event windows for {windowed} events")
        summary, self.checked_scenario = self._closing_checks(meta, config, self.samples_streamed, gaps)
        if isinstance((summary or {}).get("interrupted"), dict):
            self.problems.append(interruption_statement(summary["interrupted"]))
        return dict(self.checks)

    def _summary(self) -> dict[str, Any] | None:
        raw = self.metadata.get("mrac.summary")
        if raw is None:
            return None
        out = {}
        for key, value in raw.items():
            try:
                out[key] = json.loads(value)
            except ValueError:
                self.problems.append(f"metadata mrac.summary key {key!r} holds {value[:40]!r}, not JSON")
        return out

    def _check_attachment(self, config: Config) -> None:
        """The config.toml attachment (crc checked when read) must be the recorded config."""
        toml = [data for name, data, _ in self.attachments if name == "config.toml"]
        if not toml:  # another writer may not attach it; a removed or damaged one fails the data crc
            self._check("attachment", None, "no intact config.toml attachment")
        elif toml[0] != self.metadata.get("mrac.config", {}).get("toml", "").encode("utf-8"):
            sentence = "the config.toml attachment differs from the recorded config (mrac.config)"
            self.problems.append(sentence)
            self._check("attachment", False, sentence)
        else:
            self._check("attachment", True, "config.toml attached, crc32 checked, same config as mrac.config")

    def _check_statistics(self, held: int) -> None:
        """The summary's chunk index and statistics against the data section actually read."""
        if not (self.summary_ok and self.complete):
            self._check("statistics", None, "no usable summary")
            return
        found = []
        seen = [head.offset for head in self.chunks]
        if self.chunk_index_offsets is not None and self.chunk_index_offsets != seen:
            extra = sorted(set(seen) - set(self.chunk_index_offsets))
            gone = sorted(set(self.chunk_index_offsets) - set(seen))
            found.append(
                f"the summary's chunk index ({len(self.chunk_index_offsets)} chunks) does not match the "
                f"{len(seen)} chunks of the data section"
                + (f" (not indexed: offsets {extra[:3]})" if extra else "")
                + (f" (indexed but absent: offsets {gone[:3]})" if gone else "")
            )
        if self.stats is None:
            found.append("the summary holds no Statistics record")
        else:
            if self.stats.chunk_count != len(self.chunks) + self.chunks_lost:
                found.append(
                    f"the statistics count {self.stats.chunk_count} chunks, the data section "
                    f"holds {len(self.chunks) + self.chunks_lost}"
                )
            channel = self._sample_channel()
            if channel is not None:
                stated = self.stats.channel_message_counts.get(channel.id, 0)
                if stated != held:
                    found.append(f"the statistics count {stated} sample messages, {held} distinct samples were read")
            expected = self.stats.message_count
            got = self._messages_read
            if got != expected:
                found.append(f"the statistics count {expected} messages, {got} were read")
        self.problems += found
        detail = "; ".join(found) or "chunk index and message counts match the data section"
        self._check("statistics", not found, detail)

    def _samples(self, p: int) -> np.ndarray:
        if self._out is None:
            return np.zeros(0, sample_dtype(p))
        if len(self._out) - self._n > self._n // 8:  # the estimate counted event chunks too
            return self._out[: self._n].copy()
        return self._out[: self._n]

    def _run_metadata(self) -> dict[str, Any]:
        raw = self.metadata.get("mrac.run")
        if raw is None:
            hint = " (the file holds no complete record after its header)" if not self.chunks else ""
            self.fail(f"no mrac.run metadata record: not a log written by mrac-telemetry{hint}")
        meta = {}
        for key, value in raw.items():
            try:
                meta[key] = json.loads(value)
            except ValueError:  # a damaged value: stated, and the checks of the run record see it missing
                self.problems.append(f"metadata mrac.run key {key!r} holds {value[:40]!r}, not JSON: it is not used")
        if "format" not in meta and self.data_crc_ok is False and self._sample_channel() is not None:
            # our channels, and a data crc that says bytes changed: a damaged run record, not a foreign file
            self.problems.append("the run record has no 'format' key (damaged): the file is read as this project's log")
        elif meta.get("format") != LOG_FORMAT:
            self.fail(f"metadata mrac.run format is {meta.get('format')!r}, expected {LOG_FORMAT!r}")
        return meta

    def _config(self, meta: dict[str, Any]) -> Config:
        """The run's config from mrac.config (TOML + sha256), else from the crc-checked config.toml attachment.

        The attachment stands in only when its hash is the one the run record names, so a
        damaged mrac.config costs a statement, not the log.
        """
        raw = self.metadata.get("mrac.config") or {}
        problem = None
        config = None
        if "toml" not in raw:
            problem = "no mrac.config metadata record with the run's config TOML"
        else:
            try:
                config = Config.from_toml(raw["toml"], source=f"{self.path}: metadata mrac.config")
            except ConfigError as exc:
                problem = f"metadata mrac.config: the recorded config is invalid: {exc}"
            else:
                if config.hash != raw.get("sha256"):
                    problem = (
                        f"metadata mrac.config: the TOML hashes to {config.hash}, "
                        f"the recorded sha256 is {raw.get('sha256')}"
                    )
        if problem is None:
            return config
        for name, data, offset in self.attachments:
            if name != "config.toml":
                continue
            try:
                attached = Config.from_toml(data.decode("utf-8"), source=f"{self.path}: attachment config.toml")
            except (ConfigError, UnicodeDecodeError):
                continue
            if attached.hash == meta.get("config_hash"):
                self.problems.append(
                    f"{problem}; the config.toml attachment at offset {offset} (crc checked, the hash the run "
                    "record names) is used instead"
                )
                return attached
        self.fail(problem)

    def _scenario(self) -> dict[str, Any]:
        raw = self.metadata.get("mrac.scenario", {}).get("json")
        if raw is None:
            self.problems.append(
                "the file holds no mrac.scenario record with its json: scenario and ground truth unknown"
            )
            return {}
        try:
            scenario = json.loads(raw)
        except ValueError as exc:
            self.problems.append(f"metadata mrac.scenario is not JSON ({exc}): scenario and ground truth unknown")
            return {}
        if not isinstance(scenario, dict):
            self.problems.append(f"metadata mrac.scenario holds a {type(scenario).__name__}, not an object: not used")
            return {}
        return scenario

    def damage(self, held: int, span: tuple[int, int] | None, gaps, meta, summary) -> Damage | None:
        """The loss statement from :attr:`problems`, ``held`` samples (first and last step ``span``) read."""
        if not self.problems:
            return None
        written = summary.get("samples_written")
        planned = meta.get("steps")
        dropped = sum(count for _, count in gaps)
        if written is not None:
            samples_lost = max(0, int(written) - held)
        elif planned is not None:
            samples_lost = max(0, int(planned) - held - dropped)
        else:
            samples_lost = None
        holds = f"{held} samples" + (f" (steps {span[0]}-{span[1]})" if span is not None else "")
        tail = f"; the log holds {holds} and {len(self.events)} events"
        if written is not None:
            tail += f"; {samples_lost} of the {written} samples written are not in the file"
        elif planned is not None:
            tail += f"; of the {planned} planned steps, {dropped} were dropped and counted in gap records and {samples_lost} are not in the file"
        statement = "; ".join(self.problems) + tail
        return Damage(
            statement=statement,
            bytes_lost=self.bytes_lost,
            chunks_lost=self.chunks_lost,
            samples_lost=samples_lost,
            events_missing=self.events_missing,
            first_bad_offset=self.first_bad,
        )


def _viewing(inflate, views: WireViews, source, parts: DataCrcParts | None):
    """:meth:`_Reader._inflated`'s ``inflate`` with a chunk of sample messages only viewed, not decoded (:func:`_viewed`);
    any other chunk is inflated as before, from the bytes already decompressed when there are some. With ``parts``,
    the data crc's part that begins at each chunk is taken first (its pages then in cache for zstd), and that crc
    proves the viewed chunks (:func:`_viewed`)."""

    def inflate_viewed(head: ChunkHead, slot):
        if parts is not None:
            parts.take(source, head.offset)
        viewed, raw = _viewed(views, source, head, parts is not None)
        return viewed if viewed is not None else inflate(head, slot, raw)

    return inflate_viewed


def _viewed(views: WireViews, source, head: ChunkHead, deferred: bool = False):
    """(:meth:`_Reader._inflated`'s result for a chunk of sample messages only, its samples a view of its uncompressed
    bytes, in memory of the process's pool: free again once the view's last user lets go of it, or None for any other
    chunk, which then goes the decoder's way; the chunk's uncompressed bytes, or None where the fast path of
    :func:`~.zstd_into.decompressed_into` does not apply).

    ``deferred``: the data section's crc, taken in parts (:mod:`.data_crc`), covers the chunk's compressed bytes and
    is checked once the pass ends, before anything it handed out counts (a failed crc makes the log damaged,
    :attr:`~.mcap_blocks.McapBlocks.damaged`, and the whole-log reader judges it). The frame's content checksum
    (a fifth of zstd's time, :mod:`.zstd_into`) is then not computed for a chunk that is viewed; the bytes of one that
    is not go the decoder's way only once they are proven now (the chunk's own crc32 of them), else are decompressed
    again the ordinary way, which checks and says what is wrong.
    """
    raw = decompressed_into(source, head, recycled_records(head.uncompressed_size, np.uint8), deferred)
    viewed = None if raw is None else views.view(raw)
    if viewed is None:
        if deferred and raw is not None and not (head.crc and crc32(raw) == head.crc):
            raw = None
        return None, raw
    rows, span = viewed
    return (b"", (rows, _NO_OTHERS), None, span), raw


_NO_OTHERS = np.zeros(0, np.int64)


_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start and end time, chunk start offset, chunk length, offsets' bytes
_INDEX_ENTRY = struct.Struct("<HQ")  # a channel id and its MessageIndex offset


def _chunk_index(body) -> tuple[int, dict[int, int]]:
    """(chunk start offset, MessageIndex offsets by channel id) of a ChunkIndex record's body: unpacked in
    place when its fields are whole (what the official parser then returns; ~1 ms of a 56-chunk summary's
    Python), else by that parser, which says what is malformed."""
    n = len(body)
    if n >= _CHUNK_INDEX_HEAD.size:
        _, _, start, _, entries = _CHUNK_INDEX_HEAD.unpack_from(body, 0)
        end = _CHUNK_INDEX_HEAD.size + entries  # then the MessageIndex length, the compression, two sizes
        if entries % _INDEX_ENTRY.size == 0 and end + 12 <= n:
            (name,) = struct.unpack_from("<I", body, end + 8)
            if end + 12 + name + 16 <= n and bytes(body[end + 12 : end + 12 + name]).isascii():
                channels = dict(_INDEX_ENTRY.iter_unpack(bytes(body[_CHUNK_INDEX_HEAD.size : end])))
                return start, channels
    index = parse(Opcode.CHUNK_INDEX, body)
    return index.chunk_start_offset, index.message_index_offsets


def _decode_target(decoder: ChunkDecoder, head: ChunkHead, slot, shared):
    """(the records a chunk's samples are decoded into, the slot they then fill or None): the chunk's slot of
    the shared array, else memory of its own: a block handed out (recycled once its user lets go of it), or
    a chunk its index said holds no samples (the main thread then places none below its slot's end: it
    moves them, see _append)."""
    capacity = decoder.capacity(head.uncompressed_size)
    if slot is None or slot[1] - slot[0] < capacity:
        return recycled_records(capacity, decoder.record.dtype), None
    return shared[slot[0] : slot[1]], slot


@cache
def _chunk_decoder(p: int, version: int, channel_id: int) -> ChunkDecoder:
    """The compiled walk for sample messages of dimension ``p`` and ``version`` on ``channel_id``
    (built once: its constant words take longer to find than a small log to read)."""
    return ChunkDecoder.of(message_layout(pb.sample_layout(p, version), channel_id), channel_id)


def _step_span(records: np.ndarray) -> tuple[int, int] | None:
    """(first, last) step of a chunk's samples when each step is the one before plus 1, else None.

    Run on a worker beside the decode, while the chunk's records are still in cache.
    """
    if not len(records):
        return None
    steps = records["step"]
    first, last = int(steps[0]), int(steps[-1])
    # the span in Python ints first: first + i cannot wrap in the compiled pass then
    if last - first != len(steps) - 1 or first_break(steps, first) != len(steps):
        return None
    return first, last


def _one_per_step(samples: np.ndarray) -> np.ndarray:
    """Samples in step order, each step once; a step read twice with different bytes is not returned at all."""
    order = np.argsort(samples["step"], kind="stable")
    ordered = samples[order]
    steps = ordered["step"]
    first = np.r_[True, steps[1:] != steps[:-1]]
    rows = np.ascontiguousarray(ordered).view(np.uint8).reshape(len(ordered), -1)
    same = np.r_[True, (rows[1:] == rows[:-1]).all(axis=1) | first[1:]]
    conflicting = np.unique(steps[~same])
    kept = ordered[first]
    if len(conflicting):
        kept = kept[~np.isin(kept["step"], conflicting)]
    return kept, len(conflicting)


def _ranges(values: list[int]) -> str:
    spans = []
    start = prev = values[0]
    for v in values[1:]:
        if v != prev + 1:
            spans.append((start, prev))
            start = v
        prev = v
    spans.append((start, prev))
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def read_mcap(path: str | Path) -> DecodedLog:
    """Read an mrac-telemetry MCAP log into numpy; a truncated or damaged file yields what is intact.

    Raises LogFormatError (naming file and offset) when the file is not such a log at all.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise LogFormatError(f"cannot open: {exc.strerror}", path=str(path)) from exc
    with f:
        size = path.stat().st_size
        if size == 0:
            raise LogFormatError("the file is empty", path=str(path))
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        reader = _Reader(path, buf)
        reader.release_crc_pages = size > _KEPT_MAPPED
        try:
            reader.scan()
            reader.read_chunks()
            return reader.run()
        except LogFormatError:
            raise
        except Exception as exc:  # a damage no check above anticipated: still the project's error, never a traceback
            where = f" (first damage seen at offset {reader.first_bad})" if reader.first_bad is not None else ""
            raise LogFormatError(
                f"the file is damaged in a way the reader cannot recover from{where}: {type(exc).__name__}: {exc}",
                path=str(path),
            ) from exc
        finally:
            reader.close()
            buf.close()
