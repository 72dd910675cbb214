"""The MCAP archive: official readers agree with the fast reader, bit for bit; bad files are named."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from telemetry.telemetry_support import same_bytes

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.record_layout import EVENT_DTYPE, sample_dtype
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.mcap_sink import EVENT_TOPIC, LOG_TOPIC, SAMPLE_TOPIC
from mrac_telemetry.telemetry.events import cut_windows, describe


def official_records(path, topic: str, dtype: np.dtype) -> np.ndarray:
    """Messages of ``topic`` decoded by mcap + mcap_protobuf (google.protobuf) into records."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
            record = np.zeros(1, dtype)
            for field in msg.DESCRIPTOR.fields:
                if field.name in dtype.names:
                    record[field.name] = np.array(getattr(msg, field.name))
            out.append(record)
    return np.concatenate(out) if out else np.zeros(0, dtype)


@pytest.mark.parametrize("which", ["seed_recording", "fault_recording"])
def test_official_reader_samples_are_bit_identical(which, request):
    """Every sample the official mcap reader decodes equals the loop's sample record."""
    rec = request.getfixturevalue(which)
    assert same_bytes(official_records(rec.mcap, SAMPLE_TOPIC, sample_dtype(2)), rec.reference.samples)


def official_events(path) -> np.ndarray:
    """Events decoded by mcap + mcap_protobuf, padded back to MAX_P by the project's event rule."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        out = [pb.message_to_event(msg) for _, _, _, msg in reader.iter_decoded_messages(topics=[EVENT_TOPIC])]
    return np.concatenate(out) if out else np.zeros(0, EVENT_DTYPE)


@pytest.mark.parametrize("which", ["seed_recording", "fault_recording"])
def test_official_reader_events_are_bit_identical(which, request):
    """Every event the official mcap reader decodes equals the kernel's event record."""
    rec = request.getfixturevalue(which)
    assert same_bytes(official_events(rec.mcap), rec.reference.events)


@pytest.mark.parametrize("which", ["seed_recording", "fault_recording"])
def test_fast_reader_samples_and_events_are_bit_identical(which, request):
    """read_mcap returns exactly the loop's samples and events, and an intact file has no damage."""
    rec = request.getfixturevalue(which)
    run = read_mcap(rec.mcap)
    assert same_bytes(run.samples, rec.reference.samples)
    assert same_bytes(run.events, rec.reference.events)
    assert run.damage is None


def test_fast_reader_windows_are_the_recorded_windows(fault_recording):
    """Each event's pre/post windows are full sample records around its step."""
    rec = fault_recording
    run = read_mcap(rec.mcap)
    expected = cut_windows(rec.reference.samples, rec.reference.events, rec.cfg)
    assert len(run.windows) == len(expected) > 0
    for (pre, post, partial), window in zip(run.windows, expected):
        assert same_bytes(pre, window.pre) and same_bytes(post, window.post)
        assert partial == window.partial


def test_fast_reader_run_description(seed_recording):
    """Config (hash checked), scenario with labels, seed and the simulated flag come back."""
    rec = seed_recording
    run = read_mcap(rec.mcap)
    assert run.config == rec.cfg and run.config.hash == rec.cfg.hash
    assert run.scenario == json.loads(json.dumps(rec.scenario.to_metadata()))
    assert run.scenario["labels"][0] == {"start": 35.0, "end": 65.0, "kind": "sensor_bias", "expect": "intervene"}
    assert run.metadata["simulated"] is True and run.simulated
    assert run.metadata["seed"] == 4 and run.metadata["steps"] == 12000
    assert run.metadata["summary"]["samples_written"] == 12000


