"""Damaged, foreign and malformed inputs built from real logs (issue 11's classes).

Every MCAP mutation works on real record boundaries: the file is parsed record by record
(opcode u8 + body length u64, MCAP specification), so a mutation names the record it hits.
Every case is a :class:`Case`: the bytes to write, the file suffix, the issue class it
belongs to, and whether the reader must say something is wrong (``damaged``).

Every import of project code the corpus needs goes through :func:`loader` (the log reader)
and :func:`writers` (sinks used to forge
well-formed logs), so a move is mended in one place.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SAMPLE_LOGS = ROOT / "sample_logs"
GOLDEN = ROOT / "tests" / "golden"
MAGIC = b"\x89MCAP0\r\n"

# MCAP opcodes (specification, "Records")
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
HUGE = 2**62


# ============================================================================ project entry points


def loader() -> Callable:
    """``load(path)`` of the replay package, wherever the current tree keeps it."""
    from replay.loader import load

    return load


def writers():
    """(McapSink, write_rrd, RerunSink, RunInfo, RunSummary, typed_event): to forge well-formed short logs."""
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.sinks.rerun_convert import write_rrd
    from mrac_telemetry.sinks.rerun_sink import RerunSink
    from mrac_telemetry.telemetry.events import EventWindow, typed_event
    from mrac_telemetry.telemetry.sink import RunInfo, RunSummary

    return McapSink, write_rrd, RerunSink, RunInfo, RunSummary, typed_event, EventWindow


def cli(
    *args: str, cwd: Path | None = None, env: dict | None = None, timeout: float = 120, memory_limit: int | None = None
) -> subprocess.CompletedProcess:
    """``python -m mrac_telemetry.cli ARGS`` in a fresh process (optionally under an address-space limit)."""
    preexec = None
    if memory_limit is not None:

        def preexec():  # a config that allocates what it claims must not take the machine down
            import resource

            resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))

    full_env = dict(os.environ, CI="1")
    full_env.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", *args],
        check=False,
        capture_output=True,
        text=True,
        cwd=cwd,
        env=full_env,
        timeout=timeout,
        preexec_fn=preexec,
    )


# ============================================================================ MCAP records


@dataclass(frozen=True)
class Rec:
    """One MCAP record: opcode, offset of its opcode byte, body length."""

    op: int
    offset: int
    length: int

    @property
    def body(self) -> int:
        return self.offset + 9

    @property
    def end(self) -> int:
        return self.offset + 9 + self.length


def records(buf: bytes) -> list[Rec]:
    """Every record from after the leading magic up to and including the Footer."""
    out = []
    p = len(MAGIC)
    while p + 9 <= len(buf):
        op, length = struct.unpack_from("<BQ", buf, p)
        if p + 9 + length > len(buf):
            break
        out.append(Rec(op, p, length))
        p += 9 + length
        if op == OP_FOOTER:
            break
    return out


def find(buf: bytes, op: int) -> list[Rec]:
    return [r for r in records(buf) if r.op == op]


def data_end(buf: bytes) -> Rec:
    return find(buf, OP_DATA_END)[0]


def summary_start(buf: bytes) -> int:
    """Offset of the summary section (first record after DataEnd)."""
    return data_end(buf).end


def chunk_groups(buf: bytes) -> list[tuple[int, int, int]]:
    """(start, end, sample message count or 0) of every Chunk plus the MessageIndex records after it."""
    recs = records(buf)
    groups = []
    for i, r in enumerate(recs):
        if r.op != OP_CHUNK:
            continue
        end = r.end
        j = i + 1
        while j < len(recs) and recs[j].op == OP_MESSAGE_INDEX:
            end = recs[j].end
            j += 1
        groups.append((r.offset, end, _sample_count(buf, recs[i + 1 : j])))
    return groups


def _sample_count(buf: bytes, indexes: list[Rec]) -> int:
    """Messages of channel 1 (the writer registers the sample channel first) in a chunk's indexes."""
    for r in indexes:
        (channel,) = struct.unpack_from("<H", buf, r.body)
        if channel == 1:
            (nbytes,) = struct.unpack_from("<I", buf, r.body + 2)
            return nbytes // 16
    return 0


def sample_chunk_groups(buf: bytes) -> list[tuple[int, int, int]]:
    return [g for g in chunk_groups(buf) if g[2]]


