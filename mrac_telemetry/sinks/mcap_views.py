"""Sample chunks read where they lie: :class:`WireViews`.

The recorder's chunks hold sample Message records only, each as long as the next, one after the
other: a chunk's uncompressed bytes are then a fixed-stride array. Where every record of a chunk
is such a message (each constant word of it as :mod:`.mcap_decode` checks them: opcode, record
length, channel id, protobuf tags and lengths, widened zeros) and the steps run one by one, the
chunk's samples are handed out as a structured view of those bytes (each sample field at its wire
offset, one row per message, :attr:`WireViews.dtype`) instead of records the decoder copies them
into. One compiled pass (:func:`_fixed_stride`) checks every message of the chunk; a chunk it does
not take (events among the samples, another writer, a damaged byte, a step out of order) goes the
decoder's way, which says what is wrong and where.

A view's rows are compared with records of the sample layout by :func:`wire_row_differs`, over the
bytes a decoded record would hold (the value bytes where the decoder copies them from, zeros
where it writes zeros): the same bits as comparing the decoded record. A field whose wire form is
not its record form (an enum, one varint byte on the wire) is not in the view; :meth:`WireViews.decoded`
decodes a view when every field is wanted (saying how a replay differs).
"""

from __future__ import annotations

import threading

import numpy as np

from ..errors import SchemaError, TelemetryError
from ..kernel._jit import inline_jit, jit
from .mcap_decode import ChunkDecoder, _load4, _load8

_BY_DTYPE: dict[np.dtype, WireViews] = {}
_INT64_MAX = (1 << 63) - 1
_LOCK = threading.Lock()


