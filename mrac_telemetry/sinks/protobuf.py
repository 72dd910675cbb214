"""Protobuf schemas of the MCAP log, and the fixed wire layout that encodes samples with numpy.

Every field of ``mrac.Sample`` is fixed-width and declared proto3 ``optional`` (explicit
presence), so every sample serializes to the same bytes layout: tags at the same places,
values at fixed offsets. Encoding a block of samples is then a byte gather from the sample
records into a template (a small compiled loop that runs without the GIL), and reading is
the reverse gather plus a check of every constant byte. Any protobuf implementation writes
and parses the same bytes; the tests decode them with google.protobuf.

Field types: float64 -> double, int64 -> sfixed64, int32 -> sfixed32, uint32 -> fixed32,
uint8 -> fixed32 (protobuf has no 8-bit type), length-p vectors -> packed repeated double.
Padding fields (names starting with ``_``) are not sent; readers restore them as zeros.
Field numbers follow the dtype order, so the schema is the same for every p and the byte
layout depends only on p (recorded in the channel metadata).

Schema version 2 (:data:`~mrac_telemetry.record_layout.SAMPLE_SCHEMA_VERSION`) sends the
supervisor mode as the enum ``mrac.Mode`` (Foxglove shows NORMAL/HOLD/FALLBACK, not 0/1/2).
An enum is a varint, so the layout stays fixed only while every mode encodes to one byte
(0..127): the encoder refuses a record outside that range, and the decoder takes a row whose
mode byte has its continuation bit set for a message of another layout (decoded message by
message). ``reason`` stays a bit mask (fixed32): several reasons hold at once, which one enum
value cannot say; ``mrac.Event`` names them as a repeated ``mrac.Event.Reason`` (one value per
bit set) and as strings. In ``mrac.Event`` the kind, strategy and modes are enums, θ and P
carry p values (the record keeps MAX_P, zero-padded; readers restore the padding), and the
dwell count is left unset when there was no earlier reset (the record's COUNT_CAP).
Version 1 logs (every integer fixed-width, event vectors of MAX_P) still decode: every
function here takes the version of the log it reads.
"""

from __future__ import annotations

import math
from functools import cache, cached_property

import attrs
import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

from ..errors import SchemaError, UnknownNameError, WireFormatError
from ..kernel._jit import inline_jit, jit
from ..kernel.layout import COUNT_CAP
from ..record_layout import (
    EVENT_DTYPE,
    EVENT_KIND_NAMES,
    MAX_P,
    MODE_NAMES,
    REASON_NAMES,
    SAMPLE_SCHEMA_VERSION,
    STRATEGY_NAMES,
    sample_dtype,
)
from ..record_layout import check_schema_version as check_version
from .mcap_decode import rows_at

FDP = descriptor_pb2.FieldDescriptorProto

SAMPLE_MESSAGE = "mrac.Sample"
EVENT_MESSAGE = "mrac.Event"
WINDOW_MESSAGE = "mrac.EventWindow"
LOG_MESSAGE = "foxglove.Log"

# foxglove.Log.Level
LOG_INFO = 2
LOG_WARNING = 3
LOG_ERROR = 4

# numpy scalar type -> (protobuf type, wire type, bytes on the wire)
_SCALAR = {
    "f8": (FDP.TYPE_DOUBLE, 1, 8),
    "i8": (FDP.TYPE_SFIXED64, 1, 8),
    "u8": (FDP.TYPE_FIXED64, 1, 8),
    "i4": (FDP.TYPE_SFIXED32, 5, 4),
    "u4": (FDP.TYPE_FIXED32, 5, 4),
    "u1": (FDP.TYPE_FIXED32, 5, 4),  # widened: the three high bytes are constant zeros
}


#: The largest value a one-byte varint holds: an enum field keeps the fixed layout up to it.
ONE_BYTE_VARINT = 127

MODE_ENUM = ".mrac.Mode"
KIND_ENUM = ".mrac.Event.Kind"
STRATEGY_ENUM = ".mrac.Event.Strategy"
REASON_ENUM = ".mrac.Event.Reason"
#: record field -> protobuf enum type, per schema version (version 1 has none)
SAMPLE_ENUMS = {1: {}, 2: {"mode": MODE_ENUM}}
EVENT_ENUMS = {
    1: {},
    2: {"kind": KIND_ENUM, "strategy": STRATEGY_ENUM, "mode_before": MODE_ENUM, "mode_after": MODE_ENUM},
}
# EVENT_DTYPE's vectors of MAX_P entries: version 2 sends the first p of them
EVENT_P_VECTORS = tuple(n for n in EVENT_DTYPE.names if EVENT_DTYPE.fields[n][0].shape == (MAX_P,))


