"""Streaming everywhere: column blocks of a log file, shadow and resimulate chunk by chunk, equal to the whole-log ones."""

from __future__ import annotations

import time

import numpy as np
import pytest
from support import ROOT

from mrac_telemetry.errors import ConfigError
from replay.engine import resimulate, shadow
from replay.loader import load
from replay.log_blocks import iter_column_blocks
from replay.streaming_counterfactual import resimulate_mcap_streaming, shadow_mcap_streaming

BIAS = ROOT / "sample_logs" / "bias" / "run.mcap"
SEED = ROOT / "sample_logs" / "seed" / "run.mcap"
NEW_THRESHOLDS = [{}, {"supervisor.dwell_time": 20.0}, {"supervisor.score_off": 0.2}]


@pytest.fixture(scope="module")
def logs():
    return {path: load(path) for path in (BIAS, SEED)}


def _damaged(tmp_path, how: str):
    data = bytearray(BIAS.read_bytes())
    if how == "cut":
        data = data[: int(len(data) * 0.6)]
    else:  # a flipped byte inside the data section: one chunk's crc fails
        data[len(data) // 2] ^= 0xFF
    path = tmp_path / f"{how}.mcap"
    path.write_bytes(bytes(data))
    return path


class _GapMaker:
    """Between loop and writer: the writer caught up at every block, except that over ``frozen`` blocks the
    loop is told nothing more was consumed, so the ring fills and the kernel drops: one gap, deterministic."""

    def __init__(self, writer, frozen: range):
        self.writer, self.frozen, self.blocks, self.held = writer, frozen, 0, None

    def publish(self, ring, start, end):
        self.writer.publish(ring, start, end)

    def consumed(self):
        self.blocks += 1
        if self.blocks in self.frozen:
            self.held = self._caught_up() if self.held is None else self.held
            return self.held
        return self._caught_up()

    def _caught_up(self):
        while self.writer.consumed() < self.writer.samples_published:
            time.sleep(0.0005)
        return self.writer.consumed()

    def add_events(self, events):
        self.writer.add_events(events)


@pytest.fixture(scope="module")
def gapped(tmp_path_factory):
    """A simulated MCAP log of the bias scenario with one telemetry gap mid-run."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.telemetry.sink import RunInfo
    from mrac_telemetry.telemetry.writer import TelemetryWriter

    cfg = builtin("recommended").with_overrides(
        {"telemetry.ring_capacity": 1024, "telemetry.block_size": 64, "telemetry.overflow": "drop"}
    )
    scenario = make_scenario("bias", cfg)
    path = tmp_path_factory.mktemp("gapped") / "run.mcap"
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, [McapSink(path)], keep=0)
    writer.open(RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True))
    stats = loop.run(scenario, _GapMaker(writer, range(60, 100)))
    writer.finish(
        stats.samples_written, stats.samples_dropped, loop.ring_control, int(loop.state["mode"][0]), stats.wall_seconds
    )
    log = load(path)
    assert log.damage is None and len(log.gaps) == 1 and 0 < log.contiguous < log.steps
    return path, log


def _joined(blocks, names):
    parts = list(blocks)
    return parts, {k: np.concatenate([p[k] for p in parts]) for k in names}


@pytest.mark.parametrize("path", [BIAS, BIAS.with_suffix(".rrd")], ids=["mcap", "rrd"])
def test_column_blocks_are_the_whole_logs_columns(logs, path):
    """The column blocks of a file, joined, are RunLog.columns: names, dtypes and bytes; blocks of the size asked."""
    whole = load(path)
    blocks = iter_column_blocks(path, block_samples=3000)
    parts, joined = _joined(blocks, whole.columns)
    assert [len(p["step"]) for p in parts] == [3000, 3000, 3000, 1000]
    assert list(parts[0]) == list(whole.columns)
    for name, column in whole.columns.items():
        assert joined[name].dtype == column.dtype and joined[name].tobytes() == column.tobytes(), name
    assert blocks.damage is None and blocks.events.tobytes() == whole.events.tobytes()


@pytest.mark.parametrize("how", ["cut", "flipped"])
def test_column_blocks_of_a_damaged_log_are_the_intact_samples_and_the_loss(tmp_path, how):
    """A damaged MCAP yields the whole reader's intact samples, then its loss statement."""
    path = _damaged(tmp_path, how)
    whole = load(path)
    assert whole.damage is not None
    blocks = iter_column_blocks(path, block_samples=4096)
    _, joined = _joined(blocks, whole.columns)
    assert all(joined[k].tobytes() == v.tobytes() for k, v in whole.columns.items())
    assert blocks.damage == whole.damage


@pytest.mark.parametrize("size", [0, -1, 2.5, True, "64"])
def test_column_block_size_must_be_a_positive_integer(size):
    """A block size that is not a positive integer is refused, naming it."""
    with pytest.raises(ConfigError, match="block size must be a positive integer"):
        iter_column_blocks(BIAS, block_samples=size)


@pytest.mark.parametrize("overrides", NEW_THRESHOLDS, ids=lambda o: ",".join(o) or "recorded")
@pytest.mark.parametrize("path", [BIAS, SEED], ids=["bias", "seed"])
def test_streamed_shadow_is_the_whole_shadow(logs, path, overrides):
    """shadow chunk by chunk gives the whole-log shadow's report (dict and text), keeping no sample."""
    log = logs[path]
    cfg = log.config.with_overrides(overrides)
    streamed = shadow_mcap_streaming(path, cfg)
    whole = shadow(log, cfg)
    assert len(streamed.samples) == 0 < len(whole.samples)
    assert streamed.to_dict() == whole.to_dict() and streamed.text() == whole.text()


@pytest.mark.parametrize("overrides", NEW_THRESHOLDS, ids=lambda o: ",".join(o) or "recorded")
@pytest.mark.parametrize("path", [BIAS, SEED], ids=["bias", "seed"])
def test_streamed_resimulate_is_the_whole_resimulate(logs, path, overrides):
    """resimulate with the inputs read chunk by chunk gives the whole-log report (dict and text), keeping no sample."""
    log = logs[path]
    cfg = log.config.with_overrides(overrides)
    streamed = resimulate_mcap_streaming(path, cfg)
    whole = resimulate(log, cfg)
    assert len(streamed.samples) == 0 < len(whole.samples)
    assert streamed.to_dict() == whole.to_dict() and streamed.text() == whole.text()


@pytest.mark.parametrize("overrides", NEW_THRESHOLDS[:2], ids=lambda o: ",".join(o) or "recorded")
def test_streamed_counterfactuals_of_a_gapped_log_stop_at_its_gap(gapped, overrides):
    """On a log with a telemetry gap, both streamed counterfactuals stop where the whole ones do, same notes."""
    path, log = gapped
    cfg = log.config.with_overrides(overrides)
    for streamed, whole in (
        (shadow_mcap_streaming(path, cfg), shadow(log, cfg)),
        (resimulate_mcap_streaming(path, cfg), resimulate(log, cfg)),
    ):
        assert len(streamed.samples) == 0 and streamed.steps == log.contiguous
        assert any("telemetry gap" in note for note in streamed.notes)
        assert streamed.to_dict() == whole.to_dict() and streamed.text() == whole.text()


def test_streamed_verify_of_a_gapped_log_stops_at_its_gap(gapped):
    """The chunked verify of a log with a gap: past the gap the blocks are no longer in sequence, the replay
    stops where the whole verify's does, and the report is the whole one's."""
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks
    from replay.engine import verify
    from replay.streaming import verify_mcap_streaming

    path, log = gapped
    source = open_mcap_blocks(path)
    try:
        seen = [source.in_sequence for _ in source.blocks()]
    finally:
        source.close()
    assert seen[0] and not seen[-1]
    streamed = verify_mcap_streaming(path)
    assert streamed.steps_checked == log.contiguous
    assert streamed.to_dict() == verify(log).to_dict()


def test_column_blocks_of_a_gapped_log_are_its_columns(gapped):
    """A log with a gap: the column blocks hold every recorded sample, no loss statement (the gap is recorded)."""
    path, log = gapped
    blocks = iter_column_blocks(path, block_samples=2048)
    _, joined = _joined(blocks, log.columns)
    assert all(joined[k].tobytes() == v.tobytes() for k, v in log.columns.items())
    assert blocks.damage is None


def test_streamed_counterfactuals_of_a_damaged_log_are_the_whole_ones(tmp_path):
    """A damaged log is judged by the whole-log shadow and resimulate, whose reader says what was lost."""
    path = _damaged(tmp_path, "cut")
    log = load(path)
    cfg = log.config.with_overrides({"supervisor.score_off": 0.2})
    assert shadow_mcap_streaming(path, cfg).to_dict() == shadow(log, cfg).to_dict()
    assert resimulate_mcap_streaming(path, cfg).to_dict() == resimulate(log, cfg).to_dict()


STREAMED_COMMANDS = [["events"], ["convert", "{out}"], ["replay", "shadow"], ["replay", "resimulate"]]
BAD_LOGS = {
    "not-mcap": b"this is not an MCAP file at all, just text" * 10,
    "empty": b"",
    "magic-only": b"\x89MCAP0\r\n",
}


@pytest.mark.parametrize("bad", [*BAD_LOGS, "missing"])
@pytest.mark.parametrize("command", STREAMED_COMMANDS, ids=["events", "convert", "shadow", "resimulate"])
def test_streamed_commands_refuse_a_bad_log_naming_it(tmp_path, capsys, command, bad):
    """Every streamed command exits 2 on a bad log with a message naming the file, no traceback."""
    from mrac_telemetry.cli import main

    log = tmp_path / f"{bad}.mcap"
    if bad != "missing":
        log.write_bytes(BAD_LOGS[bad])
    head, rest = (command[:1], command[1:]) if command[0] != "replay" else (command[:2], command[2:])
    argv = [*head, str(log), *(a.format(out=tmp_path / "out.rrd") for a in rest)]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and str(log) in err and "Traceback" not in err
    assert not (tmp_path / "out.rrd").exists()
