"""What a telemetry sink receives: the run's description, sample blocks, typed events, windows.

The writer thread (and the MCAP -> RRD converter) drive every sink through the same five
calls, so a recording made live and one converted from an archive are the same recording.
"""

from __future__ import annotations

import datetime as _dt
import platform
from typing import Any, Protocol

import attrs
import numpy as np

from .. import __version__
from ..config import Config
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


@attrs.frozen(eq=False)
class RunInfo:
    """Everything known about a run before its first sample."""

    config: Config
    scenario: dict[str, Any]  # Scenario.to_metadata(): name, seed, dt, steps, labels, ...
    steps: int  # planned
    simulated: bool
    source: str = "simulation"
    started_at: str = attrs.field(factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    versions: dict[str, str] = attrs.field(factory=versions)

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
        }


@attrs.frozen
class RunSummary:
    """What a sink learns when the run ends."""

    samples_written: int
    samples_dropped: int
    events: int
    gaps: int
    wall_seconds: float

    def to_dict(self) -> dict[str, Any]:
        return attrs.asdict(self)


class Sink(Protocol):
    def open(self, info: RunInfo) -> None: ...

    def write_samples(self, samples: np.ndarray) -> None:
        """A block of consecutive kept samples (a view: copy what you keep)."""

    def write_event(self, event: TypedEvent) -> None: ...

    def write_window(self, event: TypedEvent, window: EventWindow) -> None: ...

    def close(self, summary: RunSummary) -> None: ...
