"""Audit of a one-hour run: the analysis (margins included) and the rendering, beside ``replay verify``.

Data: the saturation scenario (100 s: actuator limit with a doubled reference, so the run
has resets, fallbacks and recoveries) under the recommended config, run 36 times back to
back through one loop and one MCAP writer: one continuous hour, at dt = 10 ms and at
dt = 1 ms (360,000 and 3,600,000 samples). Each segment's ground-truth label is shifted
into the hour, so every decision has a verdict.

* ``audit_s_1h_100hz`` / ``audit_s_1h_1khz`` -- wall time from the loaded log to the three
  outputs: ``replay.audit.analysis.audit`` (decisions, verdicts, margins by shadow replays,
  jump analysis, performance) + ``render_html`` + ``render_markdown`` + the JSON text;
* ``verify_s_1h_100hz`` / ``verify_s_1h_1khz`` -- the baseline in the same run:
  ``replay.verify`` on the same loaded log (one kernel replay and the decision diff);
* ``load_s_1h_100hz`` / ``load_s_1h_1khz`` -- ``replay.load`` of the MCAP file, which both
  commands pay first (the telemetry reader's cost, reported apart so neither hides it);
* ``audit_html_bytes_1h_1khz`` -- the size of report.html for the 1 kHz hour.

The best of the repeats is reported (the first repeat also compiles what numba caches).

Targets on the 2-core machine: 2 s, 10 s and 5 MB.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

FIGURES = [
    ("audit_s_1h_100hz", "verify_s_1h_100hz", "s", "lower"),
    ("audit_s_1h_1khz", "verify_s_1h_1khz", "s", "lower"),
    ("verify_s_1h_100hz", None, "s", "lower"),
    ("verify_s_1h_1khz", None, "s", "lower"),
    ("load_s_1h_100hz", None, "s", "lower"),
    ("load_s_1h_1khz", None, "s", "lower"),
    ("audit_html_bytes_1h_1khz", None, "bytes", "lower"),
    ("audit_md_bytes_1h_1khz", None, "bytes", "lower"),
    ("audit_decisions_1h_1khz", None, "decisions", "higher"),
    ("audit_loadavg_1min", None, "load", "lower"),
]

HOUR_S = 3600.0


def record_hour(path: Path, dt: float, segments: int) -> int:
    """Record ``segments`` saturation runs back to back into one MCAP log; returns the samples written."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.telemetry.sink import RunInfo
    from mrac_telemetry.telemetry.writer import TelemetryWriter

    cfg = builtin("recommended").with_overrides({"dt": dt, "telemetry.ring_capacity": 1 << 17})
    scenario = make_scenario("saturation", cfg)
    total = segments * scenario.steps
    metadata = scenario.to_metadata()
    length = scenario.duration
    metadata["labels"] = [
        dict(label, start=label["start"] + k * length, end=label["end"] + k * length)
        for k in range(segments)
        for label in metadata["labels"]
    ]
    metadata["steps"] = total
    metadata["description"] = f"{segments} x saturation back to back: " + metadata["description"]
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, [McapSink(path)])
    writer.open(RunInfo(cfg, metadata, total, simulated=True))
    t0 = time.perf_counter()
    for _ in range(segments):
        loop.run(scenario, writer)
        while writer.consumed() < writer.samples_published:  # the ring holds one segment: let the writer catch up
            time.sleep(0.005)
    rc = loop.ring_control
    writer.finish(int(rc[0]), int(rc[4]), rc, int(loop.state["mode"][0]), time.perf_counter() - t0)
    if int(rc[4]):
        raise RuntimeError(f"the hour log dropped {int(rc[4])} samples")
    return total


def audit_once(log) -> tuple[float, dict, str, str]:
    from replay.audit.analysis import audit
    from replay.audit.html import render_html
    from replay.audit.markdown import render_markdown

    t0 = time.perf_counter()
    report = audit(log)
    page = render_html(report)
    summary = render_markdown(report)
    json.dumps(report, allow_nan=False)
    return time.perf_counter() - t0, report, page, summary


def verify_once(log) -> float:
    import replay

    t0 = time.perf_counter()
    replay.verify(log)
    return time.perf_counter() - t0


def measure_hour(dt: float, segments: int, repeats: int, tag: str) -> dict[str, float]:
    import replay

    with tempfile.TemporaryDirectory(prefix="bench-audit-") as tmp:
        path = Path(tmp) / "run.mcap"
        record_hour(path, dt, segments)
        t0 = time.perf_counter()
        log = replay.load(str(path))
        load_s = time.perf_counter() - t0
    audit_times, verify_times = [], []
    for _ in range(repeats):
        verify_times.append(verify_once(log))
        seconds, report, page, summary = audit_once(log)
        audit_times.append(seconds)
    out = {f"audit_s_1h_{tag}": min(audit_times), f"verify_s_1h_{tag}": min(verify_times), f"load_s_1h_{tag}": load_s}
    if tag == "1khz":
        out["audit_html_bytes_1h_1khz"] = float(len(page.encode()))
        out["audit_md_bytes_1h_1khz"] = float(len(summary.encode()))
        out["audit_decisions_1h_1khz"] = float(len(report["decisions"]))
    return out


def measure(quick: bool = False) -> dict[str, float]:
    os.environ.setdefault("CI", "1")
    segments = 6 if quick else 36  # quick: ten minutes, the same figures' names
    repeats = 1 if quick else 3
    out = measure_hour(0.01, segments, repeats, "100hz")
    out.update(measure_hour(0.001, segments, repeats, "1khz"))
    out["audit_loadavg_1min"] = os.getloadavg()[0]  # the machine is shared: how busy it was at the end
    return out
