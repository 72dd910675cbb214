"""What the viewer's layout promises a reader (issue 14): units on every plot, the limit in force,
one colour per estimate component, reset markers unlike the thresholds, no stray lane labels;
and what `view` says when it cannot show anything."""

from __future__ import annotations

import re

import numpy as np
import pyarrow as pa
import pytest
import rerun.blueprint as rrb
from support import ROOT
from telemetry.telemetry_support import rrd_chunks

from mrac_telemetry.cli import main
from mrac_telemetry.config import builtin
from mrac_telemetry.errors import TelemetryError
from mrac_telemetry.sinks import rerun_layout
from mrac_telemetry.sinks.rerun_reader import read_rrd
from mrac_telemetry.telemetry import viewer
from mrac_telemetry.telemetry.sink import RunInfo

SATURATION = ROOT / "sample_logs" / "saturation"
UNIT = re.compile(r"\[(dimensionless|1/s)\]")


def _time_series_views(blueprint: rrb.Blueprint) -> list:
    found, todo = [], [blueprint.root_container]
    while todo:
        item = todo.pop()
        if isinstance(item, rrb.TimeSeriesView):
            found.append(item)
        todo.extend(getattr(item, "contents", None) or [])
    return found


def _static_lines(rrd, entity: str) -> dict:
    """The static SeriesLines of ``entity`` in ``rrd``: {"names": [...], "colors": [...]}."""
    out = {}
    for chunk in rrd_chunks(rrd):
        if chunk.entity_path != entity or not chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for column in batch.schema.names:
            if column.endswith(":names"):
                out["names"] = batch.column(column).to_pylist()[0]
            elif column.endswith(":colors"):
                out["colors"] = batch.column(column).to_pylist()[0]
    return out


def _series(rrd, entity: str) -> tuple[np.ndarray, np.ndarray]:
    chunks = rrd_chunks(rrd)
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks if c.entity_path == entity and not c.is_static])
    table = table.sort_by("t")
    column = table.column("Scalars:scalars").combine_chunks()
    width = len(column[0])
    steps = table.column("t").cast(pa.int64()).to_numpy() // read_rrd(rrd).metadata["dt_ns"]
    return steps, column.values.to_numpy(zero_copy_only=False).reshape(-1, width)


def _plot_lines(entity: str) -> dict:
    """{"names", "colors"} of the series of plot ``entity``: its panel view's line visualizer drawing them."""
    found = []
    for view in _time_series_views(rerun_layout.blueprint(RunInfo(builtin("seed"), {}, 10, simulated=True))):
        for visualizer in view.visualizer_overrides.get("/" + rerun_layout.SAMPLES, []):
            (mapping,) = visualizer.mappings
            if mapping.source_component == rerun_layout.plot_component(entity):
                batches = visualizer.overrides
                found.append({str(b.component_descriptor()): b.as_arrow_array().to_pylist() for b in batches})
    (lines,) = found
    return {"names": lines["SeriesLines:names"], "colors": lines["SeriesLines:colors"]}


def test_every_plot_names_its_unit_and_time_axis():
    """Each time-series view of the embedded blueprint names its y unit and t [s]."""
    info = RunInfo(config=builtin("seed"), scenario={}, steps=10, simulated=True)
    views = _time_series_views(rerun_layout.blueprint(info))
    assert len(views) == len(rerun_layout.PANELS) == 6
    for view in views:
        name = view.name
        assert UNIT.search(name), name
        assert name.endswith("vs t [s]"), name


def test_control_panel_draws_the_limit_in_force():
    """The control view's +/- lines, drawn through their breakpoints, are min(u_limit, control_limit) at every
    sample; the limit drops in the saturation fault."""
    run = read_rrd(SATURATION / "run.rrd")
    steps, values = _series(SATURATION / "run.rrd", "/" + rerun_layout.LIMIT_IN_FORCE)
    assert rerun_layout.LIMIT_IN_FORCE.startswith("plots/control/")
    expected = np.minimum(run.samples["u_limit"], run.config.plant.control_limit)
    assert len(steps) < len(run.samples) // 10  # breakpoints, not one point per sample
    drawn = [np.interp(run.samples["step"], steps, values[:, j]) for j in (0, 1)]  # the viewer's polyline
    assert np.array_equal(drawn[0], expected) and np.array_equal(drawn[1], -expected)
    assert values[:, 0].min() < run.config.plant.control_limit  # the fault's lower limit is drawn
    names = _static_lines(SATURATION / "run.rrd", "/" + rerun_layout.LIMIT_IN_FORCE)["names"]
    assert names == rerun_layout.LIMIT_IN_FORCE_NAMES


