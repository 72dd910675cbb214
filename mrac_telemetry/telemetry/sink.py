"""What a telemetry sink receives: the run's description, sample blocks, typed events, windows.

The writer thread (and the MCAP -> RRD converter) drive every sink through the same five
calls, so a recording made live and one converted from an archive are the same recording.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import uuid
from typing import Any, Protocol

import attrs
import numpy as np

from .. import __version__
from ..config import Config
from ..errors import ConfigError
from ..record_layout import SAMPLE_SCHEMA_VERSION
from .events import EventWindow, TypedEvent, dt_ns, window_lengths

LOG_FORMAT = "mrac-telemetry-log"
LOG_FORMAT_VERSION = 1


def versions() -> dict[str, str]:
    """Versions of everything that shaped the log's bytes (read from package metadata, no imports)."""
    from importlib import metadata

    out = {"mrac_telemetry": __version__, "python": platform.python_version()}
    for package in ("numpy", "numba", "mcap", "protobuf", "zstandard", "rerun-sdk"):
        try:
            out[package.replace("-", "_")] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package.replace("-", "_")] = "absent"
    return out


def source_date_epoch() -> int | None:
    """``SOURCE_DATE_EPOCH`` (reproducible-builds.org): the time to record instead of the clock, or None."""
    raw = os.environ.get("SOURCE_DATE_EPOCH")
    if raw is None or raw == "":
        return None
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value < 0:
        raise ConfigError(f"SOURCE_DATE_EPOCH must be a non-negative integer number of seconds (got {raw!r})")
    return value


def recorded_time() -> str:
    """The run's start as stored in its logs: SOURCE_DATE_EPOCH when set (byte-reproducible logs), else now."""
    epoch = source_date_epoch()
    when = _dt.datetime.now(_dt.UTC) if epoch is None else _dt.datetime.fromtimestamp(epoch, _dt.UTC)
    return when.isoformat(timespec="seconds")


#: Namespace of the recording ids derived from a run's identity (uuid5).
RECORDING_NAMESPACE = uuid.UUID("5b0f4d3e-9a7c-5e21-8f43-6d2a1c0b7e99")


@attrs.frozen(eq=False)
class RunInfo:
    """Everything known about a run before its first sample."""

    config: Config
    scenario: dict[str, Any]  # Scenario.to_metadata(): name, seed, dt, steps, labels, ...
    steps: int | None  # planned; None for a rig, whose length is known only when it ends
    simulated: bool
    source: str = "simulation"  # "rig" for the externally driven step (:mod:`.rig`)
    started_at: str = attrs.field(factory=recorded_time)
    versions: dict[str, str] = attrs.field(factory=versions)
    #: further run-record keys (a rig's: what its log lacks, the writer's priority); none for a simulation
    extra: dict[str, Any] = attrs.field(factory=dict)

    @property
    def recording_id(self) -> uuid.UUID:
        """The Rerun recording id: config hash, scenario, seed and recorded start (reproducible with them)."""
        scenario = self.scenario
        identity = [self.config.hash, scenario.get("name"), scenario.get("seed"), self.started_at, self.source]
        return uuid.uuid5(RECORDING_NAMESPACE, json.dumps(identity, sort_keys=True))

    @property
    def p(self) -> int:
        return self.config.adaptation.dimension

    @property
    def dt_ns(self) -> int:
        return dt_ns(self.config.dt)

    def metadata(self) -> dict[str, Any]:
        """The run's metadata as stored in every log (values JSON-compatible)."""
        pre, post = window_lengths(self.config)
        return {
            "format": LOG_FORMAT,
            "format_version": LOG_FORMAT_VERSION,
            "sample_schema_version": SAMPLE_SCHEMA_VERSION,
            "p": self.p,
            "dt": self.config.dt,
            "dt_ns": self.dt_ns,
            "steps": self.steps,
            "config_name": self.config.name,
            "config_hash": self.config.hash,
            "scenario": self.scenario.get("name"),
            "seed": self.scenario.get("seed"),
            "simulated": self.simulated,
            "source": self.source,
            "started_at": self.started_at,
            "pre_window_samples": pre,
            "post_window_samples": post,
            "versions": self.versions,
            **self.extra,
        }


@attrs.frozen
class RunSummary:
    """What a sink learns when the run ends.

    ``wall_seconds`` is None when SOURCE_DATE_EPOCH is set (a clock reading would make the
    log differ run to run); ``interrupted`` is None for a run that ran every planned step,
    else ``{"signal": "SIGINT", "at_step": N, "steps_planned": M}``: the run stopped before step N.
    """

    samples_written: int
    samples_dropped: int
    events: int
    gaps: int
    wall_seconds: float | None
    interrupted: dict[str, Any] | None = None
    rig: dict[str, Any] | None = None  # a rig recording's closing facts (events lost, writer stall)

    def to_dict(self) -> dict[str, Any]:
        out = attrs.asdict(self)
        for key in ("interrupted", "rig"):
            if out[key] is None:  # a complete simulated run's summary keeps its earlier keys
                del out[key]
        return out


def interruption_statement(interrupted: dict[str, Any]) -> str:
    """One sentence for a run stopped early (``RunSummary.interrupted``), as logs and readers state it."""
    at, planned = interrupted.get("at_step"), interrupted.get("steps_planned")
    if planned is None:  # a rig: no plan, the loop ended early
        return f"the run was interrupted by {interrupted.get('signal', 'a signal')} at step {at}: the loop ended there"
    return (
        f"the run was interrupted by {interrupted.get('signal', 'a signal')} at step {at} of {planned} planned: "
        f"steps {at} to {planned - 1 if isinstance(planned, int) else '?'} were never simulated"
    )


class Sink(Protocol):
    def open(self, info: RunInfo) -> None: ...

    def write_samples(self, samples: np.ndarray) -> None:
        """A block of consecutive kept samples (a view: copy what you keep)."""

    def write_event(self, event: TypedEvent) -> None: ...

    def write_window(self, event: TypedEvent, window: EventWindow) -> None: ...

    def close(self, summary: RunSummary) -> None: ...
