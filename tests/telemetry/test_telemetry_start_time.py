"""`run --start-time`: MCAP log times anchored at a wall-clock start, recorded in the metadata."""

from __future__ import annotations

import datetime as dt

import pytest
from mcap.reader import make_reader
from telemetry.telemetry_support import same_bytes

from mrac_telemetry.cli import main
from mrac_telemetry.errors import ConfigError
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.telemetry.sink import parse_start_time

START = "2026-12-15T06:00:00Z"
START_NS = int(dt.datetime(2026, 12, 15, 6, tzinfo=dt.UTC).timestamp()) * 1_000_000_000
DT_NS = 10_000_000  # the seed config's dt = 0.01 s


def log_times(path) -> dict[str, list[int]]:
    with open(path, "rb") as f:
        out: dict[str, list[int]] = {}
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(message.log_time)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A short seed run recorded without and with --start-time."""
    plain, anchored = tmp_path_factory.mktemp("plain"), tmp_path_factory.mktemp("anchored")
    assert main(["run", "--duration", "3", "--out", str(plain), "--no-rrd", "--force"]) == 0
    assert main(["run", "--duration", "3", "--out", str(anchored), "--no-rrd", "--force", "--start-time", START]) == 0
    return plain / "run.mcap", anchored / "run.mcap"


def test_default_log_times_start_at_zero(runs):
    """Without --start-time the first sample is at log time 0 and each step adds dt (deterministic)."""
    times = log_times(runs[0])["/mrac/sample"]
    assert times[:3] == [0, DT_NS, 2 * DT_NS]


def test_start_time_anchors_every_message(runs):
    """With --start-time every message's log time is the anchored one (start + step * dt)."""
    plain, anchored = log_times(runs[0]), log_times(runs[1])
    assert {topic: [t + START_NS for t in times] for topic, times in plain.items()} == anchored


def test_start_time_is_recorded_in_the_metadata(runs):
    """The run record holds the start (started_at) and the log time of step 0."""
    meta = read_mcap(runs[1]).metadata
    assert (meta["started_at"], meta["log_time_origin_ns"]) == ("2026-12-15T06:00:00+00:00", START_NS)


def test_start_time_leaves_the_records_unchanged(runs):
    """Readers return the same samples and events either way (they use the steps, not the log times)."""
    plain, anchored = read_mcap(runs[0]), read_mcap(runs[1])
    assert anchored.damage is None
    assert same_bytes(plain.samples, anchored.samples) and same_bytes(plain.events, anchored.events)


def test_start_time_now_is_the_clock():
    """`now` anchors at the current UTC time."""
    before = dt.datetime.now(dt.UTC).timestamp() * 1e9
    ns, _ = parse_start_time("now")
    assert before - 1e9 <= ns <= dt.datetime.now(dt.UTC).timestamp() * 1e9 + 1e9


@pytest.mark.parametrize(
    "text, needle",
    [
        ("yesterday", "neither 'now' nor an ISO 8601 time"),
        ("2026-12-15T06:00:00", "has no UTC offset"),
        ("1969-12-31T23:59:59Z", "before 1970-01-01"),
    ],
)
def test_bad_start_time_is_refused(text, needle):
    """A start time that is not ISO 8601 with an offset, or before 1970, is refused with the reason."""
    with pytest.raises(ConfigError, match=needle):
        parse_start_time(text)


def test_start_time_without_out_is_refused(capsys):
    """--start-time without --out exits 2 and says it anchors recorded log times."""
    assert main(["run", "--duration", "1", "--start-time", START]) == 2
    assert "--start-time only applies with --out" in capsys.readouterr().err


def test_campaign_start_time_anchors_each_run(tmp_path):
    """`campaign --start-time` anchors every run's log times and records the start in its metadata."""
    argv = ["campaign", "--scenarios", "nominal", "--seeds", "1", "--workers", "1", "--quiet", "--out", str(tmp_path)]
    assert main([*argv, "--start-time", START]) == 0
    log = tmp_path / "runs" / "nominal-s001" / "run.mcap"
    assert log_times(log)["/mrac/sample"][0] == START_NS
    assert read_mcap(log).metadata["log_time_origin_ns"] == START_NS


def test_campaign_bad_start_time_exits_2(tmp_path, capsys):
    """A bad --start-time stops the campaign before any run, exit 2, naming the value."""
    assert main(["campaign", "--scenarios", "nominal", "--out", str(tmp_path), "--start-time", "noon"]) == 2
    assert "--start-time 'noon' is neither 'now' nor an ISO 8601 time" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
