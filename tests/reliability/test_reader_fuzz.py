"""Fuzzing the readers (issue 11, classes 1-5): damaged input is stated or refused, never a crash or a lie.

Hypothesis draws mutations of real logs (the seed sample log, zstd chunks; a fresh run with
compression off and 64 KiB chunks) on real MCAP record boundaries; the budget is fixed and
derandomized (CI: same examples every run, no shrinking so the time stays bounded, the
falsifying example is printed). The deterministic corpus (``corpus.py``) runs through the
same contract, and through the CLI.
"""

from __future__ import annotations

import struct
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from reliability import corpus as c
from reliability.contract import check_bytes, check_reader

FUZZ = settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
MCAP_SOURCES = st.sampled_from(["seed", "unc"])


def _source(pristine, data):
    tag = data.draw(MCAP_SOURCES, label="source")
    _, buf, log = pristine[tag]
    return buf, log


# ============================================================================ MCAP (Hypothesis)


@FUZZ
@given(data=st.data())
def test_mcap_truncation_is_stated_or_refused(pristine, data):
    """A truncated MCAP (anywhere, at a record boundary): written samples and a damage statement, or LogFormatError."""
    buf, log = _source(pristine, data)
    recs = c.records(buf)
    if data.draw(st.booleans(), label="at a record boundary"):
        at = data.draw(st.sampled_from(recs), label="record").offset
    else:
        at = data.draw(st.integers(0, len(buf) - 1), label="offset")
    check_bytes(buf[:at], ".mcap", log, buf)


@FUZZ
@given(data=st.data())
def test_mcap_bit_flip_is_stated_or_refused(pristine, data):
    """One flipped bit in any record (opcode, length or body) is detected: stated damage or LogFormatError."""
    buf, log = _source(pristine, data)
    rec = data.draw(st.sampled_from(c.records(buf)), label="record")
    where = data.draw(st.sampled_from(["opcode", "length", "body"]), label="where")
    if where == "opcode":
        offset = rec.offset
    elif where == "length":
        offset = rec.offset + 1 + data.draw(st.integers(0, 7), label="length byte")
    else:
        if rec.length == 0:
            offset = rec.offset
        else:
            offset = rec.body + data.draw(st.integers(0, rec.length - 1), label="body byte")
    check_bytes(c.flip(buf, offset, data.draw(st.integers(0, 7), label="bit")), ".mcap", log, buf)


@FUZZ
@given(data=st.data())
def test_mcap_huge_length_or_offset_is_refused_or_stated(pristine, data):
    """A length or offset field set to a huge value (2**62, past EOF) never makes the reader allocate or index it."""
    buf, log = _source(pristine, data)
    rec = data.draw(st.sampled_from(c.records(buf)), label="record")
    value = data.draw(st.sampled_from([2**62, 2**64 - 1, len(buf) + 1, len(buf) * 2, 2**32 - 1]), label="value")
    if data.draw(st.booleans(), label="record length") or rec.length < 8:
        mutated = c.put_u64(buf, rec.offset + 1, value)
    else:
        at = rec.body + data.draw(st.integers(0, rec.length - 8), label="field offset")
        width = data.draw(st.sampled_from([4, 8]), label="width")
        mutated = c.put_u64(buf, at, value) if width == 8 else c.put_u32(buf, at, value & 0xFFFFFFFF)
    check_bytes(mutated, ".mcap", log, buf)


@FUZZ
@given(data=st.data())
def test_mcap_chunk_duplication_removal_reordering_is_stated(pristine, data):
    """Chunks duplicated, removed or reordered: the reader says so (or refuses); it never returns a step twice."""
    buf, log = _source(pristine, data)
    groups = c.chunk_groups(buf)
    op = data.draw(st.sampled_from(["duplicate", "remove", "swap", "move-to-end"]), label="operation")
    i = data.draw(st.integers(0, len(groups) - 1), label="chunk")
    start, end, _ = groups[i]
    if op == "duplicate":
        mutated = buf[:end] + buf[start:end] + buf[end:]
    elif op == "remove":
        mutated = c.cut(buf, start, end)
    elif op == "swap":
        j = data.draw(st.integers(0, len(groups) - 1).filter(lambda j: j != i), label="other chunk")
        a, b = sorted([groups[i][:2], groups[j][:2]])
        mutated = c.swap(buf, a, b)
    else:
        tail = c.data_end(buf).offset
        mutated = buf[:start] + buf[end:tail] + buf[start:end] + buf[tail:]
    check_bytes(mutated, ".mcap", log, buf)


