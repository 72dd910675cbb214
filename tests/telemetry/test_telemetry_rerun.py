"""The Rerun recording: RrdReader reads back the same values, `rerun rrd verify` passes, MCAP converts."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader
from support import ROOT
from telemetry.telemetry_support import rrd_chunks, rrd_verify, same_bytes

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.rerun_convert import write_rrd
from mrac_telemetry.sinks.rerun_layout import TIMELINE, plot_component, plot_entities
from mrac_telemetry.sinks.rerun_reader import read_rrd
from mrac_telemetry.telemetry.events import cut_windows


@pytest.mark.parametrize("which", ["seed_recording", "fault_recording"])
def test_rrd_samples_and_events_are_bit_identical(which, request):
    """read_rrd (rerun.chunk.RrdReader) returns exactly the loop's samples and events."""
    rec = request.getfixturevalue(which)
    run = read_rrd(rec.rrd)
    assert same_bytes(run.samples, rec.reference.samples)
    assert same_bytes(run.events, rec.reference.events)


def test_rrd_windows_and_run_description(fault_recording):
    """Windows, config, scenario labels and the simulated flag come back from the .rrd."""
    rec = fault_recording
    run = read_rrd(rec.rrd)
    for (pre, post, partial), window in zip(
        run.windows, cut_windows(rec.reference.samples, rec.reference.events, rec.cfg), strict=True
    ):
        assert same_bytes(pre, window.pre) and same_bytes(post, window.post) and partial == window.partial
    assert run.config == rec.cfg
    assert run.scenario["labels"] == [label.to_dict() for label in rec.scenario.labels]
    assert run.simulated


@pytest.mark.parametrize("which", ["seed_recording", "fault_recording"])
def test_rerun_verifies_the_recording(which, request):
    """`rerun rrd verify` accepts every recording the loop writes."""
    result = rrd_verify(request.getfixturevalue(which).rrd)
    assert result.returncode == 0, result.stderr


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_recording_embeds_its_blueprint(seed_recording):
    """The .rrd carries the layout, so the viewer opens with the panels."""
    reader = RrdReader(str(seed_recording.rrd))
    assert [b.application_id for b in reader.blueprints()] == ["mrac_telemetry"]


def test_sample_chunks_hold_the_plotted_signals(seed_recording):
    """The score panel's J series (a component of mrac/samples) is the J of every sample, against the exact
    integer-ns time of the one timeline."""
    chunks = rrd_chunks(seed_recording.rrd)
    batches = [c.to_record_batch() for c in chunks if c.entity_path == "/mrac/samples" and not c.is_static]
    table = pa.Table.from_batches(batches).sort_by("t")
    samples = seed_recording.reference.samples
    score = table.column(plot_component("plots/score/J")).combine_chunks()
    assert score.type.value_type == pa.float64() and np.array_equal(score.values.to_numpy(), samples["J"])
    assert np.array_equal(table.column("t").cast(pa.int64()).to_numpy(), samples["step"] * 10_000_000)


def test_every_chunk_has_the_one_timeline(seed_recording):
    """Every temporal chunk is on timeline t alone (no step timeline: the step is t / dt_ns and a record field)."""
    timelines = {
        field.name
        for chunk in rrd_chunks(seed_recording.rrd)
        if not chunk.is_static
        for field in chunk.to_record_batch().schema
        if (field.metadata or {}).get(b"rerun:kind") == b"index"
    }
    assert timelines == {TIMELINE}


def test_converted_mcap_is_the_same_recording(fault_recording, tmp_path):
    """convert(run.mcap) gives a recording that reads back like the one written live, and verifies."""
    path = write_rrd(read_mcap(fault_recording.mcap), tmp_path / "converted.rrd")
    live, converted = read_rrd(fault_recording.rrd), read_rrd(path)
    assert same_bytes(converted.samples, live.samples) and same_bytes(converted.events, live.events)
    assert converted.config == live.config and converted.scenario == live.scenario
    assert rrd_verify(path).returncode == 0


def test_rrd_without_run_property_is_rejected(tmp_path):
    """A recording not written by mrac-telemetry is named as such."""
    import rerun as rr

    path = tmp_path / "other.rrd"
    rec = rr.RecordingStream("other")
    rec.save(str(path))
    rec.log("x", rr.TextLog("hello"))
    rec.flush()
    rec.disconnect()
    with pytest.raises(LogFormatError) as err:
        read_rrd(path)
    assert str(err.value) == f"{path}: no mrac recording property: not a recording written by mrac-telemetry"