def enum_values(enum: str) -> dict[str, int]:
    """Value name -> number of one of the schema's enums (names as Foxglove shows them)."""
    if enum == MODE_ENUM:
        return {name: code for code, name in sorted(MODE_NAMES.items())}
    if enum == KIND_ENUM:
        return {"NO_KIND": 0} | {name.upper(): code for code, name in sorted(EVENT_KIND_NAMES.items())}
    if enum == STRATEGY_ENUM:
        return {f"STRATEGY_{name.upper()}": code for code, name in sorted(STRATEGY_NAMES.items())}
    if enum == REASON_ENUM:
        return {"REASON_NONE": 0} | {f"REASON_{name.upper()}": bit for bit, name in sorted(REASON_NAMES.items())}
    raise UnknownNameError(enum)


def varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low = value & 0x7F
        value >>= 7
        if value:
            out.append(low | 0x80)
        else:
            out.append(low)
            return bytes(out)


def _kind(dt: np.dtype) -> str:
    return f"{dt.kind}{dt.itemsize}"


@attrs.frozen
class FieldSpec:
    """One dtype field as one protobuf field."""

    name: str
    number: int
    pb_type: int
    count: int  # 0: scalar; > 0: packed repeated of this length
    type_name: str = ""  # of an enum field

    @property
    def repeated(self) -> bool:
        return self.count > 0

    @property
    def enum(self) -> bool:
        return self.pb_type == FDP.TYPE_ENUM


def field_specs(dtype: np.dtype, enums: dict[str, str] | None = None) -> list[FieldSpec]:
    """The protobuf fields of a flat record dtype (padding skipped, numbered in order).

    ``enums`` maps integer fields to the enum type they are sent as (see :data:`SAMPLE_ENUMS`).
    """
    enums = enums or {}
    specs = []
    number = 0
    for name in dtype.names:
        if name.startswith("_"):
            continue
        number += 1
        base, shape = dtype.fields[name][0].base, dtype.fields[name][0].shape
        kind = _kind(base)
        if shape:
            if kind != "f8" or len(shape) != 1:
                raise SchemaError(f"field {name}: only float64 vectors are supported (got {base}{shape})")
            specs.append(FieldSpec(name, number, FDP.TYPE_DOUBLE, shape[0]))
        elif name in enums:
            if base.kind not in "iu":
                raise SchemaError(f"field {name}: an enum needs an integer field (got {base})")
            specs.append(FieldSpec(name, number, FDP.TYPE_ENUM, 0, enums[name]))
        else:
            if kind not in _SCALAR:
                raise SchemaError(f"field {name}: no fixed-width protobuf type for {base}")
            specs.append(FieldSpec(name, number, _SCALAR[kind][0], 0))
    return specs


def sample_specs(p: int = 2, version: int = SAMPLE_SCHEMA_VERSION) -> list[FieldSpec]:
    """The fields of ``mrac.Sample`` in schema ``version``."""
    return field_specs(sample_dtype(p, check_version(version)), SAMPLE_ENUMS[version])


# ----------------------------------------------------------------------------- descriptors


def _add_fields(message, specs: list[FieldSpec]) -> None:
    for spec in specs:
        f = message.field.add()
        f.name = spec.name
        f.number = spec.number
        f.type = spec.pb_type
        f.json_name = spec.name
        if spec.type_name:
            f.type_name = spec.type_name
        if spec.repeated:
            f.label = FDP.LABEL_REPEATED
        else:
            f.label = FDP.LABEL_OPTIONAL
            f.proto3_optional = True  # explicit presence: zeros are serialized too
            f.oneof_index = len(message.oneof_decl)
            message.oneof_decl.add().name = f"_{spec.name}"


def _field(message, name: str, number: int, pb_type: int, *, repeated=False, type_name=None) -> None:
    f = message.field.add()
    f.name = name
    f.number = number
    f.type = pb_type
    f.json_name = name
    if type_name:
        f.type_name = type_name
    if repeated:
        f.label = FDP.LABEL_REPEATED
    else:
        f.label = FDP.LABEL_OPTIONAL
        if pb_type != FDP.TYPE_MESSAGE:
            f.proto3_optional = True
            f.oneof_index = len(message.oneof_decl)
            message.oneof_decl.add().name = f"_{name}"


