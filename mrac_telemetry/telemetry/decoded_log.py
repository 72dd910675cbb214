"""What every reader of the project's own logs returns: :class:`DecodedLog`, a run decoded from disk.

The reader contract only (types, no reading): the MCAP and .rrd readers in
``mrac_telemetry.sinks`` both produce a :class:`DecodedLog` (pick one with
:func:`mrac_telemetry.sinks.read.read_log`); the replay package wraps it (and the seed CSV
reader's output) into its ``RunLog``. A :class:`DecodedLog` is what a file held; a
``RunResult`` (:mod:`mrac_telemetry.loop`) is a simulation's in-memory output.
"""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np

from ..config import Config


@attrs.frozen
class Damage:
    """What a reader could not recover from a damaged or truncated file."""

    statement: str  # one human sentence: what was lost and where
    bytes_lost: int = 0
    chunks_lost: int = 0
    samples_lost: int | None = None  # None when the count is unknowable
    first_bad_offset: int | None = None
    events_missing: int = 0  # event records the reader knows are lost: indices absent below the last one read


@attrs.frozen(eq=False)
class DecodedLog:
    """A run read back from disk.

    samples: structured array of ``record_layout.sample_dtype(p)``, in step order;
    events: structured array of ``record_layout.EVENT_DTYPE`` (kernel event records);
    windows: per event index, (pre_window_samples, post_window_samples, partial: bool), or None for an
    event whose kind the log records no windows for (its run record's ``window_kinds``: a rig's decisions only);
    config: the run's Config rebuilt from the recorded TOML (its hash is checked);
    scenario: the scenario metadata dict (name, seed, dt, steps, labels, actuator_tau, sensor_tau);
    metadata: everything else recorded (versions, wall-clock start, source, drop counts);
    gaps: (first_step, count) of every telemetry gap recorded in the log;
    damage: None for an intact file;
    journal: a rig log's journalled kernel inputs of its dropped samples (``record_layout.INPUT_DTYPE``,
    in step order), None when the log has no journal (a simulation, a rig that dropped nothing);
    journal_lost: inputs of dropped samples the rig's full journal had no room for.
    """

    source: str
    samples: np.ndarray
    events: np.ndarray
    config: Config
    scenario: dict[str, Any]
    metadata: dict[str, Any] = attrs.field(factory=dict)
    windows: list[tuple[np.ndarray, np.ndarray, bool] | None] = attrs.field(factory=list)
    gaps: list[tuple[int, int]] = attrs.field(factory=list)
    damage: Damage | None = None
    journal: np.ndarray | None = None
    journal_lost: int = 0

    @property
    def simulated(self) -> bool:
        """True when the log holds the exogenous inputs and true state (closed-loop resimulation is exact)."""
        return bool(self.metadata.get("simulated", False))

    @property
    def origin(self) -> str | None:
        """What made the run: ``simulation``, ``rig`` (the externally driven step), or None when unrecorded."""
        value = self.metadata.get("source")
        return value if isinstance(value, str) else None

    @property
    def rig(self) -> dict[str, Any] | None:
        """A rig log's statement of what it lacks and how it was written (run record ``rig``), else None."""
        value = self.metadata.get("rig")
        return value if isinstance(value, dict) else None
