"""Long runs in bounded memory (issue 15): peak RSS of ``mrac-telemetry run --out`` for
1 min and 10 h at 1 kHz, peak RSS of the streaming verify over 1 h and 10 h logs at 1 kHz,
and the streaming verify's rate (MCAP decoding included) beside the official ``mcap`` reader
only iterating the same log's sample messages (payloads not decoded).

Each figure comes from a fresh subprocess reporting its own ``ru_maxrss``. The run
figures are the CLI as a user calls it (the bias scenario, recommended config, MCAP only):
the writer drops the samples it cannot keep up with (telemetry.overflow=block is separate
work), which does not change what the loop holds. The verify logs are recorded with every
sample (:func:`record_every_sample`: the loop waits between blocks for the writer), so the
verify replays all of them and must say REPRODUCED. On the same logs, the peak RSS of
``events``, ``convert`` (to .rrd), ``replay shadow`` and ``replay resimulate`` (a changed dwell
time), each a fresh ``mrac-telemetry`` process, and the whole-log shadow on the shorter log
beside the streamed one. ``--quick`` replaces the 10 h run by 10 min and the 1 h and 10 h
logs by 10 min and 1 h.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FIGURES = [
    ("run_peak_rss_mb_10h_1khz", "run_peak_rss_mb_1min_1khz", "MB", "lower"),
    ("run_peak_rss_mb_1min_1khz", None, "MB", "lower"),
    ("run_peak_rss_mb_10min_1khz", "run_peak_rss_mb_1min_1khz", "MB", "lower"),
    ("verify_peak_rss_mb_1h_1khz", None, "MB", "lower"),
    ("verify_peak_rss_mb_10h_1khz", "verify_peak_rss_mb_1h_1khz", "MB", "lower"),
    ("verify_peak_rss_mb_10min_1khz", None, "MB", "lower"),
    ("verify_samples_per_s", "verify_raw_read_samples_per_s", "samples/s", "higher"),
    ("verify_raw_read_samples_per_s", None, "samples/s", "higher"),
]
# the other commands that read a log, as a user calls them, on the verify logs: flat in the log's length
STREAMED_COMMANDS = {
    "events": ["events", "{log}"],
    "convert": ["convert", "{log}", "{out}/run.rrd"],
    "shadow": ["replay", "shadow", "{log}", "--set", "supervisor.dwell_time=20"],
    "resimulate": ["replay", "resimulate", "{log}", "--set", "supervisor.dwell_time=20"],
}
for _cmd in STREAMED_COMMANDS:
    FIGURES += [
        (f"{_cmd}_peak_rss_mb_10min_1khz", None, "MB", "lower"),
        (f"{_cmd}_peak_rss_mb_1h_1khz", f"{_cmd}_peak_rss_mb_10min_1khz", "MB", "lower"),
        (f"{_cmd}_peak_rss_mb_10h_1khz", f"{_cmd}_peak_rss_mb_1h_1khz", "MB", "lower"),
    ]
# the whole-log shadow (the log loaded into a RunLog) on the shorter log: what the streamed one replaces
FIGURES.append(("shadow_whole_peak_rss_mb_10min_1khz", "shadow_peak_rss_mb_10min_1khz", "MB", "lower"))

SCENARIO = "bias"
CONFIG = "recommended"


class BlockingConsumer:
    """Wraps a consumer so the loop waits between blocks until the next block has room.

    Every sample reaches the sinks (no drops); the loop is paced by the writer.
    """

    def __init__(self, inner, ring_capacity: int, block_size: int):
        self.inner = inner
        self.room = ring_capacity - block_size

    def publish(self, ring, start: int, end: int) -> None:
        self.inner.publish(ring, start, end)
        while self.inner.consumed() < end - self.room:
            time.sleep(0.0005)

    def consumed(self) -> int:
        return self.inner.consumed()

    def add_events(self, events) -> None:
        self.inner.add_events(events)


def record_every_sample(cfg, scenario, out_dir: Path):
    """``record_run`` (MCAP only, no samples kept) with the loop waiting for the writer."""
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.sinks.read import MCAP_NAME
    from mrac_telemetry.telemetry.sink import RunInfo
    from mrac_telemetry.telemetry.writer import TelemetryWriter

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, [McapSink(out_dir / MCAP_NAME)], keep=0)
    writer.open(RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True))
    tel = cfg.telemetry
    try:
        stats = loop.run(scenario, BlockingConsumer(writer, tel.ring_capacity, tel.block_size))
    except BaseException:
        writer.abort()
        raise
    writer.finish(
        stats.samples_written, stats.samples_dropped, loop.ring_control, int(loop.state["mode"][0]), stats.wall_seconds
    )
    return stats


_CHILD_RUN = """
import contextlib, io, json, os, resource, sys
from mrac_telemetry.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main(sys.argv[1:])
print(json.dumps({"code": code, "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)
"""

_CHILD_RECORD = """
import json, sys
from pathlib import Path
from mrac_telemetry.config import builtin
from mrac_telemetry.scenarios import make_scenario
from bench.bench_longrun import record_every_sample, SCENARIO, CONFIG
cfg = builtin(CONFIG).with_overrides({"dt": 0.001})
stats = record_every_sample(cfg, make_scenario(SCENARIO, cfg, None, sys.argv[2], materialize=False), Path(sys.argv[1]))
print(json.dumps({"written": stats.samples_written, "dropped": stats.samples_dropped}), file=sys.stderr)
"""

_CHILD_VERIFY = """
import json, resource, sys, time
from replay.streaming import verify_mcap_streaming
t0 = time.perf_counter()
report = verify_mcap_streaming(sys.argv[1])
wall = time.perf_counter() - t0
print(json.dumps({"status": report.status, "steps": report.steps_checked, "wall": wall,
                  "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)
"""

# the baseline: the official mcap reader iterating the same log's sample messages, payloads not decoded
_CHILD_RAW_READ = """
import json, sys, time
from mcap.reader import make_reader
t0 = time.perf_counter()
with open(sys.argv[1], "rb") as f:
    n = sum(1 for _ in make_reader(f).iter_messages(topics=["/mrac/sample"]))
print(json.dumps({"messages": n, "wall": time.perf_counter() - t0}), file=sys.stderr)
"""


_CHILD_WHOLE_SHADOW = """
import json, resource, sys
from replay.engine import shadow
from replay.loader import load
log = load(sys.argv[1])
report = shadow(log, log.config.with_overrides({"supervisor.dwell_time": 20.0}))
print(json.dumps({"steps": report.steps, "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)
"""


def _child(code: str, *args: str) -> dict:
    """Run ``code`` in a fresh interpreter; its last stderr line is a JSON report."""
    env = dict(os.environ, CI="1")
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "") if env.get("PYTHONPATH") else root
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stderr.strip().splitlines()[-1])


def run_rss_mb(duration: str, out_dir: Path) -> float:
    report = _child(
        _CHILD_RUN,
        "run",
        "--scenario",
        SCENARIO,
        "--config",
        CONFIG,
        "--set",
        "dt=0.001",
        "--duration",
        duration,
        "--out",
        str(out_dir),
        "--no-rrd",
    )
    if report["code"] != 0:
        raise RuntimeError(f"run --duration {duration} exited {report['code']}")
    return report["rss_kb"] / 1024.0


def verify_figures(duration: str, out_dir: Path) -> dict:
    recorded = _child(_CHILD_RECORD, str(out_dir), duration)
    if recorded["dropped"]:
        raise RuntimeError(f"the {duration} verify log dropped {recorded['dropped']} samples")
    report = _child(_CHILD_VERIFY, str(out_dir / "run.mcap"))
    if report["status"] != "reproduced" or report["steps"] != recorded["written"]:
        raise RuntimeError(f"the {duration} log did not verify: {report}")
    raw = _child(_CHILD_RAW_READ, str(out_dir / "run.mcap"))
    if raw["messages"] != recorded["written"]:
        raise RuntimeError(f"the official reader found {raw['messages']} sample messages in the {duration} log")
    report["raw_rate"] = raw["messages"] / raw["wall"]
    return report


def streamed_command_figures(label: str, log: Path, out_dir: Path) -> dict[str, float]:
    """Peak RSS of each of :data:`STREAMED_COMMANDS` on ``log``, each in a fresh process."""
    out = {}
    for name, argv in STREAMED_COMMANDS.items():
        report = _child(_CHILD_RUN, *(a.format(log=log, out=out_dir) for a in argv))
        if report["code"] != 0:
            raise RuntimeError(f"{name} on the {label} log exited {report['code']}")
        out[f"{name}_peak_rss_mb_{label}_1khz"] = report["rss_kb"] / 1024.0
        (out_dir / "run.rrd").unlink(missing_ok=True)
    return out


def measure(quick: bool = False) -> dict[str, float]:
    long_label, long_duration = ("10min", "10min") if quick else ("10h", "10h")
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-longrun-") as tmp:
        tmp = Path(tmp)
        out["run_peak_rss_mb_1min_1khz"] = run_rss_mb("1min", tmp / "run-1min")
        out[f"run_peak_rss_mb_{long_label}_1khz"] = run_rss_mb(long_duration, tmp / f"run-{long_label}")
        for path in (tmp / "run-1min", tmp / f"run-{long_label}"):
            (path / "run.mcap").unlink(missing_ok=True)
        rates = []
        for label in ["10min", "1h"] if quick else ["1h", "10h"]:
            report = verify_figures(label, tmp / f"verify-{label}")
            out[f"verify_peak_rss_mb_{label}_1khz"] = report["rss_kb"] / 1024.0
            rates.append((report["steps"] / report["wall"], report["raw_rate"]))
            log = tmp / f"verify-{label}" / "run.mcap"
            out.update(streamed_command_figures(label, log, tmp / f"verify-{label}"))
            if label == "10min":
                whole = _child(_CHILD_WHOLE_SHADOW, str(log))
                out["shadow_whole_peak_rss_mb_10min_1khz"] = whole["rss_kb"] / 1024.0
            log.unlink()
        # the longest log: start-up amortized
        out["verify_samples_per_s"], out["verify_raw_read_samples_per_s"] = rates[-1]
    return out
