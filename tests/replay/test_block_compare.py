"""The compiled block comparison finds the first row whose compared fields differ in any bit."""

from __future__ import annotations

import numpy as np
import pytest

from mrac_telemetry.errors import SchemaError
from mrac_telemetry.record_layout import sample_dtype
from replay.block_compare import first_differing_row


def _block(n: int = 50) -> np.ndarray:
    out = np.zeros(n, sample_dtype(2))
    out["step"] = np.arange(n)
    out["J"] = np.linspace(0, 1, n)
    out["theta"] = np.linspace(-1, 1, 2 * n).reshape(n, 2)
    return out


def _flip_bit_of_j(rec, new):
    bits = new["J"].view(np.uint64)
    bits[17] ^= np.uint64(1)


def _theta_component(rec, new):
    new["theta"][30, 1] = 5.0


def _nan_payload(rec, new):
    rec["J"] = np.nan
    new["J"] = np.nan
    new["J"][40:41].view(np.uint64)[...] = np.uint64(0x7FF8000000000001)  # another NaN, other bits


def _integer_field(rec, new):
    new["mode"][3] = 2


def _nothing(rec, new):
    pass


CHANGES = {
    "one bit of J": (_flip_bit_of_j, 17),
    "the second component of theta": (_theta_component, 30),
    "a NaN payload for a NaN": (_nan_payload, 40),
    "an integer field": (_integer_field, 3),
    "no change": (_nothing, -1),
}


@pytest.mark.parametrize("change, row", CHANGES.values(), ids=CHANGES.keys())
def test_the_first_differing_row_is_found(change, row):
    """A change in a compared field is found at its row; an identical block gives -1."""
    rec = _block()
    new = rec.copy()
    change(rec, new)
    assert first_differing_row(rec, new, ("step", "J", "theta", "mode")) == row


def test_fields_not_compared_are_not_looked_at():
    """A difference only in a field outside the compared set is no difference."""
    rec = _block()
    new = rec.copy()
    new["u_cmd"][5] = 1.0
    assert first_differing_row(rec, new, ("J", "theta")) == -1
    assert first_differing_row(rec, new, ("J", "u_cmd")) == 5


def test_the_earliest_row_wins_across_fields():
    """Differences in two fields: the earlier row is reported, whichever field it is in."""
    rec = _block()
    new = rec.copy()
    new["J"][20] = 9.0
    new["theta"][8, 0] = 9.0
    assert first_differing_row(rec, new, ("J", "theta")) == 8


def test_blocks_of_other_shapes_are_refused():
    """Blocks of different lengths cannot be compared row by row."""
    with pytest.raises(SchemaError, match="not comparable"):
        first_differing_row(_block(5), _block(6), ("J",))


def test_a_non_contiguous_block_is_compared_too():
    """A strided view (every other record) is compared like a contiguous copy."""
    rec = _block(40)
    new = rec.copy()
    new["J"][22] = -1.0
    assert first_differing_row(rec[::2], new[::2], ("J",)) == 11


def test_empty_blocks_do_not_differ():
    """Two empty blocks (a log that holds no sample) have no differing row."""
    assert first_differing_row(_block(0), _block(0), ("J",)) == -1
