"""Where a run lives in a Rerun recording: entity paths, plot series and colors, the blueprint.

Shared by the writer (:mod:`.rerun_sink`) and the reader (:mod:`.rerun_reader`). What the
viewer shows (the embedded blueprint, every view spanning the whole run): state vs
reference model, commanded vs applied control, theta-hat with its bounds and theta_s, the
score J with score_on (J_on) / score_off (J_off) and reset markers, the weighted score
terms, the monitors, a supervisor-mode state lane with the scenario's ground-truth
intervals, and the events as a text log (their reason lines).
"""

from __future__ import annotations

import uuid

import rerun.blueprint as rrb

from ..record_layout import TERM_NAMES
from ..telemetry.sink import RunInfo

APP_ID = "mrac_telemetry"
SAMPLES = "mrac/samples"
EVENTS = "mrac/events"
WINDOWS = "mrac/windows"
DIGESTS = "mrac/digests"  # per block of samples: first and last step, count, crc32 of the records


def block_digest(rows) -> int:
    """crc32 of sample records with their padding bytes zeroed (the reader rebuilds padding as zeros)."""
    import zlib

    import numpy as np

    clean = np.array(rows, copy=True)
    for name in clean.dtype.names:
        if name.startswith("_"):
            clean[name] = 0
    return zlib.crc32(np.ascontiguousarray(clean).view(np.uint8))

# 0xRRGGBBAA
BLUE, ORANGE, GRAY, GREEN, RED, PURPLE, BROWN, PINK, OLIVE, CYAN = (
    0x1F77B4FF, 0xFF7F0EFF, 0x7F7F7FFF, 0x2CA02CFF, 0xD62728FF,
    0x9467BDFF, 0x8C564BFF, 0xE377C2FF, 0xBCBD22FF, 0x17BECFFF,
)
PALETTE = (BLUE, GREEN, PURPLE, BROWN, PINK, OLIVE, CYAN, ORANGE)
MODE_COLORS = {0: 0x4CAF50FF, 1: 0x2196F3FF, 2: 0xEF5350FF}
TRUTH_COLORS = {"intervene": 0xEF5350FF, "tolerate": 0xFFB300FF, "adapt": 0x42A5F5FF}


def plot_entities(p: int, simulated: bool) -> dict[str, tuple[list[str], list[str], list[int]]]:
    """entity -> (sample fields or field[i], series names, colors)."""
    tracking = (["y", "x_m", "r"], ["y (measured)", "x_m (reference model)", "r (reference)"], [BLUE, ORANGE, GRAY])
    if simulated:
        tracking = tuple(a + [b] for a, b in zip(tracking, ["x", "x (true state)", GREEN]))
    return {
        "plots/tracking": tracking,
        "plots/control": (["u_cmd", "u_act"], ["u_cmd (commanded)", "u_act (applied)"], [PURPLE, ORANGE]),
        "plots/theta/estimate": ([f"theta[{i}]" for i in range(p)], [f"θ̂[{i}]" for i in range(p)], list(PALETTE[:p])),
        "plots/score/J": (["J"], ["J"], [BLUE]),
        "plots/terms": (
            [f"c_{name}" for name in TERM_NAMES],
            [f"{name} term" for name in TERM_NAMES],
            [RED, PURPLE, ORANGE, BROWN, GREEN],
        ),
        "plots/monitors": (["E", "R", "B", "lambda_min", "S"], ["E (error)", "R (rate)", "B (boundary)", "λmin (excitation)", "S (saturation)"], [RED, ORANGE, PURPLE, GREEN, BROWN]),
    }


def plotted_fields(plots) -> set[str]:
    """Sample fields the plot entities hold in full (vectors are plotted component by component)."""
    return {f.split("[")[0] for fields, _, _ in plots.values() for f in fields}


def blueprint(info: RunInfo) -> rrb.Blueprint:
    """The layout embedded in every recording: six plot panels, the state lanes, the event log."""
    inf = rrb.TimeRangeBoundary.infinite()
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=inf, end=inf))  # x axis = whole run
    ranges = [rrb.VisibleTimeRange(tl, start=inf, end=inf) for tl in ("t", "step")]

    def series(origin: str, name: str):
        return rrb.TimeSeriesView(
            origin=origin, name=name, time_ranges=ranges, axis_x=whole,
            plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
        )

    layout = rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(
                series("plots/tracking", "State vs reference model"),
                series("plots/control", "Commanded vs applied control"),
                series("plots/theta", "θ̂ with bounds and θ_s"),
                series("plots/score", "Score J, score_on / score_off, resets"),
                series("plots/terms", "Weighted score terms"),
                series("plots/monitors", "Monitors"),
                grid_columns=3,
            ),
            rrb.StateTimelineView(origin="lanes", name="Supervisor mode and ground truth", time_ranges=ranges, time_view=whole),
            rrb.TextLogView(origin="events", name="Events"),
            row_shares=[6, 3, 2],
        ),
        rrb.TimePanel(timeline="t", play_state="paused", state="collapsed"),
        collapse_panels=True,
    )
    _stable_ids(layout.root_container, "root")
    return layout


_LAYOUT_IDS = uuid.UUID("0c7b9e4e-3f1a-5d6b-9a2e-41f0d8c5b7a3")


def _stable_ids(node, path: str) -> None:
    """Ids by position in the layout instead of the SDK's uuid4: the same layout is the same bytes."""
    node.id = uuid.uuid5(_LAYOUT_IDS, path)
    if isinstance(node, rrb.Container):  # a view's contents are entity queries, not children
        for i, child in enumerate(node.contents):
            _stable_ids(child, f"{path}/{i}")
