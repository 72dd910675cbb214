"""Fixed-stride views: a chunk of sample messages only is read where it lies; anything else is left to the decoder."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from mcap import records as mr
from mcap.data_stream import RecordBuilder

from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_decode import ChunkDecoder
from mrac_telemetry.sinks.mcap_format import header_view, message_layout
from mrac_telemetry.sinks.mcap_views import views_of, wire_views
from replay.block_compare import row_differs
from replay.engine import CONTROLLER_FIELDS

CHANNEL = 1


def _records(n: int, p: int = 2, first: int = 0) -> np.ndarray:
    """Samples whose every value byte differs from its neighbours' (a misplaced byte shows)."""
    rng = np.random.default_rng(11)
    out = np.zeros(n, sample_dtype(p))
    out.view(np.uint8).reshape(n, -1)[:] = rng.integers(0, 256, (n, out.dtype.itemsize), dtype=np.uint8)
    blank = np.zeros(n, out.dtype)
    for name in out.dtype.names:  # padding stays zero, as the reader restores it
        if name.startswith("_"):
            out[name] = blank[name]
    out["step"] = np.arange(first, first + n)
    out["mode"] = rng.integers(0, 128, n)  # an enum: one varint byte on the wire
    return out


def _messages(records: np.ndarray) -> np.ndarray:
    rows = message_layout(pb.sample_layout(records.dtype["theta"].shape[0]), CHANNEL).encode(records)
    header_view(rows)["sequence"] = np.arange(len(records))
    return rows


def _views(p: int = 2):
    return wire_views(ChunkDecoder.of(message_layout(pb.sample_layout(p), CHANNEL), CHANNEL))


def _event() -> bytes:
    builder = RecordBuilder()
    mr.Message(channel_id=2, sequence=0, log_time=5, publish_time=5, data=b"event").write(builder)
    return builder.end()


@pytest.mark.parametrize("p", [1, 2, 3])
def test_sample_messages_are_viewed_as_the_records_written(p):
    """Each field of the view holds the written records' bits; decoding the view gives the records back."""
    records = _records(50, p, first=7)
    views = _views(p)
    rows, span = views.view(_messages(records).reshape(-1))
    assert span == (7, 56) and views_of(rows) is views and views_of(records) is None
    for name in rows.dtype.names:
        assert np.ascontiguousarray(rows[name]).tobytes() == np.ascontiguousarray(records[name]).tobytes(), name
    assert views.decoded(rows).tobytes() == records.tobytes()


def _flipped(raw: np.ndarray, offset: int) -> np.ndarray:
    out = raw.copy()
    out[offset] ^= 0x01
    return out


_RAW = _messages(_records(10)).reshape(-1)
_SIZE = len(_RAW) // 10
_STEP = int(_views().dtype.fields["step"][1])

NOT_VIEWED = {
    "a field tag changed": _flipped(_RAW, 3 * _SIZE + 31),
    "a record length changed": _flipped(_RAW, 4 * _SIZE + 1),
    "an opcode changed": _flipped(_RAW, 6 * _SIZE),
    "the channel id changed": _flipped(_RAW, 9 * _SIZE + 9),
    "a step out of order": _flipped(_RAW, 5 * _SIZE + _STEP + 1),
    "an event among the samples": np.concatenate(
        [_RAW[: 4 * _SIZE], np.frombuffer(_event(), np.uint8), _RAW[4 * _SIZE :]]
    ),
    "a record cut at the chunk's end": _RAW[:-5],
    "no records": _RAW[:0],
}


@pytest.mark.parametrize("raw", NOT_VIEWED.values(), ids=NOT_VIEWED.keys())
def test_anything_but_sample_messages_in_step_order_is_not_viewed(raw):
    """The check fails closed: such a chunk goes the decoder's way (which says what is wrong)."""
    assert _views().view(raw) is None


@pytest.mark.parametrize(("n", "viewed"), [(10, True), (11, False)], ids=["up to the largest int64", "past it"])
def test_steps_that_wrap_past_the_largest_int64_are_not_viewed(n, viewed):
    """Steps one by one up to the largest int64 are viewed with their span; one more wraps (not one by one)."""
    records = _records(n)
    first = 2**63 - 10
    records["step"] = (np.arange(n, dtype=np.uint64) + np.uint64(first)).view(np.int64)
    got = _views().view(_messages(records).reshape(-1))
    assert (got is not None) == viewed
    if viewed:
        assert got[1] == (first, 2**63 - 1) and got[0]["step"].tolist() == records["step"].tolist()


def test_a_changed_value_byte_is_viewed_as_written():
    """Value bytes are not constants: the view holds the changed value (the replay's comparison judges it)."""
    offset = 2 * _SIZE + int(_views().dtype.fields["J"][1])
    rows, _ = _views().view(_flipped(_RAW, offset))
    assert rows["J"][2] != _records(10)["J"][2] and (rows["J"][[0, 1, 3]] == _records(10)["J"][[0, 1, 3]]).all()


@numba.njit
def _differs(compared, i, j):
    return row_differs(compared, i, j)


def test_the_row_comparison_sees_every_compared_byte_and_no_other():
    """A view's row and a record differ exactly when a byte of a compared field does (mode's high bytes included)."""
    records = _records(3)
    views = _views()
    rows, _ = views.view(_messages(records).reshape(-1))
    fields = CONTROLLER_FIELDS
    wanted = np.zeros(records.dtype.itemsize, bool)
    for name in fields:
        field, offset = records.dtype.fields[name][:2]
        wanted[offset : offset + field.itemsize] = True
    assert not _differs(views.compared(rows, records, fields), 1, 1)
    assert _differs(views.compared(rows, records, fields), 1, 2)
    for byte in range(records.dtype.itemsize):
        changed = records.copy()
        changed.view(np.uint8).reshape(3, -1)[1, byte] ^= 0x80
        assert _differs(views.compared(rows, changed, fields), 1, 1) == wanted[byte], byte
