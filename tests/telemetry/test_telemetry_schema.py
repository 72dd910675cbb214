"""Sample schema 2 in the MCAP log: enums Foxglove names, no sentinels, events sized to p; schema 1 still reads."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from telemetry.telemetry_support import same_bytes

from mrac_telemetry.cli import main
from mrac_telemetry.config import builtin
from mrac_telemetry.errors import LogFormatError, WireFormatError
from mrac_telemetry.kernel.layout import COUNT_CAP, sample_count
from mrac_telemetry.loop import simulate
from mrac_telemetry.record_layout import EV_DWELL_BLOCKED, MAX_P, MODE_NAMES, RESET_KINDS, sample_dtype
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.mcap_sink import EVENT_TOPIC, SAMPLE_TOPIC
from mrac_telemetry.sinks.rerun_reader import read_rrd

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / "sample_logs"
V1_LOG = ROOT / "tests" / "golden" / "v1" / "bias_36s.mcap"
V1_RRD = V1_LOG.with_suffix(".rrd")


def first_messages(path: Path, topic: str, n: int = 1) -> list:
    """The first ``n`` messages of ``topic``, decoded with the log's own schema."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        out = []
        for schema, _, message in reader.iter_messages(topics=[topic]):
            out.append(pb.message_class(schema.name, schema.data).FromString(message.data))
            if len(out) == n:
                break
    return out


@pytest.fixture(scope="module")
def v1_reference():
    """What today's kernel computes for the schema-1 fixture's run (bias, recommended, 36 s)."""
    cfg = builtin("recommended")
    return simulate(cfg, make_scenario("bias", cfg, None, "36"))


# ----------------------------------------------------------------------------- mode as an enum


def test_every_mode_code_fits_one_varint_byte():
    """Every supervisor mode is 0..127, so the enum keeps mrac.Sample's fixed layout."""
    assert all(0 <= code <= pb.ONE_BYTE_VARINT for code in MODE_NAMES)


def test_mode_enum_names_are_the_mode_names():
    """mrac.Mode's values are the supervisor's modes, by name and number."""
    assert pb.enum_values(pb.MODE_ENUM) == {name: code for code, name in MODE_NAMES.items()}


@pytest.mark.parametrize("name", ["seed", "bias", "saturation"])
def test_sample_log_schema_sends_mode_as_the_mode_enum(name):
    """The mrac.Sample schema in each sample log types mode as mrac.Mode (names in Foxglove)."""
    (msg,) = first_messages(LOGS / name / "run.mcap", SAMPLE_TOPIC)
    field = msg.DESCRIPTOR.fields_by_name["mode"]
    assert field.enum_type.full_name == "mrac.Mode"
    assert field.enum_type.values_by_number[msg.mode].name == "NORMAL"


@pytest.mark.parametrize("mode", [128, 255, -1, 1 << 24])
def test_encoder_refuses_a_mode_beyond_one_varint_byte(mode):
    """A record whose mode would need a longer varint is refused, naming field, step and value."""
    records = np.zeros(2, sample_dtype(2))
    records["step"] = [5, 6]
    records["mode"][1] = mode
    with pytest.raises(WireFormatError, match=f"field mode at step 6 holds {mode}: an enum field"):
        pb.sample_layout(2).encode(records)


def test_decoder_rejects_a_mode_byte_with_the_continuation_bit():
    """A row of the right length whose mode byte has bit 7 set is reported as not this layout."""
    layout = pb.sample_layout(2)
    rows = layout.encode(np.zeros(3, sample_dtype(2)))
    rows[2, layout.varints[0, 2]] = 0x80
    assert layout.decode(rows)[1] == 2


# ----------------------------------------------------------------------------- events


def test_event_vectors_carry_p_values():
    """θ and P of each mrac.Event in a sample log have p = 2 values, not MAX_P."""
    msgs = first_messages(LOGS / "bias" / "run.mcap", EVENT_TOPIC, 5)
    assert {(len(m.theta_before), len(m.theta_after), len(m.cov_before), len(m.cov_after)) for m in msgs} == {
        (2, 2, 2, 2)
    }


