"""A chunk's record stream decoded in one compiled pass: :class:`ChunkDecoder`.

The uncompressed chunk is walked record by record (opcode, length, channel id) in numba;
every Message of the sample channel has each of its constant bytes checked against the
channel's wire template (tags, packed lengths, widened zeros, the record's own opcode,
length and channel id) and its values gathered straight into the sample records. The
constant bytes are checked as masked 8-byte words (unaligned loads: a record of 457 bytes
sits at every alignment in a chunk). On a CPU with AVX-512 VBMI the values move as the
record's 64-byte blocks, each one vpermt2b of 128 bytes of the message (6 per sample of
p = 2, against 51 pieces; measured on the bench's chunks, one thread: 8-10 ms against
12-16 ms for 120k samples); elsewhere, and for a layout whose blocks do not fit, as 8-, 4-
and 1-byte pieces. Both write every byte of the record, the same bytes. Records
of other channels (events, windows, log lines) are only located: the reader handles them
in Python, they are few. The layout comes from :mod:`.protobuf`'s description of the
sample (:func:`~.protobuf.sample_layout` behind :func:`~.mcap_format.message_layout`), so a
change of the sample record flows through.

The pass fails closed: anything but a clean chunk (a sample message of another size or
with a constant byte changed, a Message too short for its header, a record cut at the
chunk's end, a Schema or Channel inside the chunk) returns None, and the reader walks that chunk in Python as before, which says
what is wrong and where.
"""

from __future__ import annotations

import threading
from functools import cache
from typing import Any

import attrs
import numba
import numpy as np
from llvmlite import binding, ir
from mcap.opcode import Opcode
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from ..errors import SchemaError, WireFormatError
from ..kernel._jit import inline_jit, jit

# a protobuf.WireLayout; not imported: protobuf decodes an event window's samples with rows_at, importing this module
Layout = Any

_MESSAGE = int(Opcode.MESSAGE)
_MESSAGE_FIELDS = 22  # channel id u16, sequence u32, log_time u64, publish_time u64
_CLEAN, _FOREIGN = 0, 1  # a clean chunk; a record the Python walk must judge
_SETUP = np.array([Opcode.SCHEMA, Opcode.CHANNEL], np.uint8)  # records that change what a chunk's messages mean


def _unaligned(width: int):
    """(load, store) of a little-endian ``width``-byte word at any byte index of a uint8 array."""
    word = getattr(types, f"uint{8 * width}")

    def address(context, builder, aty, array, index):
        data = context.make_array(aty)(context, builder, array).data
        return builder.bitcast(builder.gep(data, [index]), ir.IntType(8 * width).as_pointer())

    @intrinsic
    def load(typingctx, array, index):
        def codegen(context, builder, signature, args):
            return builder.load(address(context, builder, signature.args[0], *args), align=1)

        return word(array, types.intp), codegen

    @intrinsic
    def store(typingctx, array, index, value):
        def codegen(context, builder, signature, args):
            builder.store(args[2], address(context, builder, signature.args[0], args[0], args[1]), align=1)
            return context.get_dummy_value()

        return types.void(array, types.intp, word), codegen

    return load, store


_load8, _store8 = _unaligned(8)
_load4, _store4 = _unaligned(4)
_load2, _ = _unaligned(2)


@inline_jit
def move_pieces(dst, q, src, a, p8, p4, p1, to):
    """The 8-, 4- and 1-byte pieces of a piece table from src[a:] to dst[q:]: column ``to`` of each row is the
    piece's offset in dst, the other its offset in src (a decode moves message to record, an encode back)."""
    other = 1 - to
    for j in range(p8.shape[0]):
        _store8(dst, q + p8[j, to], _load8(src, a + p8[j, other]))
    for j in range(p4.shape[0]):
        _store4(dst, q + p4[j, to], _load4(src, a + p4[j, other]))
    for j in range(p1.shape[0]):
        dst[q + p1[j, to]] = src[a + p1[j, other]]


_BLOCK = ir.VectorType(ir.IntType(8), 64)
_PERMUTE = "llvm.x86.avx512.vpermi2var.qi.512"  # vpermt2b: 64 bytes picked from two 64-byte registers


def _host_permutes_bytes() -> bool:
    """numba compiles for this host's CPU, and it has AVX-512 VBMI (vpermt2b) and BW."""
    if numba.config.CPU_NAME or numba.config.CPU_FEATURES:  # another target: its features are not known here
        return False
    features = binding.get_host_cpu_features()
    return bool(features.get("avx512vbmi") and features.get("avx512bw"))


HOST_PERMUTES_BYTES = _host_permutes_bytes()


