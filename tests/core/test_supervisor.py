"""Hybrid supervisor: state transitions, reset strategies, dwell, persistence, sensor faults."""

from __future__ import annotations

import numpy as np
import pytest

from mrac_telemetry.config import builtin
from mrac_telemetry.kernel.layout import sample_count
from mrac_telemetry.loop import simulate
from mrac_telemetry.record_layout import (
    EV_COVARIANCE_RESET,
    EV_FALLBACK,
    EV_FREEZE,
    EV_HARD_RESET,
    EV_MODE_CHANGE,
    EV_RECOVER,
    EV_SENSOR_INVALID,
    EV_SOFT_RESET,
    MODE_FALLBACK,
    MODE_HOLD,
    MODE_NORMAL,
    R_DELAY,
    R_HOLD_EXPIRED,
    R_OVERFLOW,
    R_RECOVERY_TEST,
    R_SCORE,
    R_SCORE_CLEARED,
    R_SENSOR_INVALID,
    RESET_KINDS,
)
from mrac_telemetry.scenarios import Scenario, empty_exo, make_scenario
from mrac_telemetry.step_api import StepController

HYBRID = builtin("recommended")


def hybrid(**overrides):
    return HYBRID.with_overrides(overrides)


def always_alarming(**overrides):
    """A hybrid config whose score is above score_on at every sample."""
    base = {"supervisor.score_on": 0.02, "supervisor.score_off": 0.01}
    base.update(overrides)
    return hybrid(**base)


def sine_scenario(cfg, seconds=60.0, **columns) -> Scenario:
    exo = empty_exo(int(seconds / cfg.dt), cfg)
    t = np.arange(len(exo)) * cfg.dt
    exo["r"] = np.sin(0.45 * t) + 0.4 * np.sin(1.2 * t)
    for name, value in columns.items():
        exo[name] = value
    return Scenario(name="test", seed=0, dt=cfg.dt, exo=exo, labels=())


def events_of(run, kind):
    return run.events[run.events["kind"] == kind]


# ----------------------------------------------------------------------------- counts


@pytest.mark.parametrize(
    ("seconds", "dt", "samples"),
    [(0.75, 0.005, 150), (10.0, 0.005, 2000), (0.70, 0.01, 70), (8.0, 0.01, 800), (0.701, 0.01, 71), (0.0, 0.01, 0)],
)
def test_sample_counts_are_ceilings(seconds, dt, samples):
    """N = ceil(T / Ts), robust to the rounding of the quotient (Problem 5)."""
    assert sample_count(seconds, dt) == samples


def test_reset_fires_after_exactly_n_persist_samples():
    """Under a constantly high score the first reset comes at sample N_p - 1 (0-based)."""
    cfg = always_alarming(**{"supervisor.persistence_time": 0.5})
    run = simulate(cfg, sine_scenario(cfg, 5.0))
    first = events_of(run, EV_SOFT_RESET)["step"][0]
    assert first == sample_count(0.5, cfg.dt) - 1


def periodic_bias(cfg, seconds, on=0.8, off=3.2, size=0.8):
    t = np.arange(int(seconds / cfg.dt)) * cfg.dt
    return np.where((t % (on + off)) < on, size, 0.0)


def drive_square_fault(cfg, seconds=40.0, on=0.8, period=4.0, size=0.8):
    """Step API with r = 0 and a measurement error of ``size`` for ``on`` s of every ``period`` s."""
    ctl = StepController(cfg)
    n = int(seconds / cfg.dt)
    for k in range(n):
        ctl.step(size if (k * cfg.dt) % period < on else 0.0, 0.0)
    return ctl.drain()


@pytest.mark.parametrize(
    ("strategy", "law"),
    [("freeze", "gradient"), ("soft", "gradient"), ("hard", "gradient"), ("covariance_soft", "rls")],
)
def test_no_reset_faster_than_dwell(strategy, law):
    """A fault recurring every 4 s is acted on at most once per dwell time; withheld ones are logged."""
    cfg = hybrid(
        **{
            "supervisor.reset_strategy": strategy,
            "adaptation.law": law,
            "supervisor.dwell_time": 9.0,
            "monitor.error_time_constant": 0.2,
            "monitor.rate_time_constant": 0.2,
        }
    )
    samples, events = drive_square_fault(cfg)
    actions = events[np.isin(events["kind"], list(RESET_KINDS))]["step"]
    assert len(actions) >= 3
    assert np.diff(actions).min() >= sample_count(9.0, cfg.dt)
    assert (events["kind"] == 11).sum() >= 2  # dwell_blocked: a due reset was withheld