def test_non_rrd_file_is_rejected(tmp_path):
    """Bytes that are not an .rrd raise LogFormatError naming the file."""
    path = tmp_path / "junk.rrd"
    path.write_bytes(b"not an rrd at all" * 10)
    with pytest.raises(LogFormatError, match=rf"^{path}: not a readable \.rrd file: "):
        read_rrd(path)


def test_a_cut_rrd_that_fails_to_decode_names_the_users_file(tmp_path):
    """A cut .rrd is read through a temporary copy of its complete messages: a decode error names the file given."""
    data = (Path(__file__).resolve().parents[2] / "sample_logs" / "bias" / "run.rrd").read_bytes()[:-7]
    kind, length = struct.unpack_from("<QQ", data, 12)
    assert kind == 1, "the recording does not start with its store info"
    # valid protobuf framing (the screen passes it) that is not a SetStoreInfo: its row id as a varint
    body = b"\x08\x01"
    path = tmp_path / "cut.rrd"
    path.write_bytes(data[:12] + struct.pack("<QQ", 1, len(body)) + body + data[28 + length :])
    with pytest.raises(LogFormatError) as err:
        read_rrd(path)
    message = str(err.value)
    assert "mrac-rrd-prefix" not in message and f"Failed to read RRD file at {path}" in message, message


def test_sample_archive_is_one_struct_column(seed_recording):
    """mrac/samples holds the unplotted fields as one `record` column (a struct per row), not a column per field,
    beside one column per plot."""
    batches = [c.to_record_batch() for c in rrd_chunks(seed_recording.rrd) if c.entity_path == "/mrac/samples"]
    components = {
        field.name
        for batch in batches
        for field in batch.schema
        if (field.metadata or {}).get(b"rerun:kind") != b"index" and field.name != "rerun.controls.RowId"
    }
    assert components == {"record"} | {plot_component(entity) for entity in plot_entities(2, True)}
    assert batches[0].column("record").type.value_type.get_field_index("e") >= 0


@pytest.mark.parametrize(
    "drop, phi_width, message",
    [
        ("e", 2, "has no field 'e' in its 'record' column"),
        (None, 3, "field 'phi': expected 2 value"),
    ],
)
def test_struct_archive_with_a_wrong_field_is_refused(drop, phi_width, message):
    """A `record` column missing a field, or with a vector field of another width, raises naming the field."""
    from mrac_telemetry.sinks.rerun_reader import _records

    dtype = np.dtype([("step", "<i8"), ("e", "<f8"), ("phi", "<f8", (2,))])
    record = {
        "step": pa.array([1], pa.int64()),
        "e": pa.array([0.5]),
        "phi": pa.FixedSizeListArray.from_arrays(pa.array([1.0] * phi_width), phi_width),
    }
    record.pop(drop, None)
    struct = pa.StructArray.from_arrays(list(record.values()), names=list(record))
    table = pa.table({"record": pa.ListArray.from_arrays(pa.array([0, 1], pa.int32()), struct)})
    with pytest.raises(LogFormatError, match=message):
        _records(table, dtype, Path("x.rrd"), "mrac/samples")


def test_stderr_redirections_do_not_interleave():
    """A second sink opening while a first is inside its stderr redirection waits, and fd 2 is the original after."""
    import os
    import threading

    from mrac_telemetry.sinks.rerun_sink import _sdk_footer_warning_dropped

    original = os.fstat(2).st_ino
    inside, release, second_in = threading.Event(), threading.Event(), threading.Event()

    def first():
        with _sdk_footer_warning_dropped():
            inside.set()
            release.wait(10)

    def second():
        inside.wait(10)
        with _sdk_footer_warning_dropped():
            second_in.set()

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    inside.wait(10)
    entered_early = second_in.wait(0.3)
    release.set()
    for t in threads:
        t.join(10)
    assert not entered_early and second_in.is_set()
    assert os.fstat(2).st_ino == original