def test_reader_restores_the_event_padding():
    """read_mcap returns θ/P zero-padded to MAX_P, as the kernel's event record holds them."""
    events = read_mcap(LOGS / "bias" / "run.mcap").events
    assert events["theta_before"].shape == (5, MAX_P) and not events["theta_before"][:, 2:].any()


def test_event_dwell_is_unset_before_the_first_reset():
    """The seed's first reset had no earlier one: its mrac.Event leaves dwell (and dwell_s) unset."""
    (msg,) = first_messages(LOGS / "seed" / "run.mcap", EVENT_TOPIC)
    assert not msg.HasField("dwell") and not msg.HasField("dwell_s")


def test_reader_restores_the_unset_dwell_as_count_cap():
    """An unset event dwell reads back as the kernel's COUNT_CAP (no earlier reset)."""
    events = read_mcap(LOGS / "seed" / "run.mcap").events
    assert events["dwell"].tolist() == [COUNT_CAP, 1510]


def test_event_reasons_are_named_enum_values():
    """mrac.Event.reasons names each bit of the reason mask (the mask itself stays an integer)."""
    (msg,) = first_messages(LOGS / "seed" / "run.mcap", EVENT_TOPIC)
    enum = msg.DESCRIPTOR.fields_by_name["reasons"].enum_type
    assert [enum.values_by_number[v].name for v in msg.reasons] == ["REASON_SCORE", "REASON_TERM_ERROR"]
    assert msg.reason == sum(msg.reasons)


def test_event_kind_strategy_and_modes_are_enums():
    """kind, strategy and the modes of mrac.Event decode to names."""
    (msg,) = first_messages(LOGS / "bias" / "run.mcap", EVENT_TOPIC)
    fields = msg.DESCRIPTOR.fields_by_name
    names = [fields[f].enum_type.values_by_number[getattr(msg, f)].name for f in ("kind", "strategy", "mode_after")]
    assert names == ["SOFT_RESET", "STRATEGY_SOFT", "HOLD"]


def _event_message(p_field: int, values: int):
    record = np.zeros(1, pb.EVENT_DTYPE)
    msg = pb.event_to_message(record[0], p=2)
    msg.p = p_field
    del msg.theta_before[:]
    msg.theta_before.extend([0.0] * values)
    return msg


@pytest.mark.parametrize(
    "p_field, values, given_p, needle",
    [
        (2, 3, None, "field theta_before has 3 values, expected 2"),
        (0, 0, None, "mrac.Event field p is 0, expected 1..8"),
        (9, 9, None, "mrac.Event field p is 9, expected 1..8"),
        (3, 3, 2, "mrac.Event field p is 3, the log's parameter dimension is 2"),
    ],
)
def test_bad_event_vectors_are_refused(p_field, values, given_p, needle):
    """An mrac.Event whose vectors do not match its p (or the log's) is refused with the reason."""
    with pytest.raises(WireFormatError, match=needle):
        pb.message_to_event(_event_message(p_field, values), p=given_p)


# ----------------------------------------------------------------------------- no sentinel in the samples


@pytest.mark.parametrize("name", ["seed", "bias", "saturation"])
def test_sample_dwell_stays_within_the_dwell_time(name):
    """The samples' dwell is the dwell steps still blocking a reset: 0..N_d, never a sentinel."""
    run = read_mcap(LOGS / name / "run.mcap")
    n_d = sample_count(run.config.supervisor.dwell_time, run.config.dt)
    assert run.samples["dwell"].min() == 0 and run.samples["dwell"].max() == n_d


