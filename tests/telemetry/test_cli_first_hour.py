"""The base and telemetry commands as a newcomer meets them: refused option mixes, empty event lists (issue 14)."""

from __future__ import annotations

import json

import pytest
from support import ROOT

from mrac_telemetry.cli import main

BIAS_FOLDER = ROOT / "sample_logs" / "bias"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def quiet_run(tmp_path_factory):
    """A recorded seed run whose supervisor never acts (score_on out of reach): no decisions."""
    folder = tmp_path_factory.mktemp("quiet")
    argv = ["run", "--out", folder, "--no-rrd", "--set", "supervisor.score_on=50", "--json"]
    assert main([str(a) for a in argv]) == 0
    return folder


@pytest.mark.parametrize("flag", ["--no-rrd", "--no-mcap"])
def test_run_refuses_no_sink_flag_without_out(capsys, flag):
    """--no-rrd / --no-mcap without --out is refused (exit 2), not silently ignored."""
    code, out, err = run(capsys, "run", flag)
    assert code == 2
    assert err.startswith("mrac-telemetry: error: ") and flag in err and "--out" in err
    assert out == ""


def test_events_says_no_decisions(capsys, quiet_run):
    """events on a run whose supervisor never decided says so."""
    code, out, _ = run(capsys, "events", quiet_run)
    assert code == 0
    assert "no decisions" in out


def test_events_json_lists_every_event(capsys):
    """events --json: one object per event with step, t, kind, reasons and the reason line."""
    code, out, _ = run(capsys, "events", BIAS_FOLDER, "--json")
    data = json.loads(out)
    assert code == 0
    assert [e["step"] for e in data["events"]] == [3245, 3445, 5088, 5288, 5393]
    assert data["events"][0]["kind"] == "soft_reset" and data["events"][0]["reasons"] == ["score"]
    assert data["events"][0]["description"].startswith("soft reset (NORMAL -> HOLD)")


def test_events_json_of_a_quiet_run_is_an_empty_list(capsys, quiet_run):
    """events --json on a run with no decisions gives an empty list, not nothing."""
    code, out, _ = run(capsys, "events", quiet_run, "--json")
    assert code == 0
    assert json.loads(out)["events"] == []


def test_run_first_line_tells_scenario_stream_and_config_apart(capsys):
    """run's first line names the scenario, its random stream and the config, each by its own word."""
    code, out, _ = run(capsys, "run")
    first = out.splitlines()[0]
    assert code == 0
    assert first.startswith("scenario 'seed' (random stream ") and ", config 'seed' (" in first
    assert first.count("seed") == 2


def test_run_final_estimate_uses_the_seeds_parameter_names(capsys):
    """The final estimate names theta[0] and theta[1] as the seed's kx_hat and kr_hat."""
    code, out, _ = run(capsys, "run")
    assert code == 0
    assert out.splitlines()[-1].startswith("Final estimate: kx_hat (theta[0]) = -1.09549, kr_hat (theta[1]) = ")
