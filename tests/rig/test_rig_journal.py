"""Issue 16: a stalled rig writer drops samples, never their inputs: the kernel journals a dropped step's
(step, y, r, elapsed), the MCAP carries them on /mrac/inputs, and verify re-derives the gap through them."""

from __future__ import annotations

import attrs
import numpy as np
import pytest
from rig_support import drive

from mrac_telemetry.config import builtin
from mrac_telemetry.errors import ConfigError
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, RESET_KINDS
from mrac_telemetry.step_api import StepController
from mrac_telemetry.telemetry.rig import WriterStall
from replay.engine import verify
from replay.loader import load

STEPS = 8000
STALL_AT = 3300  # the gap opens about a ring later, before the seed's first bias reset (step 4353)
SMALL_RING = {"telemetry.ring_capacity": 1024, "telemetry.block_size": 512}
TINY_JOURNAL = 256


def _record(tmp_path_factory, name: str, rrd: bool = False, **kwargs):
    cfg = builtin("seed").with_overrides(SMALL_RING)
    folder = tmp_path_factory.mktemp(name) / "run"
    with StepController(cfg, record_to=folder, rrd=rrd, stall_writer=WriterStall(1.0, STALL_AT), **kwargs) as ctl:
        drive(ctl, cfg, STEPS, pace=0.0002)
    return folder, ctl.summary


@pytest.fixture(scope="module")
def journalled(tmp_path_factory):
    """(folder, summary): a paced rig whose writer stalls 1 s at step 3300 with a 1024-sample ring."""
    return _record(tmp_path_factory, "journal", rrd=True)


@pytest.fixture(scope="module")
def overflowed(tmp_path_factory):
    """(folder, summary): the same stall with a journal of only 256 inputs."""
    return _record(tmp_path_factory, "overflow", input_journal=TINY_JOURNAL)


@pytest.mark.parametrize("name", ["run.mcap", "run.rrd"])
def test_gap_is_recorded_and_journalled(journalled, name):
    """The stall drops samples in a gap record with its count; the journal holds the inputs of exactly those steps."""
    folder, summary = journalled
    assert summary.samples_dropped > 0, "the stall dropped nothing: the test did not stall the writer"
    log = load(folder / name)
    assert log.gaps == list(summary.gaps) and sum(c for _, c in log.gaps) == summary.samples_dropped
    dropped = np.concatenate([np.arange(first, first + count) for first, count in log.gaps])
    assert np.array_equal(log.journal["step"], dropped)
    assert log.journal_lost == 0 and summary.inputs_journalled == summary.samples_dropped
    assert not np.isin(log.journal["step"], log.samples["step"]).any()


@pytest.mark.parametrize("name", ["run.mcap", "run.rrd"])
def test_journalled_gap_verifies_reproduced(journalled, name):
    """verify re-runs the kernel through the gap on the journalled inputs: REPRODUCED, the re-derivation stated."""
    folder, summary = journalled
    log = load(folder / name)
    report = verify(log)
    assert report.status == "reproduced", report.text()
    assert report.steps_checked == STEPS
    spans = "; ".join(f"gap at step {first}, length {count}" for first, count in summary.gaps)
    statement = (
        f"{summary.samples_dropped} samples were not recorded ({spans}); their inputs were journalled and the "
        "replay re-derived them; every recorded sample and every event reproduced"
    )
    assert statement in report.notes, report.text()


def test_events_inside_the_gap_are_checked(journalled):
    """A reset the loop decided inside the gap is in the log and in the replay through the gap."""
    folder, summary = journalled
    log = load(folder)

    def in_gap(step) -> bool:
        return any(first <= step < first + count for first, count in summary.gaps)

    inside = [int(e["step"]) for e in log.events if e["kind"] in RESET_KINDS and in_gap(e["step"])]
    assert inside, f"no reset inside the gaps {summary.gaps}: the test does not cover events in a gap"
    assert inside == [s for s in verify(log).reset_steps if in_gap(s)]