def test_sample_dwell_is_positive_where_a_reset_was_deferred():
    """At every dwell_blocked decision of the bias log the sample's dwell says steps remain."""
    run = read_mcap(LOGS / "bias" / "run.mcap")
    blocked = run.events["step"][run.events["kind"] == EV_DWELL_BLOCKED]
    assert len(blocked) > 0 and (run.samples["dwell"][blocked] > 0).all()


def test_sample_dwell_is_zero_before_the_first_reset():
    """Without an earlier reset nothing blocks one: dwell is 0 up to the first reset."""
    run = read_mcap(LOGS / "seed" / "run.mcap")
    first = int(run.events["step"][np.isin(run.events["kind"], list(RESET_KINDS))][0])
    assert not run.samples["dwell"][:first].any() and run.samples["dwell"][first] > 0


# ----------------------------------------------------------------------------- schema 1 logs


def test_schema_1_log_reads_as_todays_kernel_computes(v1_reference):
    """The schema-1 fixture reads intact, its samples (dwell converted) and events bit-identical to today's run."""
    run = read_mcap(V1_LOG)
    assert run.damage is None and run.metadata["sample_schema_version"] == 1
    assert same_bytes(run.samples, v1_reference.samples) and same_bytes(run.events, v1_reference.events)


def test_schema_1_recording_reads_as_todays_kernel_computes(v1_reference):
    """The schema-1 .rrd fixture reads intact, its samples (dwell converted) and events bit-identical to today's run."""
    run = read_rrd(V1_RRD)
    assert run.damage is None and run.metadata["sample_schema_version"] == 1
    assert same_bytes(run.samples, v1_reference.samples) and same_bytes(run.events, v1_reference.events)


def test_schema_1_log_streams_as_it_reads(v1_reference):
    """The block reader converts schema-1 samples the same way."""
    blocks = open_mcap_blocks(V1_LOG)
    try:
        samples = np.concatenate(list(blocks.blocks()))
    finally:
        blocks.close()
    assert same_bytes(samples, v1_reference.samples)


def test_schema_1_log_replays_reproduced(capsys):
    """`replay verify` on the schema-1 fixture reproduces every recorded decision."""
    assert main(["replay", "verify", str(V1_LOG)]) == 0
    assert "REPRODUCED" in capsys.readouterr().out


def _with_schema_version(source: Path, target: Path, version: str) -> None:
    """A copy of ``source`` (official writer) whose channels say sample schema ``version``."""
    out = io.BytesIO()
    w = Writer(out)
    w.start()
    with open(source, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        ids = {}
        for schema in summary.schemas.values():
            ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
        channels = {}
        for channel in summary.channels.values():
            meta = dict(channel.metadata)
            if "sample_schema_version" in meta:
                meta["sample_schema_version"] = version
            channels[channel.id] = w.register_channel(
                channel.topic, channel.message_encoding, ids[channel.schema_id], meta
            )
        for _, channel, msg in reader.iter_messages():
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
    w.finish()
    target.write_bytes(out.getvalue())


@pytest.mark.parametrize("version", ["3", "0"])
def test_unknown_schema_version_is_refused_by_name(version, tmp_path):
    """A log of a schema version this reader does not know is refused, naming the version."""
    path = tmp_path / "other.mcap"
    _with_schema_version(LOGS / "seed" / "run.mcap", path, version)
    with pytest.raises(LogFormatError, match=f"sample schema version {version} is not one this mrac-telemetry reads"):
        read_mcap(path)


# ----------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("name", ["seed", "bias", "saturation"])
def test_statistics_count_every_channel(name):
    """Statistics.channel_message_counts (what `mcap info` and Foxglove show) counts each channel's messages."""
    with open(LOGS / name / "run.mcap", "rb") as f:
        reader = make_reader(f)
        stated = reader.get_summary().statistics.channel_message_counts
        counted: dict[int, int] = {}
        for _, channel, _ in reader.iter_messages():
            counted[channel.id] = counted.get(channel.id, 0) + 1
        channels = set(reader.get_summary().channels)
    assert stated == counted and set(stated) == channels
