"""SIGKILL a recording run at random points and check what each killed run's files give back.

``python scripts/sigkill_trials.py [--trials 20] [--seed 0] [--json]``: each trial starts
``mrac-telemetry run --set dt=0.001 --out D`` (120,000 steps, many MCAP chunks and .rrd
blocks) in a fresh process, kills it with SIGKILL once ``run.mcap.partial`` has reached a
random size, then reads ``run.mcap.partial`` and ``run.rrd.partial`` back: each must be
readable, state its loss, return only samples that were written (byte for byte the
in-process simulation's), and never verify REPRODUCED. Prints one line per trial and
file; exits 1 if any trial breaks the contract. tests/reliability/test_writer_safety.py
runs a few trials of the same function in CI.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RUN = ("run", "--set", "dt=0.001")
FILES = ("run.mcap.partial", "run.rrd.partial")
MIN_BYTES, MAX_BYTES = 64 << 10, 10 << 20  # the MCAP of the whole run is about 28 MiB


def reference():
    """Every sample of the run, simulated in process (what the killed files must be a prefix of)."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from replay.run_log import RunLog

    cfg = builtin("seed").with_overrides({"dt": 0.001})
    return RunLog.from_result(simulate(cfg, make_scenario("seed", cfg)))


def foreign(log, ref) -> str | None:
    """None when every returned sample is byte for byte the reference sample of its step."""
    import numpy as np

    if len(log.samples) == 0:
        return None
    steps = log.samples["step"].astype(np.int64)
    if len(steps) > len(ref.samples) or (steps != np.arange(len(steps))).any():
        return "the samples are not the run's first steps in order"
    if log.samples.tobytes() != ref.samples[: len(steps)].tobytes():
        return "returned samples differ from the written ones"
    return None


def kill_at(folder: Path, at_bytes: int, timeout: float = 120) -> bool:
    """Run into ``folder`` and SIGKILL it once run.mcap.partial holds ``at_bytes``; False if it ended first."""
    env = dict(os.environ, CI="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mrac_telemetry.cli", *RUN, "--out", str(folder)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    mcap = folder / FILES[0]
    end = time.monotonic() + timeout
    reached = False
    while time.monotonic() < end and proc.poll() is None:
        if mcap.exists() and mcap.stat().st_size >= at_bytes:
            reached = True
            break
        time.sleep(0.002)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    return reached


def trial(folder: Path, at_bytes: int, ref) -> list[dict]:
    """One killed run: per file, samples returned, the damage statement, verify's verdict, problems."""
    from mrac_telemetry.errors import MracTelemetryError
    from replay.engine import verify
    from replay.loader import load

    reached = kill_at(folder, at_bytes)
    rows = []
    for name in FILES:
        row = {"at_bytes": at_bytes, "file": name, "killed_mid_run": reached, "problems": []}
        path = folder / name
        row["size"] = path.stat().st_size if path.exists() else None
        try:
            log = load(path)
        except MracTelemetryError as exc:
            row.update(samples=None, damage=None, verdict="refused")
            row["problems"].append(f"unreadable: {exc}")
            rows.append(row)
            continue
        row.update(samples=int(log.steps), damage=None if log.damage is None else log.damage.statement)
        row["verdict"] = verify(log).status
        if log.damage is None:
            row["problems"].append("no loss stated")
        if row["verdict"] == "reproduced":
            row["problems"].append("verified REPRODUCED")
        if (problem := foreign(log, ref)) is not None:
            row["problems"].append(problem)
        if (folder / name.removesuffix(".partial")).exists():
            row["problems"].append("a finished file's name exists beside the killed run's")
        rows.append(row)
    if not reached:
        for row in rows:
            row["problems"].append("the run ended before it was killed")
    return rows


def run_trials(n: int, seed: int, ref=None) -> list[dict]:
    rng = random.Random(seed)
    ref = reference() if ref is None else ref
    rows = []
    for i in range(n):
        at = rng.randint(MIN_BYTES, MAX_BYTES)
        with tempfile.TemporaryDirectory(prefix="mrac-sigkill-") as tmp:
            for row in trial(Path(tmp) / "run", at, ref):
                row["trial"] = i
                rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = run_trials(args.trials, args.seed)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            damage = (r["damage"] or "-")[:90]
            print(
                f"trial {r['trial']:>2} kill at {r['at_bytes']:>9} B  {r['file']:<17} size {r['size']!s:>9}  "
                f"samples {r['samples']!s:>6}  {r['verdict']:<11} {'OK' if not r['problems'] else r['problems']}  "
                f"{damage}"
            )
    bad = [r for r in rows if r["problems"]]
    print(f"{len(rows) // len(FILES)} trials, {len(rows)} files, {len(bad)} breaking the contract", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
