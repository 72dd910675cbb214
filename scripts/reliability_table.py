"""The closing table of issue 11 (reader and verify half): every damaged input through the readers, verify and convert.

    python scripts/reliability_table.py [--fuzz N] [--cli] [--json OUT]

Cases: the deterministic corpus of ``tests/reliability/corpus.py`` (MCAP damage on real
record boundaries of the seed sample log and of a fresh uncompressed run, the current
writer's .rrd cut and flipped, well-formed logs holding fewer samples than they declare,
seed CSVs cut, tampered and with CR-only lines), plus N seeded random mutations per family
(``survey.mutate``: truncation, bit flip, huge length, chunk duplication/removal/reordering,
inserted bytes, metadata bytes, .rrd truncation and bit flips).

Per row (an issue class, or a random family):

* cases tried;
* samples expected lost: for an MCAP, the samples of every pristine sample chunk whose
  bytes are no longer intact in the damaged file (a chunk cut, removed or altered; a chunk
  duplicated or moved is intact); for a forged short log, the steps declared but not
  written; for a CSV, the rows removed; '-' where no count is knowable from the bytes (.rrd);
* samples observed lost: the written samples the reader did not give back intact (all of
  them when it refused the file);
* verdicts: verify's status per case (R reproduced, I incomplete, D diverged, X refused by
  the reader with LogFormatError);
* breaches: a sample returned that was not written (bytes differ from the pristine sample
  of its step), a damaged file read without a damage statement, or REPRODUCED on a damaged
  file; tracebacks: any exception outside the project's error tree (must be 0).

With ``--cli`` every case also goes through ``replay verify``, ``events`` and ``convert``
(fresh processes; a traceback on stderr counts) and the converted .rrd through verify.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import traceback
from collections import Counter, defaultdict
from pathlib import Path

os.environ.setdefault("CI", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import numpy as np  # noqa: E402
from reliability import corpus as c  # noqa: E402
from reliability import survey  # noqa: E402

from mrac_telemetry.errors import MracTelemetryError  # noqa: E402

CONVERT_ROW = "2 convert of every damaged MCAP case above (verdict of the .rrd; X: refused even with --allow-damaged)"
CLASS_NAMES = {
    1: "1 samples missing (truncation, removal, short logs)",
    2: "2 duplicated chunk (reader)",
    3: "3 malformed input (huge lengths, offsets past EOF, crc-0 flips, renamed keys, CR-only CSV)",
    4: "4 detectable damage (CRCs, summary, order, trailing bytes, attachment, metadata, .rrd flips)",
    5: "5 seed CSV (tampered columns, cut at a line)",
    8: "8 partial .rrd (cut)",
}


def intact_samples(log, pristine) -> tuple[int, int]:
    """(samples returned byte-identical to the pristine sample of their step, samples returned not as written)."""
    if len(log.samples) == 0:
        return 0, 0
    if log.samples.dtype != pristine.samples.dtype:
        return 0, len(log.samples)
    steps = log.samples["step"].astype(np.int64)
    ref = pristine.samples["step"].astype(np.int64)
    pos = np.minimum(np.searchsorted(ref, steps), len(ref) - 1)
    written = ref[pos] == steps
    a = np.ascontiguousarray(log.samples).view(np.uint8).reshape(len(steps), -1)
    b = np.ascontiguousarray(pristine.samples[pos]).view(np.uint8).reshape(len(steps), -1)
    same = written & (a == b).all(axis=1)
    unique_same = len(np.unique(steps[same]))
    return unique_same, int(len(steps) - unique_same)


def expected_mcap_loss(pristine_buf: bytes, data: bytes) -> int:
    """Samples of the pristine sample chunks whose Chunk record bytes no longer appear intact in ``data``."""
    lost = 0
    recs = {r.offset: r for r in c.records(pristine_buf) if r.op == c.OP_CHUNK}
    for start, _end, count in c.sample_chunk_groups(pristine_buf):
        rec = recs[start]
        if data.find(pristine_buf[rec.offset : rec.end]) < 0:
            lost += count
    return lost


def expected_forged_loss(case, total: int) -> int | None:
    m = re.search(r"(\d+) of the (\d+) declared steps", case.note)
    if m:
        return int(m.group(2)) - int(m.group(1))
    return total if "only the recording property" in case.note else None


def run_case(name: str, suffix: str, data: bytes, pristine, damaged: bool, expected, tmp: Path, convert: bool) -> dict:
    from replay.engine import verify
    from replay.loader import load

    path = tmp / f"case{suffix}"
    path.write_bytes(data)
    row = {"case": name, "expected": expected, "damaged": damaged}
    try:
        log = load(path)
    except MracTelemetryError:
        row.update(verdict="X", observed=pristine.steps, breach=None, traceback=0)
        if convert and suffix == ".mcap":
            row["convert"] = convert_case(path, tmp)
        return row
    except Exception as exc:  # noqa: BLE001 - counted, the table's last column
        row.update(verdict="T", observed=None, breach=None, traceback=1, where=survey.raising_line(exc.__traceback__))
        return row
    intact, foreign = intact_samples(log, pristine)
    row["observed"] = pristine.steps - intact
    breach = None
    if foreign:
        breach = f"{foreign} samples returned that were not written"
    elif damaged and log.damage is None:
        breach = "damaged file read without a damage statement"
    try:
        status = verify(log).status
    except Exception as exc:  # noqa: BLE001
        row.update(verdict="T", breach=breach, traceback=1, where=survey.raising_line(exc.__traceback__))
        return row
    if status == "reproduced" and (damaged or intact < pristine.steps):
        breach = breach or "REPRODUCED on a damaged or short log"
    row.update(verdict=status[0].upper(), breach=breach, traceback=0)
    if convert and suffix == ".mcap":
        row["convert"] = convert_case(path, tmp)
    return row


def convert_case(path: Path, tmp: Path) -> str:
    """convert without and with --allow-damaged (in process), then verify of the .rrd: 'refused+I', 'ok+R', ..."""
    from mrac_telemetry.telemetry.cli import convert
    from replay.engine import verify
    from replay.loader import load

    out = tmp / "converted.rrd"
    out.unlink(missing_ok=True)
    try:
        convert(path, out, allow_damaged=False, err=open(os.devnull, "w"))
        first = "ok"
    except MracTelemetryError:
        first = "refused"
        if out.exists():
            return "refused but wrote output"
        try:
            convert(path, out, allow_damaged=True, err=open(os.devnull, "w"))
        except MracTelemetryError:
            return "refused+refused"
    except Exception as exc:  # noqa: BLE001
        return f"TRACEBACK {type(exc).__name__} @ {survey.raising_line(exc.__traceback__)}"
    try:
        return f"{first}+{verify(load(out)).status[0].upper()}"
    except MracTelemetryError:
        return f"{first}+X"
    except Exception as exc:  # noqa: BLE001
        return f"{first}+TRACEBACK {type(exc).__name__} @ {survey.raising_line(exc.__traceback__)}"


def cli_tracebacks(suffix: str, data: bytes, tmp: Path) -> int:
    path = tmp / f"cli{suffix}"
    path.write_bytes(data)
    jobs = [("replay", "verify", str(path))]
    if suffix in (".mcap", ".rrd"):
        jobs.append(("events", str(path)))
    if suffix == ".mcap":
        jobs.append(("convert", str(path), str(tmp / "cli-out.rrd"), "--allow-damaged"))
    count = 0
    for args in jobs:
        proc = subprocess.run(
            [sys.executable, "-m", "mrac_telemetry.cli", *args],
            capture_output=True,
            text=True,
            check=False,
            timeout=300,
        )
        count += "Traceback" in proc.stderr or proc.returncode not in (0, 1, 2)
    if suffix == ".mcap" and (tmp / "cli-out.rrd").exists():
        proc = subprocess.run(
            [sys.executable, "-m", "mrac_telemetry.cli", "replay", "verify", str(tmp / "cli-out.rrd")],
            capture_output=True,
            text=True,
            check=False,
            timeout=300,
        )
        count += "Traceback" in proc.stderr
        (tmp / "cli-out.rrd").unlink()
    return count


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fuzz", type=int, default=100, help="random mutations per MCAP family (.rrd: a fifth)")
    parser.add_argument("--cli", action="store_true", help="also run every case through the CLI (slow)")
    parser.add_argument("--json", default=None, help="write every case's row here")
    args = parser.parse_args()

    import random

    from mrac_telemetry.sinks.mcap_reader import read_mcap
    from mrac_telemetry.sinks.rerun_convert import write_rrd
    from replay.loader import load

    rows: list[tuple[str, dict]] = []
    with tempfile.TemporaryDirectory(prefix="mrac-reliability-") as tmp:
        tmp = Path(tmp)
        seed_mcap = c.SAMPLE_LOGS / "seed" / "run.mcap"
        unc_mcap = c.fresh_run(tmp / "unc", *c.UNCOMPRESSED) / "run.mcap"
        rrd = write_rrd(read_mcap(seed_mcap), tmp / "seed.rrd")  # the current writer's .rrd of the seed run
        golden = c.GOLDEN / "seed_python.csv"
        pristine = {seed_mcap: load(seed_mcap), unc_mcap: load(unc_mcap), golden: load(golden)}
        pristine[rrd] = pristine[seed_mcap]
        buffers = {p: p.read_bytes() for p in (seed_mcap, unc_mcap, rrd)}
        work = tmp / "work"
        work.mkdir()

        cases = list(c.mcap_cases(seed_mcap, "seed")) + list(c.mcap_cases(unc_mcap, "unc"))
        cases += list(c.rrd_cases(rrd, "seed-rrd")) + list(c.forged_logs(seed_mcap, tmp))
        cases += list(c.csv_cases(golden))
        for case in cases:
            log = pristine[case.pristine if case.pristine in pristine else seed_mcap]
            if case.suffix == ".mcap" and not case.name.startswith("forged"):
                expected = expected_mcap_loss(buffers[case.pristine], case.data)
            elif case.name.startswith("forged"):
                expected = expected_forged_loss(case, log.steps)
            elif case.name == "csv-cut-at-line":
                expected = 1000
            elif case.suffix == ".csv":
                expected = 0
            else:
                expected = None
            row = run_case(
                case.name + case.suffix,
                case.suffix,
                case.data,
                log,
                case.damaged,
                expected,
                work,
                convert=case.suffix == ".mcap",
            )
            if case.suffix == ".csv" and case.name.startswith("csv-tampered"):
                row["breach"] = None if row["verdict"] == "D" else f"tampered CSV verifies {row['verdict']}"
            if args.cli:
                row["traceback"] += cli_tracebacks(case.suffix, case.data, work)
            rows.append((CLASS_NAMES.get(case.klass, str(case.klass)), row))
            if case.suffix == ".mcap" and case.damaged:
                conv = row.get("convert", "")
                outcome = "refused" if conv == "refused+refused" else conv.split("+")[-1]
                rows.append(
                    (
                        CONVERT_ROW,
                        {
                            "case": case.name,
                            "expected": None,
                            "observed": None,
                            "verdict": {"refused": "X"}.get(outcome, outcome[:1] or "?"),
                            "breach": None if outcome in ("I", "X", "D", "refused") else f"converted .rrd: {conv}",
                            "traceback": int("TRACEBACK" in conv),
                            "convert": conv,
                        },
                    )
                )
        for family in survey.FAMILIES:
            rnd = random.Random(f"mrac-table-{family}")
            count = args.fuzz if not family.startswith("rrd") else max(4, args.fuzz // 5)
            for i in range(count):
                if family.startswith("rrd"):
                    source = rrd
                else:
                    source = rnd.choice([seed_mcap, unc_mcap])
                data, what = survey.mutate(family, buffers[source], rnd)
                suffix = source.suffix
                expected = expected_mcap_loss(buffers[source], data) if suffix == ".mcap" else None
                row = run_case(
                    f"{family} {i}: {what}",
                    suffix,
                    data,
                    pristine[source],
                    data != buffers[source],
                    expected,
                    work,
                    convert=False,
                )
                if args.cli:
                    row["traceback"] += cli_tracebacks(suffix, data, work)
                rows.append((f"random: {family}", row))

    table = defaultdict(list)
    for key, row in rows:
        table[key].append(row)
    print(
        "| fault or input class | cases | samples expected lost | samples observed lost | verdicts "
        "| breaches | tracebacks |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for key, items in table.items():
        exp = [r["expected"] for r in items if r.get("expected") is not None]
        obs = [r["observed"] for r in items if r.get("observed") is not None]
        verdicts = Counter(r["verdict"] for r in items)
        breaches = sum(1 for r in items if r.get("breach"))
        tracebacks = sum(r.get("traceback", 0) for r in items)
        exp_text = f"{sum(exp)} ({len(exp)} cases)" if exp else "-"
        obs_text = f"{sum(obs)}" if obs else "-"
        verdict_text = " ".join(f"{v}:{n}" for v, n in sorted(verdicts.items()))
        print(f"| {key} | {len(items)} | {exp_text} | {obs_text} | {verdict_text} | {breaches} | {tracebacks} |")
    bad = [(k, r) for k, r in rows if r.get("breach") or r.get("traceback")]
    for key, row in bad[:40]:
        print(f"breach in {key}: {row['case']}: {row.get('breach')} {row.get('where', '')}")
    if args.json:
        Path(args.json).write_text(json.dumps([dict(r, row=k) for k, r in rows], indent=1, default=str))
    return 0 if not bad else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception:  # noqa: BLE001 - a crash of the script itself, shown as is
        traceback.print_exc()
        sys.exit(3)
