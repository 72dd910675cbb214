"""Long runs in bounded memory (issue 15): peak RSS of ``mrac-telemetry run --out`` for 1 min to
10 h at 1 kHz, of the streaming verify and of the audit over the logs it wrote, and the streaming
verify's rate (MCAP decoding included) beside the official ``mcap`` reader only iterating the same
log's sample messages (payloads not decoded).

Each figure comes from a fresh subprocess reporting its own ``ru_maxrss``. The runs are the CLI
as a user calls it (the bias scenario, recommended config, MCAP only): a simulated run defaults
to ``telemetry.overflow=block`` (the loop waits for the writer), so every sample is recorded; the
bench checks the run's summary says 0 dropped, that the verify replays every sample and says
REPRODUCED, and that the audit read every sample (:func:`replay.audit.analysis.audit_file`, the
log chunk by chunk). On the same logs, the peak RSS of ``events``, ``convert`` (to .rrd),
``replay shadow`` and ``replay resimulate`` (a changed dwell time), each a fresh ``mrac-telemetry``
process, and at 10 min the whole-log shadow beside the streamed one. ``--quick`` stops at 1 h (10 min and 1 h show the flatness); the full bench
adds 10 h.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FIGURES = [
    ("run_peak_rss_mb_10h_1khz", "run_peak_rss_mb_1min_1khz", "MB", "lower"),
    ("run_peak_rss_mb_1min_1khz", None, "MB", "lower"),
    ("run_peak_rss_mb_10min_1khz", "run_peak_rss_mb_1min_1khz", "MB", "lower"),
    ("run_peak_rss_mb_1h_1khz", "run_peak_rss_mb_1min_1khz", "MB", "lower"),
    ("verify_peak_rss_mb_1h_1khz", "verify_peak_rss_mb_10min_1khz", "MB", "lower"),
    ("verify_peak_rss_mb_10h_1khz", "verify_peak_rss_mb_1h_1khz", "MB", "lower"),
    ("verify_peak_rss_mb_10min_1khz", None, "MB", "lower"),
    ("audit_peak_rss_mb_10min_1khz", None, "MB", "lower"),
    ("audit_peak_rss_mb_1h_1khz", "audit_peak_rss_mb_10min_1khz", "MB", "lower"),
    ("audit_peak_rss_mb_10h_1khz", "audit_peak_rss_mb_1h_1khz", "MB", "lower"),
    ("audit_samples_per_s", None, "samples/s", "higher"),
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

_CHILD_RUN = """
import contextlib, io, json, resource, sys
from mrac_telemetry.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(sys.argv[1:])
usage = resource.getrusage(resource.RUSAGE_SELF)
try:  # run --json prints its summary; the other commands print text
    summary = json.loads(out.getvalue()) if code == 0 else {}
except ValueError:
    summary = {}
print(json.dumps({"code": code, "rss_kb": usage.ru_maxrss, "cpu": usage.ru_utime + usage.ru_stime,
                  "steps": summary.get("steps"), "dropped": summary.get("samples_dropped")}), file=sys.stderr)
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

_CHILD_AUDIT = """
import json, resource, sys, time
from replay.audit.analysis import audit_file
t0 = time.perf_counter()
report = audit_file(sys.argv[1])
wall = time.perf_counter() - t0
usage = resource.getrusage(resource.RUSAGE_SELF)
checks = {c["name"]: c["ran"] for c in report["checks"]}
print(json.dumps({"samples": report["log"]["samples"], "decisions": len(report["decisions"]), "wall": wall,
                  "cpu": usage.ru_utime + usage.ru_stime, "reproduced": checks.get("replay reproduces the recorded decisions"),
                  "rss_kb": usage.ru_maxrss}), file=sys.stderr)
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


def run_log(duration: str, out_dir: Path) -> dict:
    """``run --duration D --out DIR`` in a fresh process: its peak RSS and CPU time; every sample recorded."""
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
        "--json",
    )
    if report["code"] != 0:
        raise RuntimeError(f"run --duration {duration} exited {report['code']}")
    if report["dropped"] != 0:
        raise RuntimeError(f"run --duration {duration} dropped {report['dropped']} of {report['steps']} samples")
    return report


def verify_figures(out_dir: Path, written: int, raw: bool) -> dict:
    report = _child(_CHILD_VERIFY, str(out_dir / "run.mcap"))
    if report["status"] != "reproduced" or report["steps"] != written:
        raise RuntimeError(f"the log {out_dir} did not verify: {report}")
    if raw:
        read = _child(_CHILD_RAW_READ, str(out_dir / "run.mcap"))
        if read["messages"] != written:
            raise RuntimeError(f"the official reader found {read['messages']} sample messages in {out_dir}")
        report["raw_rate"] = read["messages"] / read["wall"]
    return report


def audit_figures(out_dir: Path, written: int) -> dict:
    report = _child(_CHILD_AUDIT, str(out_dir / "run.mcap"))
    if report["samples"] != written or not report["reproduced"]:
        raise RuntimeError(f"the audit of {out_dir} did not read every sample or reproduce its decisions: {report}")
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
    durations = ["1min", "10min", "1h"] if quick else ["1min", "10min", "1h", "10h"]
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-longrun-") as tmp:
        tmp = Path(tmp)
        for label in durations:
            folder = tmp / f"run-{label}"
            run = run_log(label, folder)
            out[f"run_peak_rss_mb_{label}_1khz"] = run["rss_kb"] / 1024.0
            if label != "1min":
                longest = label == durations[-1]
                verify = verify_figures(folder, run["steps"], raw=longest)
                out[f"verify_peak_rss_mb_{label}_1khz"] = verify["rss_kb"] / 1024.0
                audit = audit_figures(folder, run["steps"])
                out[f"audit_peak_rss_mb_{label}_1khz"] = audit["rss_kb"] / 1024.0
                if longest:  # start-up amortized
                    out["verify_samples_per_s"] = verify["steps"] / verify["wall"]
                    out["verify_raw_read_samples_per_s"] = verify["raw_rate"]
                    out["audit_samples_per_s"] = audit["samples"] / audit["wall"]
                out.update(streamed_command_figures(label, folder / "run.mcap", folder))
                if label == "10min":
                    whole = _child(_CHILD_WHOLE_SHADOW, str(folder / "run.mcap"))
                    out["shadow_whole_peak_rss_mb_10min_1khz"] = whole["rss_kb"] / 1024.0
            (folder / "run.mcap").unlink(missing_ok=True)
    return out
