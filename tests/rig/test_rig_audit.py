"""Issue 16 item 4: the audit of a rig log adds a timing section (cycle times, overruns, decisions they touch)."""

from __future__ import annotations

import json

import pytest
from conftest import OVERRUN_STEPS, STEPS

from replay.audit.analysis import audit
from replay.audit.html import render_html
from replay.audit.markdown import render_markdown
from replay.loader import load


@pytest.fixture(scope="module")
def rig_report(rig_run):
    return audit(load(rig_run[0]), margins=False)


def _validator():
    import jsonschema
    from support import ROOT

    schema = json.loads((ROOT / "replay" / "audit" / "schema.json").read_text("utf-8"))
    return jsonschema.Draft202012Validator(schema)


def test_rig_report_validates_against_the_schema(rig_report):
    """The rig report, timing section included, is valid JSON under replay/audit/schema.json."""
    data = json.loads(json.dumps(rig_report, allow_nan=False))
    errors = [f"{'/'.join(map(str, e.path))}: {e.message[:200]}" for e in _validator().iter_errors(data)]
    assert not errors, errors[:5]
    assert data["log"]["source"] == "rig"


def test_timing_counts_every_cycle_and_overrun(rig_report, rig_run):
    """Histogram and overrun counts cover every measured cycle; the overruns are the ones fed."""
    timing = rig_report["timing"]
    hist = timing["histogram"]
    assert timing["samples_measured"] == STEPS == sum(hist["counts"]) + hist["above"]
    assert hist["above"] == len(OVERRUN_STEPS)  # 3 dt > twice the budget
    assert timing["overruns"]["count"] == len(OVERRUN_STEPS) and timing["overruns"]["runs"] == 3
    assert [r["step_start"] for r in timing["overruns"]["listed"]] == [3000, 4200, 7000]
    assert timing["elapsed_s"]["max"] == pytest.approx(3 * rig_run[2][0] * 2)


def test_decisions_with_an_overrun_in_their_evidence_window(rig_report):
    """A decision is listed exactly when an overrun lies in its persistence + pre-window before it."""
    timing = rig_report["timing"]
    listed = {d["index"] for d in timing["decisions_with_overrun"]}
    span = round((0.7 + 2.0) / 0.01)  # seed: persistence_time 0.7 s, pre_window 2 s
    expected = {
        d["index"] for d in rig_report["decisions"] if any(d["step"] - span <= k <= d["step"] for k in OVERRUN_STEPS)
    }
    assert listed == expected and listed, (listed, [(d["index"], d["step"]) for d in rig_report["decisions"]])
    first = timing["decisions_with_overrun"][0]
    assert first["first_overrun_step"] == 4200 and first["overruns"] == 1


def test_timing_rendered_in_markdown_and_html(rig_report):
    """Both renderings show the timing section with its overrun count."""
    md = render_markdown(rig_report)
    assert "**Timing (rig):**" in md and "Overruns: 4 cycles in 3 run(s)" in md
    html = render_html(rig_report)
    assert 'id="timing"' in html and "4 cycles in 3 run(s)" in html


def test_simulated_report_has_no_timing_section(seed_run):
    """A simulated log measures no cycle time: its report has no timing section and no timing check."""
    from replay.run_log import RunLog

    report = audit(RunLog.from_result(seed_run), margins=False)
    assert "timing" not in report
    assert "timing" not in {c["name"] for c in report["checks"]}
    assert 'id="timing"' not in render_html(report)
