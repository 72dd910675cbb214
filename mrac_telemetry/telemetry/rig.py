"""Recording a rig: the externally driven step's samples and events written as a run log.

:class:`RigRecorder` wires a :class:`~mrac_telemetry.loop.ControlLoop`'s rings to the same
:class:`~.writer.TelemetryWriter`, typed events, windows and MCAP/Rerun sinks as a simulated
run (:func:`.recorder.record_run`); :class:`~mrac_telemetry.step_api.StepController` uses it
when given ``record_to``. The step never waits for it: the writer thread takes the ring heads
itself, a full ring drops and counts samples (the overflow policy ``drop``; a rig has a
deadline) and the kernel writes the in-band telemetry-gap record when room returns.

The log says ``source = rig`` and ``simulated = false``, and its run record's ``rig`` entry
states what a rig log cannot hold: no true plant state and no exogenous inputs (those sample
fields are NaN or 0), the actuator limit in force is ``plant.control_limit`` only
(``u_limit`` = inf) and the measurement age 0. What it does hold are the kernel's inputs
(y, r, u_limit, age and the overrun flag, with ``elapsed``, the caller's measured cycle
time that set it), so ``replay verify`` re-runs the kernel on them bit for bit.

Pre/post sample windows are cut for the supervisor's decisions only (``window_kinds`` in the run
record, which the readers follow: an overrun's or gap's window is None, not missing); a simulated
run's log keeps windows for every event, as before.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np

from ..config import Config
from ..errors import ConfigError, TelemetryError
from ..loop import ControlLoop
from ..output_paths import check_run_folder, clear_partials, commit_run
from ..record_layout import DECISION_KINDS, EV_TELEMETRY_GAP, EVENT_KIND_NAMES
from ..rings import RING_DROPPED, RING_HEAD
from ..scenarios import Label
from ..sinks.read import partial_path
from .recorder import _file_sinks
from .sink import RunInfo, source_date_epoch
from .writer import TelemetryWriter

RIG_SOURCE = "rig"
#: Sample fields a rig log cannot hold (NaN or 0): the true plant and the simulation's exogenous inputs.
RIG_LACKS = {
    "true_state": ["x", "x_actuator", "x_sensor"],
    "exogenous_inputs": ["a_p", "b_p", "bias", "noise", "disturbance", "dropout", "delay"],
}
#: The event kinds a rig log cuts pre/post windows for: the supervisor's decisions. An overrun, gap or
#: sensor flag has none: its evidence is the samples themselves, and cutting 2 s + 2 s windows (1.3 MB
#: at 1 kHz) per overrun on the writer thread made the caller's next cycles late, and so more overruns.
RIG_WINDOW_KINDS = DECISION_KINDS
#: nice value the writer thread is lowered to (best effort: Linux sets it per thread)
WRITER_NICE = 10


@attrs.frozen
class WriterStall:
    """Test hook: the writer thread sleeps ``seconds`` once, in its sink path, as a stalled disk
    would hold it, when it first takes a block holding step ``at_step`` or later."""

    seconds: float
    at_step: int = 0

    def __attrs_post_init__(self) -> None:
        if not (isinstance(self.seconds, (int, float)) and self.seconds >= 0 and np.isfinite(self.seconds)):
            raise ConfigError(f"stall_writer: seconds must be a finite number >= 0 (got {self.seconds!r})")
        if isinstance(self.at_step, bool) or not isinstance(self.at_step, int) or self.at_step < 0:
            raise ConfigError(f"stall_writer: at_step must be an integer >= 0 (got {self.at_step!r})")


def writer_stall(value: float | WriterStall | None) -> WriterStall | None:
    """``stall_writer`` as given to StepController: seconds (from the first sample), a WriterStall, or none."""
    if value is None or isinstance(value, WriterStall):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"stall_writer must be seconds or a WriterStall (got {value!r})")
    return WriterStall(float(value)) if value else None


@attrs.frozen
class RigSummary:
    """What a rig recording wrote, returned by ``StepController.close()``."""

    out_dir: Path
    files: tuple[str, ...]
    steps: int  # steps the controller ran
    samples_written: int
    samples_dropped: int
    gaps: tuple[tuple[int, int], ...]  # (first step, samples lost) of every telemetry gap
    events: int  # event records written (decisions, gaps, overruns, ...)
    events_lost: int  # events the kernel's event ring overwrote before the writer took them
    writer_priority: dict[str, Any]
    writer_stalled_seconds: float
    ended_by: str | None  # None: closed normally; else the exception that ended the loop
    inputs_journalled: int = 0  # kernel inputs of dropped samples written to the log's journal
    inputs_lost: int = 0  # inputs of dropped samples the full journal had no room for

    def text(self) -> str:
        gaps = ", ".join(f"{count} from step {first}" for first, count in self.gaps) or "none"
        line = (
            f"rig recording in {self.out_dir}: {', '.join(self.files)}; {self.steps} steps, "
            f"{self.samples_written} samples written, {self.samples_dropped} dropped (gaps: {gaps}), "
            f"{self.events} events" + (f", {self.events_lost} events LOST" if self.events_lost else "")
        )
        if self.samples_dropped:
            line += f"; inputs of dropped samples journalled: {self.inputs_journalled}"
            if self.inputs_lost:
                line += f", {self.inputs_lost} LOST (journal full: those gaps cannot be re-derived)"
        if self.ended_by:
            line += f"; the loop ended by {self.ended_by}"
        return line


def lower_priority(native_id: int | None) -> dict[str, Any]:
    """Lower the writer thread below the caller's loop where the OS allows it; say what happened."""
    out: dict[str, Any] = {"requested_nice": WRITER_NICE, "applied": False}
    if native_id is None or not sys.platform.startswith("linux") or not hasattr(os, "setpriority"):
        out["detail"] = f"per-thread priority is not set on {sys.platform}: the writer runs at the caller's"
        return out
    try:
        before = os.getpriority(os.PRIO_PROCESS, native_id)
        os.setpriority(os.PRIO_PROCESS, native_id, max(before, min(19, before + WRITER_NICE)))
        after = os.getpriority(os.PRIO_PROCESS, native_id)
    except OSError as exc:
        out["detail"] = f"setpriority failed: {exc.strerror}"
        return out
    out.update(applied=after > before, nice_before=before, nice_after=after)
    out["detail"] = f"writer thread nice {before} -> {after} (the caller's loop keeps nice {before})"
    return out