def _block_at(context, builder, aty, array, index):
    data = context.make_array(aty)(context, builder, array).data
    return builder.bitcast(builder.gep(data, [index]), _BLOCK.as_pointer())


@intrinsic
def _permuted_block(typingctx, raw, at, table, row, out, to):
    """out[to : to + 64] = the 128 bytes raw[at : at + 128] permuted by table[128 row :][:64], and-ed with
    table[128 row + 64 :][:64] (zero where no byte of the message goes). Compiled only on a host with
    AVX-512 VBMI (HOST_PERMUTES_BYTES)."""

    def codegen(context, builder, signature, args):
        raw_v, at_v, table_v, row_v, out_v, to_v = args
        raw_t, _, table_t, _, out_t, _ = signature.args
        sixty_four = ir.Constant(at_v.type, 64)
        low = builder.load(_block_at(context, builder, raw_t, raw_v, at_v), align=1)
        high = builder.load(_block_at(context, builder, raw_t, raw_v, builder.add(at_v, sixty_four)), align=1)
        start = builder.mul(row_v, ir.Constant(row_v.type, 128))
        index = builder.load(_block_at(context, builder, table_t, table_v, start), align=1)
        keep = builder.load(_block_at(context, builder, table_t, table_v, builder.add(start, sixty_four)), align=1)
        permute = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_BLOCK, [_BLOCK] * 3), _PERMUTE)
        value = builder.and_(builder.call(permute, [low, index, high]), keep)
        builder.store(value, _block_at(context, builder, out_t, out_v, to_v), align=1)
        return context.get_dummy_value()

    return types.void(raw, types.intp, table, types.intp, out, types.intp), codegen


_BLOCKS = 8  # the length of a record's words with its values as permuted blocks (else 9: _record_words)


def _move_values(raw, p, record, out, q):
    """The values of the message at raw[p:] into the record at out[q:], every byte of the record written
    (compiled only: the body is its overload's)."""


@overload(_move_values, inline="always")
def _move_values_compiled(raw, p, record, out, q):
    """By the form of ``record``: 64-byte blocks, each permuted from 128 bytes of the message (vpermt2b,
    _BLOCKS long), or zero words then 8-, 4- and 1-byte pieces."""
    if len(record) == _BLOCKS:

        def blocks(raw, p, record, out, q):
            offsets, bases, table = record[5], record[6], record[7]
            for j in range(offsets.shape[0]):
                _permuted_block(raw, p + bases[j], table, j, out, q + offsets[j])

        return blocks

    def words(raw, p, record, out, q):
        zeros = record[5]
        # the zero words before the values: a zero word may span a value's bytes, which then overwrite it
        for j in range(zeros.shape[0]):
            _store8(out, q + zeros[j], np.uint64(0))
        move_pieces(out, q, raw, p, record[6], record[7], record[8], 0)

    return words


@inline_jit  # inlined into the walk: a call passed its ~60 words of arrays on the stack per message
def _sample_message(raw, p, record, out, q):
    """Check the constant words of the sample message at ``p`` and move its values to out[q:]; False when a word differs.

    Every byte of the record at out[q:] is written (the bytes no value fills get zeros), so
    ``out`` may hold anything before. ``record``: the words of :func:`_record_words`.
    """
    masks, values, tail, tail_mask, tail_value = record[0], record[1], record[2], record[3], record[4]
    # the message's consecutive words, each masked to its constant bytes: a loop LLVM vectorizes (the
    # differences gathered, then tested once), then the word that ends the message when its size is no multiple of 8
    differ = (_load8(raw, p + tail) ^ tail_value) & tail_mask
    for j in range(masks.shape[0]):
        differ |= (_load8(raw, p + 8 * j) ^ values[j]) & masks[j]
    if differ:
        return False
    _move_values(raw, p, record, out, q)
    return True


@jit
def _walk_chunk(raw, channel_id, size, record, out, itemsize, others, result):
    """Sample messages into ``out`` (the sample records' bytes), other records' offsets into ``others``.

    result: [samples, other records, offset where the walk stopped, status].
    """
    n = raw.shape[0]
    p = 0
    k = 0
    m = 0
    status = _CLEAN
    while p + 9 <= n:
        length = _load8(raw, p + 1)
        if length > np.uint64(n - p - 9):
            break
        if raw[p] == _MESSAGE:
            if length < _MESSAGE_FIELDS:  # too short for its own fields: the Python walk says so
                status = _FOREIGN
                break
            if _load2(raw, p + 9) == channel_id:
                if length + 9 != size or not _sample_message(raw, p, record, out, k * itemsize):
                    status = _FOREIGN
                    break
                k += 1
                p += size
                continue
        others[m] = p
        m += 1
        p += 9 + np.int64(length)
    result[0] = k
    result[1] = m
    result[2] = p
    result[3] = status


