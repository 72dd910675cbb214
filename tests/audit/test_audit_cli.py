"""``mrac-telemetry audit``: per-log report folders, run folders, --json, --compare, and bad input
(exit 2 with one clear line, no traceback; an unwritable --out before any work)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from support import GOLDEN, ROOT

from mrac_telemetry.cli import main

SEED = ROOT / "sample_logs" / "seed"


def run(capsys, *argv):
    code = main(["audit", *[str(a) for a in argv]])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_run_folder_writes_three_files(capsys, tmp_path):
    """A run folder is read through its run.mcap; its reports land in DIR/<folder name>/."""
    code, out, _ = run(capsys, SEED, "--out", tmp_path)
    assert code == 0 and "2 decision(s)" in out
    folder = tmp_path / "seed"
    assert sorted(p.name for p in folder.iterdir()) == ["report.html", "report.json", "report.md"]
    report = json.loads((folder / "report.json").read_text("utf-8"))
    assert report["log"]["path"].endswith("run.mcap") and [d["step"] for d in report["decisions"]] == [4330, 5840]


def test_several_logs_and_json_summary(capsys, tmp_path):
    """Several logs (a file, a CSV) each get a folder; --json prints one summary."""
    code, out, _ = run(
        capsys, SEED / "run.rrd", GOLDEN / "seed_python.csv", "--out", tmp_path, "--json", "--no-margins"
    )
    assert code == 0
    summary = json.loads(out)
    assert [r["dir"] for r in summary["reports"]] == [str(tmp_path / "seed"), str(tmp_path / "seed_python")]
    assert all(r["decisions"] == 2 and r["counts"]["justified"] == 2 for r in summary["reports"])


def test_new_config_adds_diffs(capsys, tmp_path):
    """--set makes every report judge the log under the new config (shadow and resimulate)."""
    code, _, _ = run(capsys, SEED, "--set", "supervisor.dwell_time=20", "--out", tmp_path, "--no-margins")
    report = json.loads((tmp_path / "seed" / "report.json").read_text("utf-8"))
    assert code == 0 and [d["step"] for d in report["under_new_config"]["shadow"]["removed"]] == [5840]


def test_compare_recording_with_resimulation(capsys, tmp_path):
    """--compare LOG LOG with --set: the recording beside its resimulation under the new config."""
    code, _, _ = run(
        capsys, "--compare", SEED, SEED, "--set", "supervisor.dwell_time=20", "--out", tmp_path, "--no-margins"
    )
    assert code == 0
    folder = tmp_path / "compare"
    a = json.loads((folder / "a.json").read_text("utf-8"))
    b = json.loads((folder / "b.json").read_text("utf-8"))
    assert [d["step"] for d in a["decisions"]] == [4330, 5840] and [d["step"] for d in b["decisions"]] == [4330]
    assert (folder / "report.html").is_file() and (folder / "report.md").is_file()


BAD_INPUT = [
    ("unwritable --out", lambda tmp: [SEED, "--out", tmp / "file" / "sub"], "--out"),
    ("--out checked before the log", lambda tmp: [tmp / "missing.mcap", "--out", tmp / "file" / "sub"], "--out"),
    ("missing log", lambda tmp: [tmp / "missing.mcap", "--out", tmp / "o"], "no such file"),
    ("folder without a run", lambda tmp: [tmp, "--out", tmp / "o"], "neither run.mcap nor run.rrd"),
    ("unknown suffix", lambda tmp: [tmp / "file", "--out", tmp / "o"], "unknown log type"),
    ("no log", lambda tmp: ["--out", tmp / "o"], "nothing to audit"),
    ("logs and --compare", lambda tmp: [SEED, "--compare", SEED, SEED, "--out", tmp / "o"], "not both"),
    ("bad --set key", lambda tmp: [SEED, "--set", "supervisor.score_onn=0.7", "--out", tmp / "o"], "score_onn"),
    ("invalid --set value", lambda tmp: [SEED, "--set", "supervisor.score_on=0.1", "--out", tmp / "o"], "score_off"),
]


@pytest.mark.parametrize("case, argv, message", BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_input_exits_2(capsys, tmp_path, case, argv, message):
    """Bad input: exit 2, one line naming what is wrong, no traceback, no report written."""
    (tmp_path / "file").write_text("not a log")
    code, _, err = run(capsys, *argv(tmp_path))
    assert code == 2
    assert err.startswith("mrac-telemetry: error:") and message in err and "Traceback" not in err
    assert not list(tmp_path.glob("o/*/report.json"))


def test_unwritable_out_fails_before_reading(tmp_path):
    """In a subprocess: an unwritable --out is reported (exit 2) without reading the (huge, absent) log."""
    (tmp_path / "file").write_text("x")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mrac_telemetry.cli",
            "audit",
            str(tmp_path / "absent.mcap"),
            "--out",
            str(tmp_path / "file" / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2 and "--out" in proc.stderr and "absent.mcap" not in proc.stderr
    assert "Traceback" not in proc.stderr


def test_scenario_spec_is_simulated_under_the_given_config(capsys, tmp_path):
    """scenario:NAME runs under --config (its recorded config), with no new-config section."""
    code, _, _ = run(capsys, "scenario:bias", "--config", "recommended", "--out", tmp_path, "--no-margins")
    report = json.loads((tmp_path / "scenario-bias" / "report.json").read_text("utf-8"))
    assert code == 0 and report["config"]["name"] == "recommended" and "under_new_config" not in report
    assert report["log"]["format"] == "memory" and report["decisions"]