def test_tampered_journal_is_not_reproduced(journalled):
    """One journalled y changed makes the replay through the gap diverge from the samples recorded after it."""
    log = load(journalled[0])
    journal = log.journal.copy()
    journal["y"][len(journal) // 2] += 0.5
    report = verify(attrs.evolve(log, journal=journal))
    assert report.status == "diverged", report.text()
    assert report.first_divergence is not None or report.event_mismatch is not None


def _move_y(inputs):
    inputs["y"][len(inputs) // 2] += 0.5
    return inputs


def _recorded_step(inputs):
    inputs["step"][len(inputs) // 2] = inputs["step"][0] - 1  # a step whose sample is in the log
    return inputs


def _drop_entry(inputs):
    return np.delete(inputs, len(inputs) // 2)


def _duplicate_entry(inputs):
    return np.insert(inputs, len(inputs) // 2, inputs[len(inputs) // 2])


def _beyond_the_run(inputs):
    inputs["step"][-1] = 10**12
    return inputs


def _extra_entry(inputs):
    extra = inputs[:1].copy()
    extra["step"] = inputs["step"][-1] + 1  # a step after the gap, whose sample is in the log
    return np.concatenate([inputs, extra])


def _rewrite(src, dst, tamper) -> None:
    """Copy an MCAP with the official mcap writer; ``tamper`` (if any) rewrites the first journal block."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from mrac_telemetry.sinks import protobuf as pb

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        writer = Writer(g)
        writer.start(profile="", library="tamper")
        summary = reader.get_summary()
        schemas = {s.id: writer.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        channels = {
            c.id: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
            for c in summary.channels.values()
        }
        tampered = False
        for _, channel, message in reader.iter_messages(log_time_order=False):
            data = message.data
            if tamper and not tampered and channel.topic == "/mrac/inputs":
                inputs, lost = pb.decode_input_block(data)
                data, tampered = pb.encode_input_block(np.ascontiguousarray(tamper(inputs.copy())), lost), True
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        for metadata in reader.iter_metadata():
            writer.add_metadata(metadata.name, metadata.metadata)
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
    assert tampered or not tamper


@pytest.mark.parametrize(("tamper", "status"), [(None, "reproduced"), (_move_y, "diverged")])
def test_journal_rewritten_by_the_mcap_writer(journalled, tmp_path, tamper, status):
    """The log copied by the official mcap writer verifies REPRODUCED; with one journalled y changed, NOT REPRODUCED."""
    _rewrite(journalled[0] / "run.mcap", tmp_path / "run.mcap", tamper)
    log = load(tmp_path / "run.mcap")
    assert log.damage is None and log.journal is not None
    report = verify(log)
    assert report.status == status, report.text()


@pytest.mark.parametrize("tamper", [_recorded_step, _drop_entry, _duplicate_entry, _extra_entry, _beyond_the_run])
def test_forged_journal_never_verifies_reproduced(journalled, tmp_path, tamper):
    """A journal that does not hold exactly the gaps' steps once each is refused or not REPRODUCED.

    (The readers put the entries in step order, as the timelines do; a reordering keeps each step's inputs.)
    """
    from mrac_telemetry.errors import MracTelemetryError

    _rewrite(journalled[0] / "run.mcap", tmp_path / "run.mcap", tamper)
    try:
        log = load(tmp_path / "run.mcap")
    except MracTelemetryError:
        return  # refused with a clear error
    report = verify(log)
    assert report.status != "reproduced", report.text()


def test_journal_overflow_is_counted_and_incomplete(overflowed):
    """A journal too small for the gap loses inputs (counted in the log); verify stops at the gap, saying why."""
    folder, summary = overflowed
    assert summary.samples_dropped > TINY_JOURNAL
    log = load(folder)
    assert summary.inputs_lost == log.journal_lost == summary.samples_dropped - len(log.journal) > 0
    assert log.metadata["summary"]["rig"]["inputs_lost"] == summary.inputs_lost
    report = verify(log)
    assert report.status == "incomplete", report.text()
    assert report.steps_checked == summary.gaps[0][0]
    assert any(
        f"the rig's input journal was full: {summary.inputs_lost} inputs lost" in n and "cannot be re-derived" in n
        for n in report.notes
    ), report.text()


def test_stall_loses_no_event(journalled):
    """No event is lost by the stall: the gap record and the loop's decisions are all there."""
    folder, summary = journalled
    log = load(folder)
    assert summary.events_lost == 0
    assert int((log.events["kind"] == EV_TELEMETRY_GAP).sum()) == len(summary.gaps)


def test_a_rig_that_dropped_nothing_writes_no_journal(rig_run):
    """A kept sample journals nothing: a rig log without a gap has no /mrac/inputs (nor mrac/inputs)."""
    folder, summary, _ = rig_run
    assert summary.samples_dropped == 0 and summary.inputs_journalled == 0
    for name in ("run.mcap", "run.rrd"):
        assert load(folder / name).journal is None


@pytest.mark.parametrize("bad", [0, 3, 1000, -4, 2.0, True])
def test_journal_capacity_must_be_a_power_of_two(bad, tmp_path):
    """input_journal is refused unless a power of two, the value named."""
    with pytest.raises(ConfigError, match="input_journal must be a power of two"):
        StepController(builtin("seed"), record_to=tmp_path / "run", input_journal=bad)


def test_streaming_verify_bridges_a_journalled_gap(journalled):
    """verify --stream on a journalled rig log is judged by the whole-log verify: REPRODUCED, not a prefix."""
    from replay.streaming import verify_mcap_streaming

    report = verify_mcap_streaming(journalled[0] / "run.mcap")
    assert report.status == "reproduced" and report.steps_checked == STEPS, report.text()
