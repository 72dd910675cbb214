"""The rig recording shared by the rig tests (session-scoped: the synthetic rig is driven once)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from rig_support import BIAS_LABEL, drive  # noqa: E402

from mrac_telemetry.config import builtin  # noqa: E402
from mrac_telemetry.step_api import StepController  # noqa: E402

STEPS = 12_000  # the seed's 120 s at dt = 0.01
OVERRUN_STEPS = (3000, 3001, 4200, 7000)  # 4200: inside the evidence window of the first bias reset


@pytest.fixture(scope="session")
def rig_cfg():
    return builtin("seed")


@pytest.fixture(scope="session")
def rig_run(rig_cfg, tmp_path_factory):
    """(folder, summary, elapsed fed): the seed plant with its sensor bias, a few overrun cycles."""
    folder = tmp_path_factory.mktemp("rig") / "run"
    elapsed = np.full(STEPS, rig_cfg.dt / 2)
    elapsed[list(OVERRUN_STEPS)] = rig_cfg.dt * 3  # past monitor.overrun_budget * dt
    with StepController(rig_cfg, record_to=folder, labels=[BIAS_LABEL]) as ctl:
        drive(ctl, rig_cfg, STEPS, elapsed=elapsed)
    return folder, ctl.summary, elapsed