def test_constant_alarm_resets_once_then_falls_back():
    """Under a score that never drops, one reset, then FALLBACK until the end: no cycling."""
    cfg = always_alarming()
    run = simulate(cfg, sine_scenario(cfg, 40.0))
    assert len(run.reset_events) == 1
    fb = int(events_of(run, EV_FALLBACK)["step"][0])
    assert (run.samples["mode"][fb:] == MODE_FALLBACK).all()


def test_seed_mode_respects_dwell():
    """The seed supervisor keeps dwell_time between resets of a recurring fault."""
    cfg = builtin("seed").with_overrides({"monitor.error_time_constant": 0.2, "monitor.rate_time_constant": 0.2})
    run = simulate(cfg, sine_scenario(cfg, 60.0, bias=periodic_bias(cfg, 60.0)))
    steps = run.reset_events["step"]
    assert len(steps) >= 3
    assert np.diff(steps).min() * cfg.dt >= cfg.supervisor.dwell_time - 1e-9


def test_seed_mode_constant_alarm_resets_once():
    """The seed's hysteresis: under a score that never drops below score_off, one reset only."""
    cfg = builtin("seed").with_overrides({"supervisor.score_on": 0.02, "supervisor.score_off": 0.01})
    run = simulate(cfg, sine_scenario(cfg, 40.0))
    assert len(run.reset_events) == 1
    assert run.samples["alarm"][int(run.reset_events["step"][0]) :].all()


# ----------------------------------------------------------------------------- transitions


@pytest.fixture(scope="module")
def bias_run():
    """A bias fault under the recommended config: reset, hold, fallback, recovery, normal."""
    return simulate(HYBRID, make_scenario("bias", HYBRID, 1))


@pytest.mark.parametrize(
    ("kind", "before", "after", "reason"),
    [
        (EV_SOFT_RESET, MODE_NORMAL, MODE_HOLD, R_SCORE),
        (EV_FALLBACK, MODE_HOLD, MODE_FALLBACK, R_HOLD_EXPIRED),
        (EV_RECOVER, MODE_FALLBACK, MODE_HOLD, R_RECOVERY_TEST),
        (EV_MODE_CHANGE, MODE_HOLD, MODE_NORMAL, R_SCORE_CLEARED),
    ],
)
def test_transition_recorded(bias_run, kind, before, after, reason):
    """Each section-7 transition appears with its modes and reason code."""
    evs = events_of(bias_run, kind)
    assert len(evs) >= 1
    assert (evs["mode_before"] == before).all()
    assert (evs["mode_after"] == after).all()
    assert (evs["reason"] & reason).all()


def test_mode_stream_matches_events(bias_run):
    """The per-sample mode changes exactly at the event steps, to the event's mode_after."""
    mode = bias_run.samples["mode"]
    changes = np.flatnonzero(np.diff(mode)) + 1
    switching = bias_run.events[bias_run.events["mode_before"] != bias_run.events["mode_after"]]
    assert changes.tolist() == switching["step"].tolist()
    assert mode[changes].tolist() == switching["mode_after"].tolist()


def test_hold_freezes_adaptation(bias_run):
    """In HOLD and FALLBACK theta does not move (except at the reset jump itself)."""
    s = bias_run.samples
    frozen = s["mode"] != MODE_NORMAL
    jumps = np.zeros(len(s), bool)
    jumps[bias_run.events["step"]] = True
    steady = frozen[1:] & frozen[:-1] & ~jumps[1:]
    assert steady.sum() > 100
    assert np.array_equal(s["theta"][1:][steady], s["theta"][:-1][steady])