@pytest.mark.parametrize("simulated", [True, False])
def test_every_plot_is_drawn_in_its_panel_from_the_sample_chunks(simulated):
    """Each plot's series are drawn by one line visualizer of its panel's view, reading the plot's component of
    mrac/samples, with the plot's names and colours; the archive's other components are drawn nowhere."""
    info = RunInfo(builtin("seed"), {}, 10, simulated=simulated)
    drawn = {}
    for view in _time_series_views(rerun_layout.blueprint(info)):
        assert set(view.visualizer_overrides) == {"/" + rerun_layout.SAMPLES}
        for visualizer in view.visualizer_overrides["/" + rerun_layout.SAMPLES]:
            (mapping,) = visualizer.mappings
            assert mapping.target.value == "Scalars:scalars"
            lines = {str(b.component_descriptor()): b.as_arrow_array().to_pylist() for b in visualizer.overrides}
            drawn[mapping.source_component] = (view.origin, lines["SeriesLines:names"], lines["SeriesLines:colors"])
    plots = rerun_layout.plot_entities(2, simulated)
    assert drawn == {
        rerun_layout.plot_component(entity): (
            next(p.origin for p in rerun_layout.PANELS if entity.startswith(p.origin)),
            names,
            colors,
        )
        for entity, (_, names, colors) in plots.items()
    }


def test_theta_components_have_distinct_colours_and_the_seed_names():
    """kx_hat and kr_hat are drawn in different colours; theta_s and bounds in lighter shades of the same."""
    rrd = SATURATION / "run.rrd"
    estimate = _plot_lines("plots/theta/estimate")
    safe = _static_lines(rrd, "/plots/theta/safe")
    bounds = _static_lines(rrd, "/plots/theta/bounds")
    assert [n.split()[0] for n in estimate["names"]] == ["kx_hat", "kr_hat"]
    colors = estimate["colors"]
    assert len(set(colors)) == len(colors) == 2
    assert safe["colors"] == [rerun_layout.lighter(c, 0.4) for c in colors]
    assert bounds["colors"] == [rerun_layout.lighter(c, 0.6) for c in colors] * 2
    assert not set(safe["colors"] + bounds["colors"]) & set(colors)


@pytest.mark.parametrize(
    ("color", "amount", "expected"),
    [
        (0x1F77B4FF, 0.0, 0x1F77B4FF),
        (0x1F77B4FF, 1.0, 0xFFFFFFFF),
        (0x00000080, 0.5, 0x80808080),
    ],
)
def test_lighter_mixes_towards_white_and_keeps_alpha(color, amount, expected):
    """lighter(c, a) moves each RGB channel a of the way to 255 and leaves alpha alone."""
    assert rerun_layout.lighter(color, amount) == expected


def test_reset_markers_do_not_share_the_score_on_colour():
    """In the score panel the reset crosses and score_on (J_on) have different colours."""
    rrd = SATURATION / "run.rrd"
    thresholds = _static_lines(rrd, "/plots/score/thresholds")
    resets = _static_lines(rrd, "/plots/score/resets")
    score_on = thresholds["colors"][thresholds["names"].index("score_on (J_on)")]
    assert resets["colors"][0] != score_on
    assert resets["colors"][0] not in _plot_lines("plots/score/J")["colors"]


def test_ground_truth_lane_has_no_label_after_its_bar():
    """A ground-truth interval's 'off' state is labelled blank (no stray '-' after the bar)."""
    for chunk in rrd_chunks(SATURATION / "run.rrd"):
        if chunk.entity_path.startswith("/lanes/truth/") and chunk.is_static:
            batch = chunk.to_record_batch()
            labels = [batch.column(c).to_pylist()[0] for c in batch.schema.names if c.endswith(":labels")][0]
            assert labels[1].strip() == "" and labels[0].startswith("actuator_saturation")
            return
    pytest.fail("no ground-truth lane in the saturation recording")


def test_view_without_display_points_to_screenshot(capsys, monkeypatch):
    """`view` with neither DISPLAY nor WAYLAND_DISPLAY exits 2 and explains --screenshot."""
    monkeypatch.setattr(viewer.sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(SATURATION)]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--screenshot" in err


@pytest.mark.parametrize(
    ("loader", "icd", "missing"),
    [
        (None, True, "no Vulkan loader"),
        ("libvulkan.so.1", False, "no Vulkan driver"),
    ],
)
def test_headless_viewer_names_its_vulkan_requirement(monkeypatch, tmp_path, loader, icd, missing):
    """Without the Vulkan loader or a driver, screenshot() fails naming the Mesa packages and WGPU_BACKEND."""
    monkeypatch.setattr(viewer.sys, "platform", "linux")
    monkeypatch.setattr(viewer.ctypes.util, "find_library", lambda name: loader)
    monkeypatch.setattr(viewer, "VULKAN_ICD_DIRS", (str(tmp_path / "icd.d"),) if not icd else viewer.VULKAN_ICD_DIRS)
    monkeypatch.delenv("VK_ICD_FILENAMES", raising=False)
    monkeypatch.delenv("VK_DRIVER_FILES", raising=False)
    with pytest.raises(TelemetryError) as info:
        viewer.screenshot(SATURATION / "run.rrd", tmp_path / "x.png")
    text = str(info.value)
    assert missing in text and "mesa-vulkan-drivers libvulkan1" in text and "WGPU_BACKEND=vulkan" in text


@pytest.mark.parametrize(("verbose", "expected"), [(False, "error"), (True, None)])
def test_viewer_log_lines_are_silenced_unless_verbose(monkeypatch, verbose, expected):
    """Only the viewer's errors reach the user (RUST_LOG=error) unless -v."""
    monkeypatch.delenv("RUST_LOG", raising=False)
    viewer._viewer_logs(verbose)
    assert viewer.os.environ.get("RUST_LOG") == expected
