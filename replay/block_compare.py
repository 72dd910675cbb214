"""Bit-for-bit comparison of two blocks of records over chosen fields, compiled: :func:`first_differing_row`.

Verify compares every recorded block with its replay. Per field in numpy that is a pass
(and a temporary) per field per block; here one compiled pass over the records' 32-bit
lanes, masked to the compared fields' bytes, finds the first row that differs in any bit
(NaN payloads included) and stops there. Fields that fill a small part of the record (the
plant check's, a fifth of it, side by side) are compared over their lanes only. Which field and value differ is then asked of
:func:`replay.engine.first_sample_divergence` on that one block, so the sentences stay its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba.extending import overload

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.kernel._jit import jit
from mrac_telemetry.sinks.mcap_views import wire_row_differs

_MASKS: dict[tuple[np.dtype, tuple[str, ...]], np.ndarray] = {}
_SPANS: dict[tuple[np.dtype, tuple[str, ...]], tuple[int, np.ndarray]] = {}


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


def _comparison(compared):
    """The row comparison for ``compared`` (a tuple, or its numba type: chosen by its length when compiling)."""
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
    that compares records as it goes: (a, b, lo, masks), two blocks as 32-bit lanes (:func:`rows_differ`); or
    (raw, size, flat, itemsize, pieces), the bytes of a fixed-stride view of sample messages and of records of the
    sample layout (:meth:`mrac_telemetry.sinks.mcap_views.WireViews.compared`)."""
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
