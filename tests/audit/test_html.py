"""The HTML audit report: self-contained, well-formed, complete, bounded, and clean in a real browser."""

from __future__ import annotations

import copy
import re
from html.parser import HTMLParser

import numpy as np
import pytest
from audit import report_fixture as fx
from audit.browser import Chromium, chromium_binary

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}
# SVG elements the renderer writes self-closed
SELF_CLOSED_OK = {"rect", "line", "polyline", "polygon", "circle", "path"}


class TagBalance(HTMLParser):
    """Records every end tag that does not close the innermost open element."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.ids: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.ids += [v for k, v in attrs if k == "id"]
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.ids += [v for k, v in attrs if k == "id"]
        if tag not in VOID and tag not in SELF_CLOSED_OK:
            self.errors.append(f"self-closed <{tag}/>")

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else 'nothing'}> at {self.getpos()}")
            if tag in self.stack:
                while self.stack.pop() != tag:
                    pass
            return
        self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def parse(page: str) -> TagBalance:
    p = TagBalance()
    p.feed(page)
    p.close()
    return p


@pytest.fixture(scope="module")
def saturation():
    return fx.report(fx.SATURATION)


@pytest.fixture(scope="module")
def page(saturation):
    from replay.audit.html import render_html

    return render_html(saturation)


def render(rep):
    from replay.audit.html import render_html

    return render_html(rep)


def test_page_is_balanced_html(page):
    """html.parser finds every element closed in order, and one html/head/body."""
    p = parse(page)
    assert p.errors == []
    assert p.stack == []
    assert page.startswith("<!DOCTYPE html>")
    assert page.count("<body") == 1 and page.count("</html>") == 1


def test_ids_are_unique(page):
    """Anchors (and any SVG ids) are unique across the page, so inline plots cannot clash."""
    ids = parse(page).ids
    assert len(ids) == len(set(ids))


def test_every_decision_has_a_card_with_its_time_step_and_verdict(saturation, page):
    """Each decision gets its own card naming its time, step, kind and verdict."""
    from replay.audit.numbers import time_decimals, time_s

    cards = re.split(r'<article class="card" id="decision-\d+">', page)[1:]
    decisions = saturation["decisions"]
    assert decisions, "the saturation run has decisions"
    assert len(cards) == len(decisions)
    tdec = time_decimals(saturation["log"]["dt"])
    for d, card in zip(decisions, cards):
        assert time_s(d["t"], tdec) in card
        assert f"step {d['step']}" in card
        assert d["verdict"] in card
        assert d["kind"].replace("_", " ") in card
        assert "<svg" in card, "the card carries its window plot"


def test_no_missing_value_leaks_as_none_or_nan(saturation):
    """Nulls, NaN and absent keys render as an em dash, never as None/nan/undefined."""
    rep = fx.under_new_config(fx.damaged(saturation))
    d = rep["decisions"][0]
    d["label"] = None
    d["detection_delay_s"] = float("nan")
    d["margins"] = {"score_on": None, "persistence_time": float("nan")}
    d["jump"] = {"param_error_before": None}
    d.pop("bumpless")
    page = render(rep)
    text = " ".join(parse(page).text)
    for word in ("None", "nan", "NaN", "undefined", "inf"):
        assert not re.search(rf"\b{word}\b", text), word
    assert not re.search(r"\b(None|nan|NaN)\b", page)


def test_page_is_self_contained(page):
    """No script, stylesheet link, font, image or frame is fetched: the only URL is the SVG namespace."""
    urls = set(re.findall(r"(?:https?:)?//[^\s\"'<>)]+", page))
    assert urls <= {"http://www.w3.org/2000/svg"}
    for pattern in (r"<script", r"<link\b", r"<img\b", r"<iframe", r"@import", r"url\("):
        assert not re.search(pattern, page, re.IGNORECASE), pattern


def test_run_summary_names_config_hash_and_explains_verdicts(saturation, page):
    """The summary shows the config name, the hash's first 16 digits and each verdict word's meaning."""
    from replay.audit.html import VERDICTS

    assert saturation["config"]["hash"][:16] in page
    assert saturation["config"]["name"] in page
    for word, meaning in VERDICTS.items():
        assert meaning in page, word


def test_damage_statement_comes_first(saturation):
    """A damaged log's statement is shown above the run summary, and the gap is drawn in the timeline."""
    rep = fx.damaged(saturation)
    page = render(rep)
    statement = rep["log"]["damage"]["statement"]
    assert page.index(statement) < page.index('id="summary"')
    assert "Damaged log." in page
    timeline = page[page.index('id="timeline"') : page.index('id="decisions"')]
    assert ">gap</text>" in timeline
    assert "trust: reduced" in page


