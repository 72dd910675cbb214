"""Opening a recording in the Rerun viewer, interactively or headless (screenshot + view check).

The headless path (``rerun.experimental.ViewerClient.spawn(headless=True)``) renders with
whatever Vulkan driver is present; on machines without a GPU, Mesa's software driver works
(packages ``mesa-vulkan-drivers libvulkan1``, environment ``WGPU_BACKEND=vulkan``, which
:func:`screenshot` sets unless it is set). The viewer's own log lines (INFO, and its warning
about the ``CI`` variable) are silenced unless ``verbose``: only errors reach the user.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import attrs
import numpy as np

from ..errors import TelemetryError


@attrs.frozen
class ViewReport:
    view: str
    severity: str
    summary: str


@attrs.frozen
class ViewerCheck:
    """What the headless viewer showed: its views and any problem a view reported."""

    screenshot: Path
    views: tuple[str, ...]
    reports: tuple[ViewReport, ...]
    warnings: tuple[str, ...]  # the viewer's own WARN/ERROR log lines

    @property
    def ok(self) -> bool:
        return not self.reports


def viewer_command(rrd: Path) -> list[str]:
    """The command that opens ``rrd`` in the Rerun viewer (the CLI shipped with rerun-sdk)."""
    exe = shutil.which("rerun")
    return [exe, str(rrd)] if exe else [sys.executable, "-m", "rerun", str(rrd)]


VULKAN_REQUIREMENT = (
    "the headless viewer renders with Vulkan: on a machine without a GPU install Mesa's software driver "
    "(apt-get install mesa-vulkan-drivers libvulkan1) and keep WGPU_BACKEND=vulkan (set unless you set it)"
)
VULKAN_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


def missing_vulkan() -> str | None:
    """What of the headless viewer's Vulkan stack is missing on Linux (None: loader and a driver are there)."""
    if not sys.platform.startswith("linux"):
        return None
    if ctypes.util.find_library("vulkan") is None:
        return "no Vulkan loader (libvulkan.so.1) is installed"
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return None
    if not any(Path(d).is_dir() and any(Path(d).glob("*.json")) for d in VULKAN_ICD_DIRS):
        return "no Vulkan driver is installed (no ICD file in " + ", ".join(VULKAN_ICD_DIRS) + ")"
    return None


def has_display() -> bool:
    """Whether a desktop viewer window can open here (Linux needs an X11 or Wayland display)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _viewer_logs(verbose: bool) -> None:
    """Only the viewer's errors reach the user unless ``verbose`` (RUST_LOG, if the user set it, wins)."""
    if not verbose:
        os.environ.setdefault("RUST_LOG", "error")


def open_viewer(rrd: Path, *, verbose: bool = False) -> int:
    """Open ``rrd`` in the Rerun viewer and wait for it to close; returns its exit code."""
    if not has_display():
        raise TelemetryError(
            f"no display to open the viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set): render the run "
            f"headless instead with --screenshot, e.g. mrac-telemetry view {rrd} --screenshot run.png"
        )
    _viewer_logs(verbose)
    env = dict(os.environ, CI=os.environ.get("CI", "1"))
    return subprocess.call(viewer_command(rrd), env=env)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _headless_env() -> None:
    os.environ.setdefault("CI", "1")
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if not runtime or not os.path.isdir(runtime):  # silences the viewer's XDG warning
        path = Path(tempfile.gettempdir()) / f"mrac-telemetry-xdg-{os.getuid()}"
        path.mkdir(mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = str(path)


def screenshot(
    rrd: Path, png: Path, *, timeout: float = 60.0, max_size: int = 480, verbose: bool = False
) -> ViewerCheck:
    """Open ``rrd`` in a headless viewer, wait until the frame is stable, save ``png``.

    The cursor is put on the last sample and playback paused. Returns the views and every
    report they made (a report describes the last frame painted, so it is read after the
    screenshot).
    """
    missing = missing_vulkan()
    if missing:
        raise TelemetryError(f"cannot start the headless Rerun viewer: {missing}; {VULKAN_REQUIREMENT}")
    _headless_env()
    _viewer_logs(verbose)
    from rerun.experimental import ViewerClient

    rrd = Path(rrd).resolve()
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    try:
        viewer = ViewerClient.spawn(headless=True, port=_free_port(), hide_welcome_screen=True)
    except Exception as exc:
        raise TelemetryError(f"cannot start the headless Rerun viewer: {exc}; {VULKAN_REQUIREMENT}") from None
    try:
        viewer.open(str(rrd))
        deadline = time.monotonic() + timeout
        state = viewer.get_state()
        while state.loading and time.monotonic() < deadline:
            time.sleep(0.2)
            state = viewer.get_state()
        end = _last_time(state, "t")
        if end is not None:
            viewer.set_time("t", duration=np.timedelta64(end, "ns"), play_state="paused")
        previous, stable = None, 0
        while time.monotonic() < deadline and stable < 2:  # chunks load lazily after open()
            frame = viewer.take_screenshot(max_size=max_size)
            stable = stable + 1 if frame == previous else 0
            previous = frame
            time.sleep(0.25)
        viewer.save_screenshot(str(png))
        state = viewer.get_state()
        reports = tuple(ViewReport(v.name or v.origin, r.severity, r.summary) for v in state.views for r in v.reports)
        logs = viewer.get_logs() if hasattr(viewer, "get_logs") else []
        warnings = tuple(
            e.message
            for e in logs
            if str(e.level).upper() in ("WARN", "ERROR") and "Software rasterizer" not in e.message
        )
        return ViewerCheck(png, tuple(v.name or v.origin for v in state.views), reports, warnings)
    finally:
        viewer.quit()


def _last_time(state, timeline: str) -> int | None:
    for recording in getattr(state, "recordings", []) or []:
        for tl in recording.timelines:
            if tl.name == timeline and tl.end is not None:
                return int(tl.end)
    return None
