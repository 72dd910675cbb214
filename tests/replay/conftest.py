"""Fixtures of the replay tests: in-memory logs of the seed run and fault scenarios."""

from __future__ import annotations

import pytest
from support import GOLDEN

from mrac_telemetry.config import builtin
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario


@pytest.fixture(scope="session")
def seed_log(seed_run):
    from replay.run_log import RunLog

    return RunLog.from_result(seed_run)


@pytest.fixture(scope="session")
def python_csv():
    from replay.loader import load

    return load(GOLDEN / "seed_python.csv")


@pytest.fixture(scope="session")
def recommended():
    return builtin("recommended")


@pytest.fixture(scope="session")
def fault_logs(recommended):
    """Every library scenario under the hybrid recommended config (resets, fallbacks, recoveries)."""
    from mrac_telemetry.scenarios import SCENARIOS
    from replay.run_log import RunLog

    return {
        name: RunLog.from_result(simulate(recommended, make_scenario(name, recommended)))
        for name in SCENARIOS
        if name != "seed"
    }


def _fresh_log(log, **changes):
    import attrs

    changes.setdefault("samples", log.samples.copy())
    changes.setdefault("events", log.events.copy())
    return attrs.evolve(log, **changes)


@pytest.fixture
def fresh_log():
    """``fresh_log(log, **changes)``: a copy of a log (samples and events copied) with attribute changes."""
    return _fresh_log
