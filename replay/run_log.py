"""The replay layer's model of a recorded run: :class:`RunLog`, columns whatever file it came from.

Built from a reader's :class:`~mrac_telemetry.telemetry.decoded_log.DecodedLog` (``.mcap`` /
``.rrd``, :meth:`RunLog.from_decoded`), from an in-memory
:class:`mrac_telemetry.loop.RunResult` (:meth:`RunLog.from_result`), or from a seed CSV
(:mod:`replay.seed_csv_reader`, reconstructed by :mod:`replay.seed_csv_reconstruction`).
Pick the reader for a file with :func:`replay.loader.load`.
"""

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import attrs
import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.record_layout import (
    EVENT_DTYPE,
    EVENT_KIND_NAMES,
    EXO_DTYPE,
    MODE_NAMES,
    RESET_KINDS,
    STRATEGY_NAMES,
    TERM_NAMES,
    reason_names,
)
from mrac_telemetry.scenarios import Label, Scenario
from mrac_telemetry.telemetry.decoded_log import Damage, DecodedLog

from .columns import PADDING_FIELDS, check_block_size, columns_of

SIMULATION_FIELDS = ("x", "a_p", "b_p", "bias", "noise", "disturbance", "x_actuator", "x_sensor", "dropout", "delay")
EXO_FIELDS = ("r", "bias", "noise", "disturbance", "a_p", "b_p", "u_limit", "age", "dropout", "overrun", "delay")