def _constant_words(
    record: Layout, varint_bits: bool = False
) -> tuple[np.ndarray, np.ndarray, int, np.uint64, np.uint64]:
    """The record's constant bytes as masks of its words: (mask, value) of each whole 8-byte word at 0, 8,
    16, ..., and (offset, mask, value) of the word that ends the record (its bytes past the last whole
    word; a zero mask when the size is a multiple of 8). Every constant byte is under a mask; with
    ``varint_bits`` also the continuation bit of each enum's one-byte varint (which must be clear)."""
    constant = np.zeros(record.size, np.uint8)
    constant[record.const_idx] = 0xFF
    if varint_bits:
        constant[record.varints[:, 2]] |= 0x80  # the template holds a zero there
    template = record.template & constant
    whole = record.size // 8 * 8
    masks = constant[:whole].view("<u8").astype(np.uint64)
    values = template[:whole].view("<u8").astype(np.uint64)
    tail = record.size - 8
    tail_bytes = np.zeros(8, np.uint8)
    tail_bytes[whole - tail :] = constant[whole:]
    tail_mask = np.uint64(tail_bytes.view("<u8")[0])
    tail_value = np.uint64(template[tail:].view("<u8")[0]) & tail_mask
    return masks, values, tail, tail_mask, tail_value


