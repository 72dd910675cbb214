"""Which sample fields a counterfactual compares: the samples' dwell only under the same dwell time in steps."""

from __future__ import annotations

import pytest

from mrac_telemetry.config import builtin
from replay.engine import CONTROLLER_FIELDS, compared_fields


@pytest.mark.parametrize(
    "overrides, kept",
    [
        ({}, True),
        ({"supervisor.score_on": 0.7}, True),
        ({"supervisor.dwell_time": 8.004}, False),  # 801 steps: another N_d
        ({"supervisor.dwell_time": 20.0}, False),
    ],
)
def test_dwell_is_compared_only_under_the_recorded_dwell_steps(overrides, kept):
    """dwell (steps still blocking a reset) depends on N_d: it is compared only when N_d is the recorded one."""
    seed = builtin("seed")
    fields = compared_fields(CONTROLLER_FIELDS, seed, seed.with_overrides(overrides))
    assert ("dwell" in fields) is kept
    assert set(CONTROLLER_FIELDS) - set(fields) <= {"dwell"}
