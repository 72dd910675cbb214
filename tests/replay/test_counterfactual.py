"""shadow (open loop) and resimulate (closed loop): equal to verify / the recording with the
recorded config, and the decision diff under new thresholds."""

from __future__ import annotations

import numpy as np
import pytest
from support import SNAPSHOT_SEED_RESET_STEPS

from replay import decisions as dec
from replay.engine import CONTROLLER_FIELDS, resimulate, shadow, verify
from replay.identify import fit_first_order

FIRST_RESET, SECOND_RESET = SNAPSHOT_SEED_RESET_STEPS

SIM_FIELDS = [
    n for n in ("x", "x_actuator", "x_sensor", "a_p", "b_p", "bias", "noise", "disturbance", "dropout", "delay")
]


def bit_equal(a, b, fields, n=None):
    return all(np.ascontiguousarray(a[f][:n]).tobytes() == np.ascontiguousarray(b[f][:n]).tobytes() for f in fields)


# ------------------------------------------------------------------------ recorded config


def test_shadow_recorded_config_equals_verify(seed_log):
    """shadow with the recorded config replays exactly what verify replays, with no diff."""
    sh = shadow(seed_log, seed_log.config)
    ve = verify(seed_log)
    assert sh.samples.tobytes() == ve.replayed.samples.tobytes()
    assert sh.events.tobytes() == ve.replayed.events.tobytes()
    assert sh.diff.identical and not sh.diff.added and not sh.diff.removed and not sh.diff.shifted
    assert sh.reset_steps == ve.reset_steps == SNAPSHOT_SEED_RESET_STEPS


def test_shadow_recorded_config_equals_verify_csv(python_csv):
    """For a CSV, shadow with the recorded config is verify's forced replay."""
    sh = shadow(python_csv, python_csv.config)
    ve = verify(python_csv)
    assert sh.samples.tobytes() == ve.replayed.samples.tobytes()
    assert sh.diff.identical
    assert any("forced replay throughout" in n for n in sh.notes)


def test_shadow_recorded_config_fault_scenarios(fault_logs):
    """shadow with the recorded config reproduces every hybrid fault scenario's decisions."""
    changed = {name: shadow(log, log.config).diff.first_divergence for name, log in fault_logs.items()}
    assert set(changed.values()) == {None}


def test_resimulate_recorded_config_exact(seed_log):
    """resimulate with the recorded config reproduces the simulated recording bit for bit."""
    rs = resimulate(seed_log, seed_log.config)
    assert rs.trajectory_divergence is None
    assert bit_equal(rs.samples, seed_log.samples, list(CONTROLLER_FIELDS) + SIM_FIELDS)
    assert rs.events.tobytes() == seed_log.events.tobytes()


@pytest.mark.parametrize("name", ["unmodeled-dynamics", "delay", "dropout", "saturation", "combined"])
def test_resimulate_recorded_config_exact_faults(fault_logs, name):
    """Poles, delay line, dropouts and actuator limits are all rebuilt from the recording."""
    log = fault_logs[name]
    rs = resimulate(log, log.config)
    assert rs.trajectory_divergence is None
    assert rs.events.tobytes() == log.events.tobytes()


# ------------------------------------------------------------------------ new thresholds


@pytest.fixture(scope="module")
def long_dwell(seed_config):
    return seed_config.with_overrides({"supervisor.dwell_time": 20.0})


# what removes the 58.40 s reset and keeps the 43.30 s one on the seed run: a dwell time
# beyond the 15.1 s between them, or a J_off the score never falls below in between (the
# alarm of the first reset is never cleared). A raised J_on cannot (see below).
REMOVERS = [("supervisor.dwell_time", 20.0), ("supervisor.score_off", 0.2)]


@pytest.mark.parametrize("counterfactual", [shadow, resimulate])
@pytest.mark.parametrize("key, value", REMOVERS)
def test_second_reset_removed(seed_log, seed_config, key, value, counterfactual):
    """Shadow and the closed-loop counterfactual keep the reset at 43.30 s and remove the one at 58.40 s."""
    report = counterfactual(seed_log, seed_config.with_overrides({key: value}))
    assert [d.step for d in report.diff.unchanged] == [FIRST_RESET]
    assert [d.step for d in report.diff.removed] == [SECOND_RESET]
    assert not report.diff.added and not report.diff.shifted


@pytest.mark.parametrize("key, value", REMOVERS)
def test_shadow_and_resimulate_identical_before_divergence(seed_log, seed_config, key, value):
    """Up to their common divergence step shadow, resimulate and the recording agree bit for bit."""
    cfg = seed_config.with_overrides({key: value})
    sh = shadow(seed_log, cfg)
    rs = resimulate(seed_log, cfg)
    n = sh.diff.first_divergence
    assert n == rs.diff.first_divergence and n is not None and n <= SECOND_RESET
    # the decision stream is identical before n; the alarm flag is part of it and the new J_off
    # may clear it at another step than the recording, so compare the controller's signals
    fields = [f for f in CONTROLLER_FIELDS if f not in ("persistence", "dwell", "alarm")]
    assert bit_equal(sh.samples, seed_log.samples, fields, n)
    assert bit_equal(rs.samples, seed_log.samples, fields, n)
    assert bit_equal(sh.samples, rs.samples, fields, n)


