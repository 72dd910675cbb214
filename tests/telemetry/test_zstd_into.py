"""The libzstd fast path of the reader: clean chunks give chunk_payload's bytes, anything else goes the ordinary way."""

from __future__ import annotations

import numpy as np
import pytest
import zstandard

from mrac_telemetry.sinks import zstd_into
from mrac_telemetry.sinks.mcap_format import ChunkHead, chunk_payload
from mrac_telemetry.sinks.mcap_reader import _Reader, read_mcap
from mrac_telemetry.sinks.zstd_into import decompressed_into_scratch

_RAW = np.random.default_rng(3).integers(0, 16, 50_000, dtype=np.uint8).tobytes()
_FRAME = zstandard.ZstdCompressor(level=-1, write_checksum=True).compress(_RAW)
_SKIPPABLE = b"\x50\x2a\x4d\x18" + (4).to_bytes(4, "little") + b"skip"


def _head(data: bytes, compression: str = "zstd", size: int = len(_RAW)) -> ChunkHead:
    return ChunkHead(0, len(data), 0, 0, size, 0, compression, 0, len(data))


def _flipped(data: bytes, offset: int) -> bytes:
    out = bytearray(data)
    out[offset] ^= 0x01
    return bytes(out)


@pytest.fixture
def library():
    if zstd_into._library() is None:
        pytest.skip("no system libzstd: the reader takes the ordinary way only")


def test_every_chunk_of_a_log_decompresses_to_chunk_payloads_bytes(seed_recording, library):
    """The project's chunks all take the fast path, and it gives the very bytes of chunk_payload."""
    buf = seed_recording.mcap.read_bytes()
    reader = _Reader(seed_recording.mcap, buf)
    reader.scan()
    dctx = zstandard.ZstdDecompressor()
    for head in reader.chunks:
        fast = decompressed_into_scratch(buf, head)
        assert fast is not None and fast.tobytes() == chunk_payload(buf, head, dctx, check_crc=False)


@pytest.mark.parametrize("after", [zstandard.ZstdCompressor().compress(b""), _SKIPPABLE], ids=["empty", "skippable"])
def test_frames_without_content_after_the_first_give_the_first_frames_bytes(after, library):
    """An empty or skippable frame after the chunk's frame: both ways read the first frame's bytes."""
    data = _FRAME + after
    fast = decompressed_into_scratch(data, _head(data))
    assert fast is not None and fast.tobytes() == _RAW == chunk_payload(
        data, _head(data), zstandard.ZstdDecompressor(), check_crc=False
    )


NOT_TAKEN = {
    "a byte of the frame changed (checksum)": (_flipped(_FRAME, len(_FRAME) // 2), "zstd", len(_RAW)),
    "bytes after the frame": (_FRAME + b"garbage", "zstd", len(_RAW)),
    "a second frame with content": (_FRAME + _FRAME, "zstd", len(_RAW)),
    "a frame without its checksum": (zstandard.ZstdCompressor(level=-1).compress(_RAW), "zstd", len(_RAW)),
    "a frame that states no content size": (
        zstandard.ZstdCompressor(level=-1, write_checksum=True, write_content_size=False).compress(_RAW),
        "zstd",
        len(_RAW),
    ),
    "a header size the frame does not state": (_FRAME, "zstd", len(_RAW) + 1),
    "the frame cut short": (_FRAME[:-3], "zstd", len(_RAW)),
    "another compression": (_RAW, "", len(_RAW)),
    # its size field's low byte has the bit a frame's checksum flag would be: chunk_payload refuses the chunk
    "a skippable frame first": (b"\x50\x2a\x4d\x18" + (12).to_bytes(4, "little") + bytes(12), "zstd", 0),
}


@pytest.mark.parametrize("data, compression, size", NOT_TAKEN.values(), ids=NOT_TAKEN.keys())
def test_a_chunk_that_does_not_prove_itself_is_left_to_chunk_payload(data, compression, size, library):
    """The fast path declines (None) whatever it cannot vouch for; chunk_payload then judges the chunk."""
    assert decompressed_into_scratch(data, _head(data, compression, size)) is None


def test_a_log_reads_the_same_without_libzstd(seed_recording, monkeypatch):
    """With the system library absent the reader takes the ordinary way and reads the same log."""
    fast = read_mcap(seed_recording.mcap)
    monkeypatch.setattr(zstd_into, "_lib", None)
    monkeypatch.setattr(zstd_into, "_THREAD", type(zstd_into._THREAD)())
    slow = read_mcap(seed_recording.mcap)
    assert slow.samples.tobytes() == fast.samples.tobytes() == seed_recording.reference.samples.tobytes()
    assert slow.damage == fast.damage is None


def test_a_proven_chunk_gives_the_same_bytes(seed_recording, library):
    """A chunk whose bytes the data crc proved decompresses, checksum not computed, to the very same bytes."""
    buf = seed_recording.mcap.read_bytes()
    reader = _Reader(seed_recording.mcap, buf)
    reader.scan()
    for head in reader.chunks:
        checked = decompressed_into_scratch(buf, head).tobytes()
        assert decompressed_into_scratch(buf, head, proven=True).tobytes() == checked


def test_a_proven_frame_does_not_compute_its_checksum(library):
    """The frame's checksum bytes changed: refused when checked, read when the caller proved the bytes."""
    data = _flipped(_FRAME, len(_FRAME) - 1)
    assert decompressed_into_scratch(data, _head(data)) is None
    proven = decompressed_into_scratch(data, _head(data), proven=True)
    assert proven is not None and proven.tobytes() == _RAW


def test_a_changed_frame_checksum_loses_its_chunk_as_before(seed_recording, tmp_path):
    """The data crc fails, so no chunk counts as proven: the chunk whose checksum changed is judged and lost."""
    buf = bytearray(seed_recording.mcap.read_bytes())
    reader = _Reader(seed_recording.mcap, bytes(buf))
    reader.scan()
    head = max(reader.chunks, key=lambda h: h.uncompressed_size)
    buf[head.data_offset + head.data_length - 1] ^= 0x01  # the last byte of the frame: its content checksum
    damaged = tmp_path / "run.mcap"
    damaged.write_bytes(bytes(buf))
    log = read_mcap(damaged)
    assert log.damage is not None and log.damage.chunks_lost == 1
    assert f"the chunk at offset {head.offset} is damaged (zstd:" in log.damage.statement
