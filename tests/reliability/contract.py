"""The reader contract of issue 11, as one check shared by the fuzz tests and the corpus tests.

A reader given any file either raises the project's error (``MracTelemetryError`` family)
or returns a log whose every sample is byte for byte the sample written at that step,
with a damage statement whenever the file is not the one written; and ``verify`` never
says REPRODUCED for a log with samples missing or damage found.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from reliability import corpus as c

from mrac_telemetry.errors import MracTelemetryError


def foreign_samples(log, pristine) -> str | None:
    """None when every returned sample is the pristine sample of its step (bytes equal), else why not."""
    if len(log.samples) == 0:
        return None
    if log.samples.dtype != pristine.samples.dtype:
        return f"returned samples have dtype {log.samples.dtype}, the written ones {pristine.samples.dtype}"
    steps = log.samples["step"].astype(np.int64)
    if len(np.unique(steps)) != len(steps):
        return f"{len(steps) - len(np.unique(steps))} samples returned twice for the same step"
    ref_steps = pristine.samples["step"].astype(np.int64)
    pos = np.minimum(np.searchsorted(ref_steps, steps), len(ref_steps) - 1)
    written = ref_steps[pos] == steps
    if not written.all():
        return f"{int((~written).sum())} samples at steps that were never written (first: {int(steps[~written][0])})"
    a = np.ascontiguousarray(log.samples).view(np.uint8).reshape(len(steps), -1)
    b = np.ascontiguousarray(pristine.samples[pos]).view(np.uint8).reshape(len(steps), -1)
    bad = np.flatnonzero((a != b).any(axis=1))
    if len(bad):
        return f"{len(bad)} returned samples differ from the written ones (first at step {int(steps[bad[0]])})"
    return None


def check_reader(path: Path, pristine, *, damaged: bool) -> str:
    """Apply the contract to one file; returns 'refused' or the verify status; raises AssertionError on a breach.

    Any exception outside the project's error tree propagates: that is the traceback the
    contract forbids, and pytest shows where it was raised.
    """
    from replay.engine import verify

    load = c.loader()
    try:
        log = load(path)
    except MracTelemetryError:
        return "refused"
    problem = foreign_samples(log, pristine)
    assert problem is None, f"{path.name}: the reader returned samples that were not written: {problem}"
    if damaged:
        assert log.damage is not None, (
            f"{path.name}: the file is not the one written, yet the reader states no damage "
            f"({log.steps} of {pristine.steps} samples returned)"
        )
    report = verify(log)
    missing = pristine.steps - log.steps
    if missing > 0 or log.damage is not None or damaged:
        assert report.status != "reproduced", (
            f"{path.name}: verify says REPRODUCED although "
            + (
                f"{missing} of the {pristine.steps} written samples are missing"
                if missing > 0
                else "the file is damaged"
            )
            + f" (steps checked {report.steps_checked} of {report.steps_recorded}; damage: "
            + f"{None if log.damage is None else log.damage.statement[:120]})"
        )
    return report.status


def check_bytes(data: bytes, suffix: str, pristine, pristine_bytes: bytes) -> str:
    """:func:`check_reader` on bytes written to a temporary file (damaged unless they are the pristine bytes)."""
    with tempfile.TemporaryDirectory(prefix="mrac-fuzz-") as tmp:
        path = Path(tmp) / f"mutated{suffix}"
        path.write_bytes(data)
        return check_reader(path, pristine, damaged=data != pristine_bytes)
