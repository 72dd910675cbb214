"""An Arrow IPC stream checked for what arrow-rs 58 panics on: :func:`ipc_problem`.

Rerun's Rust reader converts each chunk's IPC schema and record batches with arrow-rs, whose
schema converter ``panic!``s or ``expect``s on a dozen malformed inputs, and whose record batch
reader slices every buffer before validating it. A panic aborts the Python process. pyarrow is
no guard for the schema: it reads an unknown time unit as seconds and accepts duplicate union
type ids, and it skips the validity buffer of a column without nulls. So the flatbuffers are
read here, bounds-checked, and held to what the recordings of this project contain:

* every field's type is one of a closed set (null, bool, int, float, utf8, binary, their large
  forms, fixed-size binary, timestamp, duration, list, large list, fixed-size list, struct,
  union), each with its parameters in range (bit widths, precisions, units, union mode and
  unique type ids, one child for a list), no dictionary encoding;
* every name and metadata entry is present where arrow-rs unwraps it, UTF-8, without NUL
  (arrow-rs hands names to pyarrow as C strings and panics on a NUL);
* every buffer of every record batch lies inside the batch's body; no dictionary batches.

The message framing itself (continuation markers, lengths, bodies) is pyarrow's
``MessageReader``, which raises on what it cannot frame.
"""

from __future__ import annotations

import struct

import pyarrow as pa

from ..errors import WireFormatError

# Schema.fbs: the Type union's tags, and what each allows
_NULL, _INT, _FLOAT, _BINARY, _UTF8, _BOOL = 1, 2, 3, 4, 5, 6
_TIMESTAMP, _LIST, _STRUCT, _UNION, _FIXED_BINARY, _FIXED_LIST = 10, 12, 13, 14, 15, 16
_DURATION, _LARGE_BINARY, _LARGE_UTF8, _LARGE_LIST = 18, 19, 20, 21
_TYPE_NAMES = {
    _NULL: "null",
    _INT: "int",
    _FLOAT: "float",
    _BINARY: "binary",
    _UTF8: "utf8",
    _BOOL: "bool",
    _TIMESTAMP: "timestamp",
    _LIST: "list",
    _STRUCT: "struct",
    _UNION: "union",
    _FIXED_BINARY: "fixed-size binary",
    _FIXED_LIST: "fixed-size list",
    _DURATION: "duration",
    _LARGE_BINARY: "large binary",
    _LARGE_UTF8: "large utf8",
    _LARGE_LIST: "large list",
}
_ONE_CHILD = (_LIST, _LARGE_LIST, _FIXED_LIST)
_NO_CHILDREN = (_NULL, _INT, _FLOAT, _BINARY, _UTF8, _BOOL, _TIMESTAMP, _FIXED_BINARY, _DURATION)
_NO_CHILDREN += (_LARGE_BINARY, _LARGE_UTF8)
_SCHEMA, _RECORD_BATCH = 1, 3  # Message.fbs: the MessageHeader union's tags
_MAX_DEPTH = 64


class Flatbuffer:
    """Bounds-checked reads of flatbuffer tables (WireFormatError when a read falls outside the bytes)."""

    def __init__(self, buf: bytes):
        self.buf = buf

    def _read(self, fmt: str, at: int):
        if at < 0 or at + struct.calcsize(fmt) > len(self.buf):
            raise WireFormatError(f"a flatbuffer read of {fmt!r} at byte {at} is outside its {len(self.buf)} bytes")
        return struct.unpack_from(fmt, self.buf, at)[0]

    def root(self) -> int:
        return self._read("<I", 0)

    def field(self, table: int, index: int) -> int | None:
        """The position of field ``index`` of the table at ``table``, None when absent."""
        vtable = table - self._read("<i", table)
        size = self._read("<H", vtable)
        if 4 + 2 * index + 2 > size:
            return None
        offset = self._read("<H", vtable + 4 + 2 * index)
        return table + offset if offset else None

    def scalar(self, table: int, index: int, fmt: str, default: int = 0) -> int:
        at = self.field(table, index)
        return default if at is None else self._read(fmt, at)

    def target(self, table: int, index: int) -> int | None:
        """Where the offset-typed field ``index`` (table, vector, string, union) points, None when absent."""
        at = self.field(table, index)
        return None if at is None else at + self._read("<I", at)

    def count(self, vector: int, item: int) -> int:
        n = self._read("<I", vector)
        if vector + 4 + n * item > len(self.buf):
            raise WireFormatError(f"a flatbuffer vector of {n} items runs past its {len(self.buf)} bytes")
        return n

    def tables(self, vector: int | None) -> list[int]:
        if vector is None:
            return []
        return [vector + 4 + 4 * i + self._read("<I", vector + 4 + 4 * i) for i in range(self.count(vector, 4))]

    def scalars(self, vector: int, fmt: str) -> list:
        size = struct.calcsize(fmt)
        return [self._read(fmt, vector + 4 + i * size) for i in range(self.count(vector, size))]

    def structs(self, vector: int, fmt: str) -> list[tuple]:
        size = struct.calcsize(fmt)
        return [struct.unpack_from(fmt, self.buf, vector + 4 + i * size) for i in range(self.count(vector, size))]

    def string(self, table: int, index: int) -> bytes | None:
        at = self.target(table, index)
        return None if at is None else self.buf[at + 4 : at + 4 + self.count(at, 1)]


def _text_problem(raw: bytes | None, what: str, *, required: bool) -> str | None:
    if raw is None:
        return f"{what} is missing" if required else None
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        return f"{what} {raw[:40]!r} is not UTF-8"
    return f"{what} {raw[:40]!r} holds a NUL byte" if b"\x00" in raw else None