def test_intact_log_has_no_damage_banner(page):
    """An intact log shows no damage banner."""
    assert 'class="damage"' not in page


def test_report_without_decisions_says_so(saturation):
    """A log with no decisions still renders and says that the supervisor never acted."""
    page = render(fx.no_decisions(saturation))
    assert "No decisions in this log" in page
    assert parse(page).errors == []


def test_new_config_diff_is_shown_for_shadow_and_resimulate(saturation):
    """Under a new config: changed keys, and per method the added/removed/shifted rows and first divergent step."""
    rep = fx.under_new_config(saturation)
    page = render(rep)
    section = page[page.index('id="new-config"') :]
    assert "supervisor.score_on" in page
    for method in ("shadow", "resimulate"):
        diff = rep["under_new_config"][method]
        assert f"<h4>{method}" in section
        assert f"<strong>{diff['first_divergent_step']}</strong>" in section
    assert section.count("<td>removed</td>") == 2
    assert section.count("<td>shifted</td>") == 1
    assert section.count("<td>added</td>") == 1


def test_analysis_diff_under_a_new_config_is_rendered_row_for_row():
    """The analysis' own report under score_on 0.7 on the seed run: one row per added/removed/shifted decision."""
    from replay.audit.html import method_diff

    rep = fx.real_under_new_config(fx.SEED, {"supervisor.score_on": 0.7})
    if rep is None:
        pytest.fail("replay.audit.analysis is not importable")
    page = render(rep)
    section = page[page.index('id="new-config"') :]
    boxes = section.split('<div class="box">')[1:]
    assert len(boxes) == 2
    for method, box in zip(("shadow", "resimulate"), boxes):
        diff = method_diff(rep, method)
        assert box.startswith(f"\n    <h4>{method}")
        for change in ("added", "removed", "shifted"):
            assert box.count(f"<td>{change}</td>") == len(diff.get(change) or [])
        step = diff["first_divergent_step"]
        assert (f"<strong>{step}</strong>" if step is not None else "none (identical)") in box
    assert "supervisor.score_on" in page


def test_recorded_config_has_no_diff_section(page):
    """Without a new config there is no decision-diff section."""
    assert 'id="new-config"' not in page


def test_missed_faults_and_near_misses_tables(saturation):
    """Missed faults list their label and margins; near-misses their fraction of score_on."""
    page = render(fx.damaged(saturation))
    missed = page[page.index('id="missed"') : page.index('id="near-misses"')]
    assert "sensor_bias" in missed and "-0.05" in missed and "-0.2" in missed
    near = page[page.index('id="near-misses"') : page.index('id="performance"')]
    assert "97.8 %" in near


def test_every_plot_axis_names_its_unit(page):
    """Every panel label of every plot carries a unit, and the time axis is in s."""
    panel_labels = re.findall(r'<text [^>]*font-weight="600"[^>]*>([^<]*)</text>', page)
    axis = [s for s in panel_labels if not s.startswith("#") and "_" not in s[:2]]
    titled = [s for s in axis if "(" in s]
    assert titled, "plots have labelled panels"
    for label in titled:
        assert label.endswith("(dimensionless)") or label.endswith("(s)"), label
    assert page.count("time t (s)") == 1 + len(re.findall(r'<article class="card"', page))