@FUZZ
@given(data=st.data())
def test_mcap_inserted_bytes_are_stated(pristine, data):
    """Garbage inserted at a record boundary or appended after the footer is reported."""
    buf, log = _source(pristine, data)
    junk = data.draw(st.binary(min_size=1, max_size=64), label="junk")
    if data.draw(st.booleans(), label="append"):
        mutated = buf + junk
    else:
        at = data.draw(st.sampled_from(c.records(buf)), label="before record").offset
        mutated = buf[:at] + junk + buf[at:]
    check_bytes(mutated, ".mcap", log, buf)


@FUZZ
@given(data=st.data())
def test_mcap_metadata_or_attachment_byte_change_is_stated(pristine, data):
    """Any byte of the run's metadata records or of the config attachment changed: stated or refused."""
    buf, log = _source(pristine, data)
    name = data.draw(
        st.sampled_from(
            ["mrac.run", "mrac.config", "mrac.scenario", "mrac.ground_truth", "mrac.summary", "attachment"]
        ),
        label="record",
    )
    rec = c.find(buf, c.OP_ATTACHMENT)[0] if name == "attachment" else c.metadata_record(buf, name)
    at = rec.body + data.draw(st.integers(0, rec.length - 1), label="byte")
    value = data.draw(st.integers(0, 255).filter(lambda v: v != buf[at]), label="new value")
    mutated = buf[:at] + bytes([value]) + buf[at + 1 :]
    check_bytes(mutated, ".mcap", log, buf)


# ============================================================================ RRD and CSV (Hypothesis)

RRD_FUZZ = settings(FUZZ, max_examples=12)


@RRD_FUZZ
@given(data=st.data())
def test_rrd_truncation_yields_prefix_or_refusal(pristine, data):
    """A cut .rrd gives back its written prefix with the loss stated, or LogFormatError (never garbage, never clean)."""
    _, buf, _ = pristine["seed-rrd"]
    log = pristine["seed"][2]  # the same run's samples
    at = data.draw(st.integers(1, len(buf) - 1), label="offset")
    check_bytes(buf[:at], ".rrd", log, buf)


@RRD_FUZZ
@given(data=st.data())
def test_rrd_bit_flip_is_stated_or_refused(pristine, data):
    """One flipped bit in an .rrd is never read back as a clean recording."""
    _, buf, _ = pristine["seed-rrd"]
    log = pristine["seed"][2]
    at = data.draw(st.integers(0, len(buf) - 1), label="offset")
    check_bytes(c.flip(buf, at, data.draw(st.integers(0, 7), label="bit")), ".rrd", log, buf)


CSV_FUZZ = settings(FUZZ, max_examples=10)


@CSV_FUZZ
@given(
    column=st.sampled_from(c.CSV_TAMPERED_COLUMNS),
    row=st.integers(1, 11999),
    factor=st.sampled_from([0.5, 0.999, 1.001, 2.0, -1.0]),
)
def test_csv_tampered_reproducible_column_does_not_verify(column, row, factor, tmp_path_factory):
    """A value changed in any column the kernel reproduces makes seed-CSV verify fail (not REPRODUCED)."""
    from replay.engine import verify

    text = (c.GOLDEN / "seed_python.csv").read_bytes()
    lines = text.split(b"\n")
    header = lines[0].decode().split(",")
    fields = lines[row].split(b",")
    value = float(fields[header.index(column)])
    fields[header.index(column)] = repr(value * factor + (1e-3 if value == 0.0 or factor == -1.0 else 0.0)).encode()
    lines[row] = b",".join(fields)
    path = tmp_path_factory.mktemp("csv") / "tampered.csv"
    path.write_bytes(b"\n".join(lines))
    report = verify(c.loader()(path))
    assert report.status == "diverged", f"{column} at step {row - 1} x{factor}: verify says {report.status}"


# ============================================================================ the deterministic corpus


def _case_names() -> list[str]:
    seed = [k.name for k in c.mcap_cases(c.SAMPLE_LOGS / "seed" / "run.mcap", "seed")]
    unc = [n.replace("seed-", "unc-", 1) for n in seed if n != "seed-zstd-payload-flip"]
    unc += ["unc-uncompressed-crc0-payload-flip", "unc-uncompressed-crc0-message-len", "unc-uncompressed-payload-flip"]
    rrd = [k.name for k in c.rrd_cases(c.SAMPLE_LOGS / "seed" / "run.rrd", "seed-rrd")]
    forged = [f"forged-{n}{s}" for n in ("half", "none", "half-honest-summary") for s in ("-mcap", "-rrd")]
    forged.append("forged-property-only-rrd")
    csv = [k.name for k in c.csv_cases(c.GOLDEN / "seed_python.csv")]
    return seed + unc + rrd + forged + csv


CASE_NAMES = _case_names()
READER_CASES = [n for n in CASE_NAMES if not n.startswith("csv-")]