def _metadata_problem(fb: Flatbuffer, table: int, index: int, where: str) -> str | None:
    for entry in fb.tables(fb.target(table, index)):
        for part, name in ((0, "key"), (1, "value")):
            problem = _text_problem(fb.string(entry, part), f"a metadata {name} of {where}", required=True)
            if problem:
                return problem
    return None


def _type_parameters_problem(fb: Flatbuffer, tag: int, spec: int | None, children: int) -> str | None:
    """What is out of range in the parameters of a type of tag ``tag`` (its table at ``spec``)."""
    if spec is None:
        return "its type table is missing"
    if tag == _INT and fb.scalar(spec, 0, "<i") not in (8, 16, 32, 64):
        return f"an integer of {fb.scalar(spec, 0, '<i')} bits"
    if tag == _FLOAT and fb.scalar(spec, 0, "<h") not in (0, 1, 2):
        return f"a floating-point precision {fb.scalar(spec, 0, '<h')}"
    if tag in (_TIMESTAMP, _DURATION) and fb.scalar(spec, 0, "<h") not in (0, 1, 2, 3):
        return f"a time unit {fb.scalar(spec, 0, '<h')}"
    if tag == _TIMESTAMP:
        return _text_problem(fb.string(spec, 1), "a timezone", required=False)
    if tag == _FIXED_BINARY and fb.scalar(spec, 0, "<i") <= 0:
        return f"a fixed-size binary of {fb.scalar(spec, 0, '<i')} bytes"
    if tag == _FIXED_LIST and fb.scalar(spec, 0, "<i") < 0:
        return f"a fixed-size list of {fb.scalar(spec, 0, '<i')} items"
    if tag == _UNION:
        if fb.scalar(spec, 0, "<h") not in (0, 1):
            return f"a union mode {fb.scalar(spec, 0, '<h')}"
        ids_at = fb.target(spec, 1)
        ids = fb.scalars(ids_at, "<i") if ids_at is not None else list(range(children))
        if len(ids) != children or len(set(ids)) != len(ids) or not all(0 <= i < 128 for i in ids):
            return f"a union of {children} children with type ids {ids}"
    return None


def _field_problem(fb: Flatbuffer, field: int, where: str, depth: int) -> str | None:
    if depth > _MAX_DEPTH:
        return f"the type at {where} nests deeper than {_MAX_DEPTH}"
    name = fb.string(field, 0)
    problem = _text_problem(name, f"the name of a field in {where}", required=False)
    if problem:
        return problem
    here = f"{where}/{(name or b'').decode()}"
    tag = fb.scalar(field, 2, "<B")
    if tag not in _TYPE_NAMES:
        return f"field {here} has type tag {tag}, which no writer of these recordings produces"
    if fb.field(field, 4) is not None:
        return f"field {here} is dictionary-encoded, which no writer of these recordings does"
    children = fb.tables(fb.target(field, 5))
    if (tag in _ONE_CHILD and len(children) != 1) or (tag in _NO_CHILDREN and children):
        return f"field {here}, a {_TYPE_NAMES[tag]}, has {len(children)} children"
    if tag in _ONE_CHILD + (_STRUCT, _UNION) and fb.field(field, 5) is None:
        return f"field {here}, a {_TYPE_NAMES[tag]}, lacks its children"
    problem = _type_parameters_problem(fb, tag, fb.target(field, 3), len(children))
    if problem:
        return f"field {here} is {problem}"
    problem = _metadata_problem(fb, field, 6, f"field {here}")
    for child in children:
        problem = problem or _field_problem(fb, child, here, depth + 1)
    return problem


def _schema_problem(fb: Flatbuffer, schema: int) -> str | None:
    if fb.field(schema, 1) is None:
        return "the schema lacks its field list"
    for field in fb.tables(fb.target(schema, 1)):
        problem = _field_problem(fb, field, "", 0)
        if problem:
            return problem
    return _metadata_problem(fb, schema, 2, "the schema")


def _batch_problem(fb: Flatbuffer, batch: int, body: int) -> str | None:
    buffers = fb.target(batch, 2)
    if buffers is None:
        return "a record batch lacks its buffer list"
    for i, (offset, length) in enumerate(fb.structs(buffers, "<qq")):  # Buffer {offset: long, length: long}
        if offset < 0 or length < 0 or offset + length > body:
            return f"buffer {i} of a record batch spans [{offset}, {offset + length}) of its {body}-byte body"
    return None


def ipc_problem(data: bytes) -> str | None:
    """What in the Arrow IPC stream ``data`` arrow-rs could panic on (see the module docstring), or None.

    Raises what pyarrow's message framing raises (ArrowException, OSError) and WireFormatError on a
    flatbuffer that points outside itself.
    """
    reader = pa.ipc.MessageReader.open_stream(pa.py_buffer(data))
    while True:
        try:
            message = reader.read_next_message()
        except StopIteration:
            return None
        fb = Flatbuffer(message.metadata.to_pybytes())
        root = fb.root()
        kind, header = fb.scalar(root, 1, "<B"), fb.target(root, 2)
        if header is None:
            return f"an IPC message of kind {kind} lacks its header"
        if kind == _SCHEMA:
            problem = _schema_problem(fb, header)
        elif kind == _RECORD_BATCH:
            problem = _batch_problem(fb, header, fb.scalar(root, 3, "<q"))
        else:  # a dictionary batch among them: no field of these recordings is dictionary-encoded
            problem = f"an IPC message of kind {kind}, neither schema nor record batch"
        if problem:
            return problem
