"""The fixed protobuf layout of mrac.Sample: what google.protobuf makes of our bytes, and back."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from telemetry.telemetry_support import same_bytes

from mrac_telemetry.record_layout import EVENT_DTYPE, sample_dtype
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_decode import rows_at
from mrac_telemetry.sinks.mcap_sink import WINDOW_TOPIC


def random_records(data: bytes, p: int) -> np.ndarray:
    """Sample records whose every non-padding byte is arbitrary (NaNs, infinities, -0.0, ...)."""
    dtype = sample_dtype(p)
    n = len(data) // dtype.itemsize
    records = np.frombuffer(data[: n * dtype.itemsize], dtype).copy()
    for name in dtype.names:
        if name.startswith("_"):
            records[name] = 0
    records["mode"] &= pb.ONE_BYTE_VARINT  # an enum: the fixed layout holds 0..127 (see the mode tests)
    return records


record_bytes = st.integers(1, 6).flatmap(
    lambda n: st.tuples(
        st.binary(min_size=n * sample_dtype(3).itemsize, max_size=n * sample_dtype(3).itemsize),
        st.sampled_from([1, 2, 3]),
    )
)


def test_sample_schema_has_one_field_per_record_field():
    """mrac.Sample's fields are the sample record's fields (padding excepted), numbered in order."""
    cls = pb.message_class(pb.SAMPLE_MESSAGE)
    names = [f.name for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number)]
    assert names == [n for n in sample_dtype(2).names if not n.startswith("_")]


@pytest.mark.parametrize(
    "p, schema, size", [(1, 1, 402), (2, 1, 426), (3, 1, 450), (1, 2, 409), (2, 2, 433), (3, 2, 457)]
)  # schema 2: mode a one-byte varint (-3 bytes), elapsed appended (+10)
def test_sample_wire_size_is_pinned(p, schema, size):
    """The serialized size of a sample is fixed by p and the sample schema (changing it changes the log format)."""
    assert pb.sample_layout(p, schema).size == size


@settings(max_examples=60, deadline=None)
@given(record_bytes)
def test_google_protobuf_reads_what_the_layout_writes(args):
    """Every field google.protobuf decodes from our bytes equals the record's, bit for bit."""
    data, p = args
    records = random_records(data, p)
    wire = pb.sample_layout(p).encode(records)
    cls = pb.message_class(pb.SAMPLE_MESSAGE)
    for record, row in zip(records, wire):
        msg = cls.FromString(row.tobytes())
        assert msg.SerializeToString() == row.tobytes()  # protobuf writes the same bytes back
        for spec in pb.sample_specs(p):
            value = np.array(getattr(msg, spec.name)).astype(records.dtype[spec.name].base)
            assert value.tobytes() == record[spec.name].tobytes(), spec.name


@settings(max_examples=60, deadline=None)
@given(record_bytes)
def test_layout_round_trip_is_bit_identical(args):
    """decode(encode(records)) gives back every byte of every record."""
    data, p = args
    records = random_records(data, p)
    back, bad = pb.sample_layout(p).decode(pb.sample_layout(p).encode(records))
    assert bad == -1
    assert same_bytes(back, records)


@settings(max_examples=30, deadline=None)
@given(arrays(np.uint8, 3), st.integers(0, 2))
def test_layout_decodes_protobuf_serialized_samples(flags, row):
    """Samples serialized by google.protobuf (all fields set) decode with the fixed layout."""
    cls = pb.message_class(pb.SAMPLE_MESSAGE)
    msg = cls()
    for spec in pb.sample_specs(2):
        if spec.repeated:
            getattr(msg, spec.name).extend([0.5, -0.0])
        elif spec.enum:
            setattr(msg, spec.name, int(flags[row]) & pb.ONE_BYTE_VARINT)
        else:
            setattr(msg, spec.name, int(flags[row]) if spec.pb_type != pb.FDP.TYPE_DOUBLE else float(row))
    rows = np.frombuffer(msg.SerializeToString(), np.uint8).reshape(1, -1)
    records, bad = pb.sample_layout(2).decode(rows)
    assert bad == -1 and records["frozen"][0] == flags[row] and records["theta"][0].tolist() == [0.5, -0.0]


def test_decoder_rejects_a_foreign_tag():
    """A payload whose tag bytes differ from the layout is reported by row, not decoded."""
    layout = pb.sample_layout(2)
    wire = layout.encode(np.zeros(3, sample_dtype(2)))
    wire[1, 0] ^= 0x08  # field 1's tag becomes field 2's
    assert layout.decode(wire)[1] == 1


def test_decoder_rejects_a_flag_wider_than_a_byte():
    """A uint8 field sent as fixed32 with a value above 255 is not this layout."""
    layout = pb.sample_layout(2)
    cls = pb.message_class(pb.SAMPLE_MESSAGE)
    good = layout.encode(np.zeros(1, sample_dtype(2)))
    msg = cls.FromString(good.tobytes())
    msg.frozen = 256
    rows = np.frombuffer(msg.SerializeToString(), np.uint8).reshape(1, -1)
    assert layout.decode(rows)[1] == 0


def test_event_message_round_trip(seed_recording):
    """A kernel event record survives mrac.Event, enrichment fields included."""
    record = seed_recording.reference.events[:1]
    msg = pb.event_to_message(
        record[0],
        index=7,
        kind_name="soft_reset",
        reason_names=["score"],
        thresholds=[{"name": "score_on", "value": 0.65}],
    )
    back = pb.message_class(pb.EVENT_MESSAGE).FromString(msg.SerializeToString())
    assert same_bytes(pb.message_to_event(back), record)
    assert (back.index, back.kind_name, list(back.reason_names), back.thresholds[0].value) == (
        7,
        "soft_reset",
        ["score"],
        0.65,
    )