def _add_enum(container, enum: str) -> None:
    target = container.enum_type.add(name=enum.rsplit(".", 1)[1])
    for name, number in enum_values(enum).items():
        target.value.add(name=name, number=number)


def _sample_file(version: int) -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name="mrac/sample.proto", package="mrac", syntax="proto3")
    if version >= 2:
        _add_enum(fd, MODE_ENUM)
    _add_fields(fd.message_type.add(name="Sample"), sample_specs(2, version))
    return fd


EVENT_ENRICHMENT = 100  # enrichment fields of mrac.Event start here; 1..99 mirror EVENT_DTYPE


def _event_file(version: int) -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name="mrac/event.proto", package="mrac", syntax="proto3")
    fd.dependency.append("mrac/sample.proto")
    named = fd.message_type.add(name="NamedValue")
    _field(named, "name", 1, FDP.TYPE_STRING)
    _field(named, "value", 2, FDP.TYPE_DOUBLE)
    _field(named, "text", 3, FDP.TYPE_STRING)
    _field(named, "flag", 4, FDP.TYPE_BOOL)
    event = fd.message_type.add(name="Event")
    if version >= 2:
        for enum in (KIND_ENUM, STRATEGY_ENUM, REASON_ENUM):
            _add_enum(event, enum)
    _add_fields(event, field_specs(EVENT_DTYPE, EVENT_ENUMS[version]))
    n = EVENT_ENRICHMENT
    for offset, (name, pb_type) in enumerate(
        [
            ("index", FDP.TYPE_UINT32),
            ("t_ns", FDP.TYPE_INT64),
            ("kind_name", FDP.TYPE_STRING),
            ("strategy_name", FDP.TYPE_STRING),
            ("mode_before_name", FDP.TYPE_STRING),
            ("mode_after_name", FDP.TYPE_STRING),
            ("persistence_s", FDP.TYPE_DOUBLE),
            ("dwell_s", FDP.TYPE_DOUBLE),
            ("config_hash", FDP.TYPE_STRING),
            ("description", FDP.TYPE_STRING),
            ("p", FDP.TYPE_UINT32),
        ]
    ):
        _field(event, name, n + offset, pb_type)
    _field(event, "reason_names", n + 20, FDP.TYPE_STRING, repeated=True)
    _field(event, "contributions", n + 21, FDP.TYPE_MESSAGE, repeated=True, type_name=".mrac.NamedValue")
    _field(event, "thresholds", n + 22, FDP.TYPE_MESSAGE, repeated=True, type_name=".mrac.NamedValue")
    if version >= 2:  # the reason mask as names Foxglove shows: one enum value per bit set
        _field(event, "reasons", n + 23, FDP.TYPE_ENUM, repeated=True, type_name=REASON_ENUM)
    window = fd.message_type.add(name="EventWindow")
    _field(window, "event_index", 1, FDP.TYPE_UINT32)
    _field(window, "step", 2, FDP.TYPE_SFIXED64)
    if version >= 2:
        _field(window, "kind", 3, FDP.TYPE_ENUM, type_name=KIND_ENUM)
    else:
        _field(window, "kind", 3, FDP.TYPE_INT32)
    _field(window, "partial", 4, FDP.TYPE_BOOL)
    _field(window, "pre_expected", 5, FDP.TYPE_UINT32)
    _field(window, "post_expected", 6, FDP.TYPE_UINT32)
    _field(window, "pre", WINDOW_PRE, FDP.TYPE_MESSAGE, repeated=True, type_name=".mrac.Sample")
    _field(window, "post", WINDOW_POST, FDP.TYPE_MESSAGE, repeated=True, type_name=".mrac.Sample")
    return fd


WINDOW_PRE = 7
WINDOW_POST = 8


