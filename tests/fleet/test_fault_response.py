"""A fault kind's expected response: dropouts answered on their samples, fallback recovery vs a lasting fault."""

from __future__ import annotations

import attrs
import numpy as np
import pandas as pd
import pytest
from fleet.fleet_support import run_cli

from mrac_telemetry.record_layout import EV_FALLBACK
from mrac_telemetry.scenarios import Label
from replay.audit.fault_response import dropout_response, fault_end
from replay.fleet.checklist import build_checklist
from replay.fleet.tasks import _audit_rows

# dropout seed 4 under recommended: a 0.51 s dropout (fallback) and a 0.09 s one (shorter than max_invalid_time)
LONG, SHORT = (22.95, 23.46), (45.82, 45.91)


@pytest.fixture(scope="module")
def dropout_log(tmp_path_factory):
    from replay.loader import load

    out = tmp_path_factory.mktemp("dropout") / "run"
    argv = ["run", "--scenario", "dropout", "--seed", "4", "--config", "recommended", "--out", str(out), "--no-rrd"]
    assert run_cli(*argv) == 0
    return load(out)


def _rows(log):
    spec = {"path": log.source, "run_id": "dropout-s004", "key": "k", "log_hash": "h", "scan": False}
    return _audit_rows(spec, log)


def _checklist(rows):
    frames = {k: pd.DataFrame(rows[k]) for k in ("decisions", "labels", "scan")}
    return build_checklist(pd.DataFrame([rows["run"]]), frames["decisions"], frames["labels"], frames["scan"])


def _faults_item(log):
    rows = _rows(log)
    return {i["key"]: i for i in _checklist(rows)["items"]}["faults-separate"], rows


def _tampered(log, field, value, at=SHORT):
    """A copy of ``log`` with ``field`` set to ``value`` on the first dropped sample of the interval ``at``."""
    samples = log.samples.copy()
    row = int(np.flatnonzero((samples["t"] >= at[0]) & (samples["dropout"] == 1))[0])
    samples[field][row] = value
    return attrs.evolve(log, samples=samples)


def test_recorded_dropouts_are_answered(dropout_log):
    """The short dropout is answered on its samples (every one flagged, theta_dot = 0), the long one by a fallback."""
    item, rows = _faults_item(dropout_log)
    labels = {(r["t_start"], r["t_end"]): r for r in rows["labels"]}
    short, long = labels[SHORT], labels[LONG]
    assert (short["detected"], short["detected_by"], short["dropped_samples"]) == (True, "samples", 9)
    assert short["flagged_samples"] == 9 and short["adapted_samples"] == 0
    assert (long["detected"], long["detected_by"], long["expected_response"]) == (
        True,
        "intervention",
        "flag+freeze samples, fallback",
    )
    assert long["detection_delay_s"] == pytest.approx(0.09)
    assert item["verdict"] == "PASS" and rows["run"]["missed_faults"] == 0


@pytest.mark.parametrize(
    "field, value, reason",
    [
        ("sensor_invalid", 0, "1 of 9 dropped sample(s) not flagged sensor_invalid"),
        ("theta_dot", 0.25, "the law ran on 1 dropped sample(s)"),
    ],
)
def test_unhandled_dropout_sample_fails(dropout_log, field, value, reason):
    """A dropped sample not flagged, or one the law adapted on, makes the short dropout a miss: the item FAILs."""
    item, rows = _faults_item(_tampered(dropout_log, field, value))
    assert item["verdict"] == "FAIL" and item["runs"] == ["dropout-s004"]
    missed = [e for e in item["evidence"] if e.strip().startswith("missed:")]
    assert len(missed) == 1 and f"{SHORT[0]:.2f}-{SHORT[1]:.2f}" in missed[0] and reason in missed[0]
    assert rows["run"]["missed_faults"] == 1  # the per-run audit counts it too


def test_long_dropout_without_fallback_fails(dropout_log):
    """A dropout lasting max_invalid_time with its fallback event removed is a miss, though every sample was flagged."""
    ev = dropout_log.events
    keep = ~((ev["kind"] == EV_FALLBACK) & (ev["t"] >= LONG[0]) & (ev["t"] < LONG[1]))
    log = attrs.evolve(
        dropout_log, events=ev[keep], windows=[w for w, k in zip(dropout_log.windows, keep, strict=True) if k]
    )
    item, _ = _faults_item(log)
    assert item["verdict"] == "FAIL"
    assert any("max_invalid_time 0.10 s and no fallback inside" in e for e in item["evidence"])


def test_dropout_response_counts_the_samples(dropout_log):
    """The response reads the dropped samples of the interval: the long one needs a fallback, the short one not."""
    long = dropout_response(dropout_log.samples, *LONG, dropout_log.dt, 10)
    short = dropout_response(dropout_log.samples, *SHORT, dropout_log.dt, 10)
    assert (long.dropped, long.fallback_required, short.dropped, short.fallback_required) == (51, True, 9, False)
    assert short.samples_handled and short.first_flag_t == pytest.approx(SHORT[0])


@pytest.mark.parametrize(
    "labels, t, end",
    [
        # the drift scenario: one growing bias, tolerated first, a fault once it is a bias fault's size
        ([("drift", 100.0, 500.0, "tolerate"), ("drift", 500.0, 1800.0, "intervene")], 300.0, 1800.0),
        ([("bias", 30.0, 55.0, "intervene")], 40.0, 55.0),
        # a condition only ever tolerated (weak excitation) is one the loop must work under
        ([("weak", 0.0, 1800.0, "tolerate")], 300.0, 300.0),
        ([("drift", 100.0, 500.0, "tolerate"), ("drift", 500.0, 1800.0, "intervene")], 50.0, 50.0),
    ],
)
def test_fault_end_follows_the_fault(labels, t, end):
    """A fallback's fault ends where the contiguous labels of its kind holding a fault end."""
    assert fault_end(t, [Label(a, b, kind, expect) for kind, a, b, expect in labels]) == end


def test_unrecovered_fallback_where_expected_fails(dropout_log):
    """A fallback whose recovery is expected and that never recovers FAILs the fallback item."""
    rows = _rows(dropout_log)
    for d in rows["decisions"]:
        if d["kind"] == "fallback":
            assert d["recovery_expected"] and d["recovered_t"] is not None
            d["recovered_t"] = None
    item = {i["key"]: i for i in _checklist(rows)["items"]}["fallback"]
    assert item["verdict"] == "FAIL" and item["runs"] == ["dropout-s004"]
