"""MCAP at the record level: a chunk writer whose hot path is numpy, and the readers' parsing.

The official ``mcap`` package serializes every record except the three the hot path builds
itself (Message, Chunk, MessageIndex), so the files are what the official readers expect.
Choices that matter for a telemetry log:

* Schema and Channel records go into the data section before any chunk (mcap-python puts
  them inside the first chunk), so a file cut anywhere still says what its messages are.
* A fixed-layout channel (the samples) gets chunks of its own: the uncompressed chunk is a
  plain array of equal-size Message records, written and read as one numpy array.
* Other messages (events, windows, log lines) collect in a small chunk that is written
  after every sample chunk, so a crash loses at most the messages of one chunk period
  (plus the chunks still compressing, see below).
* Chunks are compressed on two worker threads (zstd releases the GIL) while the next one
  fills, and written in order as they finish: at most ``IN_FLIGHT`` chunks are in flight
  (two more than the threads, so a thread finding its chunk done has the next one waiting
  while the loop thread fills another), ``flush`` and ``finish`` wait for all of them. A sample chunk hands its buffer to the
  worker (no copy) and the channel fills another one; buffers come back once written.
  Samples are encoded into the buffer by :mod:`.mcap_encode` (compiled, without the GIL).
* crc32s are ISA-L's (``isal``: the same polynomial as zlib's, about 5x faster here).
* Every chunk is flushed to the operating system when written, and zstd frames carry
  their checksum, so a reader detects a damaged chunk instead of decoding garbage.
"""

from __future__ import annotations

import io
import os
import struct
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as wait_all
from typing import BinaryIO

import attrs
import lz4.frame
import numpy as np
import zstandard
from isal.isal_zlib import crc32
from mcap import records as mr
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode

from ..errors import ChunkError, ConfigError, RecordError
from .mcap_encode import MessageEncoder
from .protobuf import WireLayout

MAGIC = b"\x89MCAP0\r\n"
MESSAGE_HEADER = 31  # opcode u8, length u64, channel u16, sequence u32, log_time u64, publish_time u64
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")
_RECORD_HEAD = struct.Struct("<BQ")
COMPRESSING = 2  # threads that compress chunks
IN_FLIGHT = 4  # chunks handed to them and not yet written (2 in flight: the bench's write 3-8% slower)

_POOLS: dict[str, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def kept_pool(name: str, workers: int) -> ThreadPoolExecutor:
    """The process's threads named ``name``, started on first use and kept (the writers' compression, the
    reader's decode and data crc). Threads started per file waited to be scheduled before the first chunk,
    and each built its zstd context and grew an allocator arena of its own again. Measured on the bench's
    120k-sample log in one process, kept reader threads against new ones each read: 3-5 ms less CPU and
    3-6 ms less wall of ~40-55."""
    pool = _POOLS.get(name)
    if pool is None:
        with _POOLS_LOCK:
            pool = _POOLS.get(name)
            if pool is None:
                pool = _POOLS[name] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)
    return pool


def _forked() -> None:
    """Threads do not survive a fork: a child starts its own pools (and a free lock)."""
    global _POOLS_LOCK
    _POOLS.clear()
    _POOLS_LOCK = threading.Lock()


os.register_at_fork(after_in_child=_forked)

_READERS = {
    Opcode.HEADER: mr.Header,
    Opcode.FOOTER: mr.Footer,
    Opcode.SCHEMA: mr.Schema,
    Opcode.CHANNEL: mr.Channel,
    Opcode.ATTACHMENT: mr.Attachment,
    Opcode.METADATA: mr.Metadata,
    Opcode.CHUNK_INDEX: mr.ChunkIndex,
    Opcode.ATTACHMENT_INDEX: mr.AttachmentIndex,
    Opcode.METADATA_INDEX: mr.MetadataIndex,
    Opcode.STATISTICS: mr.Statistics,
    Opcode.SUMMARY_OFFSET: mr.SummaryOffset,
    Opcode.DATA_END: mr.DataEnd,
    Opcode.MESSAGE_INDEX: mr.MessageIndex,
}


