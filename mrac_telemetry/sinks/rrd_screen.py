"""What of an .rrd stream may be handed to Rerun's Rust reader: :func:`screen_messages`.

Rerun's reader (arrow-rs 58 underneath) panics on some malformed Arrow data instead of
returning an error, and a panic there aborts the whole Python process. A reader that must
state damage cannot let a user's file kill it, so every message is first checked in Python,
where a failure is an exception: its RRF2 framing and protobuf fields, its LZ4 block, its
Arrow IPC flatbuffers against what arrow-rs panics on (:mod:`.arrow_ipc_check`), and its
record batches parsed and fully validated by pyarrow. Only messages that pass reach Rust; the
others are stated as lost, with their offset and reason.

This narrows what reaches Rust to well-formed Arrow data of the types our writer and the SDK's
blueprint emit; it does not prove the Rust side has no other panic. Bit flips inside the
small chunks, each read in a child process, are how the panics guarded against were found.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from ..errors import LogFormatError, WireFormatError
from .arrow_ipc_check import ipc_problem
from .rrd_stream import protobuf_fields

RRD_MAGIC = b"RRF2"
RRD_HEADER = 12  # FourCC, version, encoding options
_MESSAGE = struct.Struct("<QQ")  # kind, payload length
_KIND_END = 0
_TRAILER = 32  # manifest offset, manifest length, crc, b"RRF2FOOT", version
_KIND_STORE_INFO, _KIND_ARROW, _KIND_BLUEPRINT_ACTIVATION = 1, 2, 3
_COMPRESSION_NONE, _COMPRESSION_LZ4 = 1, 2
_ENCODING_ARROW_IPC = 1
_MAX_UNCOMPRESSED = 1 << 31  # a declared size past this is damage, not a chunk (the SDK's chunks are MBs)


@dataclass(frozen=True)
class Screened:
    """The byte spans (start, end) of the messages that passed, and a statement and span for each that did not."""

    kept: list[tuple[int, int]] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    rejected_spans: list[tuple[int, int]] = field(default_factory=list)

    @property
    def rejected_bytes(self) -> int:
        return sum(end - start for start, end in self.rejected_spans)


def _arrow_problem(payload: bytes) -> tuple[str | None, str]:
    """(what is wrong with an ArrowMsg payload or None, the entity path it names when that could be read)."""
    try:
        values = {number: value for number, _, value in protobuf_fields(payload)}
    except (WireFormatError, IndexError) as exc:
        return f"its protobuf framing is broken ({exc})", ""
    compression, size, data = values.get(2), values.get(3), values.get(5)
    if not isinstance(data, bytes) or not isinstance(size, int) or values.get(4, _ENCODING_ARROW_IPC) != 1:
        return "it lacks its payload, its size or the Arrow IPC encoding", ""
    if compression == _COMPRESSION_LZ4:
        if not 0 < size <= _MAX_UNCOMPRESSED:
            return f"it declares {size} uncompressed bytes", ""
        try:
            data = pa.decompress(data, decompressed_size=size, codec="lz4_raw").to_pybytes()
        except (pa.ArrowException, ValueError, OSError) as exc:  # pyarrow raises OSError on a corrupt block
            return f"its LZ4 block does not decompress to its declared {size} bytes ({exc})", ""
    elif compression != _COMPRESSION_NONE:
        return f"its compression is {compression!r}, neither none nor LZ4", ""
    entity = ""
    try:
        problem = ipc_problem(data)  # before pyarrow reads it: pyarrow passes some of what arrow-rs panics on
        reader = pa.ipc.open_stream(data)
        entity = (reader.schema.metadata or {}).get(b"rerun:entity_path", b"").decode("utf-8", "replace")
        if problem:
            return problem, entity
        reader.read_all().validate(full=True)
    except (pa.ArrowException, ValueError, OSError, IndexError) as exc:
        return f"its Arrow data do not parse ({str(exc)[:200]})", entity
    return None, entity


def complete_messages(buf: bytes) -> tuple[int, bool]:
    """(end of the last complete message before any End, whether an End message and trailer close the file).

    The RRD stream is a 12-byte header then messages of (kind u64, length u64, payload);
    a writer that finished adds an End message (the manifest) and a 32-byte trailer.
    """
    pos = RRD_HEADER
    while pos + _MESSAGE.size <= len(buf):
        kind, length = _MESSAGE.unpack_from(buf, pos)
        end = pos + _MESSAGE.size + length
        if end > len(buf):
            return pos, False
        if kind == _KIND_END:
            return pos, end + _TRAILER == len(buf) and buf[end + 20 : end + 28] == b"RRF2FOOT"
        pos = end
    return pos, False


@dataclass(frozen=True)
class ScreenedFile:
    """An .rrd file's bytes, where its complete messages end, whether a footer closes it, and its screen."""

    buf: bytes
    clean: int
    closed: bool
    screen: Screened


def screen_file(path: Path) -> ScreenedFile:
    """Read and screen the .rrd at ``path``; LogFormatError when it cannot be read or is not an RRF2 stream."""
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"cannot read: {exc.strerror or exc}", path=str(path)) from exc
    if len(buf) < RRD_HEADER or buf[:4] != RRD_MAGIC:
        raise LogFormatError(
            f"not a readable .rrd file: its first bytes are {buf[:4]!r}, not the FourCC {RRD_MAGIC!r}", path=str(path)
        )
    clean, closed = complete_messages(buf)
    return ScreenedFile(buf, clean, closed, screen_messages(buf, clean))


def write_kept(buf: bytes, screen: Screened, path: Path) -> Path:
    """Write the stream's header and the messages the screen kept to ``path`` (a plain stream, no footer)."""
    with path.open("wb") as out:
        out.write(buf[:RRD_HEADER])
        for start, end in screen.kept:
            out.write(buf[start:end])
    return path


def screen_messages(buf: bytes, end: int) -> Screened:
    """Check every message in ``buf[12:end]`` (complete messages only, see :func:`complete_messages`)."""
    out = Screened()
    pos = RRD_HEADER
    while pos < end:
        kind, length = _MESSAGE.unpack_from(buf, pos)
        stop = pos + _MESSAGE.size + length
        payload = buf[pos + _MESSAGE.size : stop]
        if kind == _KIND_ARROW:
            problem, entity = _arrow_problem(payload)
            what = f"the data message at offset {pos} ({length} bytes{', entity ' + entity if entity else ''})"
        elif kind in (_KIND_STORE_INFO, _KIND_BLUEPRINT_ACTIVATION):
            try:
                protobuf_fields(payload)
                problem = None
            except (WireFormatError, IndexError) as exc:
                problem = f"its protobuf framing is broken ({exc})"
            what = f"the {'store info' if kind == _KIND_STORE_INFO else 'blueprint'} message at offset {pos}"
        else:
            problem, what = f"its kind is {kind}, not one Rerun writes", f"the message at offset {pos}"
        if problem:
            out.rejected.append(f"{what} is not read: {problem}")
            out.rejected_spans.append((pos, stop))
        else:
            out.kept.append((pos, stop))
        pos = stop
    return out
