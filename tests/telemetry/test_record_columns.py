"""The compiled column gather: every field and every plot matrix as numpy's own copies would be."""

from __future__ import annotations

import numpy as np
import pytest

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.sinks.record_columns import ColumnLayout, gather


def _records(n: int) -> np.ndarray:
    """Samples whose every byte is random (a misplaced byte shows), steps 0..n-1."""
    rng = np.random.default_rng(3)
    out = np.zeros(n, sample_dtype(2))
    out.view(np.uint8).reshape(n, -1)[:] = rng.integers(0, 256, (n, out.dtype.itemsize), dtype=np.uint8)
    out["step"] = np.arange(n)
    return out


def test_fields_come_out_as_their_own_aligned_arrays():
    """Scalar and vector fields, of every width, equal the records' fields bit for bit."""
    records = _records(1001)
    names = [name for name in records.dtype.names if not name.startswith("_")]
    columns, _ = gather(records, names, {})
    for name in names:
        column = columns[name]
        assert column.flags.c_contiguous and column.ctypes.data % 8 == 0, name
        assert column.dtype == records.dtype.fields[name][0].base, name
        assert np.ascontiguousarray(records[name]).tobytes() == column.tobytes(), name


def test_matrices_hold_their_entries_as_float64_columns():
    """A matrix of float fields, vector elements and an integer field (converted as numpy converts it)."""
    records = _records(257)
    entries = ["y", "theta[1]", "step", "theta[0]"]
    _, matrices = gather(records, [], {"m": entries})
    expected = np.column_stack([records["y"], records["theta"][:, 1], records["step"], records["theta"][:, 0]])
    assert matrices["m"].shape == (257, 4) and matrices["m"].flags.c_contiguous
    assert matrices["m"].tobytes() == expected.astype(np.float64).tobytes()


def test_layout_refuses_records_past_its_rows_or_of_another_dtype():
    """ColumnLayout.scatter writes only inside its buffer: more rows than it holds, or other records, raise."""
    dtype = np.dtype([("a", "<f8"), ("b", "<i4")])
    layout = ColumnLayout(dtype, ["a", "b"], {}, 4)
    out = np.zeros(layout.size, np.uint8)
    layout.scatter(np.ones(2, dtype), out, 2)
    assert layout.views(out, 4)[0]["a"].tolist() == [0.0, 0.0, 1.0, 1.0]
    with pytest.raises(SchemaError, match="at row 3"):
        layout.scatter(np.ones(2, dtype), out, 3)
    with pytest.raises(SchemaError, match="the layout is of 4 rows"):
        layout.scatter(np.ones(1, np.dtype([("a", "<f8")])), out, 0)
