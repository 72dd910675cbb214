"""Chunks Rerun's Rust reader would abort the process on never reach it: they are stated as lost.

The fixtures are real recordings of the current writer with one ArrowMsg rewritten so that
its Arrow data stay valid to pyarrow while arrow-rs panics on them. Every read runs in a
child process, because the failure being guarded against is an abort, not an exception.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pytest

from mrac_telemetry.sinks.arrow_ipc_check import Flatbuffer
from mrac_telemetry.sinks.rrd_screen import screen_messages
from mrac_telemetry.sinks.rrd_stream import _encode, protobuf_fields

_UNION_IDS = struct.pack("<5i", 4, 0, 1, 2, 3)  # a flatbuffer [int] vector: the blueprint's time-range unions
_DUPLICATE_IDS = struct.pack("<5i", 4, 0, 1, 0, 3)  # the data use only id 3, so they stay valid


def _messages(buf: bytes):
    pos = 12
    while pos + 16 <= len(buf):
        kind, length = struct.unpack_from("<QQ", buf, pos)
        yield pos, kind, buf[pos + 16 : pos + 16 + length]
        pos += 16 + length


def _with_chunk_patched(buf: bytes, old: bytes, new: bytes) -> tuple[bytes, int]:
    """``buf`` with ``old`` replaced by ``new`` in the Arrow IPC bytes of the first ArrowMsg holding ``old``."""
    for pos, kind, payload in _messages(buf):
        if kind != 2:
            continue
        fields = protobuf_fields(payload)
        values = {number: value for number, _, value in fields}
        raw = pa.decompress(values[5], decompressed_size=values[3], codec="lz4_raw").to_pybytes()
        if old not in raw:
            continue
        patched = raw.replace(old, new, 1)
        compressed = pa.compress(patched, codec="lz4_raw", asbytes=True)
        body = _encode([(n, w, compressed if n == 5 else v) for n, w, v in fields])
        message = struct.pack("<QQ", kind, len(body)) + body
        return buf[:pos] + message + buf[pos + 16 + len(payload) :], pos
    raise AssertionError(f"the recording has no chunk holding {old!r}")


def _child(code: str, path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, CI="1", RUST_BACKTRACE="0")
    return subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=env, timeout=120)


_RERUN_READS = "import sys; from rerun.chunk import RrdReader; list(RrdReader(sys.argv[1]).stream().to_chunks())"
_OUR_READ = (
    "import sys; from mrac_telemetry.sinks.rerun_reader import read_rrd; "
    "log = read_rrd(sys.argv[1]); print(len(log.samples)); print(log.damage.statement if log.damage else 'intact')"
)


def _buffer_past_body(raw: bytes) -> bytes:
    """The IPC stream ``raw`` with its record batch's first buffer (a validity bitmap pyarrow skips: no nulls)
    moved 16 MiB past the batch's body."""
    schema_length = struct.unpack_from("<i", raw, 4)[0]
    metadata = 8 + schema_length + 8  # the record batch's flatbuffer, after its continuation marker and length
    fb = Flatbuffer(raw[metadata:])
    buffers = fb.target(fb.target(fb.root(), 2), 2)
    b = bytearray(raw)
    struct.pack_into("<q", b, metadata + buffers + 4, 1 << 24)
    return bytes(b)


def _with_chunk_rewritten(buf: bytes, rewrite) -> tuple[bytes, int]:
    """``buf`` with the Arrow IPC bytes of its first ArrowMsg passed through ``rewrite``."""
    pos, kind, payload = next(m for m in _messages(buf) if m[1] == 2)
    fields = protobuf_fields(payload)
    values = {number: value for number, _, value in fields}
    raw = pa.decompress(values[5], decompressed_size=values[3], codec="lz4_raw").to_pybytes()
    compressed = pa.compress(rewrite(raw), codec="lz4_raw", asbytes=True)
    body = _encode([(n, w, compressed if n == 5 else v) for n, w, v in fields])
    return buf[:pos] + struct.pack("<QQ", kind, len(body)) + body + buf[pos + 16 + len(payload) :], pos


