"""Where a run lives in a Rerun recording: entity paths, plot series and colors, the blueprint.

Shared by the writer (:mod:`.rerun_sink`) and the reader (:mod:`.rerun_reader`). What the
viewer shows (the embedded blueprint, every view spanning the whole run): state vs
reference model, commanded vs applied control with the static limit and the limit in force,
theta-hat with its bounds and theta_s, the score J with score_on (J_on) / score_off (J_off)
and reset markers, the weighted score terms, the monitors, a supervisor-mode state lane
with the scenario's ground-truth intervals, and the events as a text log (their reason lines).

Rerun's time-series views have no axis titles, so every plot names its axes in its view
name (:data:`PANELS`): the y quantity with its unit, and ``t [s]``. The seed's plant is
nondimensional (the lesson gives no units), so its signals are ``dimensionless``; rates
are per second. (The viewer's font has no combining hat: names say θ, and kx_hat/kr_hat.)
"""

from __future__ import annotations

import functools
import uuid
from typing import NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping

from ..config import PARAMETER_NAMES
from ..record_layout import TERM_NAMES
from ..telemetry.sink import RunInfo

APP_ID = "mrac_telemetry"
#: The one timeline: step * dt_ns as a duration (exact integer ns). Recordings of earlier writers carry a "step"
#: sequence timeline on every entity as well (the reader reads both; a record's step is also one of its fields)
TIMELINE = "t"
SAMPLES = "mrac/samples"
#: The component of SAMPLES holding a sample's fields no plot holds: a list of one struct per row (older
#: recordings hold one AnyValues column per field instead; the reader reads both)
RECORD = "record"
EVENTS = "mrac/events"
WINDOWS = "mrac/windows"
INPUTS = "mrac/inputs"  # a rig's journalled kernel inputs of dropped samples (only in a log that dropped some)
DIGESTS = "mrac/digests"  # per block of samples: first and last step, count, crc32 of the records


def block_digest(rows, crc: int = 0) -> int:
    """crc32 of sample records with their padding bytes zeroed (the reader rebuilds padding as zeros), continuing
    ``crc`` (the crc of the records before them: a block's digest can be summed piece by piece).

    Records whose padding is already zero (the kernel's) are summed as they are, without a copy.
    """
    from isal.isal_zlib import crc32  # zlib's crc32, faster

    rows = np.ascontiguousarray(rows)
    padding = [name for name in rows.dtype.names if name.startswith("_")]
    if any(rows[name].any() for name in padding):
        rows = rows.copy()
        for name in padding:
            rows[name] = 0
    return crc32(rows.view(np.uint8), crc)


# 0xRRGGBBAA
BLUE, ORANGE, GRAY, GREEN, RED, PURPLE, BROWN, PINK, OLIVE, CYAN = (
    0x1F77B4FF,
    0xFF7F0EFF,
    0x7F7F7FFF,
    0x2CA02CFF,
    0xD62728FF,
    0x9467BDFF,
    0x8C564BFF,
    0xE377C2FF,
    0xBCBD22FF,
    0x17BECFFF,
)
GOLD = 0xFFD54FFF
PALETTE = (BLUE, GREEN, PURPLE, BROWN, PINK, OLIVE, CYAN, ORANGE)
# one color per theta component; its theta_s and bounds are drawn in lighter shades of it
THETA_COLORS = (BLUE, GREEN, PURPLE, BROWN, OLIVE, CYAN, ORANGE, GRAY)
RESET_COLOR = GOLD  # reset markers: unlike every line of the score and theta panels
LIMIT_IN_FORCE_COLOR = RED
MODE_COLORS = {0: 0x4CAF50FF, 1: 0x2196F3FF, 2: 0xEF5350FF}
TRUTH_COLORS = {"intervene": 0xEF5350FF, "tolerate": 0xFFB300FF, "adapt": 0x42A5F5FF}

DIMENSIONLESS = "dimensionless"
TIME_AXIS = "t [s]"


