"""events and convert read an intact MCAP log chunk by chunk: the same listing, the same .rrd bytes."""

from __future__ import annotations

from support import ROOT

from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.read import read_log
from mrac_telemetry.sinks.rerun_convert import intact_mcap, write_rrd, write_rrd_streamed
from mrac_telemetry.telemetry.cli import EventListing, event_listing, event_rows

BIAS = ROOT / "sample_logs" / "bias" / "run.mcap"


def _whole_listing(path) -> EventListing:
    run = read_log(path)
    return EventListing(run.source, run.config, run.events, [w[2] for w in run.windows], len(run.samples), run.damage)


def test_streamed_event_listing_is_the_whole_readers():
    """The chunked listing names the same events, window flags, sample count and source as the whole reader."""
    whole, streamed = _whole_listing(BIAS), event_listing(BIAS)
    assert streamed.events.tobytes() == whole.events.tobytes() and len(whole.events) > 0
    assert event_rows(streamed) == event_rows(whole)
    assert (streamed.source, streamed.steps, streamed.damage) == (whole.source, whole.steps, None)


def test_damaged_log_listing_is_the_whole_readers(tmp_path):
    """A cut log is listed by the whole reader: its intact events and its loss statement."""
    path = tmp_path / "cut.mcap"
    path.write_bytes(BIAS.read_bytes()[: int(BIAS.stat().st_size * 0.6)])
    listing = event_listing(path)
    assert listing.damage is not None and listing.damage == read_log(path).damage


def test_streamed_convert_writes_the_whole_converts_bytes(tmp_path, monkeypatch):
    """An .rrd converted chunk by chunk is byte for byte the one converted from the whole log."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")  # the recording's clock fields: reproducible
    write_rrd(read_mcap(BIAS), tmp_path / "whole.rrd")
    write_rrd_streamed(intact_mcap(BIAS), tmp_path / "streamed.rrd")
    assert (tmp_path / "streamed.rrd").read_bytes() == (tmp_path / "whole.rrd").read_bytes()


def test_damaged_log_is_not_streamed(tmp_path):
    """The chunked convert declines a damaged log (the whole reader converts it and says what was lost)."""
    path = tmp_path / "cut.mcap"
    path.write_bytes(BIAS.read_bytes()[: int(BIAS.stat().st_size * 0.9)])
    assert intact_mcap(path) is None
