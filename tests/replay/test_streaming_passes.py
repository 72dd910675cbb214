"""The compiled per-block passes of the streamed verify say what the numpy they replace says."""

from __future__ import annotations

import numpy as np
import pytest

from mrac_telemetry.record_layout import EXO_DTYPE, sample_dtype
from mrac_telemetry.telemetry.log_checks import first_break
from replay.run_log import EXO_FIELDS
from replay.streaming import _tally
from replay.streaming_plant import copy_exo

J_PAIRS = {
    "finite only": ([1.0, 2.0, -3.0], [1.5, 2.0, -1.0]),
    "NaN in both": ([np.nan, 1.0], [np.nan, 4.0]),
    "finite in one only": ([1.0, np.inf], [1.0, 2.0]),
    "nothing finite in both": ([np.nan, np.inf], [1.0, np.nan]),
    "overflowing difference": ([1e308, 0.0], [-1e308, 0.0]),
}


@pytest.mark.parametrize("rec_j, new_j", J_PAIRS.values(), ids=J_PAIRS.keys())
def test_tally_is_the_numpy_score_deviation(rec_j, new_j):
    """_tally's deviation, flags and event sum are those of the masks and reductions it replaces."""
    rec_j, new_j = np.array(rec_j), np.array(new_j)
    events = np.arange(len(rec_j), dtype=np.int32) + 2
    dev, both, mismatch, total = _tally(rec_j, new_j, events)
    finite = np.isfinite(rec_j) & np.isfinite(new_j)
    assert bool(both) == bool(finite.any())
    if finite.any():
        with np.errstate(over="ignore"):
            assert dev == np.abs(rec_j[finite] - new_j[finite]).max()
    assert bool(mismatch) == bool((np.isfinite(rec_j) != np.isfinite(new_j)).any())
    assert total == int(events.sum())


def test_copy_exo_copies_every_input_field():
    """Every exogenous input field reaches the plant loop's buffer, each row from its own record."""
    rec = np.zeros(7, sample_dtype(2))
    for i, name in enumerate(EXO_FIELDS):
        rec[name] = np.arange(7) + 10 * (i + 1)
    exo = np.zeros(7, EXO_DTYPE)
    copy_exo(rec, exo)
    for name in EXO_FIELDS:
        assert (exo[name] == rec[name]).all(), name


@pytest.mark.parametrize(
    "steps, first, expected",
    [([5, 6, 7], 5, 3), ([5, 6, 8], 5, 2), ([4, 5], 5, 0), ([], 0, 0)],
    ids=["in order", "a hole", "a step before", "empty"],
)
def test_first_break_finds_the_first_step_out_of_sequence(steps, first, expected):
    """first_break names the first step that is not first + i, on a strided int64 column and on uint32 steps."""
    block = np.zeros(len(steps), sample_dtype(2))
    block["step"] = steps
    assert first_break(block["step"], first) == expected
    assert first_break(np.array(steps, np.uint32), first) == expected
