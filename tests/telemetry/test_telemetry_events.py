"""Typed events: the reason line, the enrichment, and the pre/post windows cut from the stream."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from telemetry.telemetry_support import same_bytes, truncated

from mrac_telemetry.config import builtin
from mrac_telemetry.record_layout import (
    EV_DWELL_BLOCKED,
    EV_FALLBACK,
    EV_HARD_RESET,
    EV_MODE_CHANGE,
    EV_OVERRUN,
    EV_RECOVER,
    EV_SENSOR_INVALID,
    EV_SOFT_RESET,
    EV_TELEMETRY_GAP,
    EVENT_DTYPE,
    R_DELAY,
    R_DWELL,
    R_HOLD_EXPIRED,
    R_IMPLAUSIBLE,
    R_NEAR_BOUND,
    R_OVERFLOW,
    R_OVERRUN,
    R_RECOVERY_TEST,
    R_SCORE,
    R_SCORE_CLEARED,
    R_SENSOR_INVALID,
    R_TELEMETRY,
    R_TERM_BOUNDARY,
    R_TERM_ERROR,
    R_TERM_RATE,
    sample_dtype,
)
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.telemetry.events import WindowCutter, cut_windows, describe, typed_event
from mrac_telemetry.telemetry.recorder import record_run

SEED = builtin("seed")
HYBRID = builtin("recommended")


def event(kind, reason, *, terms=(0, 0, 0, 0, 0), score=0.0, persistence=70, dwell=2**31 - 1, modes=(0, 0), **fields):
    ev = np.zeros(1, EVENT_DTYPE)
    ev["kind"], ev["reason"], ev["score"], ev["persistence"], ev["dwell"] = kind, reason, score, persistence, dwell
    ev["terms"] = terms
    ev["mode_before"], ev["mode_after"] = modes
    for name, value in fields.items():
        ev[name] = value
    return ev[0]


LINES = [
    (
        "reset on two crossed terms",
        SEED,
        event(EV_SOFT_RESET, R_SCORE | R_TERM_ERROR | R_TERM_RATE, terms=(0.31, 0.05, 0.27, 0, 0.09), score=0.72),
        "soft reset: error term 0.31 + rate term 0.27 of J = 0.72 > score_on (J_on) = 0.65 for 0.70 s",
    ),
    (
        "no term crossed: the largest explain half of J",
        HYBRID,
        event(EV_SOFT_RESET, R_SCORE, terms=(0.2, 0.1, 0.15, 0, 0.05), score=0.5, modes=(0, 1)),
        "soft reset (NORMAL -> HOLD): error term 0.20 + rate term 0.15 of J = 0.50 > score_on (J_on) = 0.45 for 0.70 s",
    ),
    (
        "deferred by dwell, J already below score_on",
        HYBRID,
        event(
            EV_DWELL_BLOCKED,
            R_SCORE | R_DWELL | R_TERM_ERROR,
            terms=(0.21, 0.05, 0.05, 0, 0.05),
            score=0.36,
            persistence=128,
            dwell=451,
        ),
        "dwell blocked: error term 0.21 of J = 0.36 <= score_on (J_on) = 0.45, after 1.28 s above score_on (T_p = 0.7 s); "
        "reset deferred: 4.51 s since the last reset < T_d = 8 s",
    ),
    (
        "near a bound",
        HYBRID,
        event(
            EV_HARD_RESET,
            R_SCORE | R_NEAR_BOUND | R_TERM_BOUNDARY,
            terms=(0.1, 0.24, 0, 0, 0),
            score=1.1,
            B=0.95,
            modes=(0, 1),
        ),
        "hard reset (NORMAL -> HOLD): boundary term 0.24 + error term 0.10 of J = 1.10 > score_on (J_on) = 0.45 for 0.70 s (near a bound: B = 0.95 > 0.9)",
    ),
    (
        "score cleared",
        HYBRID,
        event(EV_MODE_CHANGE, R_SCORE_CLEARED, score=0.3, modes=(1, 0)),
        "mode change (HOLD -> NORMAL): J = 0.30 < score_off (J_off) = 0.36",
    ),
    (
        "hold expired",
        HYBRID,
        event(EV_FALLBACK, R_HOLD_EXPIRED, score=0.5, modes=(1, 2)),
        "fallback (HOLD -> FALLBACK): hold of 2 s ended with J = 0.50 >= score_off (J_off) = 0.36 or invalid signals",
    ),
    (
        "recovery",
        HYBRID,
        event(EV_RECOVER, R_RECOVERY_TEST, score=0.2, modes=(2, 1)),
        "recover (FALLBACK -> HOLD): recovery test passed: J < score_off (J_off) = 0.36 for 1 s",
    ),
    (
        "NaN measurement",
        HYBRID,
        event(EV_SENSOR_INVALID, R_SENSOR_INVALID, y=math.nan),
        "sensor invalid: y = nan is not finite",
    ),
    (
        "measurement out of range",
        HYBRID,
        event(EV_SENSOR_INVALID, R_SENSOR_INVALID, y=2000.0),
        "sensor invalid: |y| = 2e+03 > sensor_limit = 1000",
    ),
    (
        "late measurement",
        HYBRID,
        event(EV_SENSOR_INVALID, R_DELAY),
        "sensor invalid: measurement older than max_delay = 0.05 s",
    ),
    (
        "implausible error",
        HYBRID,
        event(EV_SENSOR_INVALID, R_IMPLAUSIBLE, e=-150.0),
        "sensor invalid: |e| = 150 > plausibility_limit = 100",
    ),
    (
        "fallback on invalid signals",
        HYBRID,
        event(EV_FALLBACK, R_SENSOR_INVALID, y=math.inf, modes=(0, 2)),
        "fallback (NORMAL -> FALLBACK): y = inf is not finite for 0.1 s",
    ),
    (
        "telemetry gap",
        HYBRID,
        event(EV_TELEMETRY_GAP, R_TELEMETRY, step=1024, t=10.24, count=1984),
        "telemetry gap: 1984 samples dropped from step 1024 (t = 10.24 s)",
    ),
    (
        "overflow",
        HYBRID,
        event(EV_HARD_RESET, R_OVERFLOW, score=math.nan, modes=(0, 2)),
        "hard reset (NORMAL -> FALLBACK): theta became non-finite, reset to theta_safe",
    ),
    ("overrun", HYBRID, event(EV_OVERRUN, R_OVERRUN), "overrun: a step took longer than overrun_budget x dt = 0.01 s"),
]


@pytest.mark.parametrize("name, cfg, record, line", LINES, ids=[c[0] for c in LINES])
def test_reason_line(name, cfg, record, line):
    """describe() names the action, the mode switch, and the numbers that decided it."""
    assert describe(record, cfg) == line


def test_reason_lines_of_the_seed_run(seed_recording):
    """The seed's two resets read as the lesson explains them."""
    lines = [describe(ev, SEED) for ev in seed_recording.reference.events]
    assert lines == [
        "soft reset: error term 0.49 of J = 0.72 > score_on (J_on) = 0.65 for 0.70 s",
        "soft reset: error term 0.49 + excitation term 0.06 of J = 0.76 > score_on (J_on) = 0.65 for 0.70 s",
    ]


