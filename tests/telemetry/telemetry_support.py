"""Helpers of the telemetry tests (``tests`` is on the pytest pythonpath)."""

from __future__ import annotations

import os
import shutil
import subprocess

import attrs
import numpy as np

from mrac_telemetry.scenarios import Scenario


@attrs.frozen(eq=False)
class Recording:
    cfg: object
    scenario: Scenario
    reference: object  # simulate(): every sample and event, no telemetry in the way
    result: object  # record_run()
    folder: object

    @property
    def mcap(self):
        return self.folder / "run.mcap"

    @property
    def rrd(self):
        return self.folder / "run.rrd"


def truncated(scenario: Scenario, steps: int) -> Scenario:
    """The first ``steps`` steps of a scenario (the loop is causal: same samples up to there)."""
    return attrs.evolve(scenario, exo=scenario.exo[:steps].copy())


def rrd_verify(path) -> subprocess.CompletedProcess:
    exe = shutil.which("rerun")
    return subprocess.run(
        [exe, "rrd", "verify", str(path)], capture_output=True, text=True, env=dict(os.environ, CI="1")
    )


def same_bytes(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
