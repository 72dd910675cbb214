"""Decision margins: every reported change removes its decision in a full shadow replay and 90 % of
it does not; missed-fault margins catch the fault; the fast parameter rows equal build_params."""

from __future__ import annotations

import math

import numpy as np
import pytest
from audit.audit_logs import SAMPLE_LOGS, sample_log, sample_report

from mrac_telemetry.kernel.layout import build_params
from mrac_telemetry.record_layout import EVENT_KIND_NAMES
from replay.audit import margins as mg
from replay.audit.analysis import INTERVENTION_KINDS, audit
from replay.engine import shadow

KIND_CODES = {name: code for code, name in EVENT_KIND_NAMES.items()}


def shadow_has_decision(log, key: str, value: float, decision: dict) -> bool:
    """The full open-loop shadow replay with ``key = value`` keeps ``decision``: an event of its kind
    within T_d (>= 1 s) of its step, nearer to it than to the neighbouring recorded ones of that kind."""
    cfg = log.config.with_overrides({f"supervisor.{key}": value})
    events = shadow(log, cfg).events
    kind = KIND_CODES[decision["kind"]]
    same = np.sort(log.events["step"][log.events["kind"] == kind])
    w = math.floor((max(1.0, log.config.supervisor.dwell_time) + 1e-9) / log.dt)
    step = decision["step"]
    lo, hi = step - w, step + w
    before, after = same[same < step], same[same > step]
    if len(before):
        lo = max(lo, (int(before[-1]) + step) // 2 + 1)
    if len(after):
        hi = min(hi, (step + int(after[0])) // 2)
    steps = events["step"][events["kind"] == kind]
    return bool(((steps >= lo) & (steps <= hi)).any())


def margin_cases():
    for name in SAMPLE_LOGS:
        for d in sample_report(name)["decisions"]:
            for key in mg.MARGIN_KEYS:
                if d["margins"][key] is not None:
                    yield pytest.param(name, d["index"], key, id=f"{name}-{d['t']:.2f}s-{d['kind']}-{key}")


@pytest.mark.parametrize("name, index, key", list(margin_cases()))
def test_margin_removes_decision_and_ninety_percent_does_not(name, index, key):
    """Applying the reported change with replay shadow removes the decision; 90 % of it does not."""
    log = sample_log(name)
    d = next(x for x in sample_report(name)["decisions"] if x["index"] == index)
    change = d["margins"][key]
    v0 = getattr(log.config.supervisor, key)
    assert d["margin_search"][key]["basis"] == "global"
    assert not shadow_has_decision(log, key, v0 + change, d)
    assert shadow_has_decision(log, key, v0 + 0.9 * change, d)


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_margin_bracket_within_one_percent(name):
    """Each found margin is bracketed to 1 % of its size (bisection), its far end being the change."""
    for d in sample_report(name)["decisions"]:
        for m in d["margin_search"].values():
            if m["status"] == "found":
                a, b = m["bracket"]
                assert b == m["change"] and abs(b - a) <= 0.01 * abs(b) + 1e-12


def test_every_sample_log_decision_gets_a_searched_margin():
    """Every decision of the sample logs is reproduced by the replay and searched for every key."""
    statuses = {
        m["status"]
        for name in SAMPLE_LOGS
        for d in sample_report(name)["decisions"]
        for m in d["margin_search"].values()
    }
    assert statuses <= {"found", "none"} and "found" in statuses


def test_first_reset_has_no_dwell_margin():
    """No dwell time removes the seed run's first reset (nothing before it to wait for): null."""
    first = sample_report("seed")["decisions"][0]
    assert first["margins"]["dwell_time"] is None
    assert first["margin_search"]["dwell_time"]["status"] == "none"


def test_raised_score_on_removes_first_reset_near_0_6875():
    """The seed run's first reset goes between J_on = 0.6875 and 0.69 (replay.engine's own test: 0.69)."""
    m = sample_report("seed")["decisions"][0]["margin_search"]["score_on"]
    assert m["direction"] == "up" and 0.035 < m["change"] <= 0.04


def test_local_basis_equals_global_when_nothing_earlier_changes():
    """Started at the last quiet step instead of step 0, the first reset's margins are unchanged
    (no earlier event can change), and they still pass the full shadow check."""
    log = sample_log("seed")
    local = audit(log, global_horizon=0)["decisions"][0]
    glob = sample_report("seed")["decisions"][0]
    for key in mg.MARGIN_KEYS:
        assert local["margin_search"][key]["basis"] == "local"
        assert local["margin_search"][key]["replayed_from_step"] > 0
        assert local["margins"][key] == glob["margins"][key]


def test_missed_fault_margin_catches_it():
    """A fault the recorded thresholds miss gets the (negative) change that catches it, checked in shadow."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from replay.run_log import RunLog

    cfg = builtin("recommended").with_overrides({"supervisor.score_on": 0.7})  # too high for this bias
    log = RunLog.from_result(simulate(cfg, make_scenario("bias", cfg, 2)))
    report = audit(log)
    assert report["missed_faults"], "the raised J_on should miss the bias"
    fault = report["missed_faults"][0]
    change = fault["margins"]["score_on"]
    assert change is not None and change < 0
    for factor, caught in ((1.0, True), (0.9, False)):
        events = shadow(log, cfg.with_overrides({"supervisor.score_on": 0.7 + factor * change})).events
        t = events["t"][np.isin(events["kind"], list(INTERVENTION_KINDS))]
        assert bool(((t >= fault["t_start"]) & (t < fault["t_end"])).any()) == caught, factor


@pytest.mark.parametrize("key", mg.MARGIN_KEYS)
@pytest.mark.parametrize("config", ["seed", "recommended"])
def test_threshold_params_equal_build_params(config, key):
    """The search's parameter rows are exactly build_params of the config with that key changed."""
    from mrac_telemetry.config import builtin

    cfg = builtin(config)
    v0 = getattr(cfg.supervisor, key)
    values = [v0 * f for f in (0.81, 0.9, 1.0, 1.013, 1.5, 3.7)] + ([0.0] if key != "score_on" else [])
    rows = mg.threshold_params(build_params(cfg), cfg, [key] * len(values), values)
    for row, v in zip(rows, values):
        want = build_params(cfg.with_overrides({f"supervisor.{key}": float(v)}))[0]
        assert row.tobytes() == want.tobytes(), v


def test_bisection_continues_below_a_non_monotone_ninety_percent():
    """When 90 % of the bracketed change also flips, the search continues below it."""

    # the bisection converges on 0.5; 90 % of that lands in a narrow flip region below it
    def flips(d):
        return 0.4512 <= d <= 0.4516 or d >= 0.5

    gen = mg._direction_search(1.0, 0.0, 10.0, 0.3, 0.01, None)
    d = next(gen)
    try:
        while True:
            d = gen.send(flips(d))
    except StopIteration as stop:
        a, b = stop.value
    assert b < 0.5 and flips(b) and not flips(0.9 * b) and abs(b - a) <= 0.01 * b


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_quiet_start_equals_sync_start(name, monkeypatch):
    """Replays of raised values from the last zero of the persistence counter give the same margins
    as replays from the last sync decision (every decision of the sample logs, searched locally)."""
    log = sample_log(name)
    quiet = audit(log, global_horizon=0)
    original = mg.MarginSearch.__init__

    def sync_only(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.last_zero = None

    monkeypatch.setattr(mg.MarginSearch, "__init__", sync_only)
    sync = audit(log, global_horizon=0)
    pairs = [
        (a["margin_search"][k], b["margin_search"][k])
        for a, b in zip(quiet["decisions"], sync["decisions"])
        for k in mg.MARGIN_KEYS
    ]
    assert any(a["replayed_from_step"] > b["replayed_from_step"] for a, b in pairs)  # the quiet start is later
    assert [a["change"] for a, _ in pairs] == [b["change"] for _, b in pairs]


def test_direction_that_never_settles_is_unresolved():
    """When 90 % of every bracketed change flips too, the direction ends unresolved (a null margin)."""
    gen = mg._direction_search(1.0, 0.0, 10.0, 0.3, 0.01, None)
    d = next(gen)
    probes = 0
    try:
        while True:
            probes += 1
            d = gen.send(d > 0)  # every positive change flips: no bracket ever settles
    except StopIteration as stop:
        assert stop.value == mg.UNRESOLVED
    assert probes < 1000
