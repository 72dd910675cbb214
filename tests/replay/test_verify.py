"""verify: own logs bit-identical (or the first divergent step and signal), CSV within 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from support import GOLDEN, ROOT

from mrac_telemetry.record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE
from replay.engine import verify
from replay.loader import load

SAMPLE_LOGS = ROOT / "sample_logs"
SAMPLE_FILES = sorted(p for p in SAMPLE_LOGS.glob("**/*") if p.suffix in (".mcap", ".rrd"))


def test_seed_run_reproduced(seed_log):
    """The seed run verifies bit-identically with its two resets."""
    report = verify(seed_log)
    assert report.status == "reproduced"
    assert report.reset_steps == report.recorded_reset_steps == [4330, 5840]
    assert report.max_score_deviation == 0.0
    assert report.first_divergence is None and report.event_mismatch is None


def test_fault_scenarios_reproduced(fault_logs):
    """Every library scenario under the hybrid supervisor verifies bit-identically."""
    bad = {name: verify(log).status for name, log in fault_logs.items() if verify(log).status != "reproduced"}
    assert bad == {}


def test_fault_scenarios_exercise_decisions(fault_logs):
    """The fault scenarios hold resets, fallbacks and mode changes (verify checks real decisions)."""
    kinds = set()
    for log in fault_logs.values():
        kinds |= set(log.events["kind"].tolist())
    from mrac_telemetry.record_layout import EV_FALLBACK, EV_MODE_CHANGE, EV_SOFT_RESET

    assert {EV_SOFT_RESET, EV_FALLBACK, EV_MODE_CHANGE} <= kinds


DAMAGE = [
    ("J", 2000, None, "J"),
    ("E", 3000, None, "E"),
    ("theta", 4000, 1, "theta[1]"),
    ("alarm", 4500, None, "alarm"),
    ("y", 1234, None, "u_cmd"),  # a damaged input: the replayed control (first in record order) follows it
    ("mode", 7000, None, "mode"),
]


@pytest.mark.parametrize("field, step, index, signal", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_damaged_sample_names_first_divergence(fresh_log, seed_log, field, step, index, signal):
    """Damaging one recorded sample makes verify fail at that step, naming the signal."""
    log = fresh_log(seed_log)
    col = log.samples[field]
    if index is None:
        col[step] = col[step] + (1 if col.dtype.kind in "iu" else 1e-9)
    else:
        col[step, index] += 1e-9
    report = verify(log)
    assert report.status == "diverged"
    assert report.first_divergence.step == step
    assert report.first_divergence.signal == signal


def test_damaged_event_named(fresh_log, seed_log):
    """A damaged recorded event is reported with its index and field."""
    log = fresh_log(seed_log)
    log.events["score"][1] += 1e-12
    report = verify(log)
    assert report.status == "diverged"
    assert report.event_mismatch.startswith("event 1 (soft_reset at step 5840) differs in score")


def test_extra_recorded_event_named(fresh_log, seed_log):
    """A recorded decision the replay does not make is reported."""
    extra = seed_log.events[:1].copy()
    extra["step"] = 9000
    log = fresh_log(seed_log, events=np.concatenate([seed_log.events, extra]))
    report = verify(log)
    assert (
        report.event_mismatch
        == "3 recorded events, 2 replayed: the first unmatched recorded event is soft_reset at step 9000"
    )


def test_telemetry_gap_is_incomplete(fresh_log, seed_log):
    """Samples missing in a gap stop the replay there: verify says what it could not check."""
    keep = np.r_[0:6000, 6100:12000]
    gap = np.zeros(1, EVENT_DTYPE)
    gap["step"], gap["kind"], gap["count"] = 6000, EV_TELEMETRY_GAP, 100
    log = fresh_log(
        seed_log,
        samples=seed_log.samples[keep].copy(),
        gaps=[(6000, 100)],
        events=np.concatenate([seed_log.events, gap]),
    )
    report = verify(log)
    assert report.status == "incomplete"
    assert report.steps_checked == 6000
    assert any("next recorded sample is step 6100" in n for n in report.notes)
    assert report.reset_steps == [4330, 5840]


def test_verify_with_other_config_says_so(seed_log, seed_config):
    """Verifying with a config that is not the recorded one is noted and fails."""
    other = seed_config.with_overrides({"supervisor.score_on": 0.7})
    report = verify(seed_log, other)
    assert report.status == "diverged"
    assert any("is not the log's recorded config" in n for n in report.notes)


# ------------------------------------------------------------------------------- CSV


def test_python_golden_within_1e9(python_csv):
    """The seed Python program's CSV: score within 1e-9 and its two resets."""
    report = verify(python_csv)
    assert report.status == "reproduced"
    assert report.max_score_deviation <= 1e-9
    assert report.reset_steps == [4330, 5840]


@pytest.mark.parametrize(
    "name, resets",
    [
        ("cpp", [4332, 5837]),
        ("java", [4331, 5838]),
        ("matlab_synth", [4330, 5840]),
        ("mathematica_synth", [4330, 5840]),
    ],
)
def test_other_programs_within_1e9(name, resets):
    """C++, Java (12 digits) and the synthesized MATLAB/Mathematica files verify within 1e-9."""
    report = verify(load(GOLDEN / f"seed_{name}.csv"))
    assert report.status == "reproduced"
    assert report.max_score_deviation <= 1e-9
    assert report.reset_steps == report.recorded_reset_steps == resets


def test_csv_damaged_score_named(fresh_log, python_csv):
    """A CSV score off by more than 1e-9 is the first divergence, named monitor_score."""
    log = fresh_log(python_csv)
    log.samples["J"][777] += 2e-9
    report = verify(log)
    assert report.status == "diverged"
    assert (report.first_divergence.step, report.first_divergence.signal) == (777, "monitor_score")


def test_csv_missing_reset_named(fresh_log, python_csv):
    """A CSV whose alarm edge (reset) was removed fails on the reset steps."""
    log = fresh_log(python_csv)
    log.samples["alarm"][5000:] = 0  # the second alarm episode (reset at 5840) erased
    from replay.seed_csv_reconstruction import _csv_reset_events

    log = fresh_log(log, events=_csv_reset_events(log.samples, log.config))
    report = verify(log)
    assert report.status == "diverged"
    assert report.first_divergence.signal == "alarm" and report.first_divergence.step == 5840
    assert report.event_mismatch == "reset steps differ: recorded [4330], replayed [4330, 5840]"


# --------------------------------------------------------------------------- sample_logs


def test_sample_logs_present():
    """sample_logs/ holds the project's own MCAP and RRD logs (issue 4)."""
    suffixes = {p.suffix for p in SAMPLE_FILES}
    assert {".mcap", ".rrd"} <= suffixes, f"no MCAP/RRD logs in {SAMPLE_LOGS}"


@pytest.mark.parametrize("path", SAMPLE_FILES, ids=[str(p.relative_to(SAMPLE_LOGS)) for p in SAMPLE_FILES])
def test_sample_log_reproduced(path: Path):
    """verify reproduces every decision of every file in sample_logs/ bit-identically."""
    report = verify(load(path))
    assert report.status == "reproduced", report.text()


def test_damaged_sample_log_names_step(fresh_log):
    """A recorded sample of a real MCAP log, damaged in memory: verify names that step and signal."""
    log = fresh_log(load(SAMPLE_LOGS / "bias" / "run.mcap"))
    log.samples["R"][4000] += 1e-12
    report = verify(log)
    assert report.status == "diverged"
    assert (report.first_divergence.step, report.first_divergence.signal) == (4000, "R")
