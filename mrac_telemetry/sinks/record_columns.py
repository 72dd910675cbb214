"""Fields of structured records copied out into aligned columns in one compiled pass: :func:`gather`.

Copying each field with numpy walks the whole block once per field (a strided copy per
field, 30-50 of them for a sample); this walks it once, a tile of records at a time, moving
every requested field's bytes to its column (whole 8-byte words where it can). A column is
either a field's own array (``n`` values, or ``n`` rows of a vector field) or one column
of a row-major float64 matrix (the Rerun plot series): the copy is the same with another
stride.
"""

from __future__ import annotations

import numpy as np

from ..errors import SchemaError
from ..kernel._jit import jit
from .mcap_decode import _load8, _store8

_ALIGN = 64


_TILE = 256  # records per pass: a tile (85 kB of samples) stays in L2 while each field is copied out of it


@jit
def _scatter(src, itemsize, n, table, out):
    """For each record r and table row (source offset, bytes, target offset, target stride):
    out[target + r * stride : ... + bytes] = record r's bytes at the source offset.

    Field by field within tiles of records: each inner loop is one field's strided copy
    (8-byte words without a width loop, the common case), and the tile is read from cache."""
    for lo in range(0, n, _TILE):
        hi = min(lo + _TILE, n)
        for j in range(table.shape[0]):
            offset, width, target, stride = table[j, 0], table[j, 1], table[j, 2], table[j, 3]
            if width == 8:
                for r in range(lo, hi):
                    _store8(out, target + r * stride, _load8(src, r * itemsize + offset))
                continue
            for r in range(lo, hi):
                s = r * itemsize + offset
                d = target + r * stride
                k = 0
                while k + 8 <= width:
                    _store8(out, d + k, _load8(src, s + k))
                    k += 8
                while k < width:
                    out[d + k] = src[s + k]
                    k += 1


def _element(dtype: np.dtype, field: str) -> tuple[int, np.dtype]:
    """(byte offset in the record, dtype) of ``name`` or of one element ``name[i]`` of a vector field."""
    if field.endswith("]"):
        name, i = field[:-1].split("[")
        base, offset = dtype.fields[name][0].base, dtype.fields[name][1]
        return offset + int(i) * base.itemsize, base
    return dtype.fields[field][1], dtype.fields[field][0]


class ColumnLayout:
    """Where the fields of ``n`` records of ``dtype`` go in one buffer of ``size`` bytes: each field of
    ``fields`` as its own aligned array (shape (n, *field shape)), and each matrix of ``matrices`` (name ->
    fields or vector elements ``name[i]``, float64 each) as an aligned row-major (n, k) float64 array.

    :meth:`scatter` fills rows of the buffer from records (a block can be filled piece by piece, straight
    from the caller's records), :meth:`views` gives the arrays of its first rows."""

    def __init__(self, dtype: np.dtype, fields: list[str], matrices: dict[str, list[str]], n: int):
        self.dtype, self.n = dtype, n
        rows, self._places, size = [], {}, 0

        def reserve(nbytes: int) -> int:
            nonlocal size
            at = size
            size += -(-nbytes // _ALIGN) * _ALIGN
            return at

        for name in fields:
            field = dtype.fields[name][0]
            at = reserve(n * field.itemsize)
            self._places[name] = (at, field)
            rows.append((dtype.fields[name][1], field.itemsize, at, field.itemsize))
        self._convert = []  # matrix entries of another type than float64: converted by numpy
        for matrix, entries in matrices.items():
            k = len(entries)
            at = reserve(n * k * 8)
            self._places[matrix] = (at, np.dtype((np.float64, (k,))))
            for j, entry in enumerate(entries):
                offset, kind = _element(dtype, entry)
                if kind == np.float64:
                    rows.append((offset, 8, at + 8 * j, 8 * k))
                else:
                    self._convert.append((matrix, j, entry))
        self._fields, self._matrices = list(fields), list(matrices)
        self._table = np.array(rows, np.int64).reshape(-1, 4)
        self.size = size

    def scatter(self, records: np.ndarray, out: np.ndarray, at: int = 0) -> None:
        """Rows ``at`` to ``at + len(records)`` of ``out`` (a buffer of :attr:`size` bytes) from ``records``."""
        records = np.ascontiguousarray(records)
        if records.dtype != self.dtype or at + len(records) > self.n:
            raise SchemaError(f"records of {records.dtype} at row {at}: the layout is of {self.n} rows of {self.dtype}")
        table = self._table
        if at:
            table = table.copy()
            table[:, 2] += at * table[:, 3]
        _scatter(records.view(np.uint8).reshape(-1), self.dtype.itemsize, len(records), table, out)
        if self._convert:
            _, mats = self.views(out, self.n)
            for matrix, j, entry in self._convert:
                rows = mats[matrix][at : at + len(records)]
                if entry.endswith("]"):
                    name, i = entry[:-1].split("[")
                    rows[:, j] = records[name][:, int(i)]
                else:
                    rows[:, j] = records[entry]

    def views(self, out: np.ndarray, n: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(columns, matrices): the arrays of the first ``n`` rows of ``out``."""

        def view(name):
            at, field = self._places[name]
            return out[at : at + n * field.itemsize].view(field.base).reshape(n, *field.shape)

        return {name: view(name) for name in self._fields}, {name: view(name) for name in self._matrices}


def gather(records: np.ndarray, fields: list[str], matrices: dict[str, list[str]], allocate=None):
    """(columns, matrices) of ``records`` as :class:`ColumnLayout` places them.

    ``allocate`` (nbytes -> writable uint8 array, 64-byte aligned), where the columns are placed
    (default: a numpy array)."""
    records = np.ascontiguousarray(records)
    layout = ColumnLayout(records.dtype, fields, matrices, len(records))
    out = np.empty(layout.size, np.uint8) if allocate is None else allocate(layout.size)
    layout.scatter(records, out)
    return layout.views(out, len(records))