def test_divergence_after_removed_reset_changes_trajectory(seed_log, long_dwell):
    """After the removed reset the closed-loop trajectory differs from the recording."""
    rs = resimulate(seed_log, long_dwell)
    assert not bit_equal(rs.samples, seed_log.samples, ["theta"], SECOND_RESET + 1)
    assert rs.trajectory_divergence.step == SECOND_RESET


def test_raised_score_on_removes_a_reset(seed_log, seed_config):
    """J_on 0.65 -> 0.69: in shadow the reset at 43.30 s goes and the one at 58.40 s stays;
    resimulate shifts the survivor to 58.44 s (the seed run: J_on cannot remove only the second)."""
    cfg = seed_config.with_overrides({"supervisor.score_on": 0.69})
    sh = shadow(seed_log, cfg)
    rs = resimulate(seed_log, cfg)
    assert [d.step for d in sh.diff.removed] == [FIRST_RESET] and [d.step for d in sh.diff.unchanged] == [SECOND_RESET]
    assert [d.step for d in rs.diff.removed] == [FIRST_RESET]
    # snapshot: 5844 is where this resimulation moves the second reset (regenerate: print rs.diff.shifted)
    assert [(s.recorded.step, s.new.step) for s in rs.diff.shifted] == [(SECOND_RESET, 5844)]
    assert rs.diff.shifted[0].dt == pytest.approx(0.04)


@pytest.mark.parametrize("score_on", [0.655, 0.66, 0.665, 0.67, 0.675, 0.68, 0.685, 0.69, 0.7, 0.72, 0.75])
def test_no_score_on_removes_only_the_second_reset(seed_log, seed_config, score_on):
    """For no raised J_on does the 58.40 s reset vanish while the 43.30 s one survives (both views)."""
    cfg = seed_config.with_overrides({"supervisor.score_on": score_on})
    for report in (shadow(seed_log, cfg), resimulate(seed_log, cfg)):
        first_kept = any(abs(d.t - 43.30) < 1.0 for d in report.new_decisions)
        second_kept = any(abs(d.t - 58.40) < 1.0 for d in report.new_decisions)
        assert not (first_kept and not second_kept), (report.command, [d.t for d in report.new_decisions])


def test_no_score_on_on_a_fine_grid_removes_only_the_second_reset(seed_log, seed_config):
    """Open loop (the sweep is shadow replay's decisions, bit for bit), J_on from 0.65 to 0.80
    in steps of 0.0005: every J_on that keeps the 43.30 s reset keeps the 58.40 s one too.
    The recorded score peaks at 0.750 before the first reset and at 0.795 before the second."""
    from replay.sweep import sweep_log

    ons = np.round(np.arange(seed_config.supervisor.score_on, 0.8001, 0.0005), 4)
    configs = [seed_config.with_overrides({"supervisor.score_on": float(on)}) for on in ons]
    swept = sweep_log(seed_log, configs)
    kept_first = 0
    for i, on in enumerate(ons):
        steps = swept.reset_steps(i)
        first = any(abs(k - FIRST_RESET) < 100 for k in steps)
        second = any(abs(k - SECOND_RESET) < 100 for k in steps)
        assert second or not first, (on, steps)
        kept_first += first
    assert 0 < kept_first < len(ons)  # the grid spans J_on that keep and that remove the first reset
    scores = seed_log.samples["J"]
    assert scores[4000 : FIRST_RESET + 1].max() < scores[FIRST_RESET + 1 : SECOND_RESET + 1].max()


def test_shadow_note_says_indicative(seed_log, long_dwell):
    """After a divergence the shadow report says the open-loop result is only indicative."""
    sh = shadow(seed_log, long_dwell)
    assert any("only indicative" in n for n in sh.notes)
    assert f"decision streams first diverge at step {SECOND_RESET}" in sh.text()


def test_shadow_reports_reason_and_monitors(seed_log, long_dwell):
    """Each diffed decision carries its reason bits and monitor values."""
    removed = shadow(seed_log, long_dwell).diff.removed[0]
    assert "score" in removed.reasons
    assert removed.monitors["E"] == pytest.approx(seed_log.events["E"][1])
    assert removed.label == "intervene"


def test_shadow_csv_matches_own_log(python_csv, seed_log, long_dwell):
    """The same counterfactual on the Python CSV and on the simulated log: the same diff."""
    a = shadow(python_csv, long_dwell).diff
    b = shadow(seed_log, long_dwell).diff
    assert [d.step for d in a.removed] == [d.step for d in b.removed] == [SECOND_RESET]
    assert a.first_divergence == b.first_divergence


def test_shadow_csv_changed_law_runs_free(python_csv, seed_config):
    """A changed adaptive law cannot follow the recorded estimate: the CSV replay runs free."""
    cfg = seed_config.with_overrides({"adaptation.gamma": [5.0, 4.0]})
    sh = shadow(python_csv, cfg)
    assert any("runs free from the first step" in n for n in sh.notes)


