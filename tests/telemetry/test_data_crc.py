"""The data section's crc from parts taken by the decode workers: the crc of the same bytes, damage still found."""

from __future__ import annotations

import shutil
import zlib

import numpy as np
import pytest
from mcap.opcode import Opcode
from support import ROOT

from mrac_telemetry.sinks import zstd_into
from mrac_telemetry.sinks.data_crc import DataCrcParts
from mrac_telemetry.sinks.mcap_format import iter_records
from mrac_telemetry.sinks.mcap_reader import _Reader
from mrac_telemetry.sinks.mcap_views import wire_views
from mrac_telemetry.sinks.zstd_into import decompressed_into
from replay.engine import verify
from replay.loader import load
from replay.streaming import verify_mcap_streaming

LOG = ROOT / "sample_logs" / "bias" / "run.mcap"


@pytest.mark.parametrize("taken", [(), (1,), (0, 2), (1, 2, 3), (0, 1, 2, 3)], ids=str)
def test_the_parts_combine_to_the_crc_of_the_whole(taken):
    """Whichever parts were taken before the result is asked, it is the crc32 of every byte before the end."""
    data = np.random.default_rng(3).integers(0, 256, 10_000, dtype=np.uint8).tobytes()
    starts = [17, 4096, 7001]
    parts = DataCrcParts(data, 9_000, 0, 0, starts)
    bounds = [0, *starts]
    for i in taken:
        parts.take(memoryview(data), bounds[i])  # part 0 begins at no chunk: not taken (computed at the end)
    assert parts.result() == zlib.crc32(data[:9_000])


@pytest.mark.parametrize("starts", [[0, 10], [10, 10], [30, 20], [10, 100]], ids=str)
def test_parts_that_do_not_cut_the_section_in_order_are_refused(starts):
    """Starts must rise strictly between the section's first byte and its end."""
    with pytest.raises(ValueError):
        DataCrcParts(b"x" * 200, 100, 0, 0, starts)


def test_a_byte_no_decode_reads_is_still_found_damaged(tmp_path):
    """A changed byte in a MessageIndex record (only the data crc covers it) makes the streamed verify the
    whole-log verify's, as before."""
    data = bytearray(LOG.read_bytes())
    index = next(offset for op, offset, length in iter_records(data, 8) if op == Opcode.MESSAGE_INDEX)
    data[index + 9 + 8] ^= 0x01  # inside its records array, after the channel id and the array's length
    path = tmp_path / "run.mcap"
    shutil.copyfile(LOG, path)
    path.write_bytes(bytes(data))
    whole = verify(load(path)).to_dict()
    assert "data_section_crc" in str(whole) and whole["status"] != "reproduced"
    assert verify_mcap_streaming(path).to_dict() == whole


def _changed_viewed_chunk(data: bytearray) -> bytes:
    """``data`` with one bit of a sample chunk's compressed bytes flipped where zstd, not asked for the frame's
    checksum, still gives a chunk of the same size that the fixed-stride view takes, with other bytes."""
    reader = _Reader(LOG, bytes(data))
    reader.scan()
    views = wire_views(reader._sample_decoder())
    for head in reader.chunks:
        written = decompressed_into(bytes(data), head, np.empty(head.uncompressed_size, np.uint8))
        if written is None or views.view(written) is None:
            continue
        for offset in range(head.data_offset + head.data_length - 5, head.data_offset + head.data_length // 2, -7):
            data[offset] ^= 0x10
            raw = decompressed_into(bytes(data), head, np.empty(head.uncompressed_size, np.uint8), proven=True)
            if raw is not None and views.view(raw) is not None and raw.tobytes() != written.tobytes():
                return bytes(data)
            data[offset] ^= 0x10
    raise AssertionError("no flipped bit gave a viewed chunk with other bytes")


def test_a_viewed_chunk_whose_bytes_changed_is_still_found_damaged(tmp_path):
    """A sample chunk viewed without its frame's checksum (the data crc proves it at the end of the pass) with a
    changed compressed byte: the streamed verify is the whole-log verify's, which says the log is damaged."""
    if zstd_into._library() is None:
        pytest.skip("no system libzstd: every chunk goes the ordinary way")
    path = tmp_path / "run.mcap"
    path.write_bytes(_changed_viewed_chunk(bytearray(LOG.read_bytes())))
    whole = verify(load(path)).to_dict()
    assert whole["status"] != "reproduced" and "data_section_crc" in str(whole)
    assert verify_mcap_streaming(path).to_dict() == whole
