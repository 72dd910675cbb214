"""Bit-for-bit comparison of two blocks of records over chosen fields, compiled: :func:`first_differing_row`.

Verify compares every recorded block with its replay. Per field in numpy that is a pass
(and a temporary) per field per block; here one compiled pass over the records' 32-bit
lanes, masked to the compared fields' bytes, finds the first row that differs in any bit
(NaN payloads included) and stops there. Fields that fill a small part of the record (the
plant check's, a fifth of it, side by side) are compared over their lanes only. Which field and value differ is then asked of
:func:`replay.engine.first_sample_divergence` on that one block, so the sentences stay its own.

The compiled passes that compare as they go call :func:`row_differs`; the comparison of a fixed-stride view of sample
messages with records (:func:`view_compared`) permutes each 64-byte block of the record's compared bytes out of the
message where the host has a byte permute (AVX-512 VBMI): four permutes a row for the controller's fields, where the
bytes piece by piece took 28 8-byte, 4 4-byte and 8 1-byte loads of each side (30 against 8-12 ns a row measured).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.kernel._jit import jit
from mrac_telemetry.sinks.mcap_decode import HOST_PERMUTES_BYTES
from mrac_telemetry.sinks.mcap_views import WireViews, wire_row_differs

_MASKS: dict[tuple[np.dtype, tuple[str, ...]], np.ndarray] = {}
_SPANS: dict[tuple[np.dtype, tuple[str, ...]], tuple[int, np.ndarray]] = {}
_WINDOWS: dict[tuple[np.dtype, tuple[str, ...]], tuple[np.ndarray, np.ndarray] | None] = {}


def field_mask(dtype: np.dtype, fields: Sequence[str]) -> np.ndarray:
    """The record's 32-bit lanes, all ones over the bytes of ``fields`` (padded to whole lanes)."""
    key = (dtype, tuple(fields))
    mask = _MASKS.get(key)
    if mask is None:
        raw = np.zeros(dtype.itemsize + (-dtype.itemsize) % 4, np.uint8)
        for name in fields:
            field, offset = dtype.fields[name][:2]
            raw[offset : offset + field.itemsize] = 0xFF
        mask = _MASKS[key] = raw.view(np.uint32)
    return mask


def compared_span(dtype: np.dtype, fields: Sequence[str]) -> tuple[int, np.ndarray]:
    """(first lane, masks of the lanes from it to the last nonzero one) of :func:`field_mask`."""
    key = (dtype, tuple(fields))
    span = _SPANS.get(key)
    if span is None:
        mask = field_mask(dtype, fields)
        where = np.flatnonzero(mask)
        lo, hi = (int(where[0]), int(where[-1]) + 1) if len(where) else (0, 0)
        span = _SPANS[key] = (lo, mask[lo:hi].copy())
    return span


@jit
def _first_masked_difference(a, b, mask):
    """First row i where (a[i] ^ b[i]) & mask has a bit set, else -1 (a, b: uint32 lanes, one row per record)."""
    for i in range(a.shape[0]):
        acc = np.uint32(0)
        for j in range(mask.shape[0]):
            acc |= (a[i, j] ^ b[i, j]) & mask[j]
        if acc:
            return i
    return -1


@jit
def rows_differ(a, i, b, j, lo, masks) -> bool:
    """Whether row i of ``a`` and row j of ``b`` (uint32 lanes) differ in any bit of lanes lo .. lo + len(masks)
    under ``masks``: the one row comparison of every compiled pass that compares records as it goes."""
    acc = np.uint32(0)
    for k in range(masks.shape[0]):
        acc |= (a[i, lo + k] ^ b[j, lo + k]) & masks[k]
    return acc != 0


_VECTOR = ir.VectorType(ir.IntType(8), 64)
_PERMUTE = "llvm.x86.avx512.vpermi2var.qi.512"  # vpermt2b: 64 bytes picked from two 64-byte registers
_TABLE_ROW = 192  # a block's bytes in the table: 64 indices, 64 keep masks, 64 compare masks