def _log_files() -> list[descriptor_pb2.FileDescriptorProto]:
    """foxglove.Log as in foxglove's schemas (fields 1-6), with its Timestamp dependency."""
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fd = descriptor_pb2.FileDescriptorProto(name="foxglove/Log.proto", package="foxglove", syntax="proto3")
    fd.dependency.append("google/protobuf/timestamp.proto")
    log = fd.message_type.add(name="Log")
    level = log.enum_type.add(name="Level")
    for number, name in enumerate(["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]):
        level.value.add(name=name, number=number)
    for number, (name, pb_type, type_name) in enumerate(
        [
            ("timestamp", FDP.TYPE_MESSAGE, ".google.protobuf.Timestamp"),
            ("level", FDP.TYPE_ENUM, ".foxglove.Log.Level"),
            ("message", FDP.TYPE_STRING, None),
            ("name", FDP.TYPE_STRING, None),
            ("file", FDP.TYPE_STRING, None),
            ("line", FDP.TYPE_FIXED32, None),
        ],
        start=1,
    ):
        f = log.field.add(name=name, number=number, type=pb_type, label=FDP.LABEL_OPTIONAL, json_name=name)
        if type_name:
            f.type_name = type_name
    return [ts, fd]


LIMITS_MESSAGE = "mrac.Limits"


def _limits_file() -> descriptor_pb2.FileDescriptorProto:
    """mrac.Limits: the run's static thresholds and bounds, for plots to draw next to the signals."""
    fd = descriptor_pb2.FileDescriptorProto(name="mrac/limits.proto", package="mrac", syntax="proto3")
    limits = fd.message_type.add(name="Limits")
    for number, name in enumerate(["score_on", "score_off", "control_limit"], start=1):
        _field(limits, name, number, FDP.TYPE_DOUBLE)
    for number, name in enumerate(["theta_lower", "theta_upper", "theta_safe"], start=4):
        _field(limits, name, number, FDP.TYPE_DOUBLE, repeated=True)
    return fd


INPUT_BLOCK_MESSAGE = "mrac.InputBlock"
#: mrac.InputBlock fields: packed columns of record_layout.INPUT_DTYPE, then the journal's lost count
INPUT_BLOCK_FIELDS = (
    ("step", 1, FDP.TYPE_SFIXED64, "<i8"),
    ("y", 2, FDP.TYPE_DOUBLE, "<f8"),
    ("r", 3, FDP.TYPE_DOUBLE, "<f8"),
    ("elapsed", 4, FDP.TYPE_DOUBLE, "<f8"),
)
INPUT_BLOCK_LOST = 5


def _input_block_file() -> descriptor_pb2.FileDescriptorProto:
    """mrac.InputBlock: a rig's journalled kernel inputs of dropped samples, as packed columns.

    ``inputs_lost``: inputs the full journal had no room for, in the whole run up to this block.
    """
    fd = descriptor_pb2.FileDescriptorProto(name="mrac/inputs.proto", package="mrac", syntax="proto3")
    block = fd.message_type.add(name="InputBlock")
    for name, number, pb_type, _ in INPUT_BLOCK_FIELDS:
        _field(block, name, number, pb_type, repeated=True)
    _field(block, "inputs_lost", INPUT_BLOCK_LOST, FDP.TYPE_SFIXED64)
    return fd


def encode_input_block(inputs: np.ndarray, lost: int) -> bytes:
    """A serialized ``mrac.InputBlock``: each column one packed field (tag, length, little-endian values)."""
    parts = []
    for name, number, _, code in INPUT_BLOCK_FIELDS:
        data = np.ascontiguousarray(inputs[name], code).tobytes()
        if data:
            parts += [varint(number << 3 | 2), varint(len(data)), data]
    parts += [varint(INPUT_BLOCK_LOST << 3 | 1), np.int64(lost).astype("<i8").tobytes()]
    return b"".join(parts)


def decode_input_block(data: bytes) -> tuple[np.ndarray, int]:
    """(inputs as record_layout.INPUT_DTYPE, inputs lost so far) of a serialized ``mrac.InputBlock``."""
    from ..record_layout import INPUT_DTYPE

    msg = message_class(INPUT_BLOCK_MESSAGE).FromString(bytes(data))
    columns = [np.asarray(getattr(msg, name), code) for name, _, _, code in INPUT_BLOCK_FIELDS]
    if len({len(c) for c in columns}) > 1:
        raise WireFormatError(f"mrac.InputBlock columns differ in length: {[len(c) for c in columns]}")
    out = np.zeros(len(columns[0]), INPUT_DTYPE)
    for (name, *_), column in zip(INPUT_BLOCK_FIELDS, columns):
        out[name] = column
    return out, int(msg.inputs_lost)


def _fds(*files: descriptor_pb2.FileDescriptorProto) -> bytes:
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.extend(files)
    return fds.SerializeToString()


@cache
def schema_data(message: str, version: int = SAMPLE_SCHEMA_VERSION) -> bytes:
    """Serialized FileDescriptorSet of ``message`` with its dependencies (MCAP schema data)."""
    check_version(version)
    if message == SAMPLE_MESSAGE:
        return _fds(_sample_file(version))
    if message in (EVENT_MESSAGE, WINDOW_MESSAGE):
        return _fds(_sample_file(version), _event_file(version))
    if message == LOG_MESSAGE:
        return _fds(*_log_files())
    if message == LIMITS_MESSAGE:
        return _fds(_limits_file())
    if message == INPUT_BLOCK_MESSAGE:
        return _fds(_input_block_file())
    raise UnknownNameError(message)


@cache
def message_class(message: str, data: bytes | None = None, version: int = SAMPLE_SCHEMA_VERSION):
    """A google.protobuf message class for ``message`` built from schema data (ours of ``version`` by default).

    Built once per (message, data, version): a descriptor pool of its own took 0.7 ms, paid per event and
    per window a log holds."""
    return _message_class(message, None if data is None else bytes(data), version)


@cache
def _message_class(message: str, data: bytes | None, version: int):
    fds = descriptor_pb2.FileDescriptorSet.FromString(data if data is not None else schema_data(message, version))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(message))


# ----------------------------------------------------------------------------- wire layout


@attrs.frozen(eq=False, slots=False)
class WireLayout:
    """The fixed serialized form of one record dtype.

    template: the payload bytes that never change (tags, packed lengths, widened zeros);
    src_idx/dst_idx: byte i of the value bytes comes from record byte src_idx[i] and goes to
    payload byte dst_idx[i]; const_idx: the payload bytes that must equal the template.
    """

    dtype: np.dtype = attrs.field(repr=False)
    template: np.ndarray = attrs.field(repr=lambda t: f"<{len(t)} bytes>")
    src_idx: np.ndarray = attrs.field(repr=False)
    dst_idx: np.ndarray = attrs.field(repr=False)
    const_idx: np.ndarray = attrs.field(repr=False)
    # enum fields as one-byte varints: (record offset, record width, payload offset) per field
    varints: np.ndarray = attrs.field(repr=False, factory=lambda: np.zeros((0, 3), np.int64))
    varint_names: tuple[str, ...] = ()

    def shifted(self, prefix: np.ndarray, const_prefix: np.ndarray) -> WireLayout:
        """The same layout behind ``prefix`` bytes (of which ``const_prefix`` are constant)."""
        n = len(prefix)
        return WireLayout(
            dtype=self.dtype,
            template=np.concatenate([prefix.astype(np.uint8), self.template]),
            src_idx=self.src_idx,
            dst_idx=self.dst_idx + n,
            const_idx=np.concatenate([const_prefix, self.const_idx + n]).astype(np.int64),
            varints=self.varints + np.array([0, 0, n], np.int64),
            varint_names=self.varint_names,
        )

    @property
    def size(self) -> int:
        return len(self.template)

    @staticmethod
    def build(dtype: np.dtype, enums: dict[str, str] | None = None) -> WireLayout:
        template = bytearray()
        src: list[int] = []
        dst: list[int] = []
        varints: list[tuple[int, int, int]] = []
        names: list[str] = []
        for spec in field_specs(dtype, enums):
            offset = dtype.fields[spec.name][1]
            if spec.enum:  # a varint of one byte: the record's low byte (little-endian), checked both ways
                if dtype.fields[spec.name][0].byteorder == ">":
                    raise SchemaError(f"field {spec.name}: an enum needs a little-endian field")
                template += varint(spec.number << 3 | 0)
                varints.append((offset, dtype.fields[spec.name][0].itemsize, len(template)))
                names.append(spec.name)
                src.append(offset)
                dst.append(len(template))
                template += bytes(1)
                continue
            if spec.repeated:
                template += varint(spec.number << 3 | 2) + varint(8 * spec.count)
                width, value_bytes = 8 * spec.count, 8 * spec.count
            else:
                wire_type, width = _SCALAR[_kind(dtype.fields[spec.name][0])][1:]
                template += varint(spec.number << 3 | wire_type)
                value_bytes = dtype.fields[spec.name][0].itemsize
            start = len(template)
            template += bytes(width)
            src.extend(range(offset, offset + value_bytes))
            dst.extend(range(start, start + value_bytes))
        const = np.setdiff1d(np.arange(len(template)), np.array(dst, np.int64))
        return WireLayout(
            dtype=dtype,
            template=np.frombuffer(bytes(template), np.uint8).copy(),
            src_idx=np.array(src, np.int64),
            dst_idx=np.array(dst, np.int64),
            const_idx=const.astype(np.int64),
            varints=np.array(varints, np.int64).reshape(-1, 3),
            varint_names=tuple(names),
        )

    @cached_property
    def _pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The value mapping as (record, payload) byte offsets of 8-, 4- and 1-byte copies.

        Fixed-width copies let LLVM emit one load and one store per value.
        """
        pieces: dict[int, list[tuple[int, int]]] = {8: [], 4: [], 1: []}
        for src, dst, length in _runs(self.src_idx, self.dst_idx):
            k = 0
            for width in (8, 4, 1):
                while length - k >= width:
                    pieces[width].append((src + k, dst + k))
                    k += width
        return tuple(np.array(pieces[w], np.int64).reshape(-1, 2) for w in (8, 4, 1))

    def encode_into(self, records: np.ndarray, out: np.ndarray, offset: int = 0) -> None:
        """Write the payload of records[i] into out[i, offset:offset + size] (out: uint8 rows).

        WireFormatError when an enum field holds a value outside 0..127 (it would not be one
        varint byte, so the message would not have this layout).
        """
        p8, p4, p1 = self._pieces
        bad = _encode(_rows(records), out, offset, self.template, self.const_idx, p8, p4, p1, self.varints)
        if bad >= 0:
            raise WireFormatError(self._unfit(records[bad]))

    def _unfit(self, record) -> str:
        for name in self.varint_names:
            value = int(record[name])
            if not 0 <= value <= ONE_BYTE_VARINT:
                step = f" at step {int(record['step'])}" if "step" in self.dtype.names else ""
                return (
                    f"field {name}{step} holds {value}: an enum field of the fixed layout takes 0..{ONE_BYTE_VARINT} "
                    "(one varint byte)"
                )
        return "a record does not fit the fixed layout"

    def encode(self, records: np.ndarray) -> np.ndarray:
        out = np.empty((len(records), self.size), np.uint8)
        self.encode_into(records, out)
        return out

    def decode(self, wire: np.ndarray, offset: int = 0) -> tuple[np.ndarray, int]:
        """Records from payload rows wire[i, offset:offset+size]; returns (records, first bad row or -1)."""
        out = np.zeros(len(wire), self.dtype)
        return out, self.decode_into(wire, out, offset)

    def decode_into(self, wire: np.ndarray, out: np.ndarray, offset: int = 0) -> int:
        """Decode into ``out`` (zeroed records, len(wire) of them); returns the first bad row or -1.

        A row is bad when a constant byte differs or an enum byte has its varint continuation
        bit set (a longer varint: the message is not in this layout).
        """
        p8, p4, p1 = self._pieces
        return _decode(wire, offset, self.template, self.const_idx, p8, p4, p1, _rows(out), self.varints)


def _rows(records: np.ndarray) -> np.ndarray:
    records = np.ascontiguousarray(records)
    return records.view(np.uint8).reshape(len(records), records.dtype.itemsize)


def _runs(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(src start, dst start, length) of the contiguous stretches of a byte mapping."""
    if len(src) == 0:
        return np.zeros((0, 3), np.int64)
    breaks = np.flatnonzero((np.diff(src) != 1) | (np.diff(dst) != 1)) + 1
    starts = np.r_[0, breaks]
    lengths = np.diff(np.r_[starts, len(src)])
    return np.column_stack([src[starts], dst[starts], lengths]).astype(np.int64)


@inline_jit
def _move(dst, d, src, a, width):
    """dst[d : d + width] = src[a : a + width]; width is 8, 4 or 1 (the loop unrolls)."""
    for b in range(width):
        dst[d + b] = src[a + b]


@inline_jit
def _move_fields(dst, dst_offset, src, src_offset, p8, p4, p1, to_wire):
    """Copy every field between a record and its wire row (to the wire or back).

    Column 0 of a pair table is the field's offset in the record, column 1 in the row.
    """
    d = 1 if to_wire else 0
    a = 1 - d
    for j in range(p8.shape[0]):
        _move(dst, dst_offset + p8[j, d], src, src_offset + p8[j, a], 8)
    for j in range(p4.shape[0]):
        _move(dst, dst_offset + p4[j, d], src, src_offset + p4[j, a], 4)
    for j in range(p1.shape[0]):
        _move(dst, dst_offset + p1[j, d], src, src_offset + p1[j, a], 1)


@jit
def _encode(src, out, offset, template, consts, p8, p4, p1, varints):
    """Encode every row; returns the first row whose enum field is not one varint byte, or -1."""
    for i in range(src.shape[0]):
        record = src[i]
        for j in range(varints.shape[0]):  # value in 0..127: low byte < 0x80, the other bytes zero
            at = varints[j, 0]
            if record[at] > 127:
                return i
            for b in range(1, varints[j, 1]):
                if record[at + b] != 0:
                    return i
        row = out[i]
        for j in range(consts.shape[0]):
            row[offset + consts[j]] = template[consts[j]]
        _move_fields(row, offset, record, 0, p8, p4, p1, True)
    return -1


@jit
def _decode(wire, offset, template, consts, p8, p4, p1, out, varints):
    for i in range(wire.shape[0]):
        row = wire[i]
        for j in range(consts.shape[0]):
            if row[offset + consts[j]] != template[consts[j]]:
                return i
        for j in range(varints.shape[0]):
            if row[offset + varints[j, 2]] > 127:
                return i
        _move_fields(out[i], 0, row, offset, p8, p4, p1, False)
    return -1


@cache
def sample_layout(p: int, version: int = SAMPLE_SCHEMA_VERSION) -> WireLayout:
    """The fixed wire layout of ``mrac.Sample`` for parameter dimension ``p`` in schema ``version``."""
    return WireLayout.build(sample_dtype(p, check_version(version)), SAMPLE_ENUMS[version])


# ----------------------------------------------------------------------------- events


def event_to_message(record: np.void, p: int | None = None, **enrichment):
    """An ``mrac.Event`` message (schema version 2) from a kernel event record plus enrichment fields.

    θ and P carry their first ``p`` values (``enrichment["p"]`` when not given); a dwell
    count at COUNT_CAP (no earlier reset) and an infinite ``dwell_s`` are left unset.
    """
    p = int(enrichment.get("p", MAX_P) if p is None else p)
    if not 1 <= p <= MAX_P:
        raise SchemaError(f"an event's parameter dimension must be in [1, {MAX_P}] (got {p})")
    enrichment["p"] = p
    cls = message_class(EVENT_MESSAGE)
    msg = cls()
    for spec in field_specs(EVENT_DTYPE, EVENT_ENUMS[SAMPLE_SCHEMA_VERSION]):
        value = record[spec.name]
        if spec.repeated:
            values = value[:p] if spec.name in EVENT_P_VECTORS else value
            getattr(msg, spec.name).extend(float(v) for v in values)
        elif spec.name == "dwell" and int(value) >= COUNT_CAP:
            continue  # no earlier reset: unset, not a sentinel
        else:
            setattr(msg, spec.name, value.item())
    bits = int(record["reason"])
    msg.reasons.extend(bit for bit in REASON_NAMES if bits & bit)
    for name, value in enrichment.items():
        if name in ("contributions", "thresholds"):
            target = getattr(msg, name)
            for item in value:
                target.add(**item)
        elif name == "reason_names":
            msg.reason_names.extend(value)
        elif name == "dwell_s" and math.isinf(value):
            continue
        else:
            setattr(msg, name, value)
    return msg


def message_to_event(msg, version: int = SAMPLE_SCHEMA_VERSION, p: int | None = None) -> np.ndarray:
    """The kernel event record held in an ``mrac.Event`` message of schema ``version`` (one-element array).

    Version 2 messages carry θ and P with ``p`` values (the message's own ``p`` field; ``p``
    given must agree): the record's remaining MAX_P - p entries are zeros, as the kernel
    leaves them. An unset dwell count is COUNT_CAP (no earlier reset).
    """
    check_version(version)
    out = np.zeros(1, EVENT_DTYPE)
    sized = version >= 2
    if sized:
        carried = int(msg.p)
        if not 1 <= carried <= MAX_P:
            raise WireFormatError(f"mrac.Event field p is {carried}, expected 1..{MAX_P}")
        if p is not None and carried != p:
            raise WireFormatError(f"mrac.Event field p is {carried}, the log's parameter dimension is {p}")
    for spec in field_specs(EVENT_DTYPE, EVENT_ENUMS[version]):
        value = getattr(msg, spec.name)
        if spec.repeated:
            expected = carried if sized and spec.name in EVENT_P_VECTORS else spec.count
            if len(value) != expected:
                raise WireFormatError(f"field {spec.name} has {len(value)} values, expected {expected}")
            out[spec.name][0][:expected] = np.array(value, np.float64)
        elif sized and spec.name == "dwell" and not msg.HasField("dwell"):
            out[spec.name][0] = COUNT_CAP
        else:
            out[spec.name][0] = value
    return out


def encode_window(header: dict, pre: np.ndarray, post: np.ndarray, layout: WireLayout) -> bytes:
    """An ``mrac.EventWindow`` message: header fields, then the windows as nested samples.

    The nested samples are built with the wire layout (a protobuf message is the
    concatenation of its fields, so the two parts can be serialized separately).
    """
    head = message_class(WINDOW_MESSAGE)(**header).SerializeToString()
    return head + _nested(WINDOW_PRE, pre, layout) + _nested(WINDOW_POST, post, layout)


def _nested(number: int, records: np.ndarray, layout: WireLayout) -> bytes:
    if len(records) == 0:
        return b""
    prefix = varint(number << 3 | 2) + varint(layout.size)
    out = np.empty((len(records), len(prefix) + layout.size), np.uint8)
    out[:, : len(prefix)] = np.frombuffer(prefix, np.uint8)
    layout.encode_into(records, out, len(prefix))
    return out.tobytes()


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = 0
    shift = 0
    while True:
        if pos >= len(data):
            raise WireFormatError("varint runs past the end of the message")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _same_fields_after(data, pos: int, number: int, size: int, starts: list[np.ndarray]) -> int:
    """Past the run of nested samples at ``pos`` that repeat field ``number`` with ``size`` bytes each.

    A window holds thousands of them back to back: found in one numpy pass, not a varint at a time.
    Their value offsets go to ``starts`` (as one array); returns where the run ends (``pos`` when there is none).
    """
    prefix = np.frombuffer(varint(number << 3 | 2) + varint(size), np.uint8)
    stride = len(prefix) + size
    count = (len(data) - pos) // stride
    if count <= 0:
        return pos
    rows = np.frombuffer(data, np.uint8, count * stride, pos).reshape(count, stride)
    same = (rows[:, : len(prefix)] == prefix).all(axis=1)
    run = count if same.all() else int(np.argmin(same))
    starts.append(np.arange(pos + len(prefix), pos + run * stride, stride, dtype=np.int64))
    return pos + run * stride


def decode_window(
    data, layout: WireLayout, version: int = SAMPLE_SCHEMA_VERSION
) -> tuple[dict, np.ndarray, np.ndarray]:
    """(header fields, pre records, post records) of an ``mrac.EventWindow`` message (bytes, or any buffer:
    the records returned are copies, not views of it)."""
    spans: dict[int, list[np.ndarray]] = {WINDOW_PRE: [], WINDOW_POST: []}
    rest = bytearray()
    pos = 0
    while pos < len(data):
        start = pos
        key, pos = _read_varint(data, pos)
        number, wire_type = key >> 3, key & 7
        if wire_type == 0:
            _, pos = _read_varint(data, pos)
        elif wire_type == 1:
            pos += 8
        elif wire_type == 5:
            pos += 4
        elif wire_type == 2:
            length, pos = _read_varint(data, pos)
            if number in spans:
                if length != layout.size:
                    raise WireFormatError(f"window sample of {length} bytes, expected {layout.size}")
                spans[number].append(np.array([pos], np.int64))
                pos += length
                pos = _same_fields_after(data, pos, number, layout.size, spans[number])
                continue
            pos += length
        else:
            raise WireFormatError(f"unsupported wire type {wire_type}")
        if pos > len(data):
            raise WireFormatError("field runs past the end of the message")
        rest += data[start:pos]
    header = _message_class(WINDOW_MESSAGE, None, version).FromString(bytes(rest))
    buf = np.frombuffer(data, np.uint8)
    windows = []
    for number in (WINDOW_PRE, WINDOW_POST):
        starts = np.concatenate(spans[number]) if spans[number] else np.zeros(0, np.int64)
        if len(starts) and starts[-1] > len(buf) - layout.size:  # the last sample cut: IndexError, as gathered
            records, bad = layout.decode(np.lib.stride_tricks.sliding_window_view(buf, layout.size)[starts])
        else:  # decoded where they lie (in order: each start past the one before)
            records, bad = rows_at(layout, buf, starts)
        if bad >= 0:
            raise WireFormatError(f"window sample {bad} is not in the fixed mrac.Sample layout")
        windows.append(records)
    fields = {f.name: getattr(header, f.name) for f in header.DESCRIPTOR.fields if f.name not in ("pre", "post")}
    return fields, windows[0], windows[1]


def limits_message(limits: dict) -> bytes:
    """A serialized ``mrac.Limits`` (keys: its field names)."""
    return message_class(LIMITS_MESSAGE)(**limits).SerializeToString()


def log_message(t_ns: int, level: int, text: str, name: str = "mrac.supervisor") -> bytes:
    """A serialized foxglove.Log line."""
    cls = message_class(LOG_MESSAGE)
    msg = cls(level=level, message=text, name=name)
    msg.timestamp.seconds = t_ns // 1_000_000_000
    msg.timestamp.nanos = t_ns % 1_000_000_000
    return msg.SerializeToString()
