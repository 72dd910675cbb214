"""Reads an mrac-telemetry MCAP log into numpy, crash-tolerant: :func:`read_mcap`.

:func:`read_mcap` walks the data section record by record, so a file without summary or
footer (a crashed writer) reads like a complete one up to its last intact chunk, and the
returned :class:`~mrac_telemetry.telemetry.decoded_log.DecodedLog` says what was lost. The
channels and metadata it reads are the ones :mod:`.mcap_sink` writes.
"""

from __future__ import annotations

import json
import mmap
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.opcode import Opcode

from ..config import Config
from ..errors import ConfigError, LogFormatError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE, sample_dtype
from ..telemetry.decoded_log import Damage, DecodedLog
from ..telemetry.sink import LOG_FORMAT, interruption_statement
from . import protobuf as pb
from .mcap_format import (
    MAGIC,
    MESSAGE_HEADER,
    ChunkError,
    ChunkHead,
    chunk_head,
    chunk_payload,
    iter_records,
    message_layout,
    opcode_name,
    parse,
    read_footer,
    split_message,
)
from .mcap_sink import EVENT_TOPIC, LOG_TOPIC, SAMPLE_TOPIC, WINDOW_TOPIC


class _Reader:
    """One pass over an MCAP file: data section records, chunks, then the run."""

    def __init__(self, path: Path, buf):
        self.path = path
        self.buf = buf
        self.size = len(buf)
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.chunks: list[ChunkHead] = []
        self.library = ""
        self.problems: list[str] = []
        self.bytes_lost = 0
        self.chunks_lost = 0
        self.first_bad: int | None = None
        self.complete = False  # the data section ended with DataEnd
        self.stats = None
        self._out: np.ndarray | None = None  # samples, decoded in place
        self._n = 0
        self.events: dict[int, np.ndarray] = {}
        self.windows: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}

    def fail(self, message: str, offset: int | None = None):
        raise LogFormatError(message, path=str(self.path), offset=offset)

    def _lost(self, offset: int, sentence: str) -> None:
        self.problems.append(sentence)
        if self.first_bad is None or offset < self.first_bad:
            self.first_bad = offset

    # ---------------------------------------------------------------- data section

    def scan(self) -> None:
        if self.size < len(MAGIC) or bytes(self.buf[: len(MAGIC)]) != MAGIC:
            self.fail("not an MCAP file (the first 8 bytes are not the MCAP magic)", 0)
        end = len(MAGIC)
        for op, offset, length in iter_records(self.buf, len(MAGIC)):
            end = offset + 9 + length
            if op == Opcode.CHUNK:
                self.chunks.append(chunk_head(self.buf, offset))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.HEADER):
                self._register(op, self.buf[offset + 9 : end], offset)
            elif op == Opcode.DATA_END:
                self.complete = True
                break
            elif op == Opcode.FOOTER:
                break
        footer = read_footer(self.buf)
        if footer is not None and footer.summary_start:
            self._read_summary(footer, end)
        if not self.complete:
            if footer is None:
                self._truncated(end)
            else:
                self._interrupted(end, footer)

    def _register(self, op: int, body, offset: int) -> None:
        try:
            record = parse(op, body)
        except Exception as exc:  # a record whose body does not parse: the file is damaged here
            self.fail(f"malformed {opcode_name(op)} record: {exc}", offset)
        if op == Opcode.SCHEMA:
            self.schemas[record.id] = record
        elif op == Opcode.CHANNEL:
            self.channels[record.id] = record
        elif op == Opcode.METADATA:
            self.metadata[record.name] = dict(record.metadata)
        else:
            self.library = record.library

    def _truncated(self, end: int) -> None:
        rest = self.size - end
        if rest <= 0:
            where = f"the file ends at offset {end} after a complete record, without summary or footer: the writer did not finish"
        elif rest < 9:
            where = f"the file ends inside a record header at offset {end}: the writer did not finish (no summary or footer); the last {rest} bytes were not read"
        else:
            op, length = self.buf[end], int.from_bytes(self.buf[end + 1 : end + 9], "little")
            where = (
                f"the file ends inside a {opcode_name(op)} record at offset {end} (it needs {9 + length} bytes, {rest} are present): "
                f"the writer did not finish (no summary or footer); the {rest} bytes of that record were not read"
            )
            if op == Opcode.CHUNK:
                self.chunks_lost += 1
        self.bytes_lost += max(rest, 0)
        self._lost(end, where)

    def _interrupted(self, end: int, footer) -> None:
        """A complete file whose data section breaks off: the summary located what follows."""
        resumed = min([c.offset for c in self.chunks if c.offset > end] + [footer.summary_start])
        self.bytes_lost += resumed - end
        self._lost(
            end,
            f"the record at offset {end} is damaged (its length runs past the data section): "
            f"{resumed - end} bytes up to offset {resumed} were not read; later chunks were found through the summary",
        )

    def _read_summary(self, footer, data_end: int) -> None:
        """Statistics; and when the data section broke off, the chunks and metadata after the break."""
        for op, offset, length in iter_records(self.buf, footer.summary_start, self.size - 8 - 29):
            body = self.buf[offset + 9 : offset + 9 + length]
            if op == Opcode.STATISTICS:
                self.stats = parse(op, body)
            elif self.complete:
                continue
            elif op == Opcode.CHUNK_INDEX:
                index = parse(op, body)
                if index.chunk_start_offset > data_end:
                    self.chunks.append(chunk_head(self.buf, index.chunk_start_offset))
            elif op == Opcode.METADATA_INDEX:
                index = parse(op, body)
                if index.offset > data_end:
                    self._register(Opcode.METADATA, self.buf[index.offset + 9 : index.offset + index.length], index.offset)

    # ---------------------------------------------------------------- chunks

    def read_chunks(self) -> None:
        """Decode every chunk in file order; two workers decompress and decode ahead.

        zstd and the compiled decoder release the GIL, so the workers run in parallel; the
        main thread only copies decoded blocks into place and walks the event chunks.
        """
        self._reserve(self._estimate())
        layout = self._sample_message_layout()
        local = threading.local()

        def inflate(head: ChunkHead):
            if not hasattr(local, "dctx"):  # a decompressor is not shared between threads
                local.dctx = zstandard.ZstdDecompressor()
            try:
                raw = chunk_payload(self.buf, head, local.dctx, check_crc=False)
            except ChunkError as exc:
                return exc, None
            return raw, _decode_fixed(raw, layout)

        with ThreadPoolExecutor(max_workers=2) as pool:
            pending: deque = deque()
            for head in self.chunks:
                pending.append((head, pool.submit(inflate, head)))
                if len(pending) > 4:
                    self._take_chunk(*pending.popleft())
            while pending:
                self._take_chunk(*pending.popleft())

    def _take_chunk(self, head: ChunkHead, future) -> None:
        raw, records = future.result()
        if isinstance(raw, ChunkError):
            self.chunks_lost += 1
            self.bytes_lost += head.length
            self._lost(head.offset, f"the chunk at offset {head.offset} is damaged ({raw}): its messages from log time {head.start_time} to {head.end_time} ns are lost")
        elif records is not None:
            self._append(records)
        else:
            self._walk(raw, head)

    def _sample_message_layout(self):
        """The wire layout of a whole sample Message record, or None when there is no sample channel."""
        channel = self._sample_channel()
        return None if channel is None else message_layout(pb.sample_layout(self._p(channel)), channel.id)

    def _estimate(self) -> int:
        """An upper bound of the sample count: every chunk byte as sample messages."""
        channel = self._sample_channel()
        if channel is None:
            return 0
        size = pb.sample_layout(self._p(channel)).size + MESSAGE_HEADER
        return sum(head.uncompressed_size for head in self.chunks) // size

    def _reserve(self, extra: int) -> None:
        channel = self._sample_channel()
        if channel is None:
            return
        dtype = sample_dtype(self._p(channel))
        if self._out is None:
            self._out = np.zeros(max(extra, 0), dtype)
        elif self._n + extra > len(self._out):  # only for files written by other writers
            grown = np.zeros(max(2 * len(self._out), self._n + extra), dtype)
            grown[: self._n] = self._out[: self._n]
            self._out = grown

    def _append(self, records: np.ndarray) -> None:
        self._reserve(len(records))
        self._out[self._n : self._n + len(records)] = records
        self._n += len(records)

    def _sample_channel(self):
        for channel in self.channels.values():
            if channel.topic == SAMPLE_TOPIC:
                return channel
        return None

    def _p(self, channel) -> int:
        try:
            return int(channel.metadata.get("p") or json.loads(self.metadata["mrac.run"]["p"]))
        except (KeyError, ValueError):
            self.fail(f"channel {channel.topic} does not say its parameter dimension p")

    def _walk(self, raw: bytes, head: ChunkHead) -> None:
        channel = self._sample_channel()
        batch: list[memoryview] = []
        end = 0
        for op, offset, length in iter_records(raw):
            end = offset + 9 + length
            if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._register(op, raw[offset + 9 : end], head.offset)
                channel = self._sample_channel()
                continue
            if op != Opcode.MESSAGE:
                continue
            cid, _seq, _log_time, payload = split_message(raw, offset, length)
            topic = self.channels[cid].topic if cid in self.channels else None
            if channel is not None and cid == channel.id:
                batch.append(payload)
            elif topic == EVENT_TOPIC:
                self._event(payload, head)
            elif topic == WINDOW_TOPIC:
                self._window(payload, head)
        if end != len(raw):
            self._lost(head.offset, f"the chunk at offset {head.offset} ends inside a record: its last {len(raw) - end} bytes are lost")
        if batch:
            self._samples_from_payloads(batch, self._p(channel), head)

    def _samples_from_payloads(self, payloads: list[memoryview], p: int, head: ChunkHead) -> None:
        layout = pb.sample_layout(p)
        fixed = [m for m in payloads if len(m) == layout.size]
        if len(fixed) == len(payloads):
            rows = np.frombuffer(b"".join(fixed), np.uint8).reshape(-1, layout.size)
            records, bad = layout.decode(rows)
            if bad < 0:
                self._append(records)
                return
        # some writer serialized mrac.Sample differently: decode message by message
        cls = pb.message_class(pb.SAMPLE_MESSAGE)
        out = np.zeros(len(payloads), sample_dtype(p))
        specs = pb.field_specs(out.dtype)
        for i, payload in enumerate(payloads):
            try:
                msg = cls.FromString(bytes(payload))
            except Exception as exc:
                self.fail(f"a {SAMPLE_TOPIC} message does not decode as {pb.SAMPLE_MESSAGE}: {exc}", head.offset)
            for spec in specs:
                value = getattr(msg, spec.name)
                out[spec.name][i] = np.array(value, np.float64) if spec.repeated else value
        self._append(out)

    def _event(self, payload, head: ChunkHead) -> None:
        try:
            msg = pb.message_class(pb.EVENT_MESSAGE).FromString(bytes(payload))
            record = pb.message_to_event(msg)
        except Exception as exc:
            self.fail(f"an {EVENT_TOPIC} message does not decode as {pb.EVENT_MESSAGE}: {exc}", head.offset)
        self.events[int(msg.index)] = record

    def _window(self, payload, head: ChunkHead) -> None:
        channel = self._sample_channel()
        try:
            fields, pre, post = pb.decode_window(bytes(payload), pb.sample_layout(self._p(channel)))
        except Exception as exc:
            self.fail(f"an {WINDOW_TOPIC} message does not decode as {pb.WINDOW_MESSAGE}: {exc}", head.offset)
        self.windows[int(fields["event_index"])] = (pre, post, bool(fields["partial"]))

    # ---------------------------------------------------------------- the run

    def run(self) -> DecodedLog:
        meta = self._run_metadata()
        config = self._config()
        p = config.adaptation.dimension
        samples = self._samples(p)
        if samples.dtype != sample_dtype(p):
            self.fail(f"samples have parameter dimension {samples.dtype['theta'].shape[0]}, the config has {p}")
        if len(samples) > 1 and not (np.diff(samples["step"]) > 0).all():
            samples = samples[np.argsort(samples["step"], kind="stable")]
        indices = sorted(self.events)
        events = np.concatenate([self.events[i] for i in indices]) if indices else np.zeros(0, EVENT_DTYPE)
        missing = [i for i in range(indices[-1] + 1) if i not in self.events] if indices else []
        if missing:
            self.problems.append(f"events {_ranges(missing)} are missing")
        windows = []
        absent = []
        for i in indices:
            if i in self.windows:
                windows.append(self.windows[i])
            else:
                absent.append(i)
                windows.append((np.zeros(0, samples.dtype), np.zeros(0, samples.dtype), True))
        if absent:
            self.problems.append(f"the windows of events {_ranges(absent)} were not written (they are returned empty and partial)")
        gaps = [(int(ev["step"]), int(ev["count"])) for ev in events if ev["kind"] == EV_TELEMETRY_GAP]
        summary = {k: json.loads(v) for k, v in self.metadata.get("mrac.summary", {}).items()}
        meta["summary"] = summary
        meta["library"] = self.library
        meta["file"] = str(self.path)
        damage = self._damage(samples, gaps, meta, summary)
        return DecodedLog(
            source=str(self.path),
            samples=samples,
            events=events,
            config=config,
            scenario=self._scenario(),
            metadata=meta,
            windows=windows,
            gaps=gaps,
            damage=damage,
        )

    def _samples(self, p: int) -> np.ndarray:
        if self._out is None:
            return np.zeros(0, sample_dtype(p))
        if len(self._out) - self._n > self._n // 8:  # the estimate counted event chunks too
            return self._out[: self._n].copy()
        return self._out[: self._n]

    def _run_metadata(self) -> dict[str, Any]:
        raw = self.metadata.get("mrac.run")
        if raw is None:
            hint = " (the file holds no complete record after its header)" if not self.chunks else ""
            self.fail(f"no mrac.run metadata record: not a log written by mrac-telemetry{hint}")
        try:
            meta = {k: json.loads(v) for k, v in raw.items()}
        except ValueError as exc:
            self.fail(f"metadata mrac.run holds a value that is not JSON: {exc}")
        if meta.get("format") != LOG_FORMAT:
            self.fail(f"metadata mrac.run format is {meta.get('format')!r}, expected {LOG_FORMAT!r}")
        return meta

    def _config(self) -> Config:
        raw = self.metadata.get("mrac.config")
        if raw is None or "toml" not in raw:
            self.fail("no mrac.config metadata record with the run's config TOML")
        try:
            config = Config.from_toml(raw["toml"], source=f"{self.path}: metadata mrac.config")
        except ConfigError as exc:
            raise LogFormatError(f"metadata mrac.config: the recorded config is invalid: {exc}", path=str(self.path)) from None
        if config.hash != raw.get("sha256"):
            self.fail(f"metadata mrac.config: the TOML hashes to {config.hash}, the recorded sha256 is {raw.get('sha256')}")
        return config

    def _scenario(self) -> dict[str, Any]:
        raw = self.metadata.get("mrac.scenario", {}).get("json")
        try:
            return json.loads(raw) if raw else {}
        except ValueError as exc:
            self.fail(f"metadata mrac.scenario is not JSON: {exc}")

    def _damage(self, samples: np.ndarray, gaps, meta, summary) -> Damage | None:
        if self.stats is not None and self.complete and not self.problems:
            expected = self.stats.message_count
            got = len(samples) + len(self.events) + len(self.windows)
            log_channel = [c.id for c in self.channels.values() if c.topic == LOG_TOPIC]
            got += sum(self.stats.channel_message_counts.get(c, 0) for c in log_channel)
            if got != expected:
                self.problems.append(f"the summary counts {expected} messages, {got} were read")
        if isinstance(summary.get("interrupted"), dict):  # closed cleanly, but short of its planned steps
            self.problems.append(interruption_statement(summary["interrupted"]))
        if not self.problems:
            return None
        written = summary.get("samples_written")
        planned = meta.get("steps")
        dropped = sum(count for _, count in gaps)
        if written is not None:
            samples_lost = max(0, int(written) - len(samples))
        elif planned is not None:
            samples_lost = max(0, int(planned) - len(samples) - dropped)
        else:
            samples_lost = None
        held = f"{len(samples)} samples" + (f" (steps {int(samples['step'][0])}-{int(samples['step'][-1])})" if len(samples) else "")
        tail = f"; the log holds {held} and {len(self.events)} events"
        if written is not None:
            tail += f"; {samples_lost} of the {written} samples written are not in the file"
        elif planned is not None:
            tail += f"; of the {planned} planned steps, {dropped} were dropped and counted in gap records and {samples_lost} are not in the file"
        statement = "; ".join(self.problems) + tail
        return Damage(
            statement=statement,
            bytes_lost=self.bytes_lost,
            chunks_lost=self.chunks_lost,
            samples_lost=samples_lost,
            first_bad_offset=self.first_bad,
        )


def _decode_fixed(raw: bytes, layout) -> np.ndarray | None:
    """The samples of a chunk that is one array of sample messages, else None."""
    if layout is None or len(raw) < layout.size or len(raw) % layout.size:
        return None
    rows = np.frombuffer(raw, np.uint8).reshape(-1, layout.size)
    records, bad = layout.decode(rows)
    return records if bad < 0 else None


def _ranges(values: list[int]) -> str:
    spans = []
    start = prev = values[0]
    for v in values[1:]:
        if v != prev + 1:
            spans.append((start, prev))
            start = v
        prev = v
    spans.append((start, prev))
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def read_mcap(path: str | Path) -> DecodedLog:
    """Read an mrac-telemetry MCAP log into numpy; a truncated or damaged file yields what is intact.

    Raises LogFormatError (naming file and offset) when the file is not such a log at all.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise LogFormatError(f"cannot open: {exc.strerror}", path=str(path)) from None
    with f:
        size = path.stat().st_size
        if size == 0:
            raise LogFormatError("the file is empty", path=str(path))
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            reader = _Reader(path, buf)
            reader.scan()
            reader.read_chunks()
            return reader.run()
        finally:
            buf.close()
