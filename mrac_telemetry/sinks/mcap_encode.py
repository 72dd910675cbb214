"""Sample records written as whole MCAP Message records in one compiled pass: :class:`MessageEncoder`.

The chunk buffer is a plain array of equal-size Message records (see :mod:`.mcap_format`).
Its constant bytes (opcode, length, channel id, protobuf tags, packed lengths, widened
zeros) are the same in every row and at the same places for every chunk, so they are
written once, when the buffer is made (:meth:`MessageEncoder.blank`); a block of samples
then only moves each record's value bytes, its sequence and its two times into its row
and notes the row's (log time, offset) for the chunk's MessageIndex. The bytes are those
of :meth:`~.protobuf.WireLayout.encode_into` behind the record header: the same file.

Bytes move as whole 8-, 4- and 1-byte words (unaligned loads and stores, as the decoder
in :mod:`.mcap_decode` reads them), without the GIL: the chunks before this one compress
on worker threads meanwhile.
"""

from __future__ import annotations

import attrs
import numpy as np

from ..errors import WireFormatError
from ..kernel._jit import jit
from .mcap_decode import _store4, _store8, move_pieces
from .protobuf import WireLayout

_SEQUENCE, _LOG_TIME, _PUBLISH_TIME = 11, 15, 23  # offsets in the Message record (after opcode, length, channel)


@jit
def _encode_messages(src, itemsize, out, row0, size, log_time, sequence, p8, p4, p1, varints, index):
    """Rows row0.. of ``out`` (flat bytes of Message records) from the records in ``src`` (their flat bytes).

    Returns the first record whose enum field is not one varint byte (0..127), or -1.
    """
    for i in range(log_time.shape[0]):
        a = i * itemsize
        for j in range(varints.shape[0]):  # value in 0..127: low byte < 0x80, the other bytes zero
            at = a + varints[j, 0]
            if src[at] > 127:
                return i
            for b in range(1, varints[j, 1]):
                if src[at + b] != 0:
                    return i
        q = (row0 + i) * size
        t = log_time[i]
        _store4(out, q + _SEQUENCE, sequence[i])
        _store8(out, q + _LOG_TIME, t)
        _store8(out, q + _PUBLISH_TIME, t)
        move_pieces(out, q, src, a, p8, p4, p1, 1)
        index[row0 + i, 0] = t
        index[row0 + i, 1] = q
    return -1


@attrs.frozen(eq=False)
class MessageEncoder:
    """The compiled encoder of one fixed-layout channel's Message records (``record``: mcap_format.message_layout)."""

    record: WireLayout

    def blank(self, capacity: int) -> np.ndarray:
        """A chunk buffer of ``capacity`` rows, each holding the record's constant bytes."""
        rows = np.empty((capacity, self.record.size), np.uint8)
        rows[:] = self.record.template
        return rows

    def encode(
        self, records: np.ndarray, rows: np.ndarray, row0: int, log_time: np.ndarray, sequence: np.ndarray, index
    ) -> None:
        """Fill rows[row0 : row0 + len(records)] (of :meth:`blank`) and the same rows of ``index`` ((log time,
        offset) as uint64). WireFormatError when an enum field is outside 0..127 (not this layout)."""
        records = np.ascontiguousarray(records)
        if records.dtype != self.record.dtype:
            raise WireFormatError(f"records of dtype {records.dtype}, the layout encodes {self.record.dtype}")
        src = records.view(np.uint8).reshape(-1)
        p8, p4, p1 = self.record._pieces
        bad = _encode_messages(
            src,
            records.dtype.itemsize,
            rows.reshape(-1),
            row0,
            self.record.size,
            np.ascontiguousarray(log_time, np.uint64),
            np.ascontiguousarray(sequence, np.uint32),
            p8,
            p4,
            p1,
            self.record.varints,
            index,
        )
        if bad >= 0:
            raise WireFormatError(self.record._unfit(records[bad]))
