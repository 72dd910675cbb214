"""Fixtures of the telemetry tests: real recordings (MCAP + RRD) of the seed and a fault run."""

from __future__ import annotations

import pytest
from telemetry.telemetry_support import Recording

from mrac_telemetry.config import builtin
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.telemetry.recorder import record_run


def _record(tmp_path_factory, name: str, cfg, scenario) -> Recording:
    folder = tmp_path_factory.mktemp(name)
    return Recording(cfg, scenario, simulate(cfg, scenario), record_run(cfg, scenario, folder), folder)


@pytest.fixture(scope="module", autouse=True)
def rerun_strict():
    """Rerun logging mistakes raise instead of warning (restored after each module)."""
    import rerun as rr

    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


@pytest.fixture(scope="session")
def seed_recording(tmp_path_factory) -> Recording:
    cfg = builtin("seed")
    return _record(tmp_path_factory, "seed", cfg, make_scenario("seed", cfg))


@pytest.fixture(scope="session")
def fault_recording(tmp_path_factory) -> Recording:
    """The hybrid supervisor on the bias scenario: resets, mode changes, deferred resets."""
    cfg = builtin("recommended")
    return _record(tmp_path_factory, "bias", cfg, make_scenario("bias", cfg))