def test_fallback_uses_fallback_gains(bias_run):
    """In FALLBACK the command is the fixed validated controller, fallback_gains . phi."""
    s = bias_run.samples
    fb = (s["mode"] == MODE_FALLBACK) & (bias_run.samples["u_cmd"] == bias_run.samples["u_cmd"])
    gains = np.array(HYBRID.fallback_gains)
    # away from bumpless blends the command is exactly gains . phi
    blend = sample_count(HYBRID.supervisor.blend_time, HYBRID.dt)
    starts = events_of(bias_run, EV_FALLBACK)["step"]
    for start in starts:
        fb[start : start + blend + 1] = False
    expected = s["phi"][fb] @ gains
    assert fb.sum() > 100
    assert np.allclose(s["u_cmd"][fb], expected, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- strategies


def first_reset(cfg, kind):
    run = simulate(cfg, make_scenario("bias", cfg, 1))
    evs = events_of(run, kind)
    assert len(evs) >= 1, f"no {kind} event"
    return run, evs[0]


def test_soft_reset_moves_toward_theta_safe():
    """Soft reset: theta+ = (1 - rho) theta- + rho theta_s, exactly."""
    _, ev = first_reset(HYBRID, EV_SOFT_RESET)
    rho = HYBRID.supervisor.reset_fraction
    safe = np.array(HYBRID.theta_safe)
    assert np.array_equal(ev["theta_after"][:2], (1.0 - rho) * ev["theta_before"][:2] + rho * safe)


def test_hard_reset_goes_to_theta_safe():
    """Hard reset: theta+ = theta_s."""
    cfg = hybrid(**{"supervisor.reset_strategy": "hard"})
    _, ev = first_reset(cfg, EV_HARD_RESET)
    assert ev["theta_after"][:2].tolist() == list(cfg.theta_safe)


def test_freeze_keeps_theta():
    """Freeze: theta unchanged at the decision and through the hold."""
    cfg = hybrid(**{"supervisor.reset_strategy": "freeze"})
    run, ev = first_reset(cfg, EV_FREEZE)
    assert np.array_equal(ev["theta_after"], ev["theta_before"])
    k = int(ev["step"])
    hold = sample_count(cfg.supervisor.freeze_time, cfg.dt)
    assert (run.samples["theta"][k : k + hold] == ev["theta_before"][:2]).all()


@pytest.mark.parametrize("strategy", ["covariance", "covariance_soft", "covariance_hard"])
def test_covariance_reset(strategy):
    """Covariance reset: P+ = (1 - alpha) P- + alpha P0; theta per the strategy."""
    cfg = hybrid(
        **{"adaptation.law": "rls", "supervisor.reset_strategy": strategy, "supervisor.covariance_reset_fraction": 0.6}
    )
    _, ev = first_reset(cfg, EV_COVARIANCE_RESET)
    alpha, p0 = 0.6, cfg.adaptation.rls_p0
    assert np.allclose(ev["cov_after"][:2], (1 - alpha) * ev["cov_before"][:2] + alpha * p0, rtol=1e-15, atol=0)
    if strategy == "covariance":
        assert np.array_equal(ev["theta_after"], ev["theta_before"])
    elif strategy == "covariance_hard":
        assert ev["theta_after"][:2].tolist() == list(cfg.theta_safe)
    else:
        rho = cfg.supervisor.reset_fraction
        assert np.array_equal(
            ev["theta_after"][:2], (1 - rho) * ev["theta_before"][:2] + rho * np.array(cfg.theta_safe)
        )


def test_fallback_strategy_switches_controller():
    """The fallback strategy goes straight to FALLBACK at the decision."""
    cfg = hybrid(**{"supervisor.reset_strategy": "fallback"})
    _, ev = first_reset(cfg, EV_FALLBACK)
    assert (ev["mode_before"], ev["mode_after"]) == (MODE_NORMAL, MODE_FALLBACK)
    assert ev["reason"] & R_SCORE


@pytest.mark.parametrize("bumpless", ["blend", "rate_limit"])
def test_bumpless_transfer_reduces_control_jump(bumpless):
    """A hard reset with bumpless transfer moves u less on the next step than without."""

    def jump(mode):
        cfg = hybrid(
            **{"supervisor.reset_strategy": "hard", "supervisor.bumpless": mode, "supervisor.control_rate_limit": 10.0}
        )
        run, ev = first_reset(cfg, EV_HARD_RESET)
        k = int(ev["step"])
        return abs(run.samples["u_cmd"][k + 1] - run.samples["u_cmd"][k])

    assert jump(bumpless) < 0.5 * jump("none")


def test_rate_limit_bounds_control_rate():
    """With rate_limit, |du| <= limit*dt on every sample of the transition."""
    cfg = hybrid(
        **{
            "supervisor.reset_strategy": "hard",
            "supervisor.bumpless": "rate_limit",
            "supervisor.control_rate_limit": 5.0,
        }
    )
    run, ev = first_reset(cfg, EV_HARD_RESET)
    k = int(ev["step"])
    du = np.abs(np.diff(run.samples["u_cmd"][k : k + 20]))
    assert du.max() <= 5.0 * cfg.dt + 1e-12


# ----------------------------------------------------------------------------- implementation conditions


def test_nan_burst_keeps_theta_finite_and_is_reported():
    """A NaN burst: theta and all monitors stay finite, every NaN sample is flagged, onset reported."""
    cfg = HYBRID
    dropout = np.zeros(int(60 / cfg.dt), np.uint8)
    dropout[2000:2050] = 1
    dropout[4000:4003] = 1
    run = simulate(cfg, sine_scenario(cfg, 60.0, dropout=dropout))
    s = run.samples
    assert np.isfinite(s["theta"]).all() and np.isfinite(s["J"]).all() and np.isfinite(s["E"]).all()
    assert np.array_equal(s["sensor_invalid"].astype(bool), dropout.astype(bool))
    onsets = events_of(run, EV_SENSOR_INVALID)
    assert onsets["step"].tolist() == [2000, 4000]
    assert (onsets["reason"] & R_SENSOR_INVALID).all()
    # the 0.5 s burst exceeds max_invalid_time (0.1 s): the fixed controller takes over
    fb = events_of(run, EV_FALLBACK)
    assert fb["step"].tolist() == [2000 + sample_count(cfg.supervisor.max_invalid_time, cfg.dt) - 1]


def test_invalid_samples_do_not_adapt():
    """While the sensor is invalid, theta_dot is zero."""
    cfg = HYBRID
    dropout = np.zeros(int(30 / cfg.dt), np.uint8)
    dropout[1000:1005] = 1
    run = simulate(cfg, sine_scenario(cfg, 30.0, dropout=dropout))
    assert (run.samples["theta_dot"][1000:1005] == 0).all()


def test_excessive_delay_is_flagged():
    """A measurement older than max_delay is flagged with the delay reason and not adapted on."""
    cfg = HYBRID
    age = np.zeros(int(30 / cfg.dt))
    age[500:520] = 0.2
    run = simulate(cfg, sine_scenario(cfg, 30.0, age=age))
    s = run.samples
    assert (s["reason"][500:520] & R_DELAY).all()
    assert not (s["reason"][:500] & R_DELAY).any()
    assert (s["theta_dot"][500:520] == 0).all()


def test_overflow_hard_resets_and_falls_back():
    """A non-finite theta is replaced by theta_s and the fixed controller takes over."""
    cfg = hybrid(**{"monitor.sensor_limit": 1e308, "monitor.plausibility_limit": 1e308})
    ctl = StepController(cfg)
    for _ in range(5):
        ctl.step(0.1, 0.2)
    ctl.step(1e300, 0.2)
    ctl.step(1e300, 0.2)
    samples, events = ctl.drain()
    overflow = events[(events["reason"] & R_OVERFLOW) != 0]
    assert len(overflow) == 1
    assert overflow[0]["kind"] == EV_HARD_RESET
    assert overflow[0]["mode_after"] == MODE_FALLBACK
    assert np.isfinite(samples["theta"]).all()
    assert samples["theta"][-1].tolist() == list(cfg.theta_safe)


def test_overrun_flag_from_callers_clock():
    """An elapsed time above overrun_budget * dt flags the sample and reports the onset once."""
    ctl = StepController(HYBRID)
    ctl.step(0.0, 0.1, elapsed=0.001)
    ctl.step(0.0, 0.1, elapsed=0.02)
    ctl.step(0.0, 0.1, elapsed=0.03)
    ctl.step(0.0, 0.1, elapsed=0.001)
    samples, events = ctl.drain()
    assert samples["overrun"].tolist() == [0, 1, 1, 0]
    assert [int(e["step"]) for e in events if e["kind"] == 10] == [1]


# ----------------------------------------------------------------------------- Problem 6


@pytest.mark.parametrize("seed", range(20))
def test_plant_change_is_followed_without_reset(seed):
    """Problem 6: a genuine plant change under rich excitation causes no reset (recommended)."""
    run = simulate(HYBRID, make_scenario("plant-change", HYBRID, seed))
    assert len(run.reset_events) == 0


@pytest.mark.parametrize("seed", range(20))
def test_bias_fault_is_reset(seed):
    """A sensor bias fault causes at least one reset inside its interval (recommended)."""
    scenario = make_scenario("bias", HYBRID, seed)
    run = simulate(HYBRID, scenario)
    (label,) = scenario.labels
    inside = (run.reset_events["t"] >= label.start) & (run.reset_events["t"] < label.end)
    assert inside.sum() >= 1


def test_nominal_has_no_reset():
    """No fault, no reset (recommended config, 5 seeds)."""
    for seed in range(5):
        assert len(simulate(HYBRID, make_scenario("nominal", HYBRID, seed)).reset_events) == 0


def test_every_reset_kind_is_a_reset():
    """The reset-kind set holds exactly the parameter actions."""
    assert RESET_KINDS == {EV_SOFT_RESET, EV_HARD_RESET, EV_COVARIANCE_RESET, EV_FREEZE}


def test_external_step_equals_simulation():
    """Driving the step API with a simulation's measurements reproduces its commands exactly."""
    run = simulate(HYBRID, make_scenario("bias", HYBRID, 3))
    ctl = StepController(HYBRID)
    u = [ctl.step(y, r) for y, r in zip(run.samples["y"], run.samples["r"])]
    assert np.array_equal(np.array(u), run.samples["u_act"])
    samples, events = ctl.drain()
    assert np.array_equal(samples["J"], run.samples["J"])
    assert np.array_equal(events["step"], run.events["step"])
