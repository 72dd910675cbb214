"""The MCAP archive of a run, written with bounded memory: :class:`McapSink` (read back by :mod:`.mcap_reader`).

Channels (all protobuf):

* ``/mrac/sample`` -- ``mrac.Sample``, one message per kept sample at log time
  step * dt_ns (Foxglove's Plot panel plots its fields against message time);
* ``/mrac/event`` -- ``mrac.Event``, the kernel event record plus names, contributions,
  thresholds and the reason line;
* ``/mrac/event_window`` -- ``mrac.EventWindow``, an event's pre/post sample windows,
  written once the post window has filled (or the run ended: then marked partial);
* ``/mrac/log`` -- ``foxglove.Log``, the reason line of every event (Foxglove's and
  Rerun's log views show it as is);
* ``/mrac/inputs`` -- ``mrac.InputBlock``, a rig's journalled kernel inputs (step, y, r, elapsed)
  of the samples its ring dropped, and the inputs its full journal lost (only in such a log)
* ``/mrac/limits`` -- ``mrac.Limits``, the run's static thresholds and bounds (score_on,
  score_off, plant.control_limit, θ bounds and θ_s), once at the first and once at the last
  sample's time, so a Plot panel draws them as lines across the run (docs/foxglove-layout.json).

Log times are ``log_time_origin_ns + step * dt_ns``: the origin is 0 (deterministic) unless
the run was anchored at a wall-clock start (``run --start-time``, recorded in ``mrac.run``).
Readers use the steps in the payloads, never the log times.

Metadata records ``mrac.run``, ``mrac.config`` (TOML and sha256), ``mrac.scenario`` and
``mrac.ground_truth`` are written before the first chunk, ``mrac.summary`` at the end; the
config file is also attached as ``config.toml``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..record_layout import MODE_NAMES
from ..telemetry.events import EventWindow, TypedEvent
from ..telemetry.sink import RunInfo, RunSummary, interruption_statement
from . import protobuf as pb
from .mcap_format import ChunkWriter

SAMPLE_TOPIC = "/mrac/sample"
EVENT_TOPIC = "/mrac/event"
WINDOW_TOPIC = "/mrac/event_window"
LOG_TOPIC = "/mrac/log"
LIMITS_TOPIC = "/mrac/limits"
INPUTS_TOPIC = "/mrac/inputs"

_LOG_LEVEL = {"INFO": pb.LOG_INFO, "WARN": pb.LOG_WARNING, "ERROR": pb.LOG_ERROR}


def _json_values(data: dict[str, Any]) -> dict[str, str]:
    return {key: json.dumps(value, sort_keys=True) for key, value in data.items()}


class McapSink:
    """Writes one run to an MCAP file with bounded memory (one chunk buffer per kind).

    zstd at ``telemetry.mcap_level`` (``level`` overrides it), -1 by default: on noisy float
    telemetry compression is what bounds the writer, and -1 is about 1.3x as fast as level 1
    (2x as fast as 3) for files about 1% larger (see the config key).
    """

    def __init__(self, path: str | Path, *, level: int | None = None):
        self.path = Path(path)
        self.level = level
        self._writer: ChunkWriter | None = None

    def open(self, info: RunInfo) -> None:
        cfg = info.config
        tel = cfg.telemetry
        self._info = info
        self._dt_ns = np.uint64(info.dt_ns)
        self._origin = int(info.log_time_origin_ns)
        self._first_step: int | None = None
        self._last_step: int | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        w = self._writer = ChunkWriter(
            self._file,
            chunk_size=tel.mcap_chunk_size,
            compression=tel.mcap_compression,
            level=tel.mcap_level if self.level is None else self.level,
            library=f"mrac-telemetry {__version__}",
        )
        layout = pb.sample_layout(info.p)
        meta = {"p": str(info.p), "sample_schema_version": str(info.metadata()["sample_schema_version"])}
        sample_schema = w.add_schema(pb.SAMPLE_MESSAGE, "protobuf", pb.schema_data(pb.SAMPLE_MESSAGE))
        event_schema = w.add_schema(pb.EVENT_MESSAGE, "protobuf", pb.schema_data(pb.EVENT_MESSAGE))
        window_schema = w.add_schema(pb.WINDOW_MESSAGE, "protobuf", pb.schema_data(pb.WINDOW_MESSAGE))
        log_schema = w.add_schema(pb.LOG_MESSAGE, "protobuf", pb.schema_data(pb.LOG_MESSAGE))
        limits_schema = w.add_schema(pb.LIMITS_MESSAGE, "protobuf", pb.schema_data(pb.LIMITS_MESSAGE))
        self._samples = w.add_channel(SAMPLE_TOPIC, "protobuf", sample_schema, meta, layout=layout)
        # the compiled encoder loaded now, on the opening thread: at a rig writer's first block it held
        # the GIL ~70 ms (numba's cache load) while the caller's loop waited for its turns
        layout.encode(np.zeros(1, layout.dtype))
        self._events = w.add_channel(EVENT_TOPIC, "protobuf", event_schema, meta)
        self._windows = w.add_channel(WINDOW_TOPIC, "protobuf", window_schema, meta)
        self._log = w.add_channel(LOG_TOPIC, "protobuf", log_schema)
        self._limits = w.add_channel(LIMITS_TOPIC, "protobuf", limits_schema)
        self._limits_data = pb.limits_message(run_limits(cfg))
        self._layout = layout
        self._inputs: int | None = None  # the journal's channel, registered at its first block
        self._input_blocks = 0
        toml = cfg.to_toml()
        w.add_metadata("mrac.run", _json_values(info.metadata()))
        w.add_metadata("mrac.config", {"toml": toml, "sha256": cfg.hash})
        w.add_metadata("mrac.scenario", {"json": json.dumps(info.scenario, sort_keys=True)})
        w.add_metadata("mrac.ground_truth", {"labels": json.dumps(info.scenario.get("labels", []), sort_keys=True)})
        w.add_attachment("config.toml", "application/toml", toml.encode("utf-8"))
        self._file.flush()  # a file cut before its first chunk still says what run it is

    def _time(self, step: int) -> int:
        return self._origin + int(step) * int(self._dt_ns)

    def write_samples(self, samples: np.ndarray) -> None:
        if len(samples) == 0:
            return
        steps = samples["step"].astype(np.uint64)
        if self._first_step is None:
            self._first_step = int(steps[0])
            self._writer.add_message(self._limits, self._time(self._first_step), self._limits_data, 0)
        self._last_step = int(steps[-1])
        times = steps * self._dt_ns + np.uint64(self._origin)
        self._writer.write_fixed(self._samples, samples, times, (steps & 0xFFFFFFFF).astype(np.uint32))

    def write_event(self, event: TypedEvent) -> None:
        msg = pb.event_to_message(
            event.record[0],
            index=event.index,
            t_ns=event.t_ns,
            kind_name=event.kind_name,
            strategy_name=event.strategy_name,
            mode_before_name=_mode_name(event.record["mode_before"][0]),
            mode_after_name=_mode_name(event.record["mode_after"][0]),
            persistence_s=event.persistence_s,
            dwell_s=event.dwell_s,
            config_hash=event.config_hash,
            description=event.description,
            p=self._info.p,
            reason_names=list(event.reason_names),
            contributions=[{"name": k, "value": v, "flag": k in event.crossed} for k, v in event.contributions.items()],
            thresholds=[_threshold(k, v) for k, v in event.thresholds.items()],
        )
        t_ns = self._origin + event.t_ns
        self._writer.add_message(self._events, t_ns, msg.SerializeToString(), event.index)
        level = _LOG_LEVEL.get(event.severity, pb.LOG_INFO)
        self._writer.add_message(
            self._log,
            t_ns,
            pb.log_message(t_ns, level, f"t={event.t_ns / 1e9:.2f} s {event.description}"),
            event.index,
        )

    def write_window(self, event: TypedEvent, window: EventWindow) -> None:
        header = {
            "event_index": event.index,
            "step": event.step,
            "kind": event.kind,
            "partial": window.partial,
            "pre_expected": window.pre_expected,
            "post_expected": window.post_expected,
        }
        self._writer.add_message(
            self._windows,
            self._origin + event.t_ns,
            pb.encode_window(header, window.pre, window.post, self._layout),
            event.index,
        )

    def write_inputs(self, inputs: np.ndarray, lost: int) -> None:
        """A rig's journalled kernel inputs of dropped samples (``record_layout.INPUT_DTYPE``), one
        ``mrac.InputBlock``; the channel exists only in a log that dropped samples."""
        w = self._writer
        if self._inputs is None:
            schema = w.add_schema(pb.INPUT_BLOCK_MESSAGE, "protobuf", pb.schema_data(pb.INPUT_BLOCK_MESSAGE))
            self._inputs = w.add_channel(INPUTS_TOPIC, "protobuf", schema)
        step = int(inputs["step"][0]) if len(inputs) else (self._last_step or 0)
        w.add_message(self._inputs, self._time(step), pb.encode_input_block(inputs, lost), self._input_blocks)
        self._input_blocks += 1

    def close(self, summary: RunSummary) -> None:
        if self._writer is None:
            return
        if self._last_step is not None and self._last_step != self._first_step:
            self._writer.add_message(self._limits, self._time(self._last_step), self._limits_data, 1)
        if summary.interrupted is not None:  # the closing line Foxglove's log panel shows
            t_ns = self._time(int(summary.interrupted["at_step"]))
            text = interruption_statement(summary.interrupted)
            self._writer.add_message(self._log, t_ns, pb.log_message(t_ns, pb.LOG_WARNING, text, name="mrac.run"))
        self._writer.add_metadata("mrac.summary", _json_values(summary.to_dict()))
        self._writer.finish()
        self._file.close()
        self._writer = None

    def abort(self) -> None:
        """Stop without a summary (the file stays readable up to its last chunk)."""
        if self._writer is not None:
            try:
                self._writer.flush()
            finally:
                self._writer.close_workers()
                self._file.close()
                self._writer = None


def run_limits(cfg) -> dict:
    """The static thresholds and bounds of a run under ``cfg`` (the fields of ``mrac.Limits``)."""
    return {
        "score_on": float(cfg.supervisor.score_on),
        "score_off": float(cfg.supervisor.score_off),
        "control_limit": float(cfg.plant.control_limit),
        "theta_lower": [float(v) for v in cfg.adaptation.lower],
        "theta_upper": [float(v) for v in cfg.adaptation.upper],
        "theta_safe": [float(v) for v in cfg.theta_safe],
    }


def _mode_name(code) -> str:
    return MODE_NAMES.get(int(code), str(int(code)))


def _threshold(name: str, value) -> dict:
    if isinstance(value, str):
        return {"name": name, "text": value}
    return {"name": name, "value": float(value)}
