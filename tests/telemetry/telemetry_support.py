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
    """`rerun rrd verify`: every message decodes and every chunk is well formed. A recording has no footer
    (the SDK's manifest of every chunk, built in memory over the whole run; RerunSink leaves it out so that
    memory stays flat), so the footer check is off: the file is a plain stream, read by scanning."""
    exe = shutil.which("rerun")
    return subprocess.run(
        [exe, "rrd", "verify", "--check-footers", "false", str(path)],
        capture_output=True,
        text=True,
        env=dict(os.environ, CI="1"),
    )


def rrd_chunks(path) -> list:
    """Every chunk of a recording, read by scanning (the SDK's lazy ``store()`` needs the footer a recording
    leaves out; without one the SDK warns that the file is of the legacy format)."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return list(RrdReader(str(path)).stream().to_chunks())


def same_bytes(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