@attrs.frozen(eq=False)
class RunLog:
    """A recorded run as columns, whatever file it came from.

    samples: structured array of ``record_layout.sample_dtype(p)`` in step order; events:
    ``record_layout.EVENT_DTYPE``; labels: the ground truth; ``recorded``: the sample fields
    read from the file; ``reconstructed``: the others that carry meaning, and how each
    was obtained. ``theta_entering``/``freeze_entering`` are set for logs that do not
    carry the controller state (seed CSV): replay injects them (forced replay).
    """

    source: str
    format: str
    samples: np.ndarray
    events: np.ndarray
    config: Config
    scenario: dict[str, Any] = attrs.field(factory=dict)
    metadata: dict[str, Any] = attrs.field(factory=dict)
    labels: tuple[Label, ...] = ()
    simulated: bool = False
    recorded: frozenset[str] = frozenset()
    reconstructed: dict[str, str] = attrs.field(factory=dict)
    theta_entering: np.ndarray | None = None
    freeze_entering: np.ndarray | None = None
    windows: list = attrs.field(factory=list)
    gaps: list[tuple[int, int]] = attrs.field(factory=list)
    damage: Damage | None = None
    #: a rig log's journalled kernel inputs of its dropped samples (see DecodedLog.journal), and the lost count
    journal: np.ndarray | None = None
    journal_lost: int = 0

    # ------------------------------------------------------------------ shape

    @property
    def p(self) -> int:
        return self.samples.dtype["theta"].shape[0]

    @property
    def steps(self) -> int:
        return len(self.samples)

    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def origin(self) -> str | None:
        """What made the run: ``simulation``, ``rig``, ``memory``; None for a file that does not say (seed CSV)."""
        value = self.metadata.get("source")
        return value if isinstance(value, str) else None

    @property
    def is_rig(self) -> bool:
        """A rig recording (the externally driven step): no true plant, no exogenous inputs, ``elapsed`` measured."""
        return self.origin == "rig"

    @property
    def rig(self) -> dict[str, Any] | None:
        """A rig log's run-record statement (what it lacks, the writer's priority and stall), else None."""
        value = self.metadata.get("rig")
        return value if isinstance(value, dict) else None

    @property
    def forced(self) -> bool:
        """True when replay must inject the recorded estimate (the log lacks the controller state)."""
        return self.theta_entering is not None

    @property
    def declared_steps(self) -> int | None:
        """Steps the log says it recorded (run record, summary, or a known scenario's length); None when unknown."""
        from mrac_telemetry.telemetry.log_checks import declared_steps

        if "declared_steps" in self.metadata:
            return self.metadata["declared_steps"]
        if self.format == "memory":
            return self.steps
        return declared_steps(self.metadata, self.metadata.get("summary") or None)

    @property
    def contiguous(self) -> int:
        """Number of leading samples whose step equals their index (replay stops at a gap)."""
        steps = self.samples["step"]
        bad = np.flatnonzero(steps != np.arange(len(steps)))
        return int(bad[0]) if len(bad) else len(steps)

    @property
    def reset_events(self) -> np.ndarray:
        return self.events[np.isin(self.events["kind"], list(RESET_KINDS))]

    @property
    def name(self) -> str:
        return Path(self.source).name if self.format != "memory" else self.source

    # ------------------------------------------------------------------ columns

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """Dict-of-columns view: one 1-D array per scalar field, vectors split as theta_0, theta_1, ..."""
        return columns_of(self.samples)

    def named_codes(self) -> dict[str, tuple[np.ndarray, list[str]]]:
        """The integer-coded columns as (codes into names, names): ``mode_name`` (NORMAL, HOLD,
        FALLBACK) and ``reason_names`` (the sample's reason bits joined by '+', '' for none)."""
        modes = [MODE_NAMES[k] for k in sorted(MODE_NAMES)]
        mode_codes = np.searchsorted(sorted(MODE_NAMES), self.samples["mode"]).astype(np.int32)
        bits, reason_codes = np.unique(self.samples["reason"], return_inverse=True)
        reasons = ["+".join(reason_names(int(b))) for b in bits]
        return {"mode_name": (mode_codes, modes), "reason_names": (reason_codes.astype(np.int32), reasons)}

    def iter_blocks(self, n: int):
        """The samples in consecutive blocks of ``n`` (views; the last may be shorter). For a file too
        long to load whole, :func:`replay.log_blocks.iter_column_blocks` reads it block by block."""
        check_block_size(n)
        for k in range(0, len(self.samples), n):
            yield self.samples[k : k + n]

    def to_pandas(self):
        """The samples as a pandas DataFrame indexed by step (columns as in :attr:`columns`, plus the
        categorical ``mode_name`` and ``reason_names`` beside their integer codes)."""
        import pandas as pd

        cols = self.columns
        frame = pd.DataFrame({k: v for k, v in cols.items() if k != "step"}, index=pd.Index(cols["step"], name="step"))
        for name, (codes, names) in self.named_codes().items():
            frame[name] = pd.Categorical.from_codes(codes, categories=names)
        frame.attrs.update(self.describe())
        return frame

    def to_arrow(self):
        """The samples as a pyarrow Table (``mode_name``, ``reason_names`` dictionary-encoded); config,
        scenario and provenance in the schema metadata."""
        import pyarrow as pa

        table = pa.table(self.columns)
        for name, (codes, names) in self.named_codes().items():
            table = table.append_column(name, pa.DictionaryArray.from_arrays(pa.array(codes), pa.array(names)))
        meta = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in self.describe().items()}
        meta["config_toml"] = self.config.to_toml()
        return table.replace_schema_metadata({k.encode(): v.encode() for k, v in meta.items()})

    def events_frame(self):
        """The events as a pandas DataFrame: the record's scalars, the weighted score terms as
        ``c_error`` ... ``c_excitation`` (the samples' names), theta before/after truncated to p, and
        categorical ``kind_name``, ``strategy_name``, ``mode_before_name``, ``mode_after_name``."""
        import pandas as pd

        rows = []
        for ev in self.events:
            row = {name: ev[name] for name in EVENT_DTYPE.names if EVENT_DTYPE[name].shape == ()}
            row["reasons"] = ",".join(reason_names(int(ev["reason"])))
            for term, v in zip(TERM_NAMES, ev["terms"]):
                row[f"c_{term}"] = v
            for vec in ("theta_before", "theta_after"):
                for i in range(self.p):
                    row[f"{vec}_{i}"] = ev[vec][i]
            rows.append(row)
        columns = [n for n in EVENT_DTYPE.names if EVENT_DTYPE[n].shape == ()] + ["reasons"]
        columns += [f"c_{term}" for term in TERM_NAMES]
        columns += [f"{vec}_{i}" for vec in ("theta_before", "theta_after") for i in range(self.p)]
        frame = pd.DataFrame(rows, columns=columns)
        for column, code_column, names in (
            ("kind_name", "kind", EVENT_KIND_NAMES),
            ("strategy_name", "strategy", STRATEGY_NAMES),
            ("mode_before_name", "mode_before", MODE_NAMES),
            ("mode_after_name", "mode_after", MODE_NAMES),
        ):
            codes = frame[code_column].astype(int) if len(frame) else []
            frame[column] = pd.Categorical(
                [names.get(c, str(c)) for c in codes], categories=[names[k] for k in sorted(names)]
            )
        return frame

    def describe(self) -> dict[str, Any]:
        """Provenance: source, format, config name and hash, scenario, ground truth, damage."""
        return {
            "source": self.source,
            "format": self.format,
            "config_name": self.config.name,
            "config_hash": self.config.hash,
            "scenario": self.scenario.get("name"),
            "steps": self.steps,
            "dt": self.dt,
            "simulated": self.simulated,
            "origin": self.origin,
            "labels": [label.to_dict() for label in self.labels],
            "reconstructed": dict(self.reconstructed),
            "damage": None if self.damage is None else self.damage.statement,
        }

    # ------------------------------------------------------------------ simulated runs

    def exogenous(self) -> np.ndarray:
        """The recorded exogenous inputs of a simulated run, one EXO_DTYPE row per step."""
        if not self.simulated:
            what = "a rig recording: its plant was real" if self.is_rig else "not a simulated run"
            raise LogFormatError(f"the log holds no exogenous inputs ({what})", path=self.source)
        exo = np.zeros(self.contiguous, EXO_DTYPE)
        for name in EXO_FIELDS:
            exo[name] = self.samples[name][: len(exo)]
        return exo

    def scenario_for_replay(self) -> Scenario:
        """The recorded run's scenario rebuilt from its samples (inputs, plant schedule, poles)."""
        meta = self.scenario
        return Scenario(
            name=str(meta.get("name", "recorded")),
            seed=int(meta.get("seed", 0)),
            dt=self.dt,
            exo=self.exogenous(),
            labels=self.labels,
            description=f"replayed from {self.source}",
            actuator_tau=float(meta.get("actuator_tau", 0.0)),
            sensor_tau=float(meta.get("sensor_tau", 0.0)),
        )

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_decoded(cls, run: DecodedLog, fmt: str) -> "RunLog":
        """Wrap what a reader decoded from an MCAP or RRD file."""
        simulated = run.simulated
        recorded = set(run.samples.dtype.names) - set(PADDING_FIELDS)
        if not simulated:
            recorded -= set(SIMULATION_FIELDS)
        return cls(
            source=run.source,
            format=fmt,
            samples=run.samples,
            events=run.events,
            config=run.config,
            scenario=dict(run.scenario),
            metadata=dict(run.metadata),
            labels=labels_from_metadata(run.scenario.get("labels", ())),
            simulated=simulated,
            recorded=frozenset(recorded),
            windows=list(run.windows),
            gaps=list(run.gaps),
            damage=run.damage,
            journal=run.journal,
            journal_lost=run.journal_lost,
        )

    @classmethod
    def from_result(cls, result, name: str | None = None) -> "RunLog":
        """An in-memory run (``mrac_telemetry.loop.simulate``) as a log."""
        scenario = result.scenario
        return cls(
            source=name or f"memory:{scenario.name}",
            format="memory",
            samples=result.samples,
            events=result.events,
            config=result.config,
            scenario=scenario.to_metadata(),
            metadata={"simulated": True, "source": "memory"},
            labels=tuple(scenario.labels),
            simulated=True,
            recorded=frozenset(set(result.samples.dtype.names) - set(PADDING_FIELDS)),
        )


def labels_from_metadata(items: Iterable[Any]) -> tuple[Label, ...]:
    out = []
    for item in items:
        if isinstance(item, Label):
            out.append(item)
        else:
            out.append(Label(float(item["start"]), float(item["end"]), str(item["kind"]), str(item["expect"])))
    return tuple(out)
