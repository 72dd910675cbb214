"""Bit-flip fuzz of read_rrd in child processes, counting what the suite cannot: aborts.

    python scripts/fuzz_rrd_reader.py RUN.rrd --cases 1000 --seed 1 [--keep DIR] [--anywhere]

Each case flips one bit of the recording, inside one of its messages under 100 KB (the
blueprint, properties and small chunks, whose Arrow schemas Rerun's Rust reader parses) or,
with ``--anywhere``, at any byte. A worker process reads the cases one after another with
``read_rrd``; when Rust panics the process aborts, so the parent counts the case as an abort,
keeps the file (``--keep``) and starts a new worker at the next case. Cases are derived from
(seed, index): the same command flips the same bits.

Outcomes: ``stated`` (read, damage stated), ``refused`` (the project's error), ``intact`` (read
as intact: with the samples and events bit-identical to the original's, or not), ``traceback``
(any other exception), ``abort``. The last stop's reader aborted on 3.4% of the small-message
flips of the seed sample run; this one is meant to give none.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import struct
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

os.environ.setdefault("CI", "1")
ROOT = Path(__file__).resolve().parents[1]
SMALL = 100_000  # bytes: a message below this is a candidate for --small flips


def _messages(buf: bytes) -> list[tuple[int, int]]:
    """(offset, payload length) of every message of an RRF2 stream."""
    out, pos = [], 12
    while pos + 16 <= len(buf):
        _, length = struct.unpack_from("<QQ", buf, pos)
        out.append((pos, length))
        pos += 16 + length
    return out


def mutation(buf: bytes, seed: int, index: int, anywhere: bool) -> tuple[bytes, str]:
    """Case ``index`` of ``seed``: ``buf`` with one bit flipped, and where."""
    rnd = random.Random(f"{seed}-{index}")
    if anywhere:
        at = rnd.randrange(len(buf))
    else:
        pos, length = rnd.choice([m for m in _messages(buf) if 0 < m[1] < SMALL])
        at = rnd.randrange(pos + 16, pos + 16 + length)
    bit = rnd.randrange(8)
    flipped = bytearray(buf)
    flipped[at] ^= 1 << bit
    return bytes(flipped), f"bit {bit} of byte {at}"


def worker(args: argparse.Namespace) -> None:
    """Read cases args.start.. and append one JSON line per case to args.results (the case first, to find aborts)."""
    from mrac_telemetry.errors import MracTelemetryError
    from mrac_telemetry.sinks.rerun_reader import read_rrd

    buf = Path(args.rrd).read_bytes()
    original = read_rrd(args.rrd)
    case_file = Path(args.workdir) / "case.rrd"
    with open(args.results, "a") as out:
        for index in range(args.start, args.cases):
            data, where = mutation(buf, args.seed, index, args.anywhere)
            case_file.write_bytes(data)
            Path(args.workdir, "current").write_text(f"{index} {where}")
            try:
                log = read_rrd(case_file)
                same = log.samples.tobytes() == original.samples.tobytes() and log.events.tobytes() == (
                    original.events.tobytes()
                )
                row = {"outcome": "stated" if log.damage else "intact", "same": same}
            except MracTelemetryError as exc:
                row = {"outcome": "refused", "detail": str(exc)[-160:]}
            except Exception as exc:  # what the contract forbids: counted, not raised
                row = {"outcome": "traceback", "detail": f"{type(exc).__name__}: {exc}"[:200]}
            out.write(json.dumps({"case": index, "where": where, **row}) + "\n")
            out.flush()


def fuzz(rrd: Path, cases: int, seed: int, keep: Path | None, anywhere: bool) -> Counter:
    """Run every case in workers, restarting after each abort; the outcomes counted."""
    workdir = Path(tempfile.mkdtemp(prefix="mrac-fuzz-rrd-"))
    results = workdir / "results.jsonl"
    counts: Counter = Counter()
    start = 0
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RUST_BACKTRACE": "0"}
    while start < cases:
        argv = [sys.executable, __file__, str(rrd), "--worker", "--start", str(start), "--cases", str(cases)]
        argv += ["--seed", str(seed), "--workdir", str(workdir), "--results", str(results)]
        argv += ["--anywhere"] if anywhere else []
        proc = subprocess.run(argv, env=env, capture_output=True, text=True)
        if proc.returncode == 0:
            break
        current = (workdir / "current").read_text() if (workdir / "current").exists() else ""
        if proc.returncode > 0 or not current:  # the worker itself failed: not a case's outcome
            raise SystemExit(f"fuzz worker failed (exit {proc.returncode}): {proc.stderr[-2000:]}")
        index = int(current.split()[0])
        counts["abort"] += 1
        print(f"abort (signal {-proc.returncode}) at case {index}: {current.split(' ', 1)[1]}", flush=True)
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            shutil.copy(workdir / "case.rrd", keep / f"abort-{seed}-{index}.rrd")
        start = index + 1
    for line in results.read_text().splitlines():
        row = json.loads(line)
        counts[
            row["outcome"] + ("" if row["outcome"] != "intact" else " (same data)" if row["same"] else " (DIFFERENT)")
        ] += 1
    shutil.rmtree(workdir)
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd")
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--keep", type=Path, help="folder for the files that aborted the reader")
    parser.add_argument("--anywhere", action="store_true", help="flip any byte, not only in small messages")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--start", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--workdir", help=argparse.SUPPRESS)
    parser.add_argument("--results", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    counts = fuzz(Path(args.rrd), args.cases, args.seed, args.keep, args.anywhere)
    print(json.dumps(dict(sorted(counts.items())), indent=1))
    return 1 if counts["abort"] or counts["traceback"] or counts["intact (DIFFERENT)"] else 0


if __name__ == "__main__":
    sys.exit(main())