def rig_scenario(cfg: Config, name: str, labels: Sequence[Label]) -> dict[str, Any]:
    """The scenario record of a rig run: no generated inputs, the ground truth the caller knows."""
    return {
        "name": name,
        "seed": None,
        "dt": cfg.dt,
        "description": "rig: externally driven step (the plant's I/O outside the kernel)",
        "actuator_tau": 0.0,
        "sensor_tau": 0.0,
        "labels": [label.to_dict() for label in labels],
    }


class RigRecorder:
    """The writer thread and file sinks of one rig recording of ``loop`` (see the module doc)."""

    def __init__(
        self,
        loop: ControlLoop,
        out_dir: str | Path,
        *,
        rrd: bool = True,
        stall: WriterStall | None = None,
        force: bool = False,
        name: str = RIG_SOURCE,
        labels: Sequence[Label] = (),
    ):
        self.loop = loop
        self.cfg = loop.cfg
        self.out_dir = check_run_folder(out_dir, force=force, label="record_to")
        self.stall = stall
        self.name = name
        self.labels = tuple(labels)
        self.rrd = rrd
        self._writer: TelemetryWriter | None = None
        self._names: list[str] = []
        self._start = 0.0
        self.priority: dict[str, Any] = {}

    def open(self) -> None:
        clear_partials(self.out_dir)
        self._names, sinks = _file_sinks(self.out_dir, self.rrd, True, live=True)
        loop = self.loop
        writer = TelemetryWriter(self.cfg, sinks, window_kinds=RIG_WINDOW_KINDS)
        writer.follow(
            loop.ring,
            loop.ring_control,
            loop.events,
            loop.event_control,
            stall=self.stall,
            inputs=loop.inputs,
            input_control=loop.input_control,
        )
        writer.start()  # waits for open(); its thread id is known now
        self.priority = lower_priority(writer.native_id)
        rig = {
            "overflow": "drop",
            "lacks": RIG_LACKS,
            "lacks_statement": (
                "a rig log holds no true plant state and no exogenous inputs (those sample fields are NaN or 0); "
                "u_limit is inf (only plant.control_limit applies) and the measurement age 0; "
                "elapsed is the caller's measured cycle time that set the overrun flag"
            ),
            "writer_priority": self.priority,
            "input_journal": {
                "capacity": len(loop.inputs),
                "bytes": loop.inputs.nbytes,
                "topic": "/mrac/inputs",
                "statement": (
                    "the kernel inputs (step, y, r, elapsed) of every sample the ring dropped are journalled "
                    "(/mrac/inputs in the .mcap, mrac/inputs in the .rrd); inputs beyond the journal's capacity "
                    "are counted lost (their gap is unrecoverable)"
                ),
            },
            "simulated_writer_stall": None if self.stall is None else attrs.asdict(self.stall),
            "windows_statement": (
                "pre/post sample windows are recorded for the supervisor's decisions only (window_kinds); "
                "overruns, telemetry gaps and sensor flags have none (their samples are all in the log)"
            ),
        }
        window_kinds = sorted(EVENT_KIND_NAMES[kind] for kind in RIG_WINDOW_KINDS)
        info = RunInfo(
            self.cfg,
            rig_scenario(self.cfg, self.name, self.labels),
            None,
            simulated=False,
            source=RIG_SOURCE,
            extra={"rig": rig, "window_kinds": window_kinds},
        )
        try:
            writer.open(info)
        except BaseException:
            writer.abort()
            raise
        self._writer = writer
        self._start = time.perf_counter()

    def close(self, ended_by: BaseException | None = None) -> RigSummary:
        """Finish both files (summary, footer) and commit them; ``ended_by``: the loop stopped on an exception."""
        writer, self._writer = self._writer, None
        if writer is None:
            raise TelemetryError(f"the rig recording in {self.out_dir} is already closed")
        loop = self.loop
        steps = int(loop.state["k"][0])
        interrupted = None
        if ended_by is not None:
            what = f"{type(ended_by).__name__}: {ended_by}"[:200]
            interrupted = {"signal": f"an exception ({what})", "at_step": steps, "steps_planned": None}
        wall = None if source_date_epoch() is not None else time.perf_counter() - self._start
        try:
            _, events = writer.finish(
                int(loop.ring_control[RING_HEAD]),
                int(loop.ring_control[RING_DROPPED]),
                loop.ring_control,
                int(loop.state["mode"][0]),
                wall,
                interrupted=interrupted,
                rig=lambda: {
                    "events_lost": writer.events_lost,
                    "writer_stalled_seconds": writer.stalled_seconds,
                    "inputs_journalled": writer.inputs_journalled,
                    "inputs_lost": writer.inputs_lost,
                },
            )
        except TelemetryError as exc:
            left = ", ".join(partial_path(name).name for name in self._names)
            raise TelemetryError(
                f"{exc}; the rig ran {steps} steps and its files were left unfinished in {self.out_dir}: {left} "
                "(readable up to where writing stopped, the loss stated)"
            ) from exc
        commit_run(self.out_dir, self._names)
        gaps = events[events["kind"] == EV_TELEMETRY_GAP]
        return RigSummary(
            out_dir=self.out_dir,
            files=tuple(self._names),
            steps=steps,
            samples_written=int(loop.ring_control[RING_HEAD]),
            samples_dropped=int(loop.ring_control[RING_DROPPED]),
            gaps=tuple((int(g["step"]), int(g["count"])) for g in gaps),
            events=len(events),
            events_lost=writer.events_lost,
            writer_priority=self.priority,
            writer_stalled_seconds=writer.stalled_seconds,
            ended_by=None if interrupted is None else interrupted["signal"],
            inputs_journalled=writer.inputs_journalled,
            inputs_lost=writer.inputs_lost,
        )

    def abort(self) -> None:
        """Stop without a summary (the ``.partial`` files stay, readable, their loss stated)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()

    @property
    def is_open(self) -> bool:
        return self._writer is not None
