"""Fixtures of the fleet tests: one cheap 48-log campaign and its two damaged copies, per session."""

from __future__ import annotations

import pytest
from fleet.fleet_support import CHEAP_SCENARIOS, CHEAP_SEEDS, damage_copies, run_cli


@pytest.fixture(scope="session")
def cheap_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("cheap") / "camp"
    assert (
        run_cli(
            "campaign",
            "--config",
            "recommended",
            "--scenarios",
            CHEAP_SCENARIOS,
            "--seeds",
            str(CHEAP_SEEDS),
            "--out",
            str(out),
            "--quiet",
        )
        == 0
    )
    return out


@pytest.fixture(scope="session")
def fleet_logs(cheap_campaign, tmp_path_factory):
    """(the log arguments: the campaign folder + two damaged logs, the damaged paths)."""
    damaged = damage_copies(cheap_campaign / "runs" / "bias-s001", tmp_path_factory.mktemp("damaged"))
    return [str(cheap_campaign), *map(str, damaged)], damaged


@pytest.fixture(scope="session")
def serial_results(fleet_logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    code = run_cli(
        "fleet", "audit", *fleet_logs[0], "--out", str(out), "--scheduler", "serial", "--no-reports", "--quiet"
    )
    assert code == 1  # one task failed (the unreadable copy)
    return out
