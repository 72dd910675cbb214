"""The recording in the real (headless) Rerun viewer: it renders, and no view reports a problem."""

from __future__ import annotations

import struct

from mrac_telemetry.sinks.rerun_layout import PANELS
from mrac_telemetry.telemetry.viewer import screenshot

VIEWS = {panel.name for panel in PANELS} | {"Supervisor mode and ground truth", "Events"}


def test_headless_viewer_shows_every_view_without_errors(fault_recording, tmp_path):
    """The blueprint's eight views open, a 1920x1080 screenshot is saved, and no view reports an error."""
    check = screenshot(fault_recording.rrd, tmp_path / "viewer.png")
    png = check.screenshot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (1920, 1080)
    assert set(check.views) == VIEWS
    assert check.reports == ()