@pytest.mark.parametrize("name", READER_CASES)
def test_corpus_case_keeps_the_reader_contract(name, corpus, pristine_by_source, tmp_path):
    """Each corpus case: written samples and a damage statement, or LogFormatError; never REPRODUCED on damage."""
    case = corpus[name]
    pristine = pristine_by_source[case.pristine if case.suffix != ".rrd" else case.pristine.with_suffix(".mcap")]
    check_reader(case.write(tmp_path), pristine, damaged=case.damaged)


@pytest.mark.parametrize("name", [n for n in CASE_NAMES if n.startswith("csv-tampered")])
def test_corpus_tampered_csv_column_does_not_verify(name, corpus, tmp_path):
    """A seed CSV with one tampered value in a reproducible column verifies NOT REPRODUCED."""
    from replay.engine import verify

    case = corpus[name]
    report = verify(c.loader()(case.write(tmp_path)))
    assert report.status == "diverged", f"{case.note}: verify says {report.status}"


def test_csv_cut_at_line_boundary_is_incomplete(corpus, tmp_path):
    """A seed CSV cut at a line boundary is INCOMPLETE: the seed run's length (12000 steps) is known."""
    from replay.engine import verify

    report = verify(c.loader()(corpus["csv-cut-at-line"].write(tmp_path)))
    assert report.status == "incomplete", f"verify says {report.status} for 11000 of the seed's 12000 rows"


def test_csv_cr_only_line_endings_read_like_lf(corpus, tmp_path, pristine_by_source):
    """A seed CSV with CR-only line endings reads to the same samples as the original (or is refused cleanly)."""
    check_reader(corpus["csv-cr-only"].write(tmp_path), pristine_by_source[c.GOLDEN / "seed_python.csv"], damaged=False)


# ============================================================================ through the CLI

CLI_CASE_NAMES = [  # one per distinct behaviour seen in the survey (small uncompressed run where it applies)
    "unc-cut-before-last-chunk",
    "unc-remove-last-sample-chunk",
    "unc-duplicate-first-chunk",
    "unc-no-summary",
    "unc-chunk-index-offsets-past-eof",
    "unc-chunk-uncompressed-size-huge",
    "unc-opcode-message-index-as-chunk",
    "unc-opcode-attachment-index-as-statistics",
    "unc-summary-value-not-json",
    "unc-scenario-label-key-renamed",
    "unc-uncompressed-crc0-payload-flip",
    "forged-none-mcap",
    "seed-rrd-flip-0.3",
    "forged-property-only-rrd",
    "csv-cr-only",
    "csv-cut-at-line",
]


def _commands(path: Path, out: Path) -> dict[str, tuple[str, ...]]:
    """The CLI commands that take this kind of file."""
    commands = {"verify": ("replay", "verify", str(path))}
    if path.suffix in (".mcap", ".rrd"):
        commands["events"] = ("events", str(path))
    if path.suffix == ".mcap":
        commands["convert"] = ("convert", str(path), str(out))
    return commands


@pytest.mark.parametrize("name", CLI_CASE_NAMES)
def test_cli_on_corpus_case_exits_cleanly(name, corpus, tmp_path):
    """verify / events / convert on a corpus case exit 0, 1 or 2, no traceback; verify exits 0 only if intact."""
    case = corpus[name]
    path = case.write(tmp_path)
    commands = _commands(path, tmp_path / "converted.rrd")
    with ThreadPoolExecutor(max_workers=2) as pool:  # fresh processes, two at a time (2-core CI)
        procs = dict(zip(commands, pool.map(lambda args: c.cli(*args, memory_limit=6 << 30), commands.values())))
    problems = []
    for command, proc in procs.items():
        if "Traceback" in proc.stderr:
            problems.append(f"{command}: traceback:\n{proc.stderr[-1200:]}")
        elif proc.returncode not in (0, 1, 2):
            problems.append(f"{command}: exit {proc.returncode}: {proc.stderr[-300:]}")
    if case.damaged and procs["verify"].returncode == 0:
        problems.append(
            f"verify: exit 0 (REPRODUCED) on a damaged log: {procs['verify'].stdout.strip().splitlines()[-2:]}"
        )
    assert not problems, f"{case.note}\n" + "\n".join(problems)


def test_mcap_record_walk_matches_the_specification():
    """The corpus's record walker ends on the Footer and its closing magic (so mutations hit real boundaries)."""
    buf = (c.SAMPLE_LOGS / "seed" / "run.mcap").read_bytes()
    recs = c.records(buf)
    assert recs[0].op == c.OP_HEADER and recs[-1].op == c.OP_FOOTER
    assert recs[-1].end + len(c.MAGIC) == len(buf) and buf[-8:] == c.MAGIC
    (summary_start,) = struct.unpack_from("<Q", buf, recs[-1].body)
    assert summary_start == c.summary_start(buf)