ABORTING = {  # what arrow-rs 58 panics on while pyarrow reads it: (make the file, the reason stated)
    "duplicate-union-ids": (
        lambda buf: _with_chunk_patched(buf, _UNION_IDS, _DUPLICATE_IDS),
        "a union of 4 children with type ids [0, 1, 0, 3]",
    ),
    "buffer-past-body": (lambda buf: _with_chunk_rewritten(buf, _buffer_past_body), "of a record batch spans"),
}


@pytest.fixture(scope="module", params=sorted(ABORTING))
def aborting(request, current_rrd, tmp_path_factory) -> tuple[Path, int, str]:
    make, reason = ABORTING[request.param]
    buf, at = make(current_rrd.read_bytes())
    path = tmp_path_factory.mktemp("screen") / f"{request.param}.rrd"
    path.write_bytes(buf)
    return path, at, reason


def test_rerun_alone_aborts_on_the_fixture(aborting):
    """The fixture is a real abort: Rerun's own reader kills the process on it (so the screen is what protects)."""
    path, _, _ = aborting
    proc = _child(_RERUN_READS, path)
    assert proc.returncode < 0, f"rerun read it (rc {proc.returncode}); the fixture no longer exercises the screen"


def test_the_aborting_chunk_is_stated_not_fatal(aborting, pristine):
    """read_rrd leaves the chunk out, names its offset and reason, and returns every sample."""
    path, at, reason = aborting
    proc = _child(_OUR_READ, path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    count, statement = proc.stdout.splitlines()[:2]
    assert int(count) == len(pristine["seed"][2].samples)
    assert f"the data message at offset {at} " in statement
    assert reason in statement


def test_an_intact_recording_passes_the_screen_whole(current_rrd):
    """Every message of an intact recording is kept, in order, end to end."""
    buf = current_rrd.read_bytes()
    screen = screen_messages(buf, len(buf))
    assert not screen.rejected
    assert screen.kept[0][0] == 12 and screen.kept[-1][1] == len(buf)
    assert all(a[1] == b[0] for a, b in zip(screen.kept, screen.kept[1:]))


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda p: p[:-3], "protobuf field"),  # the payload's last field cut
        (lambda p: p + b"\x0b", "protobuf wire type 3"),  # a group: no Rerun message has one
    ],
    ids=["field-past-end", "wire-type-3"],
)
def test_broken_protobuf_framing_is_rejected(current_rrd, damage, reason):
    """An ArrowMsg whose protobuf framing is broken is rejected with the reason, not handed on."""
    buf = current_rrd.read_bytes()
    pos, kind, payload = next(m for m in _messages(buf) if m[1] == 2)
    body = damage(payload)
    bad = buf[:pos] + struct.pack("<QQ", kind, len(body)) + body + buf[pos + 16 + len(payload) :]
    screen = screen_messages(bad, len(bad))
    assert len(screen.rejected) == 1 and reason in screen.rejected[0], screen.rejected
    assert screen.rejected_spans[0][0] == pos


def test_a_column_name_that_is_not_utf8_is_rejected(current_rrd):
    """A column name with a byte that is not UTF-8 (a flatbuffer string must be) is rejected, not a traceback."""
    buf, at = _with_chunk_patched(current_rrd.read_bytes(), b"CursorRelative", b"Cursor\xaeelative")
    screen = screen_messages(buf, len(buf))
    assert [start for start, _ in screen.rejected_spans] == [at]
    assert "b'Cursor\\xaeelative' is not UTF-8" in screen.rejected[0], screen.rejected


def test_view_shows_a_copy_without_the_aborting_chunk(aborting, tmp_path, capsys):
    """`view` hands the viewer a copy without the chunk (which Rerun then reads), and warns what was left out."""
    from mrac_telemetry.telemetry.cli import recording_for

    path, at, reason = aborting
    shown = recording_for(path, tmp_path)
    assert shown.parent == tmp_path
    warning = capsys.readouterr().err
    assert f"{path}: the data message at offset {at} " in warning and reason in warning
    proc = _child(_RERUN_READS, shown)
    assert proc.returncode == 0, proc.stderr[-2000:]