def test_metadata_records_and_config_attachment(seed_recording):
    """The official reader finds the run metadata records and the config file attachment."""
    with open(seed_recording.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        names = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    assert set(names) == {"mrac.run", "mrac.config", "mrac.scenario", "mrac.ground_truth", "mrac.summary"}
    assert names["mrac.config"]["sha256"] == seed_recording.cfg.hash
    assert attachments["config.toml"].data.decode() == seed_recording.cfg.to_toml()
    assert attachments["config.toml"].media_type == "application/toml"


def test_one_foxglove_log_line_per_event(fault_recording):
    """/mrac/log holds one foxglove.Log per event, carrying the event's reason line."""
    rec = fault_recording
    with open(rec.mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        lines = [(schema.name, msg.message) for schema, _, _, msg in reader.iter_decoded_messages(topics=[LOG_TOPIC])]
    expected = [f"t={ev['t']:.2f} s {describe(ev, rec.cfg)}" for ev in rec.reference.events]
    assert [text for _, text in lines] == expected
    assert {name for name, _ in lines} == {"foxglove.Log"}


def test_stream_reader_validates_every_crc(seed_recording):
    """A non-seeking official reader checks the data-section and chunk CRCs and reads every record."""
    with open(seed_recording.mcap, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"


def test_damaged_chunk_is_skipped_and_named(seed_recording, tmp_path):
    """A corrupted chunk is reported with its offset; every other chunk still reads bit-identically."""
    data = bytearray(seed_recording.mcap.read_bytes())
    with open(seed_recording.mcap, "rb") as f:
        sample_chunks = [c for c in make_reader(f).get_summary().chunk_indexes if 1 in c.message_index_offsets]
    chunk = sample_chunks[1]  # channel 1: /mrac/sample
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    run = read_mcap(path)
    kept = np.isin(seed_recording.reference.samples["step"], run.samples["step"])
    assert same_bytes(run.samples, seed_recording.reference.samples[kept])
    assert run.damage.chunks_lost == 1 and run.damage.first_bad_offset == chunk.chunk_start_offset
    assert f"the chunk at offset {chunk.chunk_start_offset} is damaged" in run.damage.statement
    assert run.damage.samples_lost == 12000 - len(run.samples) > 0


def test_file_cut_inside_a_chunk_yields_the_chunks_before(seed_recording, tmp_path):
    """A file cut in the middle of a chunk reads up to the chunk before, and says where it breaks off."""
    with open(seed_recording.mcap, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]
    path = tmp_path / "cut.mcap"
    path.write_bytes(seed_recording.mcap.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length // 2])
    run = read_mcap(path)
    kept = seed_recording.reference.samples[: len(run.samples)]
    assert len(run.samples) > 0 and same_bytes(run.samples, kept)
    assert run.damage.statement.startswith(
        f"the file ends inside a Chunk record at offset {chunk.chunk_start_offset} (it needs {chunk.chunk_length} bytes, {chunk.chunk_length // 2} are present)"
    )
    assert (run.damage.chunks_lost, run.damage.bytes_lost) == (1, chunk.chunk_length // 2)


def _official_copy(rec, path) -> None:
    """The seed log rewritten by the official mcap writer (zstd chunks without frame checksums)."""
    from mcap.writer import CompressionType

    with open(rec.mcap, "rb") as src, open(path, "wb") as dst:
        reader = make_reader(src)
        w = Writer(dst, compression=CompressionType.ZSTD)
        w.start()
        ids = {}
        for schema, channel, msg in reader.iter_messages():
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                )
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        w.finish()


def test_fast_reader_reads_an_official_writer_file(seed_recording, tmp_path):
    """A file written by the official mcap writer (schemas inside chunks, mixed chunks) reads bit-identically."""
    path = tmp_path / "official.mcap"
    _official_copy(seed_recording, path)
    run = read_mcap(path)
    assert same_bytes(run.samples, seed_recording.reference.samples)
    assert same_bytes(run.events, seed_recording.reference.events)
    assert run.damage is None


def test_crc_catches_corruption_without_zstd_checksums(seed_recording, tmp_path):
    """In chunks without zstd frame checksums, a flipped byte is caught by the chunk crc32."""
    path = tmp_path / "official.mcap"
    _official_copy(seed_recording, path)
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[3]
    data[chunk.chunk_start_offset + chunk.chunk_length - 100] ^= 0x01
    path.write_bytes(bytes(data))
    run = read_mcap(path)
    assert (
        run.damage.chunks_lost == 1
        and f"the chunk at offset {chunk.chunk_start_offset} is damaged" in run.damage.statement
    )
    assert same_bytes(
        run.samples,
        seed_recording.reference.samples[np.isin(seed_recording.reference.samples["step"], run.samples["step"])],
    )


def _foreign_mcap() -> bytes:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("x", "jsonschema", b"{}")
    cid = w.register_channel("/x", "json", sid)
    w.add_message(cid, 0, b"{}", 0)
    w.finish()
    return buf.getvalue()


def _with_metadata(seed_recording, name: str, key: str, value: str) -> bytes:
    """The seed log with one metadata value replaced, rewritten by the official writer."""
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    with open(seed_recording.mcap, "rb") as f:
        reader = make_reader(f)
        for m in reader.iter_metadata():
            meta = dict(m.metadata)
            if m.name == name:
                meta[key] = value
            w.add_metadata(m.name, meta)
    w.finish()
    return buf.getvalue()


BAD_FILES = [
    ("empty", lambda rec: b"", "{path}: the file is empty"),
    (
        "not MCAP",
        lambda rec: b"PK\x03\x04" + bytes(100),
        "{path} at offset 0: not an MCAP file (the first 8 bytes are not the MCAP magic)",
    ),
    (
        "foreign MCAP",
        lambda rec: _foreign_mcap(),
        "{path}: no mrac.run metadata record: not a log written by mrac-telemetry",
    ),
    (
        "hash mismatch",
        lambda rec: _with_metadata(rec, "mrac.config", "sha256", "0" * 64),
        "{path}: metadata mrac.config: the TOML hashes to {hash}, the recorded sha256 is " + "0" * 64,
    ),
    (
        "invalid config",
        lambda rec: _with_metadata(
            rec, "mrac.config", "toml", rec.cfg.to_toml().replace("score_off = 0.36", "score_off = 0.9")
        ),
        "{path}: metadata mrac.config: the recorded config is invalid: supervisor.score_off must be < supervisor.score_on (got 0.9 >= 0.65)",
    ),
]


def test_run_record_value_not_json_is_stated(seed_recording, tmp_path):
    """A run-record value that is not JSON is damage the reader states (the key is not used), not a crash."""
    path = tmp_path / "bad.mcap"
    path.write_bytes(_with_metadata(seed_recording, "mrac.run", "steps", "twelve"))
    run = read_mcap(path)
    assert "metadata mrac.run key 'steps' holds 'twelve', not JSON: it is not used" in run.damage.statement
    assert "the run record lacks 'steps'" in run.damage.statement


@pytest.mark.parametrize("name, content, message", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_files_get_a_message_naming_file_and_problem(name, content, message, seed_recording, tmp_path):
    """A file that is not an intact mrac-telemetry MCAP raises LogFormatError with an exact message."""
    path = tmp_path / "bad.mcap"
    path.write_bytes(content(seed_recording))
    with pytest.raises(LogFormatError) as err:
        read_mcap(path)
    assert str(err.value) == message.format(path=path, hash=seed_recording.cfg.hash)


def test_missing_file_is_named(tmp_path):
    """A path that does not exist is an error naming it."""
    with pytest.raises(LogFormatError, match=r"absent\.mcap: cannot open: No such file or directory"):
        read_mcap(tmp_path / "absent.mcap")


def test_broken_record_in_a_complete_file_is_bridged_by_the_summary(seed_recording, tmp_path):
    """A damaged record length mid-file: the summary index finds the chunks after it, and no sample is lost."""
    with open(seed_recording.mcap, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    index_at = chunk.chunk_start_offset + chunk.chunk_length  # the MessageIndex after chunk 1
    data = bytearray(seed_recording.mcap.read_bytes())
    data[index_at + 1 : index_at + 9] = (1 << 40).to_bytes(8, "little")
    path = tmp_path / "broken.mcap"
    path.write_bytes(bytes(data))
    run = read_mcap(path)
    assert same_bytes(run.samples, seed_recording.reference.samples)
    assert same_bytes(run.events, seed_recording.reference.events)
    assert run.damage.statement.startswith(f"the record at offset {index_at} is damaged")
    assert run.damage.samples_lost == 0


def _short_sample(data: bytes) -> bytes:
    """A sample message as a writer that leaves out zero fields serializes it (the same sample, fewer bytes)."""
    msg = pb.message_class(pb.SAMPLE_MESSAGE).FromString(data)
    for field in msg.DESCRIPTOR.fields:
        if field.has_presence and getattr(msg, field.name) == 0:
            msg.ClearField(field.name)
    return msg.SerializeToString()


def _copy_writer(src, dst):
    """The official reader on ``src`` and a project ChunkWriter on ``dst`` holding src's schemas, channels
    (the sample channel with its fixed layout) and metadata; (reader, writer, src channel id -> dst id)."""
    from mrac_telemetry.sinks.mcap_format import ChunkWriter

    reader = make_reader(src)
    summary = reader.get_summary()
    w = ChunkWriter(dst)
    ids = {}
    for cid, channel in sorted(summary.channels.items()):
        schema = summary.schemas[channel.schema_id]
        sid = w.add_schema(schema.name, schema.encoding, schema.data)
        layout = pb.sample_layout(2) if channel.topic == SAMPLE_TOPIC else None
        ids[cid] = w.add_channel(channel.topic, channel.message_encoding, sid, dict(channel.metadata), layout)
    for m in reader.iter_metadata():
        w.add_metadata(m.name, dict(m.metadata))
    return reader, w, ids


def test_samples_beyond_a_chunks_slot_still_read_in_order(seed_recording, tmp_path):
    """A chunk of sample messages shorter than the fixed layout holds more samples than its slot of the
    sample array: they, and the chunks decoded in place after them, read bit-identically."""
    reference = seed_recording.reference.samples
    short = 3000  # more than one chunk's slot (1 MiB / 464 bytes)
    path = tmp_path / "short.mcap"
    with open(seed_recording.mcap, "rb") as src, open(path, "wb") as dst:
        reader, w, ids = _copy_writer(src, dst)
        sizes = []
        for _, channel, msg in reader.iter_messages():
            if channel.topic != SAMPLE_TOPIC:
                w.add_message(ids[channel.id], msg.log_time, msg.data, msg.sequence)
            elif msg.sequence < short:
                data = _short_sample(msg.data)
                sizes.append(len(data) - len(msg.data))
                w.add_message(ids[channel.id], msg.log_time, data, msg.sequence)
        w.flush()  # the short samples' chunk before the fixed-layout ones
        rest = reference[short:]
        steps = rest["step"].astype(np.uint64)
        w.write_fixed(ids[1], rest, steps * np.uint64(round(seed_recording.cfg.dt * 1e9)), steps.astype(np.uint32))
        w.finish()
    assert max(sizes) < 0  # every short sample is shorter than the layout
    run = read_mcap(path)
    assert same_bytes(run.samples, reference)


@pytest.fixture(scope="module", params=[("lz4", 1), ("zstd", -1)], ids=["lz4", "zstd-fast"])
def lz4_recording(request, tmp_path_factory):
    """The seed run recorded with lz4 chunk compression, or zstd at a fast (negative) level (small
    chunks: several of them)."""
    from telemetry.telemetry_support import Recording

    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.telemetry.recorder import record_run

    compression, level = request.param
    cfg = builtin("seed").with_overrides(
        {"telemetry.mcap_compression": compression, "telemetry.mcap_level": level, "telemetry.mcap_chunk_size": 65536}
    )
    scenario = make_scenario("seed", cfg)
    folder = tmp_path_factory.mktemp(compression)
    return Recording(cfg, scenario, simulate(cfg, scenario), record_run(cfg, scenario, folder, rrd=False), folder)


def test_an_lz4_log_reads_bit_identically_with_both_readers(lz4_recording):
    """Chunks compressed with lz4 (or zstd -1): the official reader (crcs validated) and read_mcap read every sample."""
    with open(lz4_recording.mcap, "rb") as f:
        compressions = {c.compression for c in make_reader(f).get_summary().chunk_indexes}
    assert compressions == {lz4_recording.cfg.telemetry.mcap_compression}
    run = read_mcap(lz4_recording.mcap)
    assert run.damage is None
    assert same_bytes(run.samples, lz4_recording.reference.samples)
    assert same_bytes(official_records(lz4_recording.mcap, SAMPLE_TOPIC, run.samples.dtype), run.samples)


def test_a_flipped_byte_in_an_lz4_chunk_is_caught(lz4_recording, tmp_path):
    """A changed byte is caught (lz4 frames carry no checksum: by the chunk's crc32), and only its chunk is lost."""
    data = bytearray(lz4_recording.mcap.read_bytes())
    with open(lz4_recording.mcap, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]
    data[chunk.chunk_start_offset + chunk.chunk_length - 100] ^= 0x01
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    run = read_mcap(path)
    assert run.damage.chunks_lost == 1
    assert f"the chunk at offset {chunk.chunk_start_offset} is damaged" in run.damage.statement
    reference = lz4_recording.reference.samples
    assert 0 < len(run.samples) < len(reference)
    assert same_bytes(run.samples, reference[np.isin(reference["step"], run.samples["step"])])


def _rewritten(seed_recording, path, samples) -> None:
    """The seed recording with its sample messages replaced by ``samples`` (fixed layout, in place decoding)."""
    with open(seed_recording.mcap, "rb") as src, open(path, "wb") as dst:
        reader, w, ids = _copy_writer(src, dst)
        for _, channel, msg in reader.iter_messages():
            if channel.topic != SAMPLE_TOPIC:
                w.add_message(ids[channel.id], msg.log_time, msg.data, msg.sequence)
        times = np.arange(len(samples), dtype=np.uint64) * np.uint64(round(seed_recording.cfg.dt * 1e9))
        w.write_fixed(ids[1], samples, times, np.arange(len(samples), dtype=np.uint32))
        w.finish()


@pytest.mark.parametrize(
    "change, sentence",
    [
        ("swap", "samples are out of file order"),  # a chunk's first, last step and count as if in order
        ("repeat", "samples repeat steps already read"),
        ("drop", "steps between 0 and"),  # across chunks: the next chunk starts one step late
    ],
)
def test_steps_wrong_inside_clean_chunks_are_stated(change, sentence, seed_recording, tmp_path):
    """Steps out of order, repeated or missing inside chunks the compiled walk takes as clean are stated."""
    samples = seed_recording.reference.samples.copy()
    if change == "swap":
        samples["step"][[1000, 1001]] = samples["step"][[1001, 1000]]
    elif change == "repeat":
        samples["step"][1000] = samples["step"][999]
        samples["step"][1001] = samples["step"][1002] - 1  # the chunk still spans as many steps as samples
    else:
        samples = np.delete(samples, 2500)
    path = tmp_path / f"{change}.mcap"
    _rewritten(seed_recording, path, samples)
    run = read_mcap(path)
    check = run.metadata["checks"]["step_continuity"]
    assert check["passed"] is False and sentence in check["detail"]
    assert run.damage is not None and sentence in run.damage.statement


def test_clean_rewritten_chunks_pass_the_step_check(seed_recording, tmp_path):
    """The rewritten log with its samples unchanged passes the step check (the cases above differ only in steps)."""
    path = tmp_path / "same.mcap"
    _rewritten(seed_recording, path, seed_recording.reference.samples)
    run = read_mcap(path)
    assert run.metadata["checks"]["step_continuity"]["passed"] is True
    assert same_bytes(run.samples, seed_recording.reference.samples)


def _bias_sample_log():
    from pathlib import Path

    return Path(__file__).resolve().parents[2] / "sample_logs" / "bias" / "run.mcap"


def test_chunks_indexed_without_samples_get_no_room_in_the_sample_array():
    """A whole read leaves no room in its sample array for a chunk whose index names no sample channel
    (the event chunks), so the samples of the chunks after it decode in place and nothing is copied."""
    import mmap

    from mrac_telemetry.sinks import mcap_reader

    with open(_bias_sample_log(), "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        reader = mcap_reader._Reader(_bias_sample_log(), buf)
        reader.scan()
        decoder = reader._sample_decoder()
        rooms = {head.offset: reader._sample_room(decoder, head) for head in reader.chunks}
        samples_at = {o for o, channels in reader.indexed_channels.items() if decoder.channel_id in channels}
        reader.close()
    assert {o for o, room in rooms.items() if room == 0} == set(rooms) - samples_at != set()
    assert set(rooms) == set(reader.indexed_channels)  # every chunk of this file is indexed


def test_samples_in_a_chunk_its_index_does_not_name_are_still_read(monkeypatch):
    """An index that names no sample channel for chunks that hold samples (a lying writer) costs speed only:
    every sample is read, bit for bit as with a true index."""
    from mrac_telemetry.sinks import mcap_reader

    truth = read_mcap(_bias_sample_log()).samples.tobytes()
    scan = mcap_reader._Reader.scan

    def lying_scan(self):
        scan(self)
        for channels in self.indexed_channels.values():
            channels.clear()

    monkeypatch.setattr(mcap_reader._Reader, "scan", lying_scan)
    assert read_mcap(_bias_sample_log()).samples.tobytes() == truth


def _chunk_index_bodies(path) -> list[bytes]:
    from mcap.opcode import Opcode

    from mrac_telemetry.sinks.mcap_format import iter_records, read_footer

    buf = path.read_bytes()
    start = read_footer(buf).summary_start
    return [buf[o + 9 : o + 9 + n] for op, o, n in iter_records(buf, start) if op == Opcode.CHUNK_INDEX]


def _officially(body: bytes):
    from mcap.opcode import Opcode

    from mrac_telemetry.sinks.mcap_format import parse

    index = parse(Opcode.CHUNK_INDEX, body)
    return index.chunk_start_offset, index.message_index_offsets


@pytest.mark.parametrize(
    "change",
    [
        lambda b: b,
        lambda b: b[:-1],  # cut: the uncompressed size runs short
        lambda b: b[:20],  # cut inside the fixed fields
        lambda b: b[:32] + (len(b) * 3).to_bytes(4, "little") + b[36:],  # offsets' length past the record
        lambda b: b[:32] + (int.from_bytes(b[32:36], "little") - 1).to_bytes(4, "little") + b[36:],  # not whole entries
        lambda b: b + b"trailing",  # bytes after the fields: the official parser ignores them
    ],
    ids=["whole", "cut-end", "cut-head", "long-map", "odd-map", "trailing"],
)
def test_a_chunk_index_reads_as_the_official_parser_reads_it(seed_recording, change):
    """Unpacked in place or not, a ChunkIndex gives the official parser's chunk offset and channels, or its error."""
    from mrac_telemetry.errors import RecordError
    from mrac_telemetry.sinks.mcap_reader import _chunk_index

    bodies = _chunk_index_bodies(seed_recording.mcap)
    assert bodies
    for body in bodies:
        body = change(body)
        try:
            want = _officially(body)
        except RecordError as exc:
            with pytest.raises(RecordError, match=re.escape(str(exc))):
                _chunk_index(body)
        else:
            assert _chunk_index(body) == want
