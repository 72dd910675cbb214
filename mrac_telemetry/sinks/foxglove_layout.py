"""The Foxglove layout of an MCAP log (``docs/foxglove-layout.json``): :func:`foxglove_layout`.

The same panels as the Rerun blueprint (:mod:`.rerun_layout`), in Foxglove's layout format
(``configById`` of panel configs, ``layout`` as a mosaic tree): six Plot panels (tracking;
control with the limit in force and ``plant.control_limit``; θ with θ_s and bounds; J with
score_on / score_off and the decisions as points; the weighted score terms; the monitors), a
State Transitions panel for the supervisor mode (an enum: Foxglove shows its names) and the
alarm, the Log panel on ``/mrac/log`` (``foxglove.Log``: every decision's reason line) and a
Raw Messages panel on ``/mrac/event``.

The thresholds and bounds come from the ``/mrac/limits`` channel (two messages, at the first
and the last sample), so one layout serves every config. :func:`message_paths` lists every
message path the layout names; ``tests/telemetry/test_foxglove_layout.py`` resolves each
against the schemas in the sample logs (:mod:`.foxglove_paths`).
"""

from __future__ import annotations

import json
from typing import Any

from ..record_layout import TERM_NAMES
from .mcap_sink import EVENT_TOPIC, LIMITS_TOPIC, LOG_TOPIC, SAMPLE_TOPIC
from .rerun_layout import (
    BLUE,
    BROWN,
    GOLD,
    GRAY,
    GREEN,
    LIMIT_IN_FORCE_COLOR,
    ORANGE,
    PANELS,
    PURPLE,
    RED,
    lighter,
    parameter_names,
    theta_colors,
)

#: the panel config key Foxglove reads a panel's title from
TITLE_KEY = "foxglovePanelTitle"
# panel types as Foxglove names them (the Log panel keeps its legacy type name)
PLOT, STATE_TRANSITIONS, LOG, RAW_MESSAGES = "Plot", "StateTransitions", "RosOut", "RawMessages"


def _hex(color: int) -> str:
    return f"#{color >> 8:06x}"


def _series(value: str, label: str, color: int, *, line: bool = True) -> dict[str, Any]:
    return {
        "value": value,
        "enabled": True,
        "label": label,
        "color": _hex(color),
        "timestampMethod": "receiveTime",
        "showLine": line,
    }


def _plot(title: str, series: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        TITLE_KEY: title,
        "paths": series,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "top",
        "showPlotValuesInLegend": False,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
    }


def _sample(field: str) -> str:
    return f"{SAMPLE_TOPIC}.{field}"


def _limit(field: str) -> str:
    return f"{LIMITS_TOPIC}.{field}"


def _plots(p: int) -> dict[str, dict[str, Any]]:
    titles = {panel.origin: panel.name for panel in PANELS}
    names = parameter_names(p)
    theta = []
    for i, (name, color) in enumerate(zip(names, theta_colors(p), strict=True)):
        theta += [
            _series(_sample(f"theta[{i}]"), f"{name} (θ[{i}])", color),
            _series(_limit(f"theta_safe[{i}]"), f"θ_s[{i}]", lighter(color, 0.35)),
            _series(_limit(f"theta_lower[{i}]"), f"lower[{i}]", lighter(color, 0.6)),
            _series(_limit(f"theta_upper[{i}]"), f"upper[{i}]", lighter(color, 0.6)),
        ]
    term_colors = [RED, PURPLE, ORANGE, BROWN, GREEN]
    return {
        "Plot!tracking": _plot(
            titles["plots/tracking"],
            [
                _series(_sample("y"), "y (measured)", BLUE),
                _series(_sample("x_m"), "x_m (reference model)", ORANGE),
                _series(_sample("r"), "r (reference)", GRAY),
                _series(_sample("x"), "x (true state)", GREEN),
            ],
        ),
        "Plot!control": _plot(
            titles["plots/control"],
            [
                _series(_sample("u_cmd"), "u_cmd (commanded)", PURPLE),
                _series(_sample("u_act"), "u_act (applied)", ORANGE),
                _series(_sample("u_limit"), "u_limit (in force)", LIMIT_IN_FORCE_COLOR),
                _series(_limit("control_limit"), "plant.control_limit", GRAY),
            ],
        ),
        "Plot!theta": _plot(titles["plots/theta"], theta),
        "Plot!score": _plot(
            titles["plots/score"],
            [
                _series(_sample("J"), "J", BLUE),
                _series(_limit("score_on"), "score_on (J_on)", RED),
                _series(_limit("score_off"), "score_off (J_off)", GREEN),
                _series(f"{EVENT_TOPIC}.score", "decisions (J at the event)", GOLD, line=False),
            ],
        ),
        "Plot!terms": _plot(
            titles["plots/terms"],
            [
                _series(_sample(f"c_{name}"), f"{name} term", color)
                for name, color in zip(TERM_NAMES, term_colors, strict=True)
            ],
        ),
        "Plot!monitors": _plot(
            titles["plots/monitors"],
            [
                _series(_sample("E"), "E (error)", RED),
                _series(_sample("R"), "R (rate, 1/s)", ORANGE),
                _series(_sample("B"), "B (boundary)", PURPLE),
                _series(_sample("lambda_min"), "λmin (excitation)", GREEN),
                _series(_sample("S"), "S (saturation)", BROWN),
            ],
        ),
    }


