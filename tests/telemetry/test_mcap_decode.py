"""The compiled chunk walk: clean chunks decode to the records written; anything else is left to the Python walk."""

from __future__ import annotations

import numpy as np
import pytest
from mcap import records as mr
from mcap.data_stream import RecordBuilder

from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_decode import HOST_PERMUTES_BYTES, ChunkDecoder
from mrac_telemetry.sinks.mcap_format import MESSAGE_HEADER, header_view, message_layout

SAMPLE_CHANNEL = 1
OTHER_CHANNEL = 2


def _records(n: int, p: int = 2) -> np.ndarray:
    """Samples whose every value byte differs from its neighbours' (a misplaced byte shows)."""
    rng = np.random.default_rng(7)
    out = np.zeros(n, sample_dtype(p))
    rows = out.view(np.uint8).reshape(n, -1)
    rows[:] = rng.integers(0, 256, rows.shape, dtype=np.uint8)
    blank = np.zeros(n, out.dtype)
    for name in out.dtype.names:  # padding stays zero, as the reader restores it
        if name.startswith("_"):
            out[name] = blank[name]
    out["step"] = np.arange(n)
    out["mode"] = rng.integers(0, 128, n)  # an enum: one varint byte on the wire (0..127)
    return out


def _sample_messages(records: np.ndarray, channel: int = SAMPLE_CHANNEL) -> np.ndarray:
    layout = message_layout(pb.sample_layout(records.dtype["theta"].shape[0]), channel)
    rows = layout.encode(records)
    head = header_view(rows)
    head["sequence"] = np.arange(len(records))
    head["log_time"] = records["step"].astype(np.uint64) * 1000
    head["publish_time"] = head["log_time"]
    return rows


def _other_message(channel: int = OTHER_CHANNEL, data: bytes = b"event") -> bytes:
    builder = RecordBuilder()
    mr.Message(channel_id=channel, sequence=0, log_time=5, publish_time=5, data=data).write(builder)
    return builder.end()


def _decoder(p: int = 2, blocks: bool = True) -> ChunkDecoder:
    decoder = ChunkDecoder.of(message_layout(pb.sample_layout(p), SAMPLE_CHANNEL), SAMPLE_CHANNEL, blocks)
    assert (len(decoder.words) == 8) == (blocks and HOST_PERMUTES_BYTES)  # the form asked for is the one tested
    return decoder


MOVES = pytest.mark.parametrize("blocks", [False, True], ids=["pieces", "blocks"])  # blocks: where the host has VBMI


@MOVES
@pytest.mark.parametrize("p", [1, 2, 3])
def test_a_chunk_of_sample_messages_decodes_to_the_records(p, blocks):
    """A chunk that is an array of sample messages gives back every record, bit for bit."""
    records = _records(300, p)
    samples, others = _decoder(p, blocks).decode(_sample_messages(records).tobytes())
    assert samples.tobytes() == records.tobytes()
    assert len(others) == 0


def test_the_compiled_walk_agrees_with_the_layout_decoder():
    """The walk and the row decoder of protobuf.py read the same records from the same messages."""
    records = _records(257)
    rows = _sample_messages(records)
    by_rows, bad = message_layout(pb.sample_layout(2), SAMPLE_CHANNEL).decode(rows)
    samples, _ = _decoder().decode(rows.tobytes())
    assert bad == -1
    assert samples.tobytes() == by_rows.tobytes()


def test_other_records_are_located_between_the_samples():
    """Messages of other channels interleaved with samples (as the official writer chunks them) are located."""
    records = _records(20)
    rows = _sample_messages(records)
    other = _other_message()
    raw = rows[:7].tobytes() + other + rows[7:].tobytes() + other
    samples, others = _decoder().decode(raw)
    assert samples.tobytes() == records.tobytes()
    assert others.tolist() == [7 * rows.shape[1], 7 * rows.shape[1] + len(other) + 13 * rows.shape[1]]


def _flip(raw: bytes, offset: int) -> bytes:
    out = bytearray(raw)
    out[offset] ^= 0x01
    return bytes(out)


def _schema_record() -> bytes:
    builder = RecordBuilder()
    mr.Schema(id=9, name="x", encoding="protobuf", data=b"").write(builder)
    return builder.end()


def _short_message() -> bytes:
    out = bytearray(_other_message(SAMPLE_CHANNEL, b""))
    out[1:9] = (12).to_bytes(8, "little")  # shorter than a Message's own fields
    return bytes(out[: 9 + 12])


_ROWS = _sample_messages(_records(10))
_RAW = _ROWS.tobytes()
_SIZE = _ROWS.shape[1]
_FIRST_TAG = MESSAGE_HEADER  # the payload's first byte is the first field's tag

LEFT_TO_PYTHON = {
    "a field tag changed": _flip(_RAW, 3 * _SIZE + _FIRST_TAG),
    "the last tag of the last message changed": _flip(
        _RAW, 9 * _SIZE + MESSAGE_HEADER + int(pb.sample_layout(2).const_idx[-1])
    ),
    "a record length changed": _flip(_RAW, 4 * _SIZE + 1),
    "a sample message of another size": _RAW + _other_message(SAMPLE_CHANNEL, b"\x08\x01"),
    "a record cut at the chunk's end": _RAW[:-5],
    "a Schema inside the chunk": _schema_record() + _RAW,
    "a Message too short for its fields": _RAW + _short_message(),
}


@pytest.mark.parametrize("raw", LEFT_TO_PYTHON.values(), ids=LEFT_TO_PYTHON.keys())
def test_anything_but_a_clean_chunk_is_left_to_the_python_walk(raw):
    """The walk fails closed: a chunk it cannot vouch for is not decoded at all."""
    assert _decoder().decode(raw) is None


def test_a_changed_value_byte_is_read_as_written():
    """Value bytes are not constants: a changed one decodes to the changed value (the crcs guard them)."""
    records = _records(5)
    rows = _sample_messages(records)
    offset = 2 * _SIZE + MESSAGE_HEADER + int(pb.sample_layout(2).dst_idx[0])
    samples, _ = _decoder().decode(_flip(rows.tobytes(), offset))
    assert samples.tobytes() != records.tobytes()
    assert (samples[[0, 1, 3, 4]].tobytes()) == records[[0, 1, 3, 4]].tobytes()


def test_an_empty_chunk_has_no_samples():
    """A chunk without records decodes to no samples and no other records."""
    samples, others = _decoder().decode(b"")
    assert len(samples) == 0 and len(others) == 0


@MOVES
@pytest.mark.parametrize("p", [1, 2, 3])
def test_every_byte_of_a_decoded_record_is_written(p, blocks):
    """Records decoded into memory full of ones equal the records written: padding and an enum's high
    bytes are zeroed by the walk, so the reader may decode into recycled memory."""
    records = _records(40, p)
    out = np.empty(len(records) + 3, records.dtype)
    out.view(np.uint8)[:] = 0xFF
    samples, _ = _decoder(p, blocks).decode(_sample_messages(records).tobytes(), out)
    assert samples.tobytes() == records.tobytes()