class Panel(NamedTuple):
    """One time-series view: its origin entity, what it shows, and its y axis with the unit."""

    origin: str
    title: str
    y_axis: str

    @property
    def name(self) -> str:
        return f"{self.title}: {self.y_axis} vs {TIME_AXIS}"


PANELS = (
    Panel("plots/tracking", "State vs reference model", f"y, x_m, r, x [{DIMENSIONLESS}]"),
    Panel("plots/control", "Commanded vs applied control, limits", f"u [{DIMENSIONLESS}]"),
    Panel("plots/theta", "Estimate θ with θ_s and bounds", f"θ [{DIMENSIONLESS}]"),
    Panel("plots/score", "Score J, score_on / score_off, resets", f"J [{DIMENSIONLESS}]"),
    Panel("plots/terms", "Weighted score terms", f"c_* [{DIMENSIONLESS}]"),
    Panel("plots/monitors", "Monitors", f"E, B, λmin, S [{DIMENSIONLESS}]; R [1/s]"),
)

# the limit in force, min(u_limit, control_limit), drawn as +/- lines (u_limit drops in a saturation fault);
# sent at its breakpoints only (the archive holds u_limit itself): the same lines, a few points per block
LIMIT_IN_FORCE = "plots/control/u_limit"
LIMIT_IN_FORCE_NAMES = ["+u_limit (in force)", "-u_limit (in force)"]


def lighter(color: int, amount: float) -> int:
    """``color`` (0xRRGGBBAA) mixed with white: ``amount`` 0 keeps it, 1 is white."""
    rgb = [(color >> shift) & 0xFF for shift in (24, 16, 8)]
    r, g, b = (round(c + (255 - c) * amount) for c in rgb)
    return (r << 24) | (g << 16) | (b << 8) | (color & 0xFF)


def parameter_names(p: int) -> list[str]:
    """The seed's CSV names of the estimate's components (kx_hat, kr_hat, ...), theta[i] beyond them."""
    return [PARAMETER_NAMES[i] if i < len(PARAMETER_NAMES) else f"theta[{i}]" for i in range(p)]


def theta_colors(p: int) -> list[int]:
    return [THETA_COLORS[i % len(THETA_COLORS)] for i in range(p)]


def plot_entities(p: int, simulated: bool) -> dict[str, tuple[list[str], list[str], list[int]]]:
    """plot -> (sample fields or field[i], series names, colors). A plot's key is its entity in recordings of
    earlier writers and names its component of SAMPLES (:func:`plot_component`) in today's."""
    tracking = (["y", "x_m", "r"], ["y (measured)", "x_m (reference model)", "r (reference)"], [BLUE, ORANGE, GRAY])
    if simulated:
        tracking = tuple(a + [b] for a, b in zip(tracking, ["x", "x (true state)", GREEN], strict=True))
    names = parameter_names(p)
    return {
        "plots/tracking": tracking,
        "plots/control": (["u_cmd", "u_act"], ["u_cmd (commanded)", "u_act (applied)"], [PURPLE, ORANGE]),
        "plots/theta/estimate": (
            [f"theta[{i}]" for i in range(p)],
            [f"{names[i]} (θ[{i}])" for i in range(p)],
            theta_colors(p),
        ),
        "plots/score/J": (["J"], ["J"], [BLUE]),
        "plots/terms": (
            [f"c_{name}" for name in TERM_NAMES],
            [f"{name} term" for name in TERM_NAMES],
            [RED, PURPLE, ORANGE, BROWN, GREEN],
        ),
        "plots/monitors": (
            ["E", "R", "B", "lambda_min", "S"],
            ["E (error)", "R (rate, 1/s)", "B (boundary)", "λmin (excitation)", "S (saturation)"],
            [RED, ORANGE, PURPLE, GREEN, BROWN],
        ),
    }