def chunk_fields(buf: bytes, rec: Rec) -> dict[str, int]:
    """Offsets of a Chunk record's fields (start/end time, uncompressed size, crc, compression, records)."""
    b = rec.body
    (clen,) = struct.unpack_from("<I", buf, b + 28)
    return {
        "start_time": b,
        "end_time": b + 8,
        "uncompressed_size": b + 16,
        "uncompressed_crc": b + 24,
        "compression_len": b + 28,
        "compression": b + 32,
        "records_len": b + 32 + clen,
        "records": b + 40 + clen,
        "compression_name": buf[b + 32 : b + 32 + clen].decode(),
    }


def metadata_record(buf: bytes, name: str) -> Rec:
    """The Metadata record called ``name`` in the data section."""
    for r in find(buf, OP_METADATA):
        if r.offset >= summary_start(buf):
            continue
        (n,) = struct.unpack_from("<I", buf, r.body)
        if buf[r.body + 4 : r.body + 4 + n].decode() == name:
            return r
    raise KeyError(name)


def attachment_fields(buf: bytes) -> dict[str, int]:
    """Offsets inside the (first) Attachment record: data start, data length, crc."""
    r = find(buf, OP_ATTACHMENT)[0]
    p = r.body + 16  # log_time, create_time
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4 + n
    (n,) = struct.unpack_from("<I", buf, p)
    p += 4 + n
    (size,) = struct.unpack_from("<Q", buf, p)
    return {"record": r.offset, "data_len": p, "data": p + 8, "size": size, "crc": p + 8 + size}


def footer_fields(buf: bytes) -> dict[str, int]:
    r = find(buf, OP_FOOTER)[0]
    return {"summary_start": r.body, "summary_offset_start": r.body + 8, "summary_crc": r.body + 16}


# ============================================================================ byte mutations


def flip(buf: bytes, offset: int, bit: int = 0) -> bytes:
    b = bytearray(buf)
    b[offset] ^= 1 << bit
    return bytes(b)


def put_u64(buf: bytes, offset: int, value: int) -> bytes:
    b = bytearray(buf)
    struct.pack_into("<Q", b, offset, value)
    return bytes(b)


def put_u32(buf: bytes, offset: int, value: int) -> bytes:
    b = bytearray(buf)
    struct.pack_into("<I", b, offset, value)
    return bytes(b)


def cut(buf: bytes, start: int, end: int) -> bytes:
    return buf[:start] + buf[end:]


def swap(buf: bytes, a: tuple[int, int], b: tuple[int, int]) -> bytes:
    """Exchange two non-overlapping byte ranges (a before b)."""
    (a0, a1), (b0, b1) = a, b
    return buf[:a0] + buf[b0:b1] + buf[a1:b0] + buf[a0:a1] + buf[b1:]


def replace_in_record(buf: bytes, rec: Rec, old: bytes, new: bytes) -> bytes:
    """Replace the first ``old`` inside a record by ``new`` of the same length (offsets stay valid)."""
    assert len(old) == len(new)
    at = buf.index(old, rec.body, rec.end)
    return buf[:at] + new + buf[at + len(old) :]


def with_crc_zero(buf: bytes, rec: Rec) -> bytes:
    """A chunk whose uncompressed_crc is 0 ('not computed', as the specification allows)."""
    return put_u32(buf, chunk_fields(buf, rec)["uncompressed_crc"], 0)


# ============================================================================ cases


@dataclass(frozen=True)
class Case:
    """One input for the readers and the CLI."""

    name: str
    klass: int  # issue 11's class (1-10) the case belongs to
    suffix: str  # .mcap, .rrd, .csv
    data: bytes
    pristine: Path  # the log it derives from (samples by step must be its samples)
    damaged: bool = True  # the reader must state damage (or refuse)
    note: str = ""
    extra: dict = field(default_factory=dict)

    def write(self, folder: Path) -> Path:
        path = Path(folder) / f"{self.name}{self.suffix}"
        path.write_bytes(self.data)
        return path


