"""Issue 16: a rig loop recorded by StepController(record_to=...) replays and audits like a simulated run."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import OVERRUN_STEPS, STEPS
from rig_support import BIAS_WINDOW, drive

from mrac_telemetry.errors import OutputPathError, TelemetryError
from mrac_telemetry.record_layout import DECISION_KINDS, EV_OVERRUN, EVENT_KIND_NAMES, RESET_KINDS
from mrac_telemetry.sinks.mcap_sink import WINDOW_TOPIC
from mrac_telemetry.step_api import StepController
from replay.engine import resimulate, verify
from replay.loader import load


@pytest.mark.parametrize("name", ["run.mcap", "run.rrd"])
def test_rig_log_verifies_reproduced(rig_run, name):
    """Both files of a rig recording verify REPRODUCED, every declared step checked, no plant needed."""
    folder, _, _ = rig_run
    report = verify(load(folder / name))
    assert report.status == "reproduced", report.text()
    assert report.steps_checked == STEPS
    assert report.checks["plant_resimulation"]["ran"] is False
    assert report.checks["plant_resimulation"]["detail"].startswith("a rig log")
    assert report.checks["overrun_from_elapsed"]["passed"] is True


def test_rig_summary_counts_what_was_written(rig_run):
    """close() returns the samples written, none dropped, no gap, no event lost, and the files it committed."""
    folder, summary, _ = rig_run
    assert (summary.steps, summary.samples_written, summary.samples_dropped) == (STEPS, STEPS, 0)
    assert summary.gaps == () and summary.events_lost == 0
    assert summary.files == ("run.mcap", "run.rrd") and all((folder / f).is_file() for f in summary.files)
    assert not list(folder.glob("*.partial"))


def test_rig_log_says_source_rig_and_what_it_lacks(rig_run):
    """The run record says source = rig, not simulated, and lists the true-state and exogenous fields it lacks."""
    log = load(rig_run[0])
    assert log.is_rig and not log.simulated
    lacks = log.rig["lacks"]
    assert "x" in lacks["true_state"] and "bias" in lacks["exogenous_inputs"]
    assert log.rig["overflow"] == "drop"
    assert not (set(lacks["true_state"]) | set(lacks["exogenous_inputs"])) & log.recorded
    assert "writer_priority" in log.rig and "applied" in log.rig["writer_priority"]


def test_rig_log_records_elapsed_and_overrun(rig_run):
    """Every sample holds the caller's elapsed as passed and the overrun flag it set."""
    folder, _, elapsed = rig_run
    log = load(folder)
    assert log.samples["elapsed"].tobytes() == elapsed.tobytes()
    assert np.flatnonzero(log.samples["overrun"]).tolist() == list(OVERRUN_STEPS)
    overrun_events = log.events[log.events["kind"] == EV_OVERRUN]["step"].tolist()
    assert overrun_events == [3000, 4200, 7000]  # one per run of overrunning cycles


def test_rig_log_writes_windows_for_decisions_only(rig_run):
    """The rig's MCAP holds one window message per decision and none for its overruns, and says so."""
    from mcap.reader import make_reader

    log = load(rig_run[0] / "run.mcap")
    decisions = np.flatnonzero(np.isin(log.events["kind"], list(DECISION_KINDS)))
    with open(rig_run[0] / "run.mcap", "rb") as f:
        written = sum(1 for _ in make_reader(f).iter_messages(topics=[WINDOW_TOPIC]))
    assert len(decisions) > 0 and written == len(decisions)
    assert sorted(log.metadata["window_kinds"]) == sorted(EVENT_KIND_NAMES[k] for k in DECISION_KINDS)


@pytest.mark.parametrize("name", ["run.mcap", "run.rrd"])
def test_rig_log_readers_know_which_events_carry_windows(rig_run, name):
    """Both readers return no window for an overrun (not a missing one: the log is intact) and whole ones for decisions."""
    log = load(rig_run[0] / name)
    assert log.damage is None, log.damage
    kinds = log.events["kind"]
    overruns = np.flatnonzero(kinds == EV_OVERRUN)
    decisions = np.flatnonzero(np.isin(kinds, list(DECISION_KINDS)))
    assert len(overruns) == 3 and len(decisions) > 0
    assert all(log.windows[i] is None for i in overruns)
    assert all(len(log.windows[i][0]) and len(log.windows[i][1]) for i in decisions)


def test_bias_is_detected(rig_run):
    """The supervisor acts on the injected sensor bias: a parameter action inside the bias interval."""
    log = load(rig_run[0])
    resets = log.events[np.isin(log.events["kind"], list(RESET_KINDS))]
    t = resets["t"]
    assert ((t >= BIAS_WINDOW[0]) & (t <= BIAS_WINDOW[1])).any(), t.tolist()


def test_rig_log_resimulates_model_based(rig_run, rig_cfg):
    """resimulate on a rig log runs on the identified plant and says so, with the fit's R²."""
    report = resimulate(load(rig_run[0]), rig_cfg.with_overrides({"supervisor.score_off": 0.2}))
    data = report.to_dict()
    assert data["method"].startswith("MODEL-BASED"), data["method"]
    assert 0.5 < data["fit"]["r_squared"] <= 1.0  # the bias is no part of the first-order model: not a perfect fit
    assert data["fit"]["samples_used"] > 0.9 * STEPS
    assert any("a rig log" in n and "R² =" in n for n in data["notes"]), data["notes"]


def test_drain_refused_while_recording(rig_cfg, tmp_path):
    """With record_to the writer owns the rings: drain() and reset() refuse with the reason."""
    with StepController(rig_cfg, record_to=tmp_path / "run", rrd=False) as ctl:
        ctl.step(0.0, 0.0, 0.0)
        with pytest.raises(TelemetryError, match="writer thread owns the rings"):
            ctl.drain()
        with pytest.raises(TelemetryError, match="restart the log"):
            ctl.reset()


def test_earlier_run_refused_without_force(rig_run, rig_cfg):
    """A folder holding a run is not overwritten unless force=True."""
    with pytest.raises(OutputPathError, match="holds an earlier run"):
        StepController(rig_cfg, record_to=rig_run[0])


def test_exception_closes_files_with_the_loss_stated(rig_cfg, tmp_path):
    """An exception inside `with` closes and commits both files; the readers state the loop's end, verify INCOMPLETE."""
    folder = tmp_path / "run"
    with pytest.raises(RuntimeError, match="rig lost"):
        with StepController(rig_cfg, record_to=folder) as ctl:
            drive(ctl, rig_cfg, 800, stop_at=500)
    assert ctl.summary.ended_by.startswith("an exception (RuntimeError: rig lost)")
    for name in ("run.mcap", "run.rrd"):
        log = load(folder / name)
        assert log.steps == 500
        assert "RuntimeError: rig lost" in log.damage.statement, log.damage
        report = verify(log)
        assert report.status == "incomplete" and report.steps_checked == 500, report.text()


@pytest.mark.parametrize("value", ["overrun", ["freeze", "no_such_kind"], [4], None])
def test_malformed_window_kinds_is_a_problem(value):
    """A run record whose window_kinds is not a list of kind names is reported, and every event's windows expected."""
    from mrac_telemetry.telemetry.log_checks import window_kinds

    kinds, problems = window_kinds({"window_kinds": value})
    assert kinds is None and len(problems) == 1 and "'window_kinds'" in problems[0]