def _permuted_windows(views: WireViews, fields: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray] | None:
    """The compared bytes of a sample record as 64-byte blocks, each the permutation of a 128-byte window of the
    message, as the decoder fills them: (rows of (block offset in the record, window offset in the message), the
    flat table of (64 indices, 64 keep masks, 64 compare masks) per block); None when the host has no byte permute
    (AVX-512 VBMI), the record is shorter than a block, the message than a window, or a block's bytes come from
    further apart. A compared byte that no value fills (kept zero) is one the decoder writes as zero."""
    key = (views.dtype, fields)
    if key in _WINDOWS:
        return _WINDOWS[key]
    itemsize, size = views.sample_dtype.itemsize, views.size
    plan = None
    if HOST_PERMUTES_BYTES and not numba.config.DISABLE_JIT and itemsize >= 64 and size >= 128:
        c8, c4, c1, zeros = views.pieces(fields)
        source = np.full(itemsize, -1, np.int64)  # the message byte each compared record byte comes from
        for rows, width in ((c8, 8), (c4, 4), (c1, 1)):
            for at, start in rows.tolist():
                source[at : at + width] = np.arange(start, start + width)
        compared = source >= 0
        compared[zeros] = True
        where = np.flatnonzero(compared)
        windows, table = [], []
        for start in range(int(where[0]), int(where[-1]) + 1, 64) if len(where) else ():
            offset = min(start, itemsize - 64)
            block = source[offset : offset + 64]
            filled = block >= 0
            low, high = (int(block[filled].min()), int(block[filled].max())) if filled.any() else (0, 0)
            base = max(0, min(low, size - 128))
            if high >= base + 128:
                windows = None
                break
            windows.append((offset, base))
            table.append(np.where(filled, block - base, 0))
            table.append(np.where(filled, 0xFF, 0))
            table.append(np.where(compared[offset : offset + 64], 0xFF, 0))
        if windows:
            plan = np.array(windows, np.int64), _cache_aligned(np.concatenate(table).astype(np.uint8))
    _WINDOWS[key] = plan
    return plan


def _cache_aligned(data: np.ndarray) -> np.ndarray:
    """A copy of ``data`` that starts at a multiple of 64 bytes (a 64-byte load across two cache lines costs two)."""
    room = np.zeros(data.nbytes + 64, np.uint8)
    start = -room.ctypes.data % 64
    aligned = room[start : start + data.nbytes].view(data.dtype)
    aligned[:] = data
    return aligned


def view_compared(views: WireViews, rows: np.ndarray, records: np.ndarray, fields: tuple[str, ...]) -> tuple:
    """The comparison :func:`row_differs` makes between ``rows`` (a view of ``views``) and ``records`` (contiguous,
    with the sample layout's fields at its offsets) over ``fields``: 64-byte blocks of the record each compared with
    the permuted window of the message that fills it (:func:`_permuted_row_differs`) where the host and the layout
    allow, else :meth:`WireViews.compared`'s piece by piece."""
    plan = _permuted_windows(views, fields)
    if plan is None:
        return views.compared(rows, records, fields)
    return rows.view(np.uint8), views.size, records.view(np.uint8), records.dtype.itemsize, *plan


def comparison(rows: np.ndarray, views: WireViews | None, records: np.ndarray, fields: tuple[str, ...]) -> tuple | None:
    """:func:`row_differs`'s comparison of ``rows`` (a view of ``views``; with None, records of ``records``' layout) and
    ``records`` over ``fields``: :func:`view_compared`, or the two as 32-bit lanes; None when either is no whole
    number of lanes or not contiguous (the caller then compares another way)."""
    if views is not None:
        return view_compared(views, rows, records, fields)
    a, b = as_lanes(rows), as_lanes(records)
    return None if a is None or b is None else (a, b, *compared_span(rows.dtype, fields))


def _pointer(builder, data, index, element):
    return builder.bitcast(builder.gep(data, [index]), element.as_pointer())


@intrinsic
def _permuted_row_differs(typingctx, raw, p, flat, q, windows, table):
    """Whether the message at raw[p:] and the record at flat[q:] differ in a compared byte of ``windows`` and
    ``table`` (:func:`view_compared`): per block, the 128 bytes of its window permuted by its indices and kept by its
    keep mask (what the decoder writes there), against the record's 64 bytes, under its compare mask. The blocks'
    differences are or-ed as 64-byte vectors and tested once. Compiled only on a host with AVX-512 VBMI
    (HOST_PERMUTES_BYTES)."""

    def codegen(context, builder, signature, args):
        raw_v, p_v, flat_v, q_v, windows_v, table_v = args
        raw_t, _, flat_t, _, windows_t, table_t = signature.args
        raw_a = context.make_array(raw_t)(context, builder, raw_v).data
        flat_a = context.make_array(flat_t)(context, builder, flat_v).data
        table_a = context.make_array(table_t)(context, builder, table_v).data
        windows_s = context.make_array(windows_t)(context, builder, windows_v)
        count = cgutils.unpack_tuple(builder, windows_s.shape)[0]
        i64 = ir.IntType(64)
        permute = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_VECTOR, [_VECTOR] * 3), _PERMUTE)
        acc = cgutils.alloca_once_value(builder, ir.Constant(_VECTOR, None))
        with cgutils.for_range(builder, count) as loop:
            row = loop.index
            offset = builder.load(builder.gep(windows_s.data, [builder.mul(row, i64(2))]))
            base = builder.load(builder.gep(windows_s.data, [builder.add(builder.mul(row, i64(2)), i64(1))]))
            at = builder.add(p_v, base)
            low = builder.load(_pointer(builder, raw_a, at, _VECTOR), align=1)
            high = builder.load(_pointer(builder, raw_a, builder.add(at, i64(64)), _VECTOR), align=1)
            start = builder.mul(row, i64(_TABLE_ROW))
            index = builder.load(_pointer(builder, table_a, start, _VECTOR), align=64)
            keep = builder.load(_pointer(builder, table_a, builder.add(start, i64(64)), _VECTOR), align=64)
            mask = builder.load(_pointer(builder, table_a, builder.add(start, i64(128)), _VECTOR), align=64)
            record = builder.load(_pointer(builder, flat_a, builder.add(q_v, offset), _VECTOR), align=1)
            decoded = builder.and_(builder.call(permute, [low, index, high]), keep)
            differ = builder.and_(builder.xor(decoded, record), mask)
            builder.store(builder.or_(builder.load(acc), differ), acc)
        words = builder.bitcast(builder.load(acc), ir.VectorType(i64, 8))
        differ = builder.icmp_unsigned("!=", words, ir.Constant(words.type, None))
        return builder.icmp_unsigned("!=", builder.bitcast(differ, ir.IntType(8)), ir.IntType(8)(0))

    return types.boolean(raw, types.intp, flat, types.intp, windows, table), codegen