def test_sink_opens_without_a_stderr_descriptor(tmp_path):
    """With file descriptor 2 closed (a daemon), the redirection around the SDK's save runs the block as is."""
    import subprocess
    import sys

    code = (  # closed after the imports: an import opening a file would take the lowest free descriptor, 2
        "import os\n"
        "from mrac_telemetry.sinks.rerun_sink import _sdk_footer_warning_dropped\n"
        "os.close(2)\n"
        "with _sdk_footer_warning_dropped():\n"
        "    print('ran')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ran"


@pytest.mark.parametrize(
    "e_values, message",
    [
        (pa.array([None], pa.float64()), "field 'e': expected double values, found 1 null"),
        (pa.array([1], pa.int64()), "field 'e': expected double values, found type int64"),
    ],
)
def test_archive_values_of_another_type_or_null_are_refused(e_values, message):
    """A null, or a value of another type than the field's, in an archive is refused naming the field."""
    from mrac_telemetry.sinks.rerun_reader import _records

    dtype = np.dtype([("step", "<i8"), ("e", "<f8")])
    struct = pa.StructArray.from_arrays([pa.array([1], pa.int64()), e_values], names=["step", "e"])
    table = pa.table({"record": pa.ListArray.from_arrays(pa.array([0, 1], pa.int32()), struct)})
    with pytest.raises(LogFormatError, match=message):
        _records(table, dtype, Path("x.rrd"), "mrac/samples")


def _sample_tables(rrd):
    """The temporal tables of ``rrd`` as read_rrd sees them (each with its index:step), and its sample dtype."""
    from mrac_telemetry.record_layout import sample_dtype
    from mrac_telemetry.sinks.rerun_reader import _tables, _with_steps

    tables = _tables(rrd, [])[1]
    return _with_steps(tables, 10_000_000, rrd), sample_dtype(2)


@pytest.mark.parametrize(
    "column, message",
    [
        (None, "entity mrac/samples has no column 'plots:score'"),
        (pa.array([[0.5, 0.5]], pa.list_(pa.float64())), "column 'plots:score': expected 1 scalars per row"),
        (pa.array([[0.5]], pa.list_(pa.float32())), "column 'plots:score': expected float64 scalars, found"),
        (pa.array([[None]], pa.list_(pa.float64())), "column 'plots:score': expected float64 scalars, found 1 null"),
    ],
)
def test_plot_series_of_another_shape_or_type_are_refused(seed_recording, column, message):
    """A plot's component of mrac/samples that is missing, of another width or type, or null, raises naming it."""
    from mrac_telemetry.sinks.rerun_reader import _samples

    tables, dtype = _sample_tables(seed_recording.rrd)
    table = tables["/mrac/samples"].slice(0, 1)
    at = table.column_names.index(plot_component("plots/score/J"))
    name = table.field(at).name
    tables["/mrac/samples"] = table.remove_column(at) if column is None else table.set_column(at, name, column)
    with pytest.raises(LogFormatError, match=message):
        _samples(tables, dtype, True, seed_recording.rrd, [])


def test_a_time_between_steps_is_refused():
    """On a recording with the t timeline alone, a time that is not a whole number of steps raises naming it."""
    from mrac_telemetry.sinks.rerun_reader import _with_steps

    table = pa.table({"index:t": pa.array([0, 10, 25], pa.duration("ns"))})
    with pytest.raises(LogFormatError, match="entity /mrac/samples row 2: time 25 ns on timeline t is not a whole"):
        _with_steps({"/mrac/samples": table}, 10, Path("x.rrd"))
    assert _with_steps({"/e": table.slice(0, 2)}, 10, Path("x.rrd"))["/e"].column("index:step").to_pylist() == [0, 1]


def test_recording_of_the_previous_layout_reads_as_a_new_one(tmp_path, monkeypatch):
    """A recording with plot entities and the step timeline (tests/golden/rrd_layout_2) reads back the very
    samples and events that the same run recorded now (one chunk per block, t alone) reads back."""
    from mrac_telemetry.cli import main

    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    args = ["run", "--scenario", "bias", "--config", "recommended", "--duration", "4", "--no-mcap"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    then = read_rrd(ROOT / "tests" / "golden" / "rrd_layout_2" / "bias_4s.rrd")
    now = read_rrd(tmp_path / "run.rrd")
    assert then.damage is None and now.damage is None and len(then.samples) == 400
    assert same_bytes(then.samples, now.samples) and same_bytes(then.events, now.events)


@pytest.mark.parametrize(
    ("steps", "copied"), [([0, 1, 1, 2], False), ([2, 0, 1, 3], True)], ids=["in-order", "shuffled"]
)
def test_rows_come_back_in_step_order_and_are_copied_only_when_out_of_order(steps, copied):
    """The reader's step sort returns the table itself when its rows are in step order, a sorted copy otherwise."""
    from mrac_telemetry.sinks.rerun_reader import _sorted

    table = pa.table({"index:step": pa.array(steps, pa.int64()), "v": pa.array(range(len(steps)), pa.int64())})
    out = _sorted(table)
    assert out.column("index:step").to_pylist() == sorted(steps)
    assert (out is not table) == copied
    assert out.column("v").to_pylist() == [v for _, v in sorted(zip(steps, range(len(steps))))]
