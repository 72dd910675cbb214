"""verify's promise and convert's honesty (issue 11, classes 1, 2 and 4), one named case per test.

These are the issue's own examples; the fuzz tests (test_reader_fuzz.py) search around them.
"""

from __future__ import annotations

import json

import pytest
from reliability import corpus as c


def _verify_cli(path):
    return c.cli("replay", "verify", str(path), "--json")


# ---------------------------------------------------------------------------- class 1: false REPRODUCED

SAMPLES_MISSING = [
    "seed-remove-last-sample-chunk",
    "unc-remove-last-sample-chunk",
    "forged-half-mcap",
    "forged-none-mcap",
    "forged-half-honest-summary-mcap",
    "forged-none-rrd",
    "forged-property-only-rrd",
]


@pytest.mark.parametrize("name", SAMPLES_MISSING)
def test_verify_is_not_reproduced_when_declared_steps_are_missing(name, corpus, tmp_path):
    """A log holding fewer samples than its run record declares never verifies REPRODUCED (exit 0)."""
    case = corpus[name]
    proc = _verify_cli(case.write(tmp_path))
    assert "Traceback" not in proc.stderr, proc.stderr[-800:]
    if proc.returncode == 2:
        return  # refused with a clear error: acceptable
    report = json.loads(proc.stdout)
    assert report["status"] != "reproduced", (
        f"{case.note}: REPRODUCED with steps checked {report['steps_checked']} of {report['steps_recorded']}"
    )
    assert proc.returncode == 1


def test_verify_reports_steps_checked_against_the_declared_steps(corpus, tmp_path):
    """verify's count of steps is against what the log declares (12000), not against what survived."""
    proc = _verify_cli(corpus["seed-remove-last-sample-chunk"].write(tmp_path))
    assert "Traceback" not in proc.stderr, proc.stderr[-800:]
    if proc.returncode == 2:
        return  # refused with a clear error: acceptable
    report = json.loads(proc.stdout)
    assert report["steps_recorded"] == 12000 or report["steps_checked"] < report["steps_recorded"], report


def test_verify_json_says_which_checks_ran():
    """verify --json names the checks it ran (the issue: 'the JSON says which checks ran')."""
    proc = _verify_cli(c.SAMPLE_LOGS / "seed" / "run.mcap")
    report = json.loads(proc.stdout)
    assert proc.returncode == 0 and report["status"] == "reproduced"
    assert "checks" in report, f"no 'checks' key in verify --json: {sorted(report)}"


# ---------------------------------------------------------------------------- class 2: convert launders damage

LAUNDERING = [
    "unc-cut-before-last-chunk",
    "unc-duplicate-first-chunk",
    "unc-remove-middle-sample-chunk",
    "unc-swap-first-two-chunks",
]


@pytest.mark.parametrize("name", LAUNDERING)
def test_convert_carries_damage_or_refuses(name, corpus, tmp_path):
    """convert of a damaged MCAP refuses (exit 2), or writes an .rrd that does not verify REPRODUCED."""
    case = corpus[name]
    src = case.write(tmp_path)
    out = tmp_path / "converted.rrd"
    proc = c.cli("convert", str(src), str(out))
    assert "Traceback" not in proc.stderr, proc.stderr[-800:]
    if proc.returncode == 2:
        assert not out.exists(), "a refused convert left an output file"
        allowed = c.cli("convert", str(src), str(out), "--allow-damaged")
        assert allowed.returncode == 0, f"convert --allow-damaged: exit {allowed.returncode}: {allowed.stderr[-300:]}"
    else:
        assert proc.returncode == 0, proc.stderr[-500:]
    verified = _verify_cli(out)
    assert verified.returncode == 1 and json.loads(verified.stdout)["status"] == "incomplete", (
        f"{case.note}: the converted .rrd verifies {verified.stdout[-300:]}"
    )


def test_convert_of_intact_log_stays_reproduced(uncompressed_run, tmp_path):
    """convert of an intact MCAP still gives an .rrd that verifies REPRODUCED (the guard must not refuse good logs)."""
    out = tmp_path / "intact.rrd"
    proc = c.cli("convert", str(uncompressed_run / "run.mcap"), str(out))
    assert proc.returncode == 0, proc.stderr
    assert _verify_cli(out).returncode == 0


# ---------------------------------------------------------------------------- class 4: damage never reported

UNREPORTED = [
    "seed-swap-first-two-chunks",
    "seed-no-summary",
    "seed-summary-flip",
    "seed-trailing-garbage",
    "seed-cut-after-data-end",
    "seed-attachment-flip",
    "seed-attachment-removed",
    "seed-meta-run-key-simulatex",
    "seed-meta-summary-key-samples_writtex",
    "unc-uncompressed-crc0-payload-flip",
    "seed-rrd-flip-0.3",
]


@pytest.mark.parametrize("name", UNREPORTED)
def test_detectable_damage_is_reported(name, corpus, tmp_path):
    """Damage the format can detect (data/summary/attachment CRC, chunk order, summary) is stated or refused."""
    from mrac_telemetry.errors import MracTelemetryError

    case = corpus[name]
    try:
        log = c.loader()(case.write(tmp_path))
    except MracTelemetryError:
        return
    assert log.damage is not None, f"{case.note}: read as an intact log ({log.steps} samples)"


def test_metadata_flip_does_not_switch_resimulate_silently(corpus, tmp_path):
    """One byte changed in mrac.run ('simulated' renamed) must not turn resimulate model-based without a word."""
    path = corpus["seed-meta-run-key-simulatex"].write(tmp_path)
    proc = c.cli("replay", "resimulate", str(path), "--json")
    assert "Traceback" not in proc.stderr, proc.stderr[-800:]
    if proc.returncode == 2:
        return
    report = json.loads(proc.stdout)
    exact = "(exact)" in report.get("method", "")
    stated = any("damage" in note for note in report.get("notes", []))
    assert exact or stated, f"resimulate went model-based silently: {report.get('method')}"