def synthetic_long_report(base: dict, decisions: int, window_samples: int) -> dict:
    """A report as large as a one-hour 1 kHz run can make it: full timeline, many decisions, long raw windows."""
    rep = copy.deepcopy(base)
    d0 = rep["decisions"][0]
    rng = np.random.default_rng(0)
    t = np.linspace(0, 4.0, window_samples)
    w = {k: rng.normal(size=window_samples).tolist() for k in ("e", "u_cmd", "u_act", "u_limit", "J")}
    w["theta"] = [rng.normal(size=window_samples).tolist() for _ in d0["window"]["theta"]]
    out = []
    for i in range(decisions):
        d = copy.deepcopy({k: v for k, v in d0.items() if k != "window"})
        d["t"] = 10.0 + 10.0 * i
        d["step"] = 10_000 + 10_000 * i
        d["window"] = dict(w, t=(t + d["t"] - 2.0).tolist())
        out.append(d)
    rep["decisions"] = out
    n = len(rep["timeline"]["t"])
    rep["timeline"]["t"] = np.linspace(0, 3600, n).tolist()
    rep["timeline"]["bucket"] = 1800
    for series in rep["timeline"]["series"].values():
        series["min"] = (rng.normal(size=n) - 1).tolist()
        series["max"] = (rng.normal(size=n) + 1).tolist()
    rep["timeline"]["series"]["mode"] = {"min": [0.0] * n, "max": rng.integers(0, 3, n).astype(float).tolist()}
    return rep


def test_size_stays_bounded_for_a_long_run_with_many_decisions(saturation):
    """300 decisions with 4000-sample windows and a noisy 2000-point timeline stay under 5 MB."""
    from replay.audit.html import MAX_WINDOW_PLOTS

    rep = synthetic_long_report(saturation, 300, 4000)
    page = render(rep)
    assert len(page.encode()) < 5_000_000
    assert page.count('<article class="card"') == 300
    assert page.count("window plot left out") == 300 - MAX_WINDOW_PLOTS


def test_plotted_points_are_bounded_by_the_pixel_width(saturation):
    """No polyline or band of the timeline has more vertices than twice the plot's pixel width."""
    from replay.audit import plots
    from replay.audit.html import timeline_svg

    svg = timeline_svg(synthetic_long_report(saturation, 1, 4000))
    width = 960 - plots.LEFT - plots.RIGHT
    counts = [len(m.split()) for m in re.findall(r'points="([^"]*)"', svg)]
    assert counts and max(counts) <= 2 * width


def test_envelope_reduction_is_exact():
    """Merging envelope buckets keeps the min of the minima and the max of the maxima."""
    from replay.audit.plots import reduce_envelope

    rng = np.random.default_rng(1)
    lo = rng.normal(size=1000)
    hi = lo + rng.uniform(size=1000)
    lo[100:130] = np.nan
    hi[100:130] = np.nan
    t = np.arange(1000.0)
    tr, lr, hr = reduce_envelope(t, lo, hi, 100)
    assert len(tr) == 100
    assert np.nanmin(lr) == np.nanmin(lo) and np.nanmax(hr) == np.nanmax(hi)
    assert lr[5] == np.nanmin(lo[50:60]) and hr[5] == np.nanmax(hi[50:60])
    assert np.isnan(lr[11]) and np.isnan(hr[11])


@pytest.mark.parametrize(
    "lo, hi",
    [
        (0.03, 3.17),
        (-0.1, 2.4),
        (-3.2, 1.2),
        (0.0, 100.0),
        (30.0, 34.0),
        (0.4, 0.45),
        (-1e-4, 1e-4),
        (1e5, 3e5),
        (-3.0, 8.5),
    ],
)
def test_ticks_are_round_and_inside_the_range(lo, hi):
    """At least three ticks, evenly spaced, inside the axis range, labelled distinctly and (nearly) exactly."""
    from replay.audit.plots import nice_ticks, tick_label

    ticks = nice_ticks(lo, hi, 4)
    assert len(ticks) >= 3
    assert lo - 1e-12 <= ticks[0] and ticks[-1] <= hi + 1e-12
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0])
    labels = [tick_label(v, ticks) for v in ticks]
    assert len(set(labels)) == len(labels)
    assert np.allclose([float(x) for x in labels], ticks, rtol=0.05, atol=1e-12)


