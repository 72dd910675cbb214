"""Run every corpus case through the readers and the CLI and print what happened (for FINDINGS.md).

``python tests/reliability/survey.py [--cli] [--json OUT]``: one line per case: the reader's
outcome in-process (exception type and the project line that raised it, or steps + damage +
whether every returned sample is the pristine one + verify's verdict), and with ``--cli`` the
exit codes of ``replay verify``, ``events``, ``convert`` (and verify of the converted .rrd),
with the raising line of any traceback.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from reliability import corpus as c

PROJECT = ("mrac_telemetry/", "replay/")


def raising_line(tb) -> str:
    """file:line of the innermost project frame of a traceback (else the innermost frame)."""
    frames = traceback.extract_tb(tb)
    own = [f for f in frames if any(p in f.filename for p in PROJECT)]
    f = (own or frames)[-1]
    name = f.filename.split("/fuzz/")[-1] if "/fuzz/" in f.filename else f.filename
    return f"{name}:{f.lineno} ({f.name})"


def cli_raising_line(stderr: str) -> str:
    frames = re.findall(r'File "([^"]+)", line (\d+), in (\S+)', stderr)
    own = [f for f in frames if any(p in f[0] for p in PROJECT)]
    if not frames:
        return ""
    f = (own or frames)[-1]
    last = stderr.strip().splitlines()[-1]
    name = f[0].split("/fuzz/")[-1] if "/fuzz/" in f[0] else f[0]
    return f"{last[:90]} @ {name}:{f[1]} ({f[2]})"


def same_samples(log, pristine) -> str:
    """'ok' when every returned sample equals the pristine sample of its step, byte for byte."""
    import numpy as np

    if len(log.samples) == 0:
        return "ok(0)"
    steps = log.samples["step"].astype(np.int64)
    ref_steps = pristine.samples["step"].astype(np.int64)
    pos = np.searchsorted(ref_steps, steps)
    inside = (pos < len(ref_steps)) & (ref_steps[np.minimum(pos, len(ref_steps) - 1)] == steps)
    if not inside.all():
        return f"FOREIGN steps ({int((~inside).sum())} samples at steps never written)"
    ref = pristine.samples[pos]
    if log.samples.dtype != ref.dtype:
        return "dtype differs"
    a = log.samples.view(np.uint8).reshape(len(steps), -1)
    b = ref.view(np.uint8).reshape(len(steps), -1)
    bad = np.flatnonzero((a != b).any(axis=1))
    if len(bad):
        return f"ALTERED ({len(bad)} samples differ from what was written, first at step {int(steps[bad[0]])})"
    dup = len(np.unique(steps)) != len(steps)
    return "DUPLICATED steps" if dup else "ok"


def in_process(case, path, pristine_logs) -> dict:
    from replay.engine import verify

    load = c.loader()
    out = {"case": case.name, "class": case.klass, "note": case.note}
    try:
        log = load(path)
    except c_errors().MracTelemetryError as exc:
        out["reader"] = f"{type(exc).__name__}: {str(exc)[-120:]}"
        return out
    except BaseException as exc:  # noqa: BLE001 - the point is to see them
        out["reader"] = f"TRACEBACK {type(exc).__name__}: {str(exc)[:80]} @ {raising_line(exc.__traceback__)}"
        return out
    pristine = pristine_logs[case.pristine]
    out["steps"] = f"{log.steps} of {pristine.steps}"
    out["damage"] = None if log.damage is None else log.damage.statement[:160]
    out["samples"] = same_samples(log, pristine)
    try:
        out["verify"] = verify(log).status
    except BaseException as exc:  # noqa: BLE001
        out["verify"] = f"TRACEBACK {type(exc).__name__} @ {raising_line(exc.__traceback__)}"
    return out


def c_errors():
    from mrac_telemetry import errors

    return errors


def cli_outcomes(case, path, tmp) -> dict:
    out = {}
    jobs = {"verify": ("replay", "verify", str(path))}
    if case.suffix in (".mcap", ".rrd"):
        jobs["events"] = ("events", str(path))
    if case.suffix == ".mcap":
        jobs["convert"] = ("convert", str(path), str(Path(tmp) / f"{case.name}.converted.rrd"))
    for name, args in jobs.items():
        proc = c.cli(*args)
        tb = "Traceback" in proc.stderr
        out[name] = f"{proc.returncode}" + (f" TRACEBACK {cli_raising_line(proc.stderr)}" if tb else "")
        if name == "verify" and not tb:
            out["verify_tail"] = (proc.stdout.strip().splitlines() or [""])[-1][:60]
        if name == "convert" and proc.returncode == 0:
            converted = Path(tmp) / f"{case.name}.converted.rrd"
            v = c.cli("replay", "verify", str(converted))
            out["converted_verify"] = f"{v.returncode} {(v.stdout.strip().splitlines() or [''])[-1][:40]}"
    return out


def all_cases(tmp: Path):
    seed = c.SAMPLE_LOGS / "seed"
    unc = c.fresh_run(tmp / "uncompressed", *c.UNCOMPRESSED)
    cases = list(c.mcap_cases(seed / "run.mcap", "seed"))
    cases += list(c.mcap_cases(unc / "run.mcap", "unc"))
    cases += list(c.rrd_cases(seed / "run.rrd", "seed-rrd"))
    cases += list(c.forged_logs(seed / "run.mcap", tmp))
    cases += list(c.csv_cases(c.GOLDEN / "seed_python.csv"))
    return cases


# ---------------------------------------------------------------------------- random mutations (no early stop)


#: the damage families :func:`mutate` knows, in survey order
FAMILIES = (
    "truncation",
    "bit-flip",
    "huge-length",
    "chunks",
    "inserted",
    "metadata",
    "rrd-truncation",
    "rrd-bit-flip",
)


def mutate(family: str, buf: bytes, rnd) -> tuple[bytes, str]:
    """One random mutation of the Hypothesis family of the same name (test_reader_fuzz.py); (bytes, description)."""
    recs = c.records(buf)
    if family == "truncation":
        at = rnd.choice(recs).offset if rnd.random() < 0.5 else rnd.randrange(len(buf))
        return buf[:at], f"head -c {at}"
    if family == "bit-flip":
        rec = rnd.choice(recs)
        where = rnd.choice(["opcode", "length", "body"])
        off = (
            rec.offset
            if where == "opcode"
            else rec.offset + 1 + rnd.randrange(8)
            if where == "length"
            else (rec.body + rnd.randrange(rec.length) if rec.length else rec.offset)
        )
        bit = rnd.randrange(8)
        return c.flip(buf, off, bit), f"flip bit {bit} at {off} ({where} of opcode 0x{rec.op:02x} at {rec.offset})"
    if family == "huge-length":
        rec = rnd.choice(recs)
        value = rnd.choice([2**62, 2**64 - 1, len(buf) + 1, len(buf) * 2, 2**32 - 1])
        if rnd.random() < 0.5 or rec.length < 8:
            return c.put_u64(buf, rec.offset + 1, value), f"length of opcode 0x{rec.op:02x} at {rec.offset} := {value}"
        at = rec.body + rnd.randrange(rec.length - 7)
        if rnd.random() < 0.5:
            return c.put_u64(buf, at, value), f"u64 at {at} (in opcode 0x{rec.op:02x} at {rec.offset}) := {value}"
        return c.put_u32(
            buf, at, value & 0xFFFFFFFF
        ), f"u32 at {at} (in opcode 0x{rec.op:02x} at {rec.offset}) := {value & 0xFFFFFFFF}"
    if family == "chunks":
        groups = c.chunk_groups(buf)
        i = rnd.randrange(len(groups))
        start, end, _ = groups[i]
        op = rnd.choice(["duplicate", "remove", "swap", "move-to-end"])
        if op == "duplicate":
            return buf[:end] + buf[start:end] + buf[end:], f"duplicate chunk {i}"
        if op == "remove":
            return c.cut(buf, start, end), f"remove chunk {i}"
        if op == "swap":
            j = rnd.choice([k for k in range(len(groups)) if k != i])
            a, b = sorted([groups[i][:2], groups[j][:2]])
            return c.swap(buf, a, b), f"swap chunks {i} and {j}"
        tail = c.data_end(buf).offset
        return buf[:start] + buf[end:tail] + buf[start:end] + buf[
            tail:
        ], f"move chunk {i} to the end of the data section"
    if family == "inserted":
        junk = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 64)))
        if rnd.random() < 0.5:
            return buf + junk, f"append {len(junk)} bytes"
        at = rnd.choice(recs).offset
        return buf[:at] + junk + buf[at:], f"insert {len(junk)} bytes at {at}"
    if family == "metadata":
        name = rnd.choice(
            ["mrac.run", "mrac.config", "mrac.scenario", "mrac.ground_truth", "mrac.summary", "attachment"]
        )
        rec = c.find(buf, c.OP_ATTACHMENT)[0] if name == "attachment" else c.metadata_record(buf, name)
        at = rec.body + rnd.randrange(rec.length)
        value = rnd.choice([v for v in range(256) if v != buf[at]])
        return buf[:at] + bytes([value]) + buf[at + 1 :], f"byte {at} of {name} := {value}"
    if family == "rrd-truncation":
        at = rnd.randrange(1, len(buf))
        return buf[:at], f"head -c {at}"
    if family == "rrd-bit-flip":
        at, bit = rnd.randrange(len(buf)), rnd.randrange(8)
        return c.flip(buf, at, bit), f"flip bit {bit} at {at}"
    raise ValueError(family)


def classify(path: Path, pristine, damaged: bool) -> str:
    from reliability.contract import foreign_samples

    from mrac_telemetry.errors import MracTelemetryError
    from replay.engine import verify

    try:
        log = c.loader()(path)
    except MracTelemetryError:
        return "refused (LogFormatError)"
    except BaseException as exc:  # noqa: BLE001
        return f"TRACEBACK {type(exc).__name__} @ {raising_line(exc.__traceback__)}"
    problem = foreign_samples(log, pristine)
    status = verify(log).status
    missing = pristine.steps - log.steps
    if problem:
        return f"FOREIGN SAMPLES ({problem.split('(')[0].strip()}) verify={status}"
    if damaged and log.damage is None:
        return f"SILENT (no damage stated, {'samples missing' if missing > 0 else 'all samples'}) verify={status}"
    if status == "reproduced" and (damaged or missing > 0):
        return "FALSE REPRODUCED (damage stated)"
    return "stated"


def fuzz(n: int, tmp: Path) -> list[dict]:
    import random
    from collections import Counter

    load = c.loader()
    unc = c.fresh_run(tmp / "uncompressed", *c.UNCOMPRESSED)
    sources = {"seed": c.SAMPLE_LOGS / "seed" / "run.mcap", "unc": unc / "run.mcap"}
    logs = {tag: load(p) for tag, p in sources.items()}
    bufs = {tag: p.read_bytes() for tag, p in sources.items()}
    rrd_buf = (c.SAMPLE_LOGS / "seed" / "run.rrd").read_bytes()
    rows = []
    for family in FAMILIES:
        rnd = random.Random(f"mrac-{family}")
        tally: Counter = Counter()
        examples: dict[str, str] = {}
        count = n if not family.startswith("rrd") else max(4, n // 5)
        for _i in range(count):
            tag = "seed-rrd" if family.startswith("rrd") else rnd.choice(["seed", "unc"])
            buf = rrd_buf if tag == "seed-rrd" else bufs[tag]
            data, what = mutate(family, buf, rnd)
            path = tmp / f"fuzz{'.rrd' if tag == 'seed-rrd' else '.mcap'}"
            path.write_bytes(data)
            outcome = classify(path, logs["seed" if tag == "seed-rrd" else tag], data != buf)
            tally[outcome] += 1
            examples.setdefault(outcome, f"{tag}: {what}")
        for outcome, k in tally.most_common():
            rows.append({"family": family, "outcome": outcome, "count": k, "of": count, "example": examples[outcome]})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cli", action="store_true")
    parser.add_argument("--json", default=None)
    parser.add_argument("--only", default=None, help="substring of case names")
    parser.add_argument("--fuzz", type=int, default=0, help="N random mutations per family instead of the corpus")
    args = parser.parse_args()
    load = c.loader()
    with tempfile.TemporaryDirectory(prefix="mrac-survey-") as tmp:
        tmp = Path(tmp)
        if args.fuzz:
            rows = fuzz(args.fuzz, tmp)
            if args.json:
                Path(args.json).write_text(json.dumps(rows, indent=1))
            return 0
        cases = all_cases(tmp)
        if args.only:
            cases = [k for k in cases if args.only in k.name]
        pristine = {}
        for k in cases:
            if k.pristine not in pristine:
                p = k.pristine
                pristine[p] = load(p if p.suffix != ".rrd" else p.with_suffix(".mcap"))
        rows = []
        paths = []
        for k in cases:
            path = k.write(tmp)
            paths.append(path)
            rows.append(in_process(k, path, pristine))
        if args.cli:
            with ThreadPoolExecutor(max_workers=2) as pool:
                for row, extra in zip(rows, pool.map(lambda kp: cli_outcomes(kp[0], kp[1], tmp), zip(cases, paths))):
                    row.update(extra)
        for row in rows:
            print(json.dumps(row))
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