class WireViews:
    """Fixed-stride views of the sample messages of one :class:`~.mcap_decode.ChunkDecoder`'s layout."""

    def __init__(self, decoder: ChunkDecoder):
        self.decoder = decoder
        self.size = decoder.record.size  # bytes of one whole Message record: the stride
        self.sample_dtype = decoder.record.dtype
        self._p8, self._p4, self._p1 = decoder.record._pieces
        self.dtype = self._view_dtype()
        self._step_at = int(self.dtype.fields["step"][1])
        self._constants = decoder.words[:5]  # the constant words, as _sample_message checks them
        self._pieces: dict[tuple[str, ...], tuple] = {}

    def _source(self) -> dict[int, tuple[int, int]]:
        """Record byte offset -> (wire offset, width) of each value piece the decoder copies."""
        return {
            int(o): (int(w), width)
            for width, pieces in ((8, self._p8), (4, self._p4), (1, self._p1))
            for o, w in pieces
        }

    def _view_dtype(self) -> np.dtype:
        """The sample fields whose record bytes are their wire bytes (element by element), at their wire offsets."""
        source = self._source()
        names, formats, offsets = [], [], []
        for name in self.sample_dtype.names:
            field, offset = self.sample_dtype.fields[name][:2]
            base = field.base
            count = int(np.prod(field.shape)) if field.shape else 1
            width = base.itemsize
            first = source.get(offset)
            if first is None or first[1] != width:
                continue
            if all(source.get(offset + k * width) == (first[0] + k * width, width) for k in range(count)):
                names.append(name)
                formats.append(field)
                offsets.append(first[0])
        if "step" not in names:
            raise SchemaError("the sample layout has no step field that reads in place")
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": self.size})

    def view(self, raw: np.ndarray) -> tuple[np.ndarray, tuple[int, int]] | None:
        """(the samples of an uncompressed chunk as rows of :attr:`dtype` over ``raw``, their first and last step)
        when the chunk is sample messages only, each whole and of this layout, the steps one by one; else None."""
        count, rest = divmod(len(raw), self.size)
        if rest or not count:
            return None
        if _fixed_stride(raw, self.size, count, self._constants, self._step_at) != count:
            return None
        # each step is the first plus its index (mod 2**64, as the compiled pass compares them): the span is known
        # without reading the rows again; made by the constructor, not .view(), whose check of a structured dtype
        # (numpy's _view_is_safe) is Python: ~1.5 us of the worker's GIL a chunk
        first = int.from_bytes(raw[self._step_at : self._step_at + 8], "little", signed=True)
        last = first + count - 1
        if last > _INT64_MAX:  # the steps wrapped past the largest int64
            return None
        return np.ndarray(count, self.dtype, raw), (first, last)

    def pieces(self, fields: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`wire_row_differs`'s plan for ``fields``: the (record, wire) offsets of their 8-, 4- and 1-byte value
        pieces, and the record offsets of their bytes the decoder writes as zeros."""
        plan = self._pieces.get(fields)
        if plan is not None:
            return plan
        wanted = np.zeros(self.sample_dtype.itemsize, bool)
        for name in fields:
            field, offset = self.sample_dtype.fields[name][:2]
            wanted[offset : offset + field.itemsize] = True
        covered = np.zeros_like(wanted)
        kept = []
        for width, pieces in ((8, self._p8), (4, self._p4), (1, self._p1)):
            rows = [(int(o), int(w)) for o, w in pieces if wanted[o : o + width].all()]
            for o, _ in rows:
                covered[o : o + width] = True
            kept.append(np.array(rows, np.int64).reshape(-1, 2))
        zeros = np.flatnonzero(wanted & ~covered).astype(np.int64)
        plan = self._pieces[fields] = (*kept, zeros)
        return plan

    def compared(self, rows: np.ndarray, records: np.ndarray, fields: tuple[str, ...]) -> tuple:
        """The comparison :func:`replay.block_compare.row_differs` makes between ``rows`` (a view) and ``records``
        (contiguous, of the sample layout) over ``fields``."""
        return rows.view(np.uint8), self.size, records.view(np.uint8), records.dtype.itemsize, self.pieces(fields)

    def decoded(self, rows: np.ndarray) -> np.ndarray:
        """The samples of a view decoded into new records of the sample layout (every field)."""
        decoded = self.decoder.decode(np.ascontiguousarray(rows).view(np.uint8))
        if decoded is None:  # a view is made only of messages the decoder takes: a bug
            raise TelemetryError("a fixed-stride view of sample messages that the decoder does not take")
        return decoded[0]


def wire_views(decoder: ChunkDecoder) -> WireViews:
    """The views of ``decoder``'s layout (one per layout in the process: :func:`views_of` finds it by dtype)."""
    with _LOCK:
        for views in _BY_DTYPE.values():
            if views.decoder is decoder:
                return views
        views = WireViews(decoder)
        _BY_DTYPE.setdefault(views.dtype, views)
        return _BY_DTYPE[views.dtype]


def views_of(rows: np.ndarray) -> WireViews | None:
    """The :class:`WireViews` whose view ``rows`` is, None for ordinary records."""
    return _BY_DTYPE.get(rows.dtype) if rows.dtype.names else None


@jit
def _fixed_stride(raw, size, count, constants, step_at):
    """How many of the ``count`` Message records of ``size`` bytes at 0, size, 2 size, ... of ``raw`` in a row hold
    every constant word of the layout (``constants``: :func:`~.mcap_decode._constant_words`) and the step of the
    first plus their index."""
    masks, values, tail, tail_mask, tail_value = constants
    first = _load8(raw, step_at)
    p = 0
    for k in range(count):
        differ = (_load8(raw, p + tail) ^ tail_value) & tail_mask
        for j in range(masks.shape[0]):
            differ |= (_load8(raw, p + 8 * j) ^ values[j]) & masks[j]
        differ |= _load8(raw, p + step_at) ^ (first + np.uint64(k))
        if differ:
            return k
        p += size
    return count


@inline_jit
def wire_row_differs(raw, p, flat, q, pieces):
    """Whether the message at raw[p:] and the record at flat[q:] (bytes of the sample layout) differ in any bit
    of the fields of ``pieces`` (:meth:`WireViews.pieces`), as the decoded message would."""
    c8, c4, c1, zeros = pieces
    acc = np.uint64(0)
    for j in range(c8.shape[0]):
        acc |= _load8(raw, p + c8[j, 1]) ^ _load8(flat, q + c8[j, 0])
    small = np.uint32(0)
    for j in range(c4.shape[0]):
        small |= _load4(raw, p + c4[j, 1]) ^ _load4(flat, q + c4[j, 0])
    for j in range(c1.shape[0]):
        small |= np.uint32(raw[p + c1[j, 1]] ^ flat[q + c1[j, 0]])
    for j in range(zeros.shape[0]):
        small |= np.uint32(flat[q + zeros[j]])
    return acc != 0 or small != 0
