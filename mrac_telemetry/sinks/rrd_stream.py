"""Byte-reproducible .rrd files (RRF2 framing): :func:`canonicalize` rewrites a closed recording with every id derived.

(A cut file's complete messages are found by :func:`.rrd_screen.complete_messages`.)

The Rerun SDK stamps a recording with values that differ run to run although the data do
not: row ids and chunk ids are TUIDs (wall-clock nanoseconds plus a random counter), the
blueprint store's id is random, the order in which the SDK's batcher thread and direct
``send_columns`` calls reach the file depends on timing, and the footer's manifest is
serialized from a hash map. With ``SOURCE_DATE_EPOCH`` set, :class:`~.rerun_sink.RerunSink`
has this module rewrite the closed file message by message:

* every TUID (store info row ids, chunk ids, row ids) becomes (SOURCE_DATE_EPOCH in ns,
  a counter), assigned in the canonical message order;
* the blueprint store id becomes one derived from the recording id, and its ``log_time``
  timeline (the SDK's clock) SOURCE_DATE_EPOCH;
* within each store, data messages are ordered by (entity, static first, first time on
  each timeline but ``log_time``, column names), ties in file order (the writer thread's own
  order);
* chunk payloads are decompressed, their ids patched in place (same lengths) and
  recompressed with pyarrow's LZ4 (a valid LZ4 block: every reader decodes it);
* the footer is dropped: the file is a plain stream (Rerun reads it by scanning; the
  project's reader knows it is complete from its run summary);
* the ``integrity`` property (crc32 and length of every byte before it, see
  :meth:`.rerun_sink.RerunSink._send_integrity`) is moved to the very end and its two
  values are replaced by those of the rewritten bytes before it, so the reader's check
  holds on the canonical file exactly as on the SDK's.

The file format (RRF2: a 12-byte header, then messages of kind u64 + length u64 +
protobuf) is Rerun's; this module touches only the fields named above and refuses
(LogFormatError) anything it does not recognize instead of guessing.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import struct
import zlib
from pathlib import Path

import pyarrow as pa

from ..errors import LogFormatError, WireFormatError

_HEADER = 12
_KIND_END, _KIND_STORE_INFO, _KIND_ARROW, _KIND_BLUEPRINT_ACTIVATION = 0, 1, 2, 3
_ROW_ID = "rerun.controls.RowId"
_LZ4 = 2  # ArrowMsg.compression
INTEGRITY_ENTITY = "__properties/integrity"


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(buf):
            raise WireFormatError("a protobuf varint runs past the message's end")
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _put_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def protobuf_fields(buf: bytes) -> list[tuple[int, int, object]]:
    """(field number, wire type, value) of a protobuf message, in order (varints as int, the rest as bytes)."""
    out = []
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        elif wire == 2:
            length, i = _varint(buf, i)
            value, i = buf[i : i + length], i + length
        else:
            raise WireFormatError(f"protobuf wire type {wire} at byte {i}")
        if i > len(buf):  # a field running past the message (a slice would cut it silently)
            raise WireFormatError(f"protobuf field {number} runs {i - len(buf)} bytes past the message's end")
        out.append((number, wire, value))
    return out


def _encode(fields: list[tuple[int, int, object]]) -> bytes:
    out = bytearray()
    for number, wire, value in fields:
        out += _put_varint(number << 3 | wire)
        if wire == 0:
            out += _put_varint(value)
        elif wire == 2:
            out += _put_varint(len(value)) + value
        else:
            out += value
    return bytes(out)


def _tuid_message(time_ns: int, inc: int) -> bytes:
    """rerun.common.Tuid {fixed64 time_ns = 1; fixed64 inc = 2}."""
    return b"\x09" + struct.pack("<Q", time_ns) + b"\x11" + struct.pack("<Q", inc)


def _messages(buf: bytes) -> list[tuple[int, bytes]]:
    if buf[:4] != b"RRF2":
        raise WireFormatError("not an RRF2 stream")
    out = []
    pos = _HEADER
    while pos < len(buf):
        if pos + 16 > len(buf):
            raise WireFormatError(f"a message header is cut at offset {pos}")
        kind, length = struct.unpack_from("<QQ", buf, pos)
        if kind == _KIND_END:
            break  # a footer: dropped (its manifest is what varies)
        if pos + 16 + length > len(buf):
            raise WireFormatError(f"the message at offset {pos} is cut")
        out.append((kind, buf[pos + 16 : pos + 16 + length]))
        pos += 16 + length
    return out


class _Ids:
    """Deterministic TUIDs: (epoch ns, 1, 2, 3, ...)."""

    def __init__(self, epoch_ns: int):
        self.time_ns = epoch_ns
        self._counter = itertools.count(1)

    def next(self) -> int:
        return next(self._counter)


def _chunk(payload_fields, ids: _Ids) -> tuple[tuple, list]:
    """The sort key of an ArrowMsg and its fields with chunk id and row ids made deterministic."""
    values = {number: value for number, _, value in payload_fields}
    if values.get(2) != _LZ4 or 5 not in values or 3 not in values:
        raise WireFormatError(f"an ArrowMsg with compression {values.get(2)!r} (expected LZ4)")
    raw = pa.decompress(values[5], decompressed_size=values[3], codec="lz4_raw").to_pybytes()
    table = pa.ipc.open_stream(raw).read_all()
    meta = table.schema.metadata or {}
    old_id = meta.get(b"rerun:id", b"")
    if not (old_id.startswith(b"chunk_") and len(old_id) == 38) or raw.count(old_id) != 1:
        raise WireFormatError(f"a chunk id {old_id!r} this module does not know how to replace")
    entity = meta.get(b"rerun:entity_path", b"").decode()
    times = []  # the first time on every timeline but the clock's (step, t; the blueprint's own counter)
    for i, field in enumerate(table.schema):  # timelines, not components of the same name ("step")
        if (field.metadata or {}).get(b"rerun:kind") == b"index" and field.name != "log_time" and table.num_rows:
            times.append((field.name, int(table.column(i).cast(pa.int64())[0].as_py())))
    # the components last: the blueprint logs a view's line visualizer as two chunks of one entity path (its
    # instruction and its overrides), whose order in the file varies run to run
    components = tuple(sorted(name for name in table.column_names if name != _ROW_ID))
    key = (entity, 1 if times else 0, tuple(sorted(times)), components)
    return key, [raw, old_id, values, payload_fields, table]


def _int_value(table, suffix: str) -> int:
    """The one integer of the column whose name ends with ``suffix`` (a property holds one row)."""
    names = [name for name in table.column_names if name.endswith(suffix)]
    if len(names) != 1 or table.num_rows != 1:
        raise WireFormatError(f"the integrity property has no single {suffix} value")
    column = table.column(names[0]).combine_chunks()
    while pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
        column = column.flatten()
    if len(column) != 1 or not pa.types.is_int64(column.type):
        raise WireFormatError(f"the integrity property's {suffix} is not one int64")
    return int(column[0].as_py())


def _integrity_patch(item, prefix: bytes) -> dict[bytes, bytes]:
    """The replacements that make the integrity property state the crc32 and length of ``prefix``."""
    table = item[4]
    out = {}
    for suffix, value in (("prefix_bytes", len(prefix)), ("prefix_crc32", zlib.crc32(prefix))):
        out[struct.pack("<q", _int_value(table, suffix))] = struct.pack("<q", value)
    if len(out) != 2:
        raise WireFormatError("the integrity property's length and crc32 hold the same value")
    return out


def _rewrite_chunk(item, ids: _Ids, patch: dict[bytes, bytes] | None = None) -> list:
    raw, old_id, values, payload_fields, table = item
    for old, new in (patch or {}).items():  # values replaced in place (same lengths): the integrity property's
        if raw.count(old) != 1:
            raise WireFormatError(f"a value of chunk {old_id!r} to replace is not unique in its payload")
        raw = raw.replace(old, new)
    chunk_inc = ids.next()
    new_id = f"chunk_{ids.time_ns:016X}{chunk_inc:016x}".encode()
    raw = raw.replace(old_id, new_id)
    if _ROW_ID in table.column_names and table.num_rows:
        old_rows = b"".join(table.column(_ROW_ID).to_pylist())
        if raw.count(old_rows) != 1:
            raise WireFormatError(f"the row ids of chunk {old_id!r} are not one contiguous buffer")
        new_rows = b"".join(struct.pack(">QQ", ids.time_ns, ids.next()) for _ in range(table.num_rows))
        raw = raw.replace(old_rows, new_rows)
    for i, field in enumerate(table.schema):  # the SDK's wall-clock timeline (the blueprint store has one)
        if field.name == "log_time" and (field.metadata or {}).get(b"rerun:kind") == b"index" and table.num_rows:
            old_times = table.column(i).cast(pa.int64()).to_numpy().astype("<i8").tobytes()
            if raw.count(old_times) != 1:
                raise WireFormatError(f"the log_time column of chunk {old_id!r} is not one contiguous buffer")
            raw = raw.replace(old_times, struct.pack("<q", ids.time_ns) * table.num_rows)
    compressed = pa.compress(raw, codec="lz4_raw", asbytes=True)
    out = []
    for number, wire, value in payload_fields:
        if number == 5:
            value = compressed
        elif number == 3:
            value = len(raw)
        elif number == 6:  # the chunk id as a Tuid
            value = _tuid_message(ids.time_ns, chunk_inc)
        out.append((number, wire, value))
    return out


def canonical_bytes(buf: bytes, epoch: int, seed: str) -> bytes:
    """The canonical form of an .rrd stream (see the module docstring); ``seed`` derives the blueprint id."""
    ids = _Ids(epoch * 1_000_000_000)
    messages = _messages(buf)
    stores: dict[bytes, dict[str, list]] = {}
    blueprint_ids: list[bytes] = []  # in the order they appear (the SDK writes the blueprint store first)
    integrity = []  # the integrity property's chunk: written last, over the rewritten bytes before it
    for kind, payload in messages:
        fields = protobuf_fields(payload)
        if kind == _KIND_STORE_INFO:
            info = dict((n, v) for n, _, v in fields)[2]
            store = dict((n, v) for n, _, v in protobuf_fields(info))[2]
        elif kind in (_KIND_ARROW, _KIND_BLUEPRINT_ACTIVATION):
            store = dict((n, v) for n, _, v in fields)[1]
        else:
            raise WireFormatError(f"a message of kind {kind}")
        store_fields = dict((n, v) for n, _, v in protobuf_fields(store))
        if store_fields.get(1) == 2 and store_fields[2] not in blueprint_ids:  # StoreKind BLUEPRINT
            blueprint_ids.append(store_fields[2])
        entry = stores.setdefault(store, {"info": [], "data": [], "other": []})
        if kind == _KIND_STORE_INFO:
            entry["info"].append(fields)
        elif kind == _KIND_ARROW:
            key, item = _chunk(fields, ids)
            if key[0].lstrip("/") == INTEGRITY_ENTITY:
                integrity.append((store, item))
            else:
                entry["data"].append((key, item))
        else:
            entry["other"].append((kind, payload))
    rename = {}
    for i, old in enumerate(blueprint_ids):
        digest = hashlib.sha256(f"{seed}/blueprint/{i}".encode()).hexdigest()[:32]
        new = f"rec_{digest}".encode()
        if len(new) != len(old):
            raise WireFormatError(f"a blueprint store id {old!r} of unexpected length")
        rename[old] = new

    def renamed(data: bytes) -> bytes:
        for old, new in rename.items():
            data = data.replace(old, new)
        return data

    out = bytearray(buf[:_HEADER])

    def emit(kind: int, payload: bytes) -> None:
        out.extend(struct.pack("<QQ", kind, len(payload)))
        out.extend(payload)

    for entry in stores.values():
        for fields in entry["info"]:
            patched = [(n, w, _tuid_message(ids.time_ns, ids.next()) if n == 1 else v) for n, w, v in fields]
            emit(_KIND_STORE_INFO, renamed(_encode(patched)))
        ordered = sorted(enumerate(entry["data"]), key=lambda item: (item[1][0], item[0]))
        for _, (_, item) in ordered:
            fields = _rewrite_chunk(item, ids)
            fields = [(n, w, renamed(v) if n == 1 else v) for n, w, v in fields]
            emit(_KIND_ARROW, _encode(fields))
        for kind, payload in entry["other"]:
            emit(kind, renamed(payload))
    if len(integrity) > 1:
        raise WireFormatError(f"{len(integrity)} integrity properties")
    for store, item in integrity:
        if store not in stores:
            raise WireFormatError("the integrity property of a store without data")
        fields = _rewrite_chunk(item, ids, _integrity_patch(item, bytes(out)))
        emit(_KIND_ARROW, _encode([(n, w, renamed(v) if n == 1 else v) for n, w, v in fields]))
    return bytes(out)


def canonicalize(path: str | Path, epoch: int, seed: str) -> None:
    """Rewrite the closed recording at ``path`` in its canonical form (in place, atomically)."""
    path = Path(path)
    buf = path.read_bytes()
    try:
        data = canonical_bytes(buf, epoch, seed)
    except (ValueError, KeyError, IndexError, pa.ArrowException) as exc:
        raise LogFormatError(f"cannot write the reproducible form of the recording: {exc}", path=str(path)) from None
    tmp = path.with_name(path.name + ".canonical")
    tmp.write_bytes(data)
    os.replace(tmp, path)
