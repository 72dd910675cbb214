"""The seed scenario under the seed config reproduces the seed's own Python program."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from support import GOLDEN, SNAPSHOT_SEED_RESET_STEPS, SNAPSHOT_SEED_STEPS, ulp_distance

from mrac_telemetry.sinks.seed_csv import SEED_CSV_COLUMNS, seed_columns, write_seed_csv


@pytest.fixture(scope="module")
def golden():
    return pd.read_csv(GOLDEN / "seed_python.csv")


def test_golden_has_seed_header(golden):
    """The committed golden file has the seed's 15 columns in order."""
    assert tuple(golden.columns) == SEED_CSV_COLUMNS


@pytest.mark.parametrize("column", SEED_CSV_COLUMNS)
def test_column_within_two_ulp(seed_run, golden, column):
    """Every CSV column matches the seed reference within 2 ulp."""
    mine = seed_columns(seed_run.samples)[column]
    assert len(mine) == len(golden) == SNAPSHOT_SEED_STEPS
    assert ulp_distance(mine, golden[column].to_numpy()).max() <= 2


def test_resets_at_seed_steps(seed_run):
    """The two soft resets happen at t = 43.30 s and 58.40 s, as in the seed."""
    resets = seed_run.reset_events
    assert resets["step"].tolist() == SNAPSHOT_SEED_RESET_STEPS
    assert np.allclose(resets["t"], [43.30, 58.40])


def test_reset_steps_match_golden_alarm_edges(seed_run, golden):
    """Resets coincide with the golden file's alarm rising edges."""
    alarm = golden["alarm"].to_numpy()
    rising = np.flatnonzero((alarm[1:] == 1.0) & (alarm[:-1] == 0.0)) + 1
    assert rising.tolist() == seed_run.reset_events["step"].tolist()


def test_written_csv_parses_back(seed_run, tmp_path, golden):
    """The CSV writer emits the seed's header and values that parse back exactly."""
    path = tmp_path / "out.csv"
    write_seed_csv(path, seed_run.samples)
    back = pd.read_csv(path)
    assert tuple(back.columns) == SEED_CSV_COLUMNS
    cols = seed_columns(seed_run.samples)
    for name in SEED_CSV_COLUMNS:
        assert np.array_equal(back[name].to_numpy(), cols[name])