def _zero_words(record: Layout, p8: np.ndarray, p4: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Offsets of 8-byte words inside a sample record that cover every byte no value piece writes
    (padding, an enum's high bytes): written as zeros, the record needs no zeroed memory."""
    itemsize = record.dtype.itemsize
    filled = np.zeros(itemsize, bool)
    for pieces, width in ((p8, 8), (p4, 4), (p1, 1)):
        for start in pieces[:, 0]:
            filled[start : start + width] = True
    words: list[int] = []
    for byte in np.flatnonzero(~filled).tolist():
        if not words or byte >= words[-1] + 8:
            words.append(min(byte, itemsize - 8))
    return np.array(words, np.int64)


def _permuted_blocks(record: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The sample record as 64-byte blocks, each permuted from 128 bytes of the message: (block offsets in the
    record, their windows' offsets in the message, the flat table of (64 indices, 64 keep masks) per block);
    None when the record is shorter than a block, the message than a window, or a block's bytes come from
    further apart. The blocks cover the record (the last one ends at its end, overlapping the one before:
    both write the same bytes there); a byte no value fills is kept zero."""
    itemsize, size = record.dtype.itemsize, record.size
    if itemsize < 64 or size < 128:
        return None
    source = np.full(itemsize, -1, np.int64)  # the message byte each record byte comes from
    for pieces, width in zip(record._pieces, (8, 4, 1)):
        for at, start in pieces.tolist():
            source[at : at + width] = np.arange(start, start + width)
    offsets = list(range(0, itemsize - 63, 64)) + ([itemsize - 64] if itemsize % 64 else [])
    bases, table = [], []
    for offset in offsets:
        block = source[offset : offset + 64]
        filled = block >= 0
        low, high = (int(block[filled].min()), int(block[filled].max())) if filled.any() else (0, 0)
        base = max(0, min(low, size - 128))
        if high >= base + 128:
            return None
        bases.append(base)
        table.append(np.concatenate([np.where(filled, block - base, 0), np.where(filled, 0xFF, 0)]))
    return np.array(offsets, np.int64), np.array(bases, np.int64), np.array(table, np.uint8).reshape(-1)


def _record_words(record: Layout, blocks: bool, varint_bits: bool = False) -> tuple:
    """The words :func:`_sample_message` takes: the constant words, then the values as permuted blocks
    (``blocks`` and a layout they fit) or as zero words and value pieces."""
    permuted = _permuted_blocks(record) if blocks else None
    if permuted is not None:
        return (*_constant_words(record, varint_bits), *permuted)
    pieces = record._pieces
    return (*_constant_words(record, varint_bits), _zero_words(record, *pieces), *pieces)


@attrs.frozen(eq=False)
class ChunkDecoder:
    """The compiled walk of chunks holding Message records of one fixed-layout channel."""

    record: Layout  # of the whole Message record (mcap_format.message_layout)
    channel_id: int
    words: tuple = attrs.field(repr=False)  # constant words and value blocks or pieces (_record_words)

    @classmethod
    def of(cls, record: Layout, channel_id: int, blocks: bool = True) -> ChunkDecoder:
        """``blocks``: the values moved as permuted 64-byte blocks where the host (AVX-512 VBMI) and the
        layout allow, else as 8-, 4- and 1-byte pieces; the same bytes either way."""
        if record.size < 8 or record.dtype.itemsize < 8:  # the constant and zero words are 8 bytes inside each
            raise SchemaError(
                f"a Message record of {record.size} bytes, a sample record of {record.dtype.itemsize}: "
                "both are at least 8 bytes long"
            )
        return cls(record, channel_id, _record_words(record, blocks and HOST_PERMUTES_BYTES))

    def capacity(self, raw_size: int) -> int:
        """The most sample records a chunk of ``raw_size`` uncompressed bytes can hold."""
        return raw_size // self.record.size

    def decode(self, raw, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """(sample records, offsets of the other records) of a clean chunk, else None (see the module).

        ``out``: records of the layout's dtype (any contents: every byte of a decoded record is
        written), at least :meth:`capacity` of them, to decode into (the records returned are
        its first ones); a new array when None. A chunk found unclean may have written into ``out``.
        """
        buf = np.frombuffer(raw, np.uint8)
        capacity = self.capacity(len(buf))
        if out is None:
            out = np.empty(capacity, self.record.dtype)
        elif len(out) < capacity or out.dtype != self.record.dtype or not out.flags.c_contiguous:
            raise SchemaError(f"{len(out)} records of {out.dtype} cannot take the {capacity} of this chunk")
        others, result = _scratch(len(buf) // 9 + 1)
        flat = out.view(np.uint8)
        _walk_chunk(buf, self.channel_id, self.record.size, self.words, flat, out.dtype.itemsize, others, result)
        samples, count, stop, status = (int(v) for v in result)
        if status != _CLEAN or stop != len(buf):
            return None
        others = others[:count].copy()  # not a view of this thread's scratch, which its next chunk reuses
        if count:
            ops = buf[others]
            if ((ops == _SETUP[0]) | (ops == _SETUP[1])).any():  # np.isin's sorting costs more than the chunk's rest
                return None
        return out[:samples], others


@jit
def _rows_at(raw, starts, record, out, itemsize):
    """The fixed-layout row at each raw[starts[i]:] checked and moved into out's record i; the first row that
    fails, or -1."""
    for i in range(starts.shape[0]):
        if not _sample_message(raw, starts[i], record, out, i * itemsize):
            return i
    return -1


@cache  # a layout is built once (sample_layout is cached): so are its words
def _row_words(layout: Layout, blocks: bool) -> tuple:
    return _record_words(layout, blocks, varint_bits=True)


def rows_at(layout: Layout, buf, starts: np.ndarray) -> tuple[np.ndarray, int]:
    """(records, first bad row or -1) of the payload rows of ``layout`` at the byte offsets ``starts`` of
    ``buf``, each row whole inside it: what ``layout.decode`` gives of those rows gathered (the same
    records, bytes and first bad row: a constant byte that differs, or an enum byte that is no one-byte
    varint), read where they lie in one compiled pass. The nested samples of an event window.
    """
    raw = np.frombuffer(buf, np.uint8)
    starts = np.ascontiguousarray(starts, np.int64)
    if len(starts) and (starts.min() < 0 or starts.max() > len(raw) - layout.size):
        raise WireFormatError(f"a row at offsets {starts.min()}..{starts.max()} runs past the {len(raw)} bytes")
    if layout.size < 8 or layout.dtype.itemsize < 8:  # no whole word inside: gathered and decoded byte by byte
        return layout.decode(raw[starts[:, None] + np.arange(layout.size)])
    out = np.empty(len(starts), layout.dtype)  # every byte of a row that decodes is written
    bad = _rows_at(raw, starts, _row_words(layout, HOST_PERMUTES_BYTES), out.view(np.uint8), layout.dtype.itemsize)
    if bad >= 0:  # as layout.decode leaves them: the rows from the bad one on zero
        out[bad:] = np.zeros(1, out.dtype)
    return out, int(bad)


_THREAD = threading.local()
_SCRATCH_KEPT = 1 << 22  # offsets (32 MB): room for a 36 MB chunk's records


def _scratch(records: int) -> tuple[np.ndarray, np.ndarray]:
    """This thread's room for ``records`` other-record offsets and the walk's result, kept from chunk to
    chunk (a new 0.9 MB array per 1 MB chunk was memory the allocator handed back and faulted in again)."""
    others = getattr(_THREAD, "others", None)
    if others is not None and len(others) >= records:
        return others, _THREAD.result
    others, result = np.empty(records, np.int64), np.zeros(4, np.int64)
    if records <= _SCRATCH_KEPT:  # another writer's huge chunk: its room is not kept
        _THREAD.others, _THREAD.result = others, result
    return others, result