@pytest.mark.parametrize(
    "value, text",
    [
        (None, "—"),
        (float("nan"), "—"),
        (float("inf"), "—"),
        (0.0, "0"),
        (43.3, "43.3"),
        (-0.29261545, "-0.2926"),
        (1.23e-4, "1.23e-4"),
        (3_600_000, "3,600,000"),
        (4330, "4330"),
        (True, "yes"),
        (-1e-20, "-1e-20"),
    ],
)
def test_number_formatting(value, text):
    """Numbers get four significant digits, missing values an em dash."""
    from replay.audit.numbers import num

    assert num(value) == text


@pytest.mark.parametrize("dt, decimals", [(0.01, 2), (0.001, 3), (0.1, 2), (None, 2), (2.5e-4, 4)])
def test_times_resolve_one_step(dt, decimals):
    """Times are shown with as many decimals as one step of dt needs (at least 2)."""
    from replay.audit.numbers import time_decimals

    assert time_decimals(dt) == decimals


# ------------------------------------------------------------------ real browser


@pytest.fixture(scope="module")
def browser():
    if chromium_binary() is None:
        pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
    with Chromium() as b:
        yield b


def test_browser_helper_sees_console_errors_exceptions_and_requests(browser, tmp_path):
    """The helper is able to fail: a page that logs an error, throws and fetches a URL is caught on all three."""
    bad = tmp_path / "bad.html"
    bad.write_text(
        "<!DOCTYPE html><html><body><img src='http://127.0.0.1:9/x.png'>"
        "<script>console.error('boom'); throw new Error('thrown');</script></body></html>"
    )
    visit = browser.visit(bad)
    assert any("boom" in e for e in visit.console_errors)
    assert any("thrown" in e for e in visit.exceptions)
    assert visit.requests == ["http://127.0.0.1:9/x.png"]


def test_report_opens_in_chromium_with_no_console_error_and_no_request(browser, page, tmp_path):
    """The saturation report loads in headless Chromium: no console message, exception or network request."""
    path = tmp_path / "report.html"
    path.write_text(page, encoding="utf-8")
    visit = browser.visit(path, screenshot=True)
    assert visit.console == [] and visit.log_entries == []
    assert visit.exceptions == []
    assert visit.requests == []
    assert visit.png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = visit.size
    assert width <= 1280, "no horizontal overflow at a laptop width"
    assert height > 2000, "the full page was captured"


def test_damaged_report_with_new_config_opens_cleanly(browser, saturation, tmp_path):
    """The damaged, new-config variant also loads without errors or requests."""
    path = tmp_path / "damaged.html"
    path.write_text(render(fx.under_new_config(fx.damaged(saturation))), encoding="utf-8")
    visit = browser.visit(path)
    assert visit.console_errors == [] and visit.exceptions == [] and visit.requests == []


def test_report_prints_to_pdf(browser, page, tmp_path):
    """Printing (print media, A4) produces a PDF without errors."""
    path = tmp_path / "report.html"
    path.write_text(page, encoding="utf-8")
    visit = browser.visit(path, media="print", pdf=True)
    assert visit.pdf[:5] == b"%PDF-"
    assert len(visit.pdf) > 10_000
    assert visit.console_errors == [] and visit.requests == []


def test_compare_page_opens_cleanly(browser, saturation, tmp_path):
    """The side-by-side comparison loads without errors or requests."""
    from replay.audit.compare import render_compare_html

    path = tmp_path / "compare.html"
    path.write_text(render_compare_html(saturation, fx.report(fx.SEED)), encoding="utf-8")
    visit = browser.visit(path)
    assert visit.console_errors == [] and visit.exceptions == [] and visit.requests == []


# ------------------------------------------------------------------ compare