def serialize(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def parse(opcode: int, body: bytes | memoryview):
    """One non-message record from its body (the bytes after opcode and length); RecordError when malformed.

    The body is a slice of the file, so a length field inside it can claim at most the
    bytes that are there: the official parser then runs out of data instead of allocating.
    """
    if opcode not in _READERS:
        raise RecordError(f"unexpected {opcode_name(opcode)} record")
    try:
        return _READERS[opcode].read(ReadDataStream(io.BytesIO(bytes(body))))
    except Exception as exc:  # the official parser raises whatever its stream raises on short data
        raise RecordError(f"{type(exc).__name__}: {exc}") from exc


def opcode_name(opcode: int) -> str:
    """The record's name as the MCAP specification writes it (Chunk, MessageIndex, ...)."""
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


def message_layout(layout: WireLayout, channel_id: int) -> WireLayout:
    """The wire layout of a whole Message record carrying one fixed-layout payload.

    The constant bytes now include the record's opcode, length and channel id, so one
    check on read proves that every row of a chunk is a message of this channel.
    """
    head = bytearray(MESSAGE_HEADER)
    _RECORD_HEAD.pack_into(head, 0, Opcode.MESSAGE, MESSAGE_HEADER - 9 + layout.size)
    struct.pack_into("<H", head, 9, channel_id)
    return layout.shifted(np.frombuffer(bytes(head), np.uint8), np.arange(11))


def header_view(rows: np.ndarray) -> np.ndarray:
    """Structured view (sequence, log_time, publish_time) of Message records held in uint8 rows."""
    dtype = np.dtype(
        {
            "names": ["sequence", "log_time", "publish_time"],
            "formats": ["<u4", "<u8", "<u8"],
            "offsets": [11, 15, 23],
            "itemsize": rows.shape[1],
        }
    )
    return rows.reshape(-1).view(dtype)


COMPRESSIONS = ("zstd", "lz4", "none")


_ZSTD = threading.local()  # this thread's zstd compressors by level: a context is not shared between threads


def _zstd(level: int) -> zstandard.ZstdCompressor:
    """This thread's compressor at ``level``, kept across files (each frame starts from a reset context: the
    bytes do not depend on what it compressed before)."""
    kept = getattr(_ZSTD, "by_level", None)
    if kept is None:
        kept = _ZSTD.by_level = {}
    zstd = kept.get(level)
    if zstd is None:
        zstd = kept[level] = zstandard.ZstdCompressor(level=level, write_checksum=True)
    return zstd


class Compressor:
    """zstd (frames with checksums), lz4 (frames stating their size) or no compression, and the
    chunk's crc32; callable from several threads (each has its own zstd context: one is not to
    be shared). ``level`` is zstd's.

    lz4 decompresses about twice as fast as zstd level 1 on sample chunks, for files about 20%
    larger; its frames carry no checksum of their own: the chunk's crc32 proves the bytes.
    """

    def __init__(self, compression: str, level: int = 3):
        if compression not in COMPRESSIONS:
            raise ConfigError(f"compression must be one of {', '.join(COMPRESSIONS)} (got {compression!r})")
        self.name = "" if compression == "none" else compression
        self.level = level

    def __call__(self, raw, crc: int | None = None) -> tuple[bytes, int]:
        """(compressed bytes, crc32 of ``raw``); ``crc``: that crc when the caller has it already."""
        crc = crc32(raw) if crc is None else crc
        if not self.name:
            return bytes(raw), crc
        if self.name == "lz4":
            return lz4.frame.compress(raw, store_size=True), crc
        return _zstd(self.level).compress(raw), crc


@attrs.define
class _FixedChannel:
    encoder: MessageEncoder  # of the whole Message record
    capacity: int  # records per chunk
    buffer: np.ndarray = None  # (capacity, record size) uint8, the chunk filling now
    index: np.ndarray = None  # (capacity, 2) uint64: (log time, offset) of each row, its MessageIndex
    fill: int = 0
    crc: int = 0  # crc32 of the rows filled so far
    spare: list = attrs.Factory(list)  # (buffer, index) pairs written out, to fill again

    def next_buffer(self) -> None:
        if self.spare:
            self.buffer, self.index = self.spare.pop()
        else:
            self.buffer = self.encoder.blank(self.capacity)
            self.index = np.empty((self.capacity, 2), "<u8")
        self.fill = 0
        self.crc = 0

    def returned(self, buffer: np.ndarray, index: np.ndarray):
        """A callable that gives a written chunk's buffer back for filling."""
        return lambda: self.spare.append((buffer, index))


class ChunkWriter:
    """Writes an MCAP file: data section with chunks as records arrive, summary at ``finish``."""

    def __init__(
        self,
        stream: BinaryIO,
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        level: int = 3,
        library: str = "mrac-telemetry",
        profile: str = "",
    ):
        self._f = stream
        self._pos = 0
        self._data_crc = 0
        self.chunk_size = chunk_size
        self._compress = Compressor(compression, level)
        self._fixed: dict[int, _FixedChannel] = {}
        self._misc = RecordBuilder()
        self._misc_index: dict[int, list[tuple[int, int]]] = {}
        self._misc_range = [None, 0]
        self.schemas: dict[int, mr.Schema] = {}
        self.channels: dict[int, mr.Channel] = {}
        self._chunk_indexes: list[mr.ChunkIndex] = []
        self._metadata_indexes: list[mr.MetadataIndex] = []
        self._attachment_indexes: list[mr.AttachmentIndex] = []
        self._counts: dict[int, int] = {}
        self._time_range: list[int | None] = [None, None]
        self._message_count = 0
        self._finished = False
        self._compressing: deque = deque()  # (future of (data, crc), t0, t1, indexes, raw size), in file order
        self._write(MAGIC)
        self._write(serialize(mr.Header(profile=profile, library=library)))

    # ------------------------------------------------------------------ low level

    def _write_record(self, data) -> None:
        """A record outside the chunks: after every chunk handed to the workers, as if written at once."""
        self._write_compressed_all()
        self._write(data)

    def _write(self, data) -> None:
        self._f.write(data)
        self._data_crc = crc32(data, self._data_crc)
        self._pos += len(data) if not isinstance(data, np.ndarray) else data.nbytes

    def _count(self, channel_id: int, n: int, t0: int, t1: int) -> None:
        self._counts[channel_id] = self._counts.get(channel_id, 0) + n
        self._message_count += n
        lo, hi = self._time_range
        self._time_range = [t0 if lo is None else min(lo, t0), t1 if hi is None else max(hi, t1)]

    # ------------------------------------------------------------------ registration

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = mr.Schema(id=len(self.schemas) + 1, name=name, encoding=encoding, data=data)
        self.schemas[schema.id] = schema
        self._write_record(serialize(schema))
        return schema.id

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
        layout: WireLayout | None = None,
    ) -> int:
        """Register a channel; with ``layout`` its messages are fixed-layout and go through ``write_fixed``."""
        channel = mr.Channel(
            id=len(self.channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self.channels[channel.id] = channel
        self._write_record(serialize(channel))
        if layout is not None:
            record = message_layout(layout, channel.id)
            fixed = _FixedChannel(MessageEncoder(record), max(1, self.chunk_size // record.size))
            fixed.next_buffer()
            self._fixed[channel.id] = fixed
        return channel.id

    # ------------------------------------------------------------------ messages

    def write_fixed(self, channel_id: int, records: np.ndarray, log_time: np.ndarray, sequence: np.ndarray) -> None:
        """Encode records of a fixed-layout channel straight into its chunk buffer."""
        ch = self._fixed[channel_id]
        i = 0
        n = len(records)
        while i < n:
            take = min(ch.capacity - ch.fill, n - i)
            j = i + take
            ch.encoder.encode(records[i:j], ch.buffer, ch.fill, log_time[i:j], sequence[i:j], ch.index)
            # the chunk's crc grows here, over rows still in this core's cache: the compressing threads, which
            # bound the writer, need not read the chunk once more for it
            ch.crc = crc32(ch.buffer[ch.fill : ch.fill + take], ch.crc)
            ch.fill += take
            i = j
            if ch.fill == ch.capacity:
                self._emit_fixed(channel_id)

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        offset = self._misc.count
        mr.Message(
            channel_id=channel_id, sequence=sequence & 0xFFFFFFFF, log_time=log_time, publish_time=log_time, data=data
        ).write(self._misc)
        self._misc_index.setdefault(channel_id, []).append((log_time, offset))
        lo, hi = self._misc_range
        self._misc_range = [log_time if lo is None else min(lo, log_time), max(hi, log_time)]
        if self._misc.count >= self.chunk_size:
            self._emit_misc()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._write_compressed_all()
        offset = self._pos
        record = serialize(mr.Metadata(name=name, metadata=data))
        self._write(record)
        self._metadata_indexes.append(mr.MetadataIndex(offset=offset, length=len(record), name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        self._write_compressed_all()
        offset = self._pos
        record = serialize(
            mr.Attachment(create_time=log_time, log_time=log_time, name=name, media_type=media_type, data=data)
        )
        self._write(record)
        self._attachment_indexes.append(
            mr.AttachmentIndex(
                offset=offset,
                length=len(record),
                log_time=log_time,
                create_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    # ------------------------------------------------------------------ chunks

    def _emit_fixed(self, channel_id: int) -> None:
        ch = self._fixed[channel_id]
        if ch.fill == 0:
            return
        index = ch.index[: ch.fill]
        times = index[:, 0]
        raw = ch.buffer[: ch.fill].reshape(-1)
        release = ch.returned(ch.buffer, ch.index)
        crc = ch.crc
        ch.next_buffer()
        self._write_chunk(raw, int(times.min()), int(times.max()), {channel_id: index}, release, crc)
        self._emit_misc()  # events of the same period are as crash-safe as their samples

    def _emit_misc(self) -> None:
        if not self._misc_index:
            return
        raw = self._misc.end()
        indexes = {cid: np.array(sorted(v), "<u8").reshape(-1, 2) for cid, v in self._misc_index.items()}
        lo, hi = self._misc_range
        self._misc_index = {}
        self._misc_range = [None, 0]
        self._write_chunk(raw, lo, hi, indexes)

    def _write_chunk(
        self, raw, t0: int, t1: int, indexes: dict[int, np.ndarray], release=None, crc: int | None = None
    ) -> None:
        """Hand the chunk to a compressing worker and write out the chunks ahead of it that are done.

        ``raw`` (and the indexes) stay untouched until the chunk is written; then ``release()``
        is called (a sample buffer goes back to its channel). ``crc``: raw's crc32 when known.
        """
        pool = kept_pool("mcap-compress", COMPRESSING)
        self._compressing.append((pool.submit(self._compress, raw, crc), t0, t1, indexes, len(raw), release))
        while self._compressing and (len(self._compressing) > IN_FLIGHT or self._compressing[0][0].done()):
            self._write_compressed(*self._compressing.popleft())

    def _write_compressed_all(self) -> None:
        while self._compressing:
            self._write_compressed(*self._compressing.popleft())

    def _write_compressed(
        self, future, t0: int, t1: int, indexes: dict[int, np.ndarray], raw_size: int, release=None
    ) -> None:
        data, crc = future.result()
        compression = self._compress.name.encode()
        start = self._pos
        body = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(data)
        self._write(
            _CHUNK_HEAD.pack(Opcode.CHUNK, body, t0, t1, raw_size, crc)
            + struct.pack("<I", len(compression))
            + compression
            + struct.pack("<Q", len(data))
        )
        self._write(data)
        chunk_length = self._pos - start
        index_start = self._pos
        offsets = {}
        for cid, index in sorted(indexes.items()):
            offsets[cid] = self._pos
            self._write(_MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + index.nbytes, cid, index.nbytes))
            self._write(index.tobytes())
            self._count(cid, len(index), int(index[:, 0].min()), int(index[:, 0].max()))
        self._chunk_indexes.append(
            mr.ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._pos - index_start,
                compression=self._compress.name,
                compressed_size=len(data),
                uncompressed_size=raw_size,
            )
        )
        if release is not None:
            release()
        self._f.flush()

    def flush(self) -> None:
        """Write every partly filled chunk now (the file stays valid to a scanning reader)."""
        for cid in self._fixed:
            self._emit_fixed(cid)
        self._emit_misc()
        self._write_compressed_all()
        self._f.flush()

    def close_workers(self) -> None:
        """Wait for the chunks still compressing (after ``finish``, or when the file is abandoned: they are not
        written); the process keeps the threads for the next file."""
        for future, *_ in self._compressing:
            future.cancel()
        wait_all([future for future, *_ in self._compressing])
        self._compressing.clear()

    # ------------------------------------------------------------------ summary

    def finish(self) -> None:
        if self._finished:
            return
        self.flush()
        self._write(serialize(mr.DataEnd(data_section_crc=self._data_crc)))
        summary_start = self._pos
        builder = RecordBuilder()
        groups: list[mr.SummaryOffset] = []

        def group(opcode: int, items) -> None:
            begin = builder.count
            for item in items:
                item.write(builder)
            if builder.count > begin:
                groups.append(
                    mr.SummaryOffset(
                        group_opcode=opcode, group_start=summary_start + begin, group_length=builder.count - begin
                    )
                )

        lo, hi = self._time_range
        stats = mr.Statistics(
            message_count=self._message_count,
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=lo or 0,
            message_end_time=hi or 0,
            channel_message_counts=dict(sorted(self._counts.items())),
        )
        group(Opcode.SCHEMA, self.schemas.values())
        group(Opcode.CHANNEL, self.channels.values())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offsets_start = summary_start + builder.count
        for g in groups:
            g.write(builder)
        summary = builder.end()
        crc = crc32(summary)
        crc = crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start), crc)
        self._f.write(summary)
        self._f.write(
            serialize(mr.Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc))
        )
        self._f.write(MAGIC)
        self._f.flush()
        self._finished = True
        self.close_workers()


# ----------------------------------------------------------------------------- reading


@attrs.frozen
class ChunkHead:
    """Where a Chunk record's compressed data sits, and what it promises."""

    offset: int  # of the record
    length: int  # of the record, header included
    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    data_offset: int
    data_length: int


def chunk_head(buf, offset: int) -> ChunkHead:
    """The head of the Chunk record at ``offset``; ChunkError when its fields do not fit the record or the file.

    Nothing a header claims is trusted beyond the file's size: the compressed data must lie
    inside the record, and the uncompressed size must be what the data can hold (exactly
    the data's length uncompressed; the zstd frame's own content size when it states one).
    """
    size = len(buf)
    if offset < 0 or offset + _CHUNK_HEAD.size + 4 > size:
        raise ChunkError(f"the chunk header at offset {offset} runs past the end of the file ({size} bytes)")
    op, length, t0, t1, usize, crc = _CHUNK_HEAD.unpack_from(buf, offset)
    if op != Opcode.CHUNK:
        raise ChunkError(f"offset {offset} holds a {opcode_name(op)} record, not a Chunk")
    end = offset + 9 + length
    if end > size:
        raise ChunkError(f"the chunk at offset {offset} claims {length} bytes, past the end of the file ({size} bytes)")
    (clen,) = struct.unpack_from("<I", buf, offset + _CHUNK_HEAD.size)
    p = offset + _CHUNK_HEAD.size + 4
    if p + clen + 8 > end:
        raise ChunkError(f"the chunk at offset {offset}: compression name length {clen} runs past the record")
    compression = bytes(buf[p : p + clen]).decode("utf-8", "replace")
    (dlen,) = struct.unpack_from("<Q", buf, p + clen)
    data_offset = p + clen + 8
    if data_offset + dlen != end:
        raise ChunkError(
            f"the chunk at offset {offset}: its data length {dlen} does not fill the record "
            f"({end - data_offset} bytes remain)"
        )
    if compression == "" and usize != dlen:
        raise ChunkError(f"the uncompressed chunk at offset {offset} holds {dlen} bytes, its header says {usize}")
    if compression == "zstd":
        try:
            stated = zstandard.frame_content_size(bytes(buf[data_offset : data_offset + min(dlen, 18)]))
        except zstandard.ZstdError:
            stated = -1
        if stated >= 0 and stated != usize:
            raise ChunkError(
                f"the chunk at offset {offset}: its zstd frame holds {stated} bytes, its header says {usize}"
            )
        if stated < 0 and usize > 1024 * dlen + 4096:  # beyond what zstd expands to (and our frames state their size)
            raise ChunkError(
                f"the chunk at offset {offset}: {dlen} compressed bytes cannot hold the {usize} its header says"
            )
    if compression == "lz4":
        stated = _lz4_content_size(bytes(buf[data_offset : data_offset + min(dlen, 19)]))
        if stated is not None and stated != usize:
            raise ChunkError(
                f"the chunk at offset {offset}: its lz4 frame holds {stated} bytes, its header says {usize}"
            )
    return ChunkHead(offset, 9 + length, t0, t1, usize, crc, compression, data_offset, dlen)


def _lz4_content_size(head: bytes) -> int | None:
    """The content size an lz4 frame header states (None: it states none, or it is no lz4 frame header)."""
    try:
        size = lz4.frame.get_frame_info(head)["content_size"]
    except (RuntimeError, ValueError):
        return None
    return size or None


def self_checked(buf, head: ChunkHead) -> bool:
    """True when the chunk's bytes prove themselves: a crc32 in its header or a zstd frame with its checksum."""
    if head.crc:
        return True
    if head.compression == "zstd" and head.data_length > 4:
        return bool(buf[head.data_offset + 4] & 0x04)  # frame header descriptor: Content_Checksum_flag
    return False


def chunk_payload(buf, head: ChunkHead, dctx: zstandard.ZstdDecompressor, *, check_crc: bool) -> bytes:
    """The uncompressed records of a chunk; raises ChunkError when it is damaged.

    The chunk's crc32 is checked when asked, and always unless the data is a zstd frame
    with its own content checksum (then zstd has already proved the bytes). ``buf`` may be a
    memoryview of the file: the compressed bytes are then read in place, not copied, and the
    slice is released before this returns (the caller can release the view once no call runs).
    """
    if head.data_offset + head.data_length > len(buf):
        raise ChunkError("chunk data runs past the end of the file")
    data = buf[head.data_offset : head.data_offset + head.data_length]
    try:
        return _payload(data, head, dctx, check_crc)
    finally:
        if isinstance(data, memoryview):
            data.release()


def _payload(data, head: ChunkHead, dctx: zstandard.ZstdDecompressor, check_crc: bool) -> bytes:
    self_checked = False
    if head.compression == "zstd":
        self_checked = len(data) > 4 and bool(data[4] & 0x04)  # frame header: Content_Checksum_flag
        try:
            raw = dctx.decompress(data, max_output_size=head.uncompressed_size)
        except zstandard.ZstdError as exc:
            raise ChunkError(f"zstd: {exc}") from exc
    elif head.compression == "lz4":
        raw = _lz4_payload(data, head.uncompressed_size)
    elif head.compression == "":
        raw = bytes(data)
    else:
        raise ChunkError(f"unsupported compression {head.compression!r}")
    if len(raw) != head.uncompressed_size:
        raise ChunkError(f"chunk holds {len(raw)} bytes, its header says {head.uncompressed_size}")
    if (check_crc or not self_checked) and head.crc and crc32(raw) != head.crc:
        raise ChunkError("chunk crc32 mismatch")
    return raw


def _lz4_payload(data, size: int) -> bytes:
    """One whole lz4 frame of at most ``size`` bytes decompressed (ChunkError when it is not that).

    At most one byte more than ``size`` is produced (then the caller's length check fails): a
    damaged frame cannot make the reader allocate what it claims.
    """
    frame = lz4.frame.LZ4FrameDecompressor()
    try:
        raw = frame.decompress(bytes(data), max_length=size + 1)
    except RuntimeError as exc:
        raise ChunkError(f"lz4: {exc}") from exc
    if not frame.eof or frame.unused_data:
        raise ChunkError(f"lz4: the chunk's data is not one frame of {size} bytes")
    return raw


def iter_records(raw, start: int = 0, end: int | None = None):
    """(opcode, offset, body length) of consecutive records; stops before one that does not fit."""
    end = len(raw) if end is None else end
    p = start
    while p + 9 <= end:
        op, length = _RECORD_HEAD.unpack_from(raw, p)
        if p + 9 + length > end:
            return
        yield op, p, length
        p += 9 + length


def split_message(raw, offset: int, length: int) -> tuple[int, int, int, memoryview]:
    """(channel_id, sequence, log_time, payload) of the Message record at ``offset``."""
    channel_id, sequence, log_time, _ = struct.unpack_from("<HIQQ", raw, offset + 9)
    return channel_id, sequence, log_time, memoryview(raw)[offset + MESSAGE_HEADER : offset + 9 + length]


@attrs.frozen
class Footer:
    summary_start: int
    summary_offset_start: int
    summary_crc: int


def read_footer(buf) -> Footer | None:
    """The footer of a complete file, or None when the file does not end with one."""
    size = len(buf)
    if size < 8 + 9 + 20 + 4 + 8 or bytes(buf[size - 8 :]) != MAGIC:
        return None
    at = size - 8 - 29
    op, length, summary_start, offsets_start, crc = struct.unpack_from("<BQQQI", buf, at)
    if op != Opcode.FOOTER or length != 20 or summary_start > at:
        return None
    return Footer(summary_start, offsets_start, crc)
