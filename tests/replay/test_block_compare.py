"""The compiled block comparison finds the first row whose compared fields differ in any bit."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_decode import HOST_PERMUTES_BYTES, ChunkDecoder
from mrac_telemetry.sinks.mcap_format import header_view, message_layout
from mrac_telemetry.sinks.mcap_views import wire_views
from replay.block_compare import first_differing_row, row_differs, view_compared
from replay.engine import CONTROLLER_FIELDS


def _block(n: int = 50) -> np.ndarray:
    out = np.zeros(n, sample_dtype(2))
    out["step"] = np.arange(n)
    out["J"] = np.linspace(0, 1, n)
    out["theta"] = np.linspace(-1, 1, 2 * n).reshape(n, 2)
    return out


def _flip_bit_of_j(rec, new):
    bits = new["J"].view(np.uint64)
    bits[17] ^= np.uint64(1)


def _theta_component(rec, new):
    new["theta"][30, 1] = 5.0


def _nan_payload(rec, new):
    rec["J"] = np.nan
    new["J"] = np.nan
    new["J"][40:41].view(np.uint64)[...] = np.uint64(0x7FF8000000000001)  # another NaN, other bits


def _integer_field(rec, new):
    new["mode"][3] = 2


def _nothing(rec, new):
    pass


CHANGES = {
    "one bit of J": (_flip_bit_of_j, 17),
    "the second component of theta": (_theta_component, 30),
    "a NaN payload for a NaN": (_nan_payload, 40),
    "an integer field": (_integer_field, 3),
    "no change": (_nothing, -1),
}


@pytest.mark.parametrize("change, row", CHANGES.values(), ids=CHANGES.keys())
def test_the_first_differing_row_is_found(change, row):
    """A change in a compared field is found at its row; an identical block gives -1."""
    rec = _block()
    new = rec.copy()
    change(rec, new)
    assert first_differing_row(rec, new, ("step", "J", "theta", "mode")) == row


def test_fields_not_compared_are_not_looked_at():
    """A difference only in a field outside the compared set is no difference."""
    rec = _block()
    new = rec.copy()
    new["u_cmd"][5] = 1.0
    assert first_differing_row(rec, new, ("J", "theta")) == -1
    assert first_differing_row(rec, new, ("J", "u_cmd")) == 5


def test_the_earliest_row_wins_across_fields():
    """Differences in two fields: the earlier row is reported, whichever field it is in."""
    rec = _block()
    new = rec.copy()
    new["J"][20] = 9.0
    new["theta"][8, 0] = 9.0
    assert first_differing_row(rec, new, ("J", "theta")) == 8


def test_blocks_of_other_shapes_are_refused():
    """Blocks of different lengths cannot be compared row by row."""
    with pytest.raises(SchemaError, match="not comparable"):
        first_differing_row(_block(5), _block(6), ("J",))


def test_a_non_contiguous_block_is_compared_too():
    """A strided view (every other record) is compared like a contiguous copy."""
    rec = _block(40)
    new = rec.copy()
    new["J"][22] = -1.0
    assert first_differing_row(rec[::2], new[::2], ("J",)) == 11


def test_empty_blocks_do_not_differ():
    """Two empty blocks (a log that holds no sample) have no differing row."""
    assert first_differing_row(_block(0), _block(0), ("J",)) == -1


# A fixed-stride view of sample messages against records of the sample layout: view_compared's comparison.

CHANNEL = 1


def _records(n: int, p: int) -> np.ndarray:
    """Samples of random bytes (NaN payloads among them), padding zero, mode an enum's one varint byte."""
    rng = np.random.default_rng(5)
    out = np.zeros(n, sample_dtype(p))
    out.view(np.uint8).reshape(n, -1)[:] = rng.integers(0, 256, (n, out.dtype.itemsize), dtype=np.uint8)
    for name in out.dtype.names:
        if name.startswith("_"):
            out[name] = np.zeros(n, out.dtype)[name]
    out["step"] = np.arange(n)
    out["mode"] = rng.integers(0, 128, n)
    return out


def _viewed(records: np.ndarray):
    """(the layout's views, a view of the records written as sample messages)."""
    p = records.dtype["theta"].shape[0]
    layout = message_layout(pb.sample_layout(p), CHANNEL)
    views = wire_views(ChunkDecoder.of(layout, CHANNEL))
    raw = layout.encode(records)
    header_view(raw)["sequence"] = np.arange(len(records))
    return views, views.view(raw.reshape(-1))[0]


@numba.njit
def _first(compared, n):
    for i in range(n):
        if row_differs(compared, i, i):
            return i
    return -1


def _found(views, rows, records, fields) -> int:
    compared = view_compared(views, rows, records, tuple(fields))
    assert len(compared) == (6 if HOST_PERMUTES_BYTES else 5)  # the permuted blocks wherever the host has them
    return _first(compared, len(rows))


@pytest.mark.parametrize("p", [1, 2, 3])
def test_a_view_and_records_differ_in_every_compared_byte_and_no_other(p):
    """A byte of a record changed is found at its row exactly when it is a compared field's (mode's high bytes,
    which the decoder writes as zeros, included); the records written are no difference."""
    records = _records(4, p)
    views, rows = _viewed(records)
    wanted = np.zeros(records.dtype.itemsize, bool)
    for name in CONTROLLER_FIELDS:
        field, offset = records.dtype.fields[name][:2]
        wanted[offset : offset + field.itemsize] = True
    assert _found(views, rows, records, CONTROLLER_FIELDS) == -1
    for byte in range(records.dtype.itemsize):
        changed = records.copy()
        changed.view(np.uint8).reshape(4, -1)[2, byte] ^= 0x10
        assert _found(views, rows, changed, CONTROLLER_FIELDS) == (2 if wanted[byte] else -1), byte


_RECORDS = _records(12, 2)
_VIEWS, _ROWS = _viewed(_RECORDS)


def _record_bytes(fields) -> list[int]:
    """The record offsets of every byte of ``fields``."""
    return [k for name in fields for k in range(*_field_span(name))]


def _field_span(name: str) -> tuple[int, int]:
    field, offset = _RECORDS.dtype.fields[name][:2]
    return offset, offset + field.itemsize


def _message_bytes(fields) -> list[int]:
    """The message offsets of every value byte of ``fields`` (where the decoder takes each from)."""
    c8, c4, c1, _ = _VIEWS.pieces(fields)
    return [w + k for pieces, width in ((c8, 8), (c4, 4), (c1, 1)) for w in pieces[:, 1].tolist() for k in range(width)]


@settings(max_examples=150, deadline=None)
@given(
    chosen=st.sets(st.sampled_from(CONTROLLER_FIELDS), min_size=1),
    row=st.integers(0, len(_RECORDS) - 1),
    pick=st.integers(0, 1 << 30),
    bit=st.integers(0, 7),
    in_message=st.booleans(),
)
def test_a_flipped_bit_in_a_compared_field_is_found_at_its_row(chosen, row, pick, bit, in_message):
    """One bit flipped in any byte of any compared field of any row, in the message or in the record, is found at
    that row, whichever fields are compared."""
    fields = tuple(name for name in CONTROLLER_FIELDS if name in chosen)
    records = _RECORDS.copy()
    rows = _ROWS.view(np.uint8).copy().view(_ROWS.dtype)
    side, offsets = (rows, _message_bytes(fields)) if in_message else (records, _record_bytes(fields))
    side.view(np.uint8).reshape(len(side), -1)[row, offsets[pick % len(offsets)]] ^= 1 << bit
    assert _found(_VIEWS, rows, records, fields) == row