def _comparison(compared):
    """The row comparison for ``compared`` (a tuple, or its numba type: chosen by its length when compiling)."""
    if len(compared) == 6:

        def permuted(compared, i, j):
            raw, size, flat, itemsize, windows, table = compared
            return _permuted_row_differs(raw, i * size, flat, j * itemsize, windows, table)

        return permuted
    if len(compared) == 4:

        def lanes(compared, i, j):
            a, b, lo, masks = compared
            return rows_differ(a, i, b, j, lo, masks)

        return lanes

    def wire(compared, i, j):
        raw, size, flat, itemsize, pieces = compared
        return wire_row_differs(raw, i * size, flat, j * itemsize, pieces)

    return wire


def row_differs(compared, i, j) -> bool:
    """Whether row i of one side and row j of the other differ under ``compared``, the comparison of a compiled pass
    that compares records as it goes: (a, b, lo, masks), two blocks as 32-bit lanes (:func:`rows_differ`);
    (raw, size, flat, itemsize, pieces), the bytes of a fixed-stride view of sample messages and of records of the
    sample layout (:meth:`mrac_telemetry.sinks.mcap_views.WireViews.compared`); or (raw, size, flat, itemsize,
    windows, table), the same two as permuted 64-byte blocks (:func:`view_compared`)."""
    return _comparison(compared)(compared, i, j)


@overload(row_differs, inline="always")
def _row_differs(compared, i, j):
    return _comparison(compared)


@jit
def _first_masked_difference_in(a, b, lo, masks):
    """:func:`_first_masked_difference` over lanes lo .. lo + len(masks) only (the rest of each row is not read)."""
    for i in range(a.shape[0]):
        if rows_differ(a, i, b, i, lo, masks):
            return i
    return -1


def as_lanes(records: np.ndarray) -> np.ndarray | None:
    """Contiguous records as their 32-bit lanes, one row per record; None when a record is no whole number of
    lanes or the array is not contiguous (the caller then compares another way)."""
    if records.dtype.itemsize % 4 or not records.flags.c_contiguous:
        return None
    return records.view(np.uint32).reshape(len(records), records.dtype.itemsize // 4)


def first_differing_row(rec: np.ndarray, new: np.ndarray, fields: Sequence[str]) -> int:
    """The first row where ``fields`` of ``rec`` and ``new`` (same dtype and length) differ in any bit, else -1."""
    if rec.dtype != new.dtype or len(rec) != len(new):
        raise SchemaError(f"blocks of {len(rec)} {rec.dtype} and {len(new)} {new.dtype} records are not comparable")
    if not len(rec):
        return -1
    a, b = as_lanes(rec), as_lanes(new)
    if a is None:
        a = as_lanes(np.ascontiguousarray(rec))
        if a is None:  # a record size that is no whole number of lanes: one field at a time
            return _per_field(rec, new, fields)
    if b is None:
        b = as_lanes(np.ascontiguousarray(new))
    lo, masks = compared_span(rec.dtype, fields)
    if 2 * len(masks) < a.shape[1]:  # a part of the record (the plant's fields): only its lanes are read
        return int(_first_masked_difference_in(a, b, lo, masks))
    # most of it: whole rows, which vectorize better (measured 33 against 58 ns a row for the controller's fields)
    return int(_first_masked_difference(a, b, field_mask(rec.dtype, fields)))


def _per_field(rec: np.ndarray, new: np.ndarray, fields: Sequence[str]) -> int:
    first = -1
    for name in fields:
        x = np.ascontiguousarray(rec[name]).view(np.uint8).reshape(len(rec), -1)
        y = np.ascontiguousarray(new[name]).view(np.uint8).reshape(len(new), -1)
        rows = np.flatnonzero((x != y).any(axis=1))
        if len(rows) and (first < 0 or rows[0] < first):
            first = int(rows[0])
    return first
