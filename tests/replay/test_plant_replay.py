"""The streamed verify's plant check: the plant alone on the recorded controller outputs, the closed loop where that
does not decide (:class:`replay.streaming_plant.PlantReplay`)."""

from __future__ import annotations

import attrs
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import ROOT

from replay.engine import LogFacts
from replay.loader import load
from replay.streaming import verify_blocks
from replay.streaming_plant import PLANT_REPLAY_FIELDS, PlantCarry, PlantReplay


@pytest.fixture(scope="module")
def bias_log():
    return load(ROOT / "sample_logs" / "bias" / "run.mcap")


def _reports(log, samples, strided=False):
    """verify_blocks' report on ``log`` with ``samples`` (``strided``: as records spread in memory, which the compiled
    pass does not take: the plant replay then runs on its own), the plant check by the plant replay and by the closed
    loop; and whether the replay's verdict stood (conclusive)."""
    if strided:
        spread = np.zeros((len(samples), 2), samples.dtype)
        spread[:, 0] = samples
        samples = spread[:, 0]
    out = []
    for carry_type in (PlantReplay, PlantCarry):
        carry = carry_type(log.config, log.declared_steps, 0.0, 0.0)
        try:
            blocks = (samples[i : i + 4096] for i in range(0, len(samples), 4096))
            out.append(verify_blocks(blocks, log.events, log.config, LogFacts.of(log), gaps=log.gaps, plant=carry))
        finally:
            carry.close()
        if carry_type is PlantReplay:
            conclusive = carry.conclusive
    return out[0].to_dict(), out[1].to_dict(), conclusive


@settings(max_examples=40, deadline=None)
@given(row=st.integers(0, 9_999), byte=st.integers(0, 1 << 16), bit=st.integers(0, 7))
def test_a_conclusive_plant_replay_is_the_closed_loops_verdict(bias_log, row, byte, bit):
    """Whatever bit of whatever sample is flipped, where the plant replay decides, its report is the closed loop's;
    a flip in a field it writes never leaves it conclusive."""
    log = bias_log
    samples = log.samples.copy()
    raw = samples.view(np.uint8).reshape(len(samples), -1)
    at = byte % raw.shape[1]
    raw[row, at] ^= np.uint8(1 << bit)
    replayed, closed, conclusive = _reports(attrs.evolve(log, samples=samples), samples)
    if conclusive:
        assert replayed == closed
    hit = {name for name in PLANT_REPLAY_FIELDS if _covers(samples.dtype, name, at)}
    assert not (hit and conclusive)


def _covers(dtype: np.dtype, name: str, at: int) -> bool:
    field, offset = dtype.fields[name][:2]
    return offset <= at < offset + field.itemsize


@pytest.mark.parametrize("strided", [False, True], ids=["in the replay's pass", "on its own"])
def test_an_intact_log_in_blocks_is_conclusive(bias_log, strided):
    """On an intact log the plant replay decides, and decides what the closed loop decides."""
    replayed, closed, conclusive = _reports(bias_log, bias_log.samples, strided)
    assert conclusive and replayed == closed and replayed["status"] == "reproduced"


@pytest.mark.parametrize("strided", [False, True], ids=["in the replay's pass", "on its own"])
@pytest.mark.parametrize("field", PLANT_REPLAY_FIELDS)
def test_a_changed_plant_field_leaves_the_plant_replay_undecided(bias_log, field, strided):
    """One changed value of a field the plant replay writes: it is not conclusive, and the closed loop fails."""
    samples = bias_log.samples.copy()
    samples[field][7001] += 1e-9
    replayed, closed, conclusive = _reports(attrs.evolve(bias_log, samples=samples), samples, strided)
    assert not conclusive and closed["status"] != "reproduced"


FIELDS = load(ROOT / "sample_logs" / "bias" / "run.mcap").samples.dtype.names


@pytest.mark.parametrize("field", FIELDS)
def test_a_flip_in_each_field_is_decided_as_the_closed_loop_decides(bias_log, field):
    """The low bit of one field of one sample flipped, for every field: a conclusive plant replay's report is the
    closed loop's, and a flip in a field it writes is never conclusive."""
    samples = bias_log.samples.copy()
    offset = samples.dtype.fields[field][1]
    samples.view(np.uint8).reshape(len(samples), -1)[5000, offset] ^= np.uint8(1)
    replayed, closed, conclusive = _reports(attrs.evolve(bias_log, samples=samples), samples)
    assert replayed == closed or not conclusive
    assert not (field in PLANT_REPLAY_FIELDS and conclusive)