def test_window_message_round_trip(seed_recording):
    """Windows encoded as nested samples decode bit-identically, and google.protobuf parses them."""
    samples = seed_recording.reference.samples
    layout = pb.sample_layout(2)
    header = {"event_index": 1, "step": 300, "kind": 1, "partial": True, "pre_expected": 200, "post_expected": 200}
    data = pb.encode_window(header, samples[100:300], samples[300:350], layout)
    fields, pre, post = pb.decode_window(data, layout)
    assert fields == header
    assert same_bytes(pre, samples[100:300]) and same_bytes(post, samples[300:350])
    msg = pb.message_class(pb.WINDOW_MESSAGE).FromString(data)
    assert [m.step for m in msg.post] == list(range(300, 350))


def test_event_dtype_fields_are_all_in_the_event_message():
    """Every kernel event field has a field of the same name in mrac.Event."""
    names = {f.name for f in pb.message_class(pb.EVENT_MESSAGE).DESCRIPTOR.fields}
    assert set(EVENT_DTYPE.names) <= names


def test_window_fields_in_another_order_decode_the_same(seed_recording):
    """A window whose nested samples are interleaved with header fields (another writer's order) decodes alike."""
    samples = seed_recording.reference.samples
    layout = pb.sample_layout(2)
    header = {"event_index": 3, "step": 120, "kind": 2, "partial": False, "pre_expected": 20, "post_expected": 10}
    ours = pb.encode_window(header, samples[100:120], samples[120:130], layout)
    head = pb.message_class(pb.WINDOW_MESSAGE)(**header).SerializeToString()
    pre_fields = ours[len(head) :][: 20 * (len(ours) - len(head)) // 30]
    post_fields = ours[len(head) + len(pre_fields) :]
    shuffled = pre_fields[: len(pre_fields) // 2] + head + post_fields + pre_fields[len(pre_fields) // 2 :]
    fields, pre, post = pb.decode_window(shuffled, layout)
    assert fields == header
    assert same_bytes(pre, samples[100:120]) and same_bytes(post, samples[120:130])
    parsed = pb.message_class(pb.WINDOW_MESSAGE).FromString(shuffled)
    assert [m.step for m in parsed.pre] == list(range(100, 120))


def _gathered(layout, buf: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, int]:
    """The reference: the rows copied out, then the layout's byte-by-byte decoder."""
    return layout.decode(buf[starts[:, None] + np.arange(layout.size)])


@pytest.mark.parametrize(
    "p, schema, damage",
    [(p, s, d) for p, s in [(1, 1), (2, 2), (3, 2)] for d in ("none", "tag", "enum", "last") if (s, d) != (1, "enum")],
)  # schema 1 has no enum field
def test_rows_at_decodes_as_the_gathering_decoder(p, schema, damage):
    """Rows read where they lie give the gathering decoder's records, bytes and first bad row, damaged or not."""
    layout = pb.sample_layout(p, schema)
    rng = np.random.default_rng(p)
    records = np.frombuffer(rng.bytes(7 * sample_dtype(p, schema).itemsize), sample_dtype(p, schema)).copy()
    for name in records.dtype.names:
        if name.startswith("_"):
            records[name] = 0
        elif name in layout.varint_names:
            records[name] &= pb.ONE_BYTE_VARINT
    gaps = np.array([3, 0, 5, 1, 0, 2, 4])  # bytes between the rows: at every alignment
    starts = np.cumsum(gaps + np.r_[0, np.full(6, layout.size)])
    buf = rng.integers(0, 256, starts[-1] + layout.size + 3, dtype=np.uint8)
    for row, start in zip(layout.encode(records), starts):
        buf[start : start + layout.size] = row
    row = 6 if damage == "last" else 3
    if damage in ("tag", "last"):
        buf[starts[row] + layout.const_idx[row * 7 % len(layout.const_idx)]] ^= 0x10
    elif damage == "enum":
        buf[starts[row] + layout.varints[0, 2]] |= 0x80
    got, bad = rows_at(layout, buf, starts)
    want, want_bad = _gathered(layout, buf, starts)
    assert bad == want_bad == (-1 if damage == "none" else row)
    assert got.dtype == want.dtype and got.tobytes() == want.tobytes()


def test_the_windows_of_a_recorded_log_decode_as_gathered(fault_recording):
    """Every window message of a recorded log: the compiled decode gives the gathered rows' records bit for bit."""
    from mcap.reader import make_reader

    layout = pb.sample_layout(fault_recording.cfg.adaptation.dimension)
    with open(fault_recording.mcap, "rb") as f:
        payloads = [m.data for _, _, m in make_reader(f).iter_messages(topics=[WINDOW_TOPIC])]
    assert payloads
    prefix = len(pb.varint(pb.WINDOW_PRE << 3 | 2) + pb.varint(layout.size))
    for data in payloads:
        _, pre, post = pb.decode_window(memoryview(data), layout)
        buf = np.frombuffer(data, np.uint8)
        first = len(data) - (len(pre) + len(post)) * (prefix + layout.size) + prefix
        starts = first + (prefix + layout.size) * np.arange(len(pre) + len(post))
        want, bad = _gathered(layout, buf, starts)
        assert bad == -1 and len(pre) + len(post) > 0
        assert pre.tobytes() + post.tobytes() == want.tobytes()


def test_a_message_class_is_built_once_per_schema():
    """The same message of the same schema is one class (a descriptor pool each call cost 0.7 ms per event)."""
    assert pb.message_class(pb.WINDOW_MESSAGE, version=2) is pb.message_class(pb.WINDOW_MESSAGE, version=2)
    assert pb.message_class(pb.EVENT_MESSAGE, version=1) is not pb.message_class(pb.EVENT_MESSAGE, version=2)