def test_config_changes_listed(seed_log, long_dwell):
    """The report lists the changed keys with recorded and new values."""
    sh = shadow(seed_log, long_dwell)
    assert sh.changes == {"supervisor.dwell_time": {"recorded": 8.0, "new": 20.0}}


# ------------------------------------------------------------------------ model-based


def test_csv_resimulate_is_model_based(python_csv, long_dwell):
    """A CSV log is resimulated on an identified plant and labelled so."""
    rs = resimulate(python_csv, long_dwell)
    assert rs.method.startswith("MODEL-BASED")
    assert rs.fit is not None and rs.fit.b > 0 and rs.fit.a < 0
    assert [d.step for d in rs.diff.removed] == [SECOND_RESET]


def test_model_with_recorded_config_reproduces_resets(python_csv):
    """With residuals held fixed, the model and the log's config reproduce the recorded resets."""
    rs = resimulate(python_csv, python_csv.config)
    assert rs.reproduction["reset_steps"] == rs.reproduction["recorded_reset_steps"] == SNAPSHOT_SEED_RESET_STEPS
    assert rs.reproduction["max_abs_y_deviation"] < 1e-9


def test_identify_recovers_noise_free_plant(seed_config):
    """On a noise-free constant plant the fit recovers a_p and b_p."""
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario

    scenario = make_scenario("seed", seed_config)
    exo = scenario.exo.copy()
    exo["noise"] = 0.0
    exo["bias"] = 0.0
    exo["disturbance"] = 0.0
    exo["a_p"] = -0.8
    import attrs

    run = simulate(seed_config, attrs.evolve(scenario, exo=exo))
    fit = fit_first_order(run.samples, seed_config.dt)
    assert fit.a == pytest.approx(-0.8, abs=1e-6)
    assert fit.b == pytest.approx(1.1, abs=1e-6)
    assert fit.c == pytest.approx(0.0, abs=1e-6)
    assert fit.r_squared > 0.999999


# ------------------------------------------------------------------------ diff matching


def D(t, kind="soft_reset"):
    return dec.Decision(step=int(round(t * 100)), t=t, kind=kind, reasons=("score",), score=1.0, monitors={}, terms={})


MATCHES = [
    ([10.0, 20.0], [10.0, 20.0], [], [], [], [10.0, 20.0]),
    ([10.0, 20.0], [10.0], [], [20.0], [], [10.0]),
    ([10.0], [10.0, 30.0], [30.0], [], [], [10.0]),
    ([10.0, 20.0], [11.5, 20.0], [], [], [(10.0, 11.5)], [20.0]),
    ([10.0], [25.0], [25.0], [10.0], [], []),
    ([], [], [], [], [], []),
    ([10.0, 12.0], [12.5], [], [12.0], [(10.0, 12.5)], []),
]


@pytest.mark.parametrize("rec, new, added, removed, shifted, same", MATCHES)
def test_match_classifies(rec, new, added, removed, shifted, same):
    """Order-preserving matching within the window: added, removed, shifted, unchanged."""
    a, r, s, u = dec.match([D(t) for t in rec], [D(t) for t in new], window=8.0)
    assert [d.t for d in a] == added
    assert [d.t for d in r] == removed
    assert [(x.recorded.t, x.new.t) for x in s] == shifted
    assert [d.t for d in u] == same


def test_label_at_prefers_intervene():
    """Overlapping labels resolve intervene > tolerate > adapt."""
    from mrac_telemetry.scenarios import Label

    labels = (Label(0, 10, "a", "adapt"), Label(5, 10, "b", "tolerate"), Label(8, 9, "c", "intervene"))
    assert [dec.label_at(t, labels) for t in (1, 6, 8.5, 11)] == ["adapt", "tolerate", "intervene", None]


@pytest.mark.parametrize("name", ["seed/run.rrd", "bias/run.mcap", "saturation/run.rrd"])
def test_sample_logs_recorded_config(name):
    """On the real sample logs, shadow with the recorded config equals verify, and resimulate is exact."""
    from support import ROOT

    from replay.loader import load

    log = load(ROOT / "sample_logs" / name)
    sh = shadow(log, log.config)
    assert sh.samples.tobytes() == verify(log).replayed.samples.tobytes()
    assert sh.diff.identical
    rs = resimulate(log, log.config)
    assert rs.trajectory_divergence is None
    from mrac_telemetry.record_layout import EV_TELEMETRY_GAP

    assert rs.events.tobytes() == log.events[log.events["kind"] != EV_TELEMETRY_GAP].tobytes()


def test_rig_log_resimulated_on_model(seed_log, long_dwell):
    """A log without exogenous inputs (a rig log) is resimulated model-based, reproducing its resets first."""
    import attrs

    rig = attrs.evolve(seed_log, simulated=False, metadata={"simulated": False})
    rs = resimulate(rig, long_dwell)
    assert rs.method.startswith("MODEL-BASED") and rs.fit is not None
    assert rs.reproduction["reset_steps"] == SNAPSHOT_SEED_RESET_STEPS
    assert [d.step for d in rs.diff.removed] == [SECOND_RESET]
