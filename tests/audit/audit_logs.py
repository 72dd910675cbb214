"""The sample logs and their audit reports, loaded once per test session (C1's audit tests)."""

from __future__ import annotations

import copy
import functools

from support import ROOT

SAMPLE_LOGS = ("seed", "bias", "saturation")


@functools.cache
def sample_log(name: str):
    from replay.loader import load

    return load(ROOT / "sample_logs" / name / "run.mcap")


@functools.cache
def _report(name: str) -> dict:
    from replay.audit.analysis import audit

    return audit(sample_log(name))


def sample_report(name: str) -> dict:
    """A fresh copy of the audit report of sample_logs/<name>/run.mcap."""
    return copy.deepcopy(_report(name))
