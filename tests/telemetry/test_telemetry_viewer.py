"""The recording in the real (headless) Rerun viewer: it renders, and no view reports a problem."""

from __future__ import annotations

import struct
from pathlib import Path

from mrac_telemetry.sinks.rerun_layout import PANELS
from mrac_telemetry.telemetry.viewer import screenshot

SAMPLE_LOGS = Path(__file__).resolve().parents[2] / "sample_logs"
VIEWS = {panel.name for panel in PANELS} | {"Supervisor mode and ground truth", "Events"}


def test_headless_viewer_shows_every_view_without_errors(fault_recording, tmp_path):
    """The blueprint's eight views open, a 1920x1080 screenshot is saved, and no view reports an error."""
    check = screenshot(fault_recording.rrd, tmp_path / "viewer.png")
    png = check.screenshot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (1920, 1080)
    assert set(check.views) == VIEWS
    assert check.reports == ()


def test_the_limit_in_force_is_drawn_as_steps(tmp_path):
    """The saturation run's limit in force (sent at its breakpoints only) is drawn with a vertical edge at each of
    its two changes, not as ramps between points the viewer averaged within one pixel."""
    import numpy as np
    from PIL import Image

    from mrac_telemetry.telemetry.cli import convert

    rrd = convert(SAMPLE_LOGS / "saturation" / "run.mcap", tmp_path / "run.rrd")
    check = screenshot(rrd, tmp_path / "viewer.png")
    pixels = np.asarray(Image.open(check.screenshot).convert("RGB")).astype(int)
    height, width, _ = pixels.shape
    panel = pixels[40 : int(height * 0.33), width // 3 : 2 * width // 3]  # the control panel: top row, middle
    red = (panel[..., 0] > 170) & (panel[..., 1] < 90) & (panel[..., 2] < 90)  # LIMIT_IN_FORCE_COLOR, antialiased
    edges = np.flatnonzero(red.sum(axis=0) >= 25)
    runs = np.split(edges, np.flatnonzero(np.diff(edges) > 3) + 1) if len(edges) else []
    assert len(runs) == 2, f"columns with a tall red edge: {edges.tolist()}"
