"""The streamed verify reads the recorder's chunks as fixed-stride views: it decides as it does on decoded records."""

from __future__ import annotations

import numpy as np
import pytest
from support import ROOT

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.sinks import mcap_reader
from mrac_telemetry.sinks.mcap_blocks import McapBlocks, open_mcap_blocks
from mrac_telemetry.sinks.mcap_views import WireViews, views_of
from replay import streaming, streaming_plant
from replay.engine import verify
from replay.loader import load
from replay.streaming import verify_mcap_streaming
from replay.streaming_plant import PlantCarry

LOG = ROOT / "sample_logs" / "bias" / "run.mcap"
STEP = 3000  # a sample inside the log's second chunk


def _fed(monkeypatch) -> list[bool]:
    """Whether each block the verifier is fed is a view, as the pass goes."""
    seen: list[bool] = []
    feed = streaming._BlockVerifier.feed

    def spy(self, block, in_sequence=False):
        seen.append(views_of(block) is not None)
        return feed(self, block, in_sequence)

    monkeypatch.setattr(streaming._BlockVerifier, "feed", spy)
    return seen


def test_the_recorders_chunks_are_verified_as_views(monkeypatch):
    """Every sample chunk of a recorded log reaches the verifier as a view, and the log is REPRODUCED."""
    seen = _fed(monkeypatch)
    report = verify_mcap_streaming(LOG).to_dict()
    assert report["status"] == "reproduced" and seen and all(seen)


def test_chunks_that_are_not_viewed_fall_back_in_the_same_pass(monkeypatch):
    """Chunks left to the decoder (here every other one) and views in one pass: the whole-log verify's report."""
    view = WireViews.view

    def every_other(self, raw):
        viewed = view(self, raw)
        return viewed if viewed is None or viewed[1][0] // 2259 % 2 == 0 else None

    monkeypatch.setattr(WireViews, "view", every_other)
    seen = _fed(monkeypatch)
    assert verify_mcap_streaming(LOG).to_dict() == verify(load(LOG)).to_dict()
    assert True in seen and False in seen


def _decoder():
    """The log's compiled chunk walk (its sample layout and channel)."""
    source = open_mcap_blocks(LOG)
    try:
        return source._reader._sample_decoder()
    finally:
        source.close()


def _wire_offset(field: str) -> int:
    """Where the field's first value byte lies in a sample Message record."""
    decoder = _decoder()
    start = decoder.record.dtype.fields[field][1]
    for pieces in decoder.record._pieces:
        for record, wire in pieces.tolist():
            if record == start:
                return wire
    raise KeyError(field)


def _tampering(monkeypatch, field: str | None, offset: int) -> None:
    """Every decompressed chunk that holds step STEP has one bit of that sample's message flipped (past the
    chunk's checks, as a writer's bug would put it there): ``offset`` into the message, or the field's first byte."""
    decoder = _decoder()
    size, channel = decoder.record.size, decoder.channel_id
    at = _wire_offset(field) if field else offset

    def tamper(raw):
        if raw is None or len(raw) < 40 or raw[0] != 5 or int(raw[9]) != channel:
            return raw
        first = int(np.frombuffer(bytes(raw[32:40]), "<i8")[0])
        if first <= STEP < first + len(raw) // size:
            raw[(STEP - first) * size + at] ^= 0x01
        return raw

    into, scratch = mcap_reader.decompressed_into, mcap_reader.decompressed_into_scratch
    monkeypatch.setattr(mcap_reader, "decompressed_into", lambda *a: tamper(into(*a)))
    monkeypatch.setattr(mcap_reader, "decompressed_into_scratch", lambda *a: tamper(scratch(*a)))


def _outcome():
    try:
        return verify_mcap_streaming(LOG).to_dict()
    except LogFormatError as exc:
        return f"{type(exc).__name__}: {exc}"


TAMPERED = {
    "a field tag": (None, 31),
    "the record length": (None, 2),
    "the step": ("step", 0),
    "J (compared, replayed)": ("J", 0),
    "mode (an enum, not in the view)": ("mode", 0),
    "theta (a vector)": ("theta", 0),
    "x (a plant field)": ("x", 0),
    "delay (a plant input)": ("delay", 0),
}


@pytest.mark.parametrize("field, offset", TAMPERED.values(), ids=TAMPERED.keys())
def test_a_tampered_message_is_judged_as_without_views(monkeypatch, field, offset):
    """Whatever byte of a message differs from what was written, the verify says what it said without views
    (a broken constant: the decoder's statement; a changed value: the same divergence, or the same gap)."""
    _tampering(monkeypatch, field, offset)
    with_views = _outcome()
    blocks = McapBlocks.blocks
    monkeypatch.setattr(McapBlocks, "blocks", lambda self, views=False: blocks(self, False))
    without = _outcome()
    assert with_views == without
    assert isinstance(with_views, str) or with_views["status"] != "reproduced"


def test_a_callers_own_frozen_objects_stay_frozen():
    """The streamed pass's collector freeze does not thaw objects the calling process froze itself."""
    import gc

    from replay.streaming import _older_objects_frozen

    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        with _older_objects_frozen():
            pass
        assert gc.get_freeze_count() == frozen
    finally:
        gc.unfreeze()
    with _older_objects_frozen():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


def _closed_loops(monkeypatch) -> list[PlantCarry]:
    """Every closed-loop carry the pass makes, as it goes."""
    made: list[PlantCarry] = []
    init = PlantCarry.__init__

    def spy(self, *args):
        made.append(self)
        init(self, *args)

    monkeypatch.setattr(streaming_plant.PlantCarry, "__init__", spy)
    return made


def test_an_intact_log_is_decided_without_the_closed_loop(monkeypatch):
    """An intact simulated log verifies REPRODUCED, as the whole verify says, with no closed loop run."""
    made = _closed_loops(monkeypatch)
    report = verify_mcap_streaming(LOG).to_dict()
    assert report == verify(load(LOG)).to_dict()
    assert report["status"] == "reproduced" and not made


@pytest.mark.parametrize("field", ["y", "u_act", "x", "x_actuator", "x_sensor", "J"])
def test_a_tampered_field_is_judged_by_the_closed_loop(monkeypatch, field):
    """One flipped bit in a plant or controller field: the closed loop runs, and the report is the whole verify's."""
    _tampering(monkeypatch, field, 0)
    made = _closed_loops(monkeypatch)
    streamed = verify_mcap_streaming(LOG).to_dict()
    assert streamed["status"] != "reproduced" and made
    assert streamed == verify(load(LOG)).to_dict()