def test_typed_event_carries_the_decision(seed_recording):
    """Contributions add up to J; thresholds, theta before/after and dwell are the config's and the kernel's."""
    first, second = (typed_event(i, ev, SEED) for i, ev in enumerate(seed_recording.reference.events))
    record = seed_recording.reference.events[1]
    assert math.isclose(sum(second.contributions.values()), float(record["score"]), rel_tol=1e-12)
    assert second.thresholds == SEED.thresholds() and second.config_hash == SEED.hash
    assert same_bytes(second.theta_before, record["theta_before"][:2]) and same_bytes(
        second.theta_after, record["theta_after"][:2]
    )
    assert (first.dwell_s, second.dwell_s, second.persistence_s) == (math.inf, 1510 * SEED.dt, 70 * SEED.dt)
    assert (second.kind_name, second.strategy_name, second.crossed) == ("soft_reset", "soft", ("error", "excitation"))
    assert second.t_ns == 58_400_000_000


def test_window_at_the_end_of_a_run_is_partial(tmp_path):
    """An event shortly before the end gets the samples that exist, and is marked partial."""
    scenario = truncated(make_scenario("seed", SEED), 4330 + 50)  # 50 steps after the first reset
    record_run(SEED, scenario, tmp_path, rrd=False)
    pre, post, partial = read_mcap(tmp_path / "run.mcap").windows[0]
    assert (len(pre), len(post), partial) == (200, 50, True)
    assert post["step"][0] == 4330 and pre["step"][-1] == 4329


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(50, 600),
    block=st.sampled_from([4, 16, 64]),
    pre=st.integers(0, 40),
    post=st.integers(0, 40),
    data=st.data(),
)
def test_cutter_windows_equal_windows_cut_afterwards(n, block, pre, post, data):
    """Cutting windows from the live stream (with drops, any blocking) equals cutting from the whole log."""
    kept_mask = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    event_steps = sorted(data.draw(st.lists(st.integers(0, n - 1), max_size=6)))
    samples = np.zeros(n, sample_dtype(1))
    samples["step"] = np.arange(n)
    kept = samples[kept_mask]
    events = np.zeros(len(event_steps), EVENT_DTYPE)
    events["step"] = event_steps
    cutter = WindowCutter(samples.dtype, pre, post, block)
    got = {}
    for lo in range(0, n, block):  # one loop block: its kept samples, then its events
        in_block = kept[(kept["step"] >= lo) & (kept["step"] < lo + block)]
        got.update(cutter.add_samples(in_block))
        for i, step in enumerate(event_steps):
            if lo <= step < lo + block:
                got.update(cutter.add_event(i, step))
    got.update(cutter.close())
    expected = cut_windows(kept, events, _lengths(pre, post))
    assert sorted(got) == list(range(len(events)))
    for i, window in enumerate(expected):
        assert same_bytes(got[i].pre, window.pre) and same_bytes(got[i].post, window.post)
        assert got[i].partial == window.partial


def _lengths(pre: int, post: int):
    """A config whose windows are ``pre`` and ``post`` samples long."""
    return SEED.with_overrides({"telemetry.pre_window": pre * SEED.dt, "telemetry.post_window": post * SEED.dt})
