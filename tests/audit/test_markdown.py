"""The Markdown summary: paste-ready, one line per decision, damage first, nothing missing leaks."""

from __future__ import annotations

import re

import pytest
from audit import report_fixture as fx


@pytest.fixture(scope="module")
def saturation():
    return fx.report(fx.SATURATION)


def md(rep):
    from replay.audit.markdown import render_markdown

    return render_markdown(rep)


def decision_rows(text: str) -> list[str]:
    return [line for line in text.splitlines() if re.match(r"^\| \d+ \|", line)]


def test_names_every_decision_with_time_kind_and_verdict(saturation):
    """One table row per decision, in order, with its time, step, kind, verdict and margins' columns."""
    from replay.audit.numbers import time_decimals, time_s

    text = md(saturation)
    rows = decision_rows(text)
    assert len(rows) == len(saturation["decisions"]) > 0
    tdec = time_decimals(saturation["log"]["dt"])
    for i, (d, row) in enumerate(zip(saturation["decisions"], rows), start=1):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == str(i)
        assert cells[1] == time_s(d["t"], tdec)
        assert cells[2] == str(d["step"])
        assert cells[3] == d["kind"] + (" (not counted)" if d.get("intervention") is False else "")
        assert cells[5] == f"**{d['verdict']}**"
        assert len(cells) == 12


def test_names_the_run_and_the_config_hash(saturation):
    """The summary names the log, the config and its hash."""
    text = md(saturation)
    assert saturation["config"]["hash"][:16] in text
    assert saturation["config"]["name"] in text
    assert str(saturation["log"]["path"]) in text


def test_margins_are_signed_with_units(saturation):
    """Margins read as signed changes, the time keys in s."""
    rep = fx.damaged(saturation)
    rep["decisions"][0]["margins"] = {"score_on": 0.0123, "persistence_time": -0.35, "dwell_time": None}
    row = decision_rows(md(rep))[0]
    assert "| +0.0123 | -0.35 s | — |" in row


def test_damage_comes_first(saturation):
    """A damaged log's statement is the first thing after the title."""
    rep = fx.damaged(saturation)
    lines = [line for line in md(rep).splitlines() if line]
    assert lines[1].startswith("> **Damaged log:**")
    assert rep["log"]["damage"]["statement"] in lines[1]


def test_intact_log_states_no_damage(saturation):
    """An intact log has no damage line."""
    assert "Damaged" not in md(saturation)


def test_missed_faults_listed_with_their_margins(saturation):
    """Each missed fault gets a line with its interval and the change that would have caught it."""
    text = md(fx.damaged(saturation))
    line = next(line for line in text.splitlines() if line.startswith("- sensor_bias"))
    assert "70.00 s" in line and "80.00 s" in line and "-0.05" in line and "-0.2 s" in line


def test_no_decisions_said_plainly(saturation):
    """A log without decisions says so instead of an empty table."""
    text = md(fx.no_decisions(saturation))
    assert decision_rows(text) == []
    assert "No decisions" in text


def test_new_config_diff_summarised(saturation):
    """Under a new config: the changed keys and per method the diff counts and first divergent step."""
    rep = fx.under_new_config(saturation)
    text = md(rep)
    assert "`supervisor.score_on` 0.45 → 0.6" in text
    for method in ("shadow", "resimulate"):
        step = rep["under_new_config"][method]["first_divergent_step"]
        assert re.search(rf"^- {method}: .* first divergent step {step}$", text, re.MULTILINE)


def test_nothing_missing_leaks(saturation):
    """Nulls and NaN read as an em dash; pipes inside values do not break the table."""
    rep = fx.damaged(saturation)
    d = rep["decisions"][0]
    d["label"] = None
    d["detection_delay_s"] = float("nan")
    d["reason"] = "a | b"
    d["kind"] = "odd|kind"
    text = md(rep)
    assert not re.search(r"\b(None|nan|NaN)\b", text)
    row = decision_rows(text)[0]
    assert "odd\\|kind" in row
    assert len(re.split(r"(?<!\\)\|", row.strip().strip("|"))) == 12


def test_compare_markdown_aligns_both_runs(saturation):
    """The comparison names both runs and has one row per aligned pair or lone decision."""
    from replay.audit.compare import align, match_window, render_compare_markdown

    seed = fx.report(fx.SEED)
    text = render_compare_markdown(saturation, seed)
    assert saturation["config"]["hash"][:16] in text and seed["config"]["hash"][:16] in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| A t")]
    expected = align(saturation["decisions"], seed["decisions"], match_window(saturation, seed))
    assert len(rows) == len(expected)