def plot_component(entity: str) -> str:
    """The component of SAMPLES holding the series of the plot entity ``entity`` (one list of them per row): its
    panel's, ``plots:<panel>``. (Recordings of earlier writers hold them on the plot entity itself, as
    ``Scalars:scalars``; the reader reads both.)"""
    return PLOT_ARCHETYPE + ":" + _panel(entity).origin.split("/", 1)[1]


PLOT_ARCHETYPE = "plots"


def _panel(entity: str) -> Panel:
    """The panel whose view shows ``entity`` (entities live under their panel's origin)."""
    return next(panel for panel in PANELS if entity == panel.origin or entity.startswith(panel.origin + "/"))


def plotted_fields(plots) -> set[str]:
    """Sample fields the plot entities hold in full (vectors are plotted component by component)."""
    return {f.split("[")[0] for fields, _, _ in plots.values() for f in fields}


def blueprint(info: RunInfo) -> rrb.Blueprint:
    """The layout embedded in every recording: six plot panels, the state lanes, the event log (one object per
    estimate dimension and simulated flag: it is the same for every run that shares them)."""
    return _blueprint(info.p, info.simulated)


@functools.cache
def _blueprint(p: int, simulated: bool) -> rrb.Blueprint:
    """The layout of :func:`blueprint`.

    A panel draws the entities under its origin (limits, thresholds, bounds, reset markers) and its
    sample series, which are a component of SAMPLES (:func:`plot_component`): one chunk per block
    holds every series of every panel and the archive, so the file carries one set of row ids and
    times per block instead of one per plot. Its lines take their names and colors from the view.
    """
    inf = rrb.TimeRangeBoundary.infinite()
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=inf, end=inf))  # x axis = whole run
    ranges = [rrb.VisibleTimeRange(TIMELINE, start=inf, end=inf)]
    plots = plot_entities(p, simulated)

    def series(panel: Panel):
        lines = [
            rr.SeriesLines(names=names, colors=np.array(colors, np.uint32)).visualizer(
                mappings=[
                    VisualizerComponentMapping(
                        target="Scalars:scalars",
                        source_kind=ComponentSourceKind.SourceComponent,
                        source_component=plot_component(entity),
                    )
                ]
            )
            for entity, (_, names, colors) in plots.items()
            if _panel(entity) == panel
        ]
        return rrb.TimeSeriesView(
            origin=panel.origin,
            name=panel.name,
            contents=["$origin/**", "/" + SAMPLES],
            overrides={"/" + SAMPLES: lines},  # only these: the archive's other components are not drawn
            time_ranges=ranges,
            axis_x=whole,
            plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
        )

    layout = rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(*(series(panel) for panel in PANELS), grid_columns=3),
            rrb.StateTimelineView(
                origin="lanes", name="Supervisor mode and ground truth", time_ranges=ranges, time_view=whole
            ),
            rrb.TextLogView(origin="events", name="Events"),
            row_shares=[8, 2, 2],  # the plots' legends (the theta panel's has 3p + p entries) fit uncut
        ),
        rrb.TimePanel(timeline=TIMELINE, play_state="paused", state="collapsed"),
        collapse_panels=True,
    )
    _stable_ids(layout.root_container, "root")
    return layout


_LAYOUT_IDS = uuid.UUID("0c7b9e4e-3f1a-5d6b-9a2e-41f0d8c5b7a3")


def _stable_ids(node, path: str) -> None:
    """Ids by position in the layout instead of the SDK's uuid4: the same layout is the same bytes."""
    node.id = uuid.uuid5(_LAYOUT_IDS, path)
    for entity, visualizers in (getattr(node, "visualizer_overrides", None) or {}).items():  # a view's lines
        for i, visualizer in enumerate(visualizers if isinstance(visualizers, list) else [visualizers]):
            visualizer.id = uuid.uuid5(_LAYOUT_IDS, f"{path}:{entity}:{i}")
    if isinstance(node, rrb.Container):  # a view's contents are entity queries, not children
        for i, child in enumerate(node.contents):
            _stable_ids(child, f"{path}/{i}")