def test_compare_aligns_decisions_by_time_and_kind():
    """Same-kind decisions within the window pair, closest first; the rest stand alone, in time order."""
    from replay.audit.compare import align

    a = [{"t": 10.0, "kind": "soft_reset"}, {"t": 30.0, "kind": "fallback"}, {"t": 50.0, "kind": "soft_reset"}]
    b = [{"t": 10.4, "kind": "soft_reset"}, {"t": 30.1, "kind": "soft_reset"}, {"t": 70.0, "kind": "soft_reset"}]
    rows = align(a, b, window=8.0)
    assert [(r["a"], r["b"]) for r in rows] == [(0, 0), (1, None), (None, 1), (2, None), (None, 2)]
    assert rows[0]["dt"] == pytest.approx(0.4)


def test_compare_alignment_keeps_both_columns_in_time_order():
    """A pair whose B side is earlier than a lone A decision does not break either column's order."""
    from replay.audit.compare import align

    a = [{"t": 43.3, "kind": "soft_reset"}, {"t": 58.4, "kind": "soft_reset"}]
    b = [
        {"t": t, "kind": k}
        for t, k in (
            (32.45, "soft_reset"),
            (34.45, "mode_change"),
            (50.88, "soft_reset"),
            (52.88, "mode_change"),
            (53.93, "dwell_blocked"),
        )
    ]
    rows = align(a, b, window=8.0)
    a_col = [a[r["a"]]["t"] for r in rows if r["a"] is not None]
    b_col = [b[r["b"]]["t"] for r in rows if r["b"] is not None]
    assert a_col == sorted(a_col) and len(a_col) == 2
    assert b_col == sorted(b_col) and len(b_col) == 5
    assert sum(r["a"] is not None and r["b"] is not None for r in rows) == 1


def test_compare_html_shows_both_runs_and_every_decision(saturation):
    """Both runs' summaries, both timelines and every decision of each side appear."""
    from replay.audit.compare import render_compare_html
    from replay.audit.numbers import time_s

    seed = fx.report(fx.SEED)
    page = render_compare_html(saturation, seed)
    assert parse(page).errors == []
    assert page.count("<svg") >= 2
    for rep in (saturation, seed):
        assert rep["config"]["hash"][:16] in page
        for d in rep["decisions"]:
            assert time_s(d["t"]) in page


def test_large_step_numbers_are_written_plain(saturation):
    """Steps of a long run read as plain integers (searchable), not grouped with commas."""
    rep = copy.deepcopy(saturation)
    rep["decisions"][0]["step"] = 1_234_567
    page = render(rep)
    assert "step 1234567" in page and "1,234,567" not in page


def test_strided_window_says_so(saturation):
    """A window the analysis thinned to every n-th sample is labelled as such under its plot."""
    rep = copy.deepcopy(saturation)
    rep["decisions"][0]["window"]["stride"] = 10
    for d in rep["decisions"][1:]:
        d["window"]["stride"] = 1
    page = render(rep)
    assert page.count("window drawn from every 10th sample") == 1


@pytest.fixture(scope="module")
def truncated_report(tmp_path_factory):
    """The analysis' report of the bias run's MCAP cut in half (a damaged log)."""
    if not fx.analysis_available():
        pytest.fail("replay.audit.analysis is not importable")
    import replay
    from replay.audit.analysis import audit

    data = (fx.ROOT / "sample_logs" / "bias" / "run.mcap").read_bytes()
    path = tmp_path_factory.mktemp("damaged") / "run.mcap"
    path.write_bytes(data[: len(data) // 2])
    return audit(replay.load(str(path)))


def test_analysis_damaged_report_states_damage_first_and_marks_the_lost_tail(truncated_report, browser, tmp_path):
    """A truncated log's real report: damage above the summary, the lost tail drawn as a gap, clean in Chromium."""
    assert truncated_report["log"]["damage"]["intact"] is False
    page = render(truncated_report)
    statement = truncated_report["log"]["damage"]["statement"]
    assert page.index("Damaged log.") < page.index('id="summary"')
    assert page.index(statement) < page.index('id="summary"')
    timeline = page[page.index('id="timeline"') : page.index('id="decisions"')]
    assert ">gap</text>" in timeline
    path = tmp_path / "damaged.html"
    path.write_text(page, encoding="utf-8")
    visit = browser.visit(path)
    assert visit.console_errors == [] and visit.exceptions == [] and visit.requests == []