def mcap_cases(path: Path, tag: str) -> Iterator[Case]:
    """Structural MCAP damage at record boundaries (deterministic: one case per kind)."""
    buf = Path(path).read_bytes()
    groups = sample_chunk_groups(buf)
    first_chunk = find(buf, OP_CHUNK)[0]
    de = data_end(buf)
    ss = summary_start(buf)
    foot = footer_fields(buf)
    att = attachment_fields(buf)
    fields = chunk_fields(buf, first_chunk)

    def case(name, klass, data, note="", **kw):
        return Case(f"{tag}-{name}", klass, ".mcap", data, Path(path), note=note, **kw)

    # truncation
    yield case(
        "cut-mid-first-chunk", 1, buf[: first_chunk.offset + first_chunk.length // 2], "cut inside the first chunk"
    )
    last_start = groups[-1][0]
    yield case("cut-before-last-chunk", 1, buf[:last_start], "cut at the record boundary before the last sample chunk")
    yield case("cut-after-data-end", 4, buf[: de.end], "summary and footer gone, DataEnd intact")
    yield case("cut-before-footer-magic", 4, buf[:-8], "trailing magic gone")
    yield case("cut-inside-header", 3, buf[:20], "cut inside the Header record")
    # samples removed at record boundaries (offsets after the cut are stale)
    yield case(
        "remove-last-sample-chunk",
        1,
        cut(buf, groups[-1][0], groups[-1][1]),
        "the last sample chunk and its indexes deleted",
    )
    mid = groups[len(groups) // 2]
    yield case(
        "remove-middle-sample-chunk", 1, cut(buf, mid[0], mid[1]), "a middle sample chunk and its indexes deleted"
    )
    yield case(
        "duplicate-first-chunk",
        2,
        buf[: groups[0][1]] + buf[groups[0][0] : groups[0][1]] + buf[groups[0][1] :],
        "the first sample chunk written twice",
    )
    if len(groups) >= 2:
        yield case("swap-first-two-chunks", 4, swap(buf, groups[0][:2], groups[1][:2]), "two sample chunks exchanged")
    # summary / footer
    yield case("no-summary", 4, buf[: de.end] + _footer(0, 0) + MAGIC, "Footer says there is no summary section")
    yield case("summary-flip", 4, flip(buf, ss + 30), "one bit flipped inside the summary section")
    yield case("trailing-garbage", 4, buf + b"\x00garbage after the footer magic" * 4, "bytes after the closing magic")
    yield case(
        "footer-summary-past-eof", 3, put_u64(buf, foot["summary_start"], len(buf) + 10_000), "summary_start beyond EOF"
    )
    yield case(
        "footer-offsets-past-eof",
        3,
        put_u64(buf, foot["summary_offset_start"], len(buf) + 10_000),
        "summary_offset_start beyond EOF",
    )
    # chunk indexes point past EOF once the data section is broken (the reader then trusts the summary)
    broken = put_u64(buf, first_chunk.offset + 1, HUGE)
    yield case("chunk-length-huge", 3, broken, "first Chunk record length 2**62")
    idx = [r for r in find(buf, OP_CHUNK_INDEX)]
    past = broken
    for r in idx:
        past = put_u64(past, r.body + 16, len(buf) + 4096)  # chunk_start_offset
    yield case("chunk-index-offsets-past-eof", 3, past, "data section broken and every ChunkIndex offset beyond EOF")
    mi = [r for r in find(buf, OP_METADATA_INDEX)]
    past_meta = broken
    for r in mi:
        past_meta = put_u64(past_meta, r.body, len(buf) + 4096)
    yield case(
        "metadata-index-offsets-past-eof", 3, past_meta, "data section broken and every MetadataIndex offset beyond EOF"
    )
    # huge length fields inside records
    yield case("chunk-records-len-huge", 3, put_u64(buf, fields["records_len"], HUGE), "Chunk records length 2**62")
    yield case(
        "chunk-uncompressed-size-huge",
        3,
        put_u64(buf, fields["uncompressed_size"], HUGE),
        "Chunk uncompressed_size 2**62",
    )
    schema = find(buf, OP_SCHEMA)[0]
    yield case("schema-length-huge", 3, put_u64(buf, schema.offset + 1, HUGE), "first Schema record length 2**62")
    meta = metadata_record(buf, "mrac.run")
    yield case("metadata-length-huge", 3, put_u64(buf, meta.offset + 1, HUGE), "mrac.run Metadata record length 2**62")
    (name_len,) = struct.unpack_from("<I", buf, meta.body)
    yield case(
        "metadata-map-len-huge",
        3,
        put_u32(buf, meta.body + 4 + name_len, 2**32 - 1),
        "mrac.run map byte length 2**32-1",
    )
    yield case("attachment-data-len-huge", 3, put_u64(buf, att["data_len"], HUGE), "attachment data length 2**62")
    msg_index = find(buf, OP_MESSAGE_INDEX)[0]
    yield case(
        "message-index-len-huge",
        3,
        put_u32(buf, msg_index.body + 2, 2**32 - 1),
        "MessageIndex records byte length 2**32-1",
    )
    # attachment and metadata
    yield case("attachment-flip", 4, flip(buf, att["data"] + 10), "one bit flipped in config.toml (attachment CRC)")
    yield case("attachment-removed", 4, cut(buf, att["record"], first_chunk.offset), "the config attachment deleted")
    for name, key, renamed in (
        ("run", "simulated", "simulatex"),
        ("run", "steps", "stepz"),
        ("run", "format", "formax"),
        ("config", "toml", "tomx"),
        ("config", "sha256", "sha257"),
        ("scenario", "json", "jsox"),
        ("summary", "samples_written", "samples_writtex"),
    ):
        rec = metadata_record(buf, f"mrac.{name}")
        old, new = (struct.pack("<I", len(k)) + k.encode() for k in (key, renamed))
        label = renamed
        yield case(
            f"meta-{name}-key-{label}",
            3 if name != "run" else 4,
            replace_in_record(buf, rec, old, new),
            f"a key of mrac.{name} renamed ({old!r} -> {new!r})",
        )
    yield case(
        "config-toml-flip",
        4,
        flip(buf, metadata_record(buf, "mrac.config").body + 40, 1),
        "one bit flipped in the recorded config TOML",
    )
    # a message bit flip the chunk cannot see: uncompressed chunks, crc field 0
    if fields["compression_name"] == "":
        chunk = find(buf, OP_CHUNK)[0]
        data = with_crc_zero(buf, chunk)
        yield case(
            "uncompressed-crc0-payload-flip",
            3,
            flip(data, fields["records"] + 31 + 40, 3),
            "uncompressed chunk, crc 0, one bit flipped in a sample message (the data-section CRC covers it)",
        )
        yield case(
            "uncompressed-crc0-message-len",
            3,
            put_u64(data, fields["records"] + 1, 2**40),
            "uncompressed chunk, crc 0, first message record length 2**40",
        )
        yield case(
            "uncompressed-payload-flip",
            4,
            flip(buf, fields["records"] + 31 + 40, 3),
            "uncompressed chunk (crc set), one bit flipped in a sample message",
        )
    else:
        yield case(
            "zstd-payload-flip", 4, flip(buf, fields["records"] + 200, 2), "one bit flipped in compressed chunk data"
        )
    # opcode flips and metadata values the fuzzer found crashing the reader (kept as named cases)
    yield case(
        "opcode-message-index-as-chunk",
        3,
        flip(buf, find(buf, OP_MESSAGE_INDEX)[0].offset, 0),
        "the first MessageIndex's opcode 0x07 flipped to 0x06 (Chunk)",
    )
    yield case(
        "opcode-channel-as-chunk",
        3,
        flip(buf, find(buf, OP_CHANNEL)[0].offset, 1),
        "the first Channel's opcode 0x04 flipped to 0x06 (Chunk)",
    )
    yield case(
        "opcode-attachment-index-as-statistics",
        3,
        flip(buf, find(buf, OP_ATTACHMENT_INDEX)[0].offset, 0),
        "the summary's AttachmentIndex opcode 0x0a flipped to 0x0b (Statistics)",
    )
    summary_rec = metadata_record(buf, "mrac.summary")
    value_at = buf.index(b"samples_written", summary_rec.body) + len("samples_written") + 4
    yield case(
        "summary-value-not-json",
        3,
        flip(buf, value_at, 6),
        "the first digit of mrac.summary samples_written flipped to 'q'",
    )
    scenario_rec = metadata_record(buf, "mrac.scenario")
    label_at = buf.index(b'"start"', scenario_rec.body, scenario_rec.end) + 1
    yield case(
        "scenario-label-key-renamed", 3, flip(buf, label_at, 0), "a ground-truth label's key 'start' renamed 'rtart'"
    )
    yield case("foreign-not-mcap", 3, b"PK\x03\x04 not an mcap file" * 10, "a zip-like file named .mcap")
    yield case("empty", 3, b"", "an empty file")
    yield case("magic-only", 1, MAGIC, "just the MCAP magic")


def _footer(summary_start: int, offsets_start: int) -> bytes:
    return struct.pack("<BQQQI", OP_FOOTER, 20, summary_start, offsets_start, 0)


# ---------------------------------------------------------------------------- well-formed but short logs


def forged_logs(pristine_mcap: Path, folder: Path) -> Iterator[Case]:
    """Well-formed logs written by the project's own sinks that hold fewer samples than they declare."""
    McapSink, _, RerunSink, RunInfo, RunSummary, typed_event, EventWindow = writers()
    load = loader()
    log = load(pristine_mcap)
    n = log.steps
    meta = log.metadata
    pre, post = int(meta.get("pre_window_samples", 0)), int(meta.get("post_window_samples", 0))
    info = RunInfo(
        log.config,
        log.scenario,
        n,
        simulated=True,
        started_at=str(meta.get("started_at", "")),
        versions=dict(meta.get("versions", {})),
    )
    half = n // 2
    for step in sorted(int(s) for s in log.events["step"]):  # no event window may straddle the cut
        if half - post <= step < half:
            half = step
    for label, keep, declared in (("half", half, n), ("none", 0, n), ("half-honest-summary", half, half)):
        samples = log.samples[:keep]
        inside = log.events["step"] < keep
        events = log.events[inside]
        windows = [w for w, ok in zip(log.windows, inside) if ok]
        for suffix in (".mcap", ".rrd"):
            path = Path(folder) / f"forged-{label}{suffix}"
            sink = McapSink(path) if suffix == ".mcap" else RerunSink(path)
            sink.open(info)
            if len(samples):
                sink.write_samples(samples)
            for i, record in enumerate(events):
                event = typed_event(i, record, log.config)
                sink.write_event(event)
                if i < len(windows):
                    w_pre, w_post, _ = windows[i]
                    sink.write_window(event, EventWindow(w_pre, w_post, pre, post))
            sink.close(
                RunSummary(samples_written=declared, samples_dropped=0, events=len(events), gaps=0, wall_seconds=0.0)
            )
            yield Case(
                f"forged-{label}",
                1,
                suffix,
                path.read_bytes(),
                Path(pristine_mcap),
                note=f"well-formed, {keep} of the {n} declared steps written, summary says {declared} written",
            )
    # an .rrd holding only the recording property (the sink opened, nothing else)
    path = Path(folder) / "forged-property-only.rrd"
    sink = RerunSink(path)
    sink.open(info)
    sink.abort()
    yield Case(
        "forged-property-only",
        1,
        ".rrd",
        path.read_bytes(),
        Path(pristine_mcap),
        note="an .rrd with only the recording property and static layout",
    )


# ---------------------------------------------------------------------------- RRD


def rrd_cases(path: Path, tag: str) -> Iterator[Case]:
    buf = Path(path).read_bytes()
    n = len(buf)
    for frac in (0.1, 0.5, 0.9, 0.999):
        yield Case(
            f"{tag}-cut-{frac}", 8, ".rrd", buf[: int(n * frac)], Path(path), note=f"cut at {frac:.1%} of the file"
        )
    for frac in (0.02, 0.3, 0.7):
        yield Case(
            f"{tag}-flip-{frac}",
            4,
            ".rrd",
            flip(buf, int(n * frac), 5),
            Path(path),
            note=f"one bit flipped at {frac:.0%}",
        )
    yield Case(
        f"{tag}-trailing-garbage", 4, ".rrd", buf + b"\x00" * 17 + b"garbage", Path(path), note="bytes after the stream"
    )
    yield Case(f"{tag}-foreign", 3, ".rrd", MAGIC + b"\x00" * 100, Path(path), note="an MCAP magic named .rrd")


# ---------------------------------------------------------------------------- seed CSV

CSV_TAMPERED_COLUMNS = ("x", "control", "error_rms", "parameter_ratio", "lambda_min_gramian", "saturation_ewma")


def csv_cases(path: Path) -> Iterator[Case]:
    text = Path(path).read_bytes()
    lines = text.split(b"\n")
    header = lines[0].decode().split(",")
    yield Case(
        "csv-cr-only",
        3,
        ".csv",
        text.replace(b"\r\n", b"\n").replace(b"\n", b"\r"),
        Path(path),
        damaged=False,
        note="CR-only line endings (classic Mac): the same rows",
    )
    body = [ln for ln in lines[1:] if ln]
    keep = len(body) - 1000
    yield Case(
        "csv-cut-at-line",
        5,
        ".csv",
        b"\n".join([lines[0]] + body[:keep]) + b"\n",
        Path(path),
        note=f"the last 1000 rows removed at a line boundary ({keep} of the seed's {len(body)} steps)",
    )
    for column in CSV_TAMPERED_COLUMNS:
        c = header.index(column)
        row = 5000
        fields = body[row].split(b",")
        value = float(fields[c])
        fields[c] = repr(value * 1.01 + 1e-3).encode()
        tampered = body[:row] + [b",".join(fields)] + body[row + 1 :]
        yield Case(
            f"csv-tampered-{column}",
            5,
            ".csv",
            b"\n".join([lines[0]] + tampered) + b"\n",
            Path(path),
            note=f"{column} at step {row} changed from {value!r} to {fields[c].decode()}",
            extra={"step": row},
        )


# ---------------------------------------------------------------------------- configs

CONFIG_OVERRIDES = {
    "ring-capacity-huge": ["telemetry.ring_capacity=1125899906842624"],  # 2**50
    "event-capacity-huge": ["telemetry.event_capacity=1125899906842624"],
    "dt-tiny": ["dt=1e-12"],
    "dt-huge": ["dt=1e6"],
    "int-too-large-for-float": ["plant.a_p=" + "9" * 400],
    "chunk-size-huge": ["telemetry.mcap_chunk_size=4611686018427387904"],
    "pre-window-huge": ["telemetry.pre_window=1e15"],
    "post-window-huge": ["telemetry.post_window=1e15"],
}


# ---------------------------------------------------------------------------- fresh runs


def fresh_run(folder: Path, *overrides: str, scenario: str = "bias", rrd: bool = True) -> Path:
    """A small run recorded through the CLI (``--set`` overrides); returns the run folder."""
    args = ["run", "--scenario", scenario, "--config", "recommended", "--out", str(folder), "--json"]
    for item in overrides:
        args += ["--set", item]
    if not rrd:
        args.append("--no-rrd")
    proc = cli(*args)
    if proc.returncode != 0:
        raise RuntimeError(f"fresh run failed: {proc.stderr}")
    return Path(folder)


UNCOMPRESSED = ("telemetry.mcap_compression=none", "telemetry.mcap_chunk_size=65536", "dt=0.05")


def crc32(data: bytes) -> int:
    return zlib.crc32(data)


# ============================================================================ reproducers from the shell


def _main(argv: list[str]) -> int:
    """``corpus.py case NAME OUT`` | ``flip SRC OFFSET BIT OUT`` | ``u64 SRC OFFSET VALUE OUT``."""
    import tempfile

    if argv[:1] == ["case"]:
        name, out = argv[1], Path(argv[2])
        with tempfile.TemporaryDirectory() as tmp:
            src = {"seed": SAMPLE_LOGS / "seed" / "run.mcap"}
            cases = list(mcap_cases(src["seed"], "seed")) + list(
                rrd_cases(SAMPLE_LOGS / "seed" / "run.rrd", "seed-rrd")
            )
            cases += list(csv_cases(GOLDEN / "seed_python.csv"))
            if name.startswith("forged-"):
                cases += list(forged_logs(src["seed"], Path(tmp)))
            for k in cases:
                if k.name == name or f"{k.name}{k.suffix.replace('.', '-')}" == name:
                    out.write_bytes(k.data)
                    print(f"{out}: {k.note}")
                    return 0
        print(f"no case {name!r}", file=sys.stderr)
        return 2
    if argv[:1] == ["flip"]:
        src, offset, bit, out = argv[1], int(argv[2]), int(argv[3]), Path(argv[4])
        out.write_bytes(flip(Path(src).read_bytes(), offset, bit))
        return 0
    if argv[:1] == ["u64"]:
        src, offset, value, out = argv[1], int(argv[2]), int(argv[3]), Path(argv[4])
        out.write_bytes(put_u64(Path(src).read_bytes(), offset, value))
        return 0
    print(_main.__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(_main(sys.argv[1:]))