def foxglove_layout(p: int = 2) -> dict[str, Any]:
    """The layout for logs of parameter dimension ``p`` (the sample logs have p = 2)."""
    config = _plots(p)
    config["StateTransitions!mode"] = {
        TITLE_KEY: "Supervisor mode (NORMAL / HOLD / FALLBACK) and alarm",
        "paths": [
            {"value": _sample("mode"), "timestampMethod": "receiveTime"},
            {"value": _sample("alarm"), "timestampMethod": "receiveTime"},
        ],
        "isSynced": True,
    }
    config["RosOut!decisions"] = {
        TITLE_KEY: "Decisions (reason lines)",
        "searchTerms": [],
        "minLogLevel": 1,
        "topicToRender": LOG_TOPIC,
    }
    config["RawMessages!event"] = {
        TITLE_KEY: "Last event (reason names, thresholds, θ before/after)",
        "topicPath": EVENT_TOPIC,
        "diffEnabled": False,
        "diffMethod": "custom",
        "diffTopicPath": "",
        "showFullMessageForDiff": False,
        "expansion": "all",
    }

    def split(direction: str, first, second, percentage: float) -> dict[str, Any]:
        return {"direction": direction, "first": first, "second": second, "splitPercentage": percentage}

    row1 = split("row", "Plot!tracking", split("row", "Plot!control", "Plot!theta", 50), 100 / 3)
    row2 = split("row", "Plot!score", split("row", "Plot!terms", "Plot!monitors", 50), 100 / 3)
    row3 = split("row", "StateTransitions!mode", split("row", "RosOut!decisions", "RawMessages!event", 55), 40)
    tree = split("column", row1, split("column", row2, row3, 60), 40)
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": tree,
    }


def layout_json(p: int = 2) -> str:
    """The layout as the file holds it (indented, sorted keys, newline at the end)."""
    return json.dumps(foxglove_layout(p), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def message_paths(layout: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(panel id, message path, what it must resolve to) for every path a layout names.

    What: ``number`` (a Plot series), ``scalar`` (a State Transitions series), ``message``
    (a Raw Messages topic path), ``topic`` (a Log panel topic). A Plot series whose value is a
    number is a reference line, not a path, and is not listed.
    """
    out = []
    for panel, config in layout["configById"].items():
        kind = panel.split("!", 1)[0]
        if kind == PLOT:
            for series in config["paths"]:
                try:
                    float(series["value"])
                except ValueError:
                    out.append((panel, series["value"], "number"))
        elif kind == STATE_TRANSITIONS:
            out += [(panel, series["value"], "scalar") for series in config["paths"]]
        elif kind == RAW_MESSAGES:
            out.append((panel, config["topicPath"], "message"))
        elif kind == LOG:
            out.append((panel, config["topicToRender"], "topic"))
        else:
            out.append((panel, "", f"unknown panel type {kind}"))
    return out
