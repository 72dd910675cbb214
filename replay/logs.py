"""Readers: every log the project knows, loaded into one columnar :class:`RunLog`.

* ``.mcap`` / ``.rrd`` -- the project's own logs, through ``mrac_telemetry.sinks.mcap.read_mcap``
  and ``mrac_telemetry.sinks.rerun.read_rrd`` (a ``RecordedRun``: full sample records,
  kernel events, config, scenario, ground truth);
* ``.csv`` -- the seed lesson's 15-column log as written by any of its five reference
  programs (same header, different float formatting: Python ``repr``, C++ ``ostream`` and
  Java ``%.12g`` with 12 significant digits, MATLAB ``dlmwrite`` ``%.12g``, Mathematica
  ``Export`` of machine reals with forms like ``0.`` and ``1.2*^-9``);
* an in-memory :class:`mrac_telemetry.loop.RunResult` (:meth:`RunLog.from_result`).

Reconstruction of a seed CSV (what the file does not hold):

* **config** -- the one given, else the seed's (``builtin("seed")``): the five programs all
  run the seed's constants;
* **step, t** -- the row index k and t = k·dt; the file's ``time`` column must equal k·dt
  (to 1e-9 relative), which also checks that the config's dt is the file's;
* **measured output** -- y = tracking_error + x_model (the programs compute
  tracking_error = measured_x - x_model); phi = [y, r];
* **estimate entering a step** (``theta_entering``) -- the previous row's (kx_hat, kr_hat),
  and theta_safe of the config before the first row: the rows hold the estimate after the
  step (after a reset, when one happened);
* **freeze state entering a step** (``freeze_entering``) -- the freeze counter the programs
  decrement: the number of consecutive ``frozen`` rows starting at the previous row (a
  reset sets the counter to int(freeze_time/dt) and each later step decrements it, so a
  counter of n entering step k leaves exactly rows k-1 .. k+n-2 frozen); 0 when the
  previous row is not frozen;
* **E** -- error_rms squared (the file holds sqrt(E));
* **theta_dot, u_cmd, R, the score terms, dead-zone and projection flags, persistence
  and dwell counters, mode, reason bits** -- from the law and monitors: one forced replay
  of the kernel's own step over the file's inputs, under the log's config, with the two
  entering states above injected (:mod:`mrac_telemetry.kernel.forced`);
* **u_limit = inf, age = 0, no overrun** -- the seed runs have no time-varying actuator
  limit, no measurement delay and no timing overruns;
* **reset events** -- at every rising edge of ``alarm`` (the seed's supervisor raises the
  alarm exactly when it resets): kind soft reset, reason ``score``, the row's score,
  monitors, y, e, control and estimate after the reset; the estimate before the reset and
  the rate monitor are not in the file (NaN);
* **exogenous inputs and true plant parameters** -- not in the file (NaN): a CSV log is not
  ``simulated``, so closed-loop resimulation identifies a plant from it
  (:mod:`replay.identify`). The file's true plant state ``x`` is kept.
* **ground truth** -- the seed scenario's labels (bias 35-65 s, plant change at 75 s, weak
  excitation after 85 s) when the log spans the seed run's duration, else none, unless
  labels are given.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import attrs
import numpy as np

from mrac_telemetry.config import Config, builtin
from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.records import (
    EV_SOFT_RESET,
    EVENT_DTYPE,
    EXO_DTYPE,
    MODE_NORMAL,
    R_SCORE,
    RESET_KINDS,
    STRATEGY_CODES,
    sample_dtype,
)
from mrac_telemetry.scenarios import Label, Scenario
from mrac_telemetry.sinks.seed_csv import SEED_CSV_COLUMNS
from mrac_telemetry.telemetry.recorded import Damage, RecordedRun

SIMULATION_FIELDS = ("x", "a_p", "b_p", "bias", "noise", "disturbance", "x_actuator", "x_sensor", "dropout", "delay")
EXO_FIELDS = ("r", "bias", "noise", "disturbance", "a_p", "b_p", "u_limit", "age", "dropout", "overrun", "delay")
PADDING_FIELDS = ("_pad", "_pad2")

CSV_RECONSTRUCTED = {
    "step": "row index",
    "t": "row index x dt (the time column is checked against it)",
    "y": "tracking_error + x_model",
    "phi": "[y, reference]",
    "E": "error_rms squared",
    "theta_dot": "the adaptive law (forced kernel replay)",
    "u_cmd": "the control law before the limit (forced kernel replay)",
    "R": "the rate monitor (forced kernel replay)",
    "c_error": "score term (forced kernel replay)",
    "c_boundary": "score term (forced kernel replay)",
    "c_rate": "score term (forced kernel replay)",
    "c_saturation": "score term (forced kernel replay)",
    "c_excitation": "score term (forced kernel replay)",
    "cov_trace": "forced kernel replay",
    "mode": "forced kernel replay (the seed supervisor has no modes: NORMAL)",
    "persistence": "forced kernel replay",
    "dwell": "forced kernel replay",
    "reason": "forced kernel replay",
    "events": "forced kernel replay",
    "dead_zone": "forced kernel replay",
    "projection": "forced kernel replay",
    "sensor_invalid": "forced kernel replay",
    "override": "forced kernel replay",
    "u_limit": "inf (the seed run has no time-varying actuator limit)",
    "age": "0 (no measurement delay in the seed run)",
    "overrun": "0 (no timing overruns in the seed run)",
}
CSV_RECORDED = frozenset(
    {"r", "x_m", "u_act", "e", "theta", "J", "B", "lambda_min", "S", "alarm", "frozen", "x"}
)


@attrs.frozen(eq=False)
class RunLog:
    """A recorded run as columns, whatever file it came from.

    samples: structured array of ``records.sample_dtype(p)`` in step order; events:
    ``records.EVENT_DTYPE``; labels: the ground truth; ``recorded``: the sample fields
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
    def forced(self) -> bool:
        """True when replay must inject the recorded estimate (the log lacks the controller state)."""
        return self.theta_entering is not None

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
        out: dict[str, np.ndarray] = {}
        for name in self.samples.dtype.names:
            if name in PADDING_FIELDS:
                continue
            col = self.samples[name]
            if col.ndim == 1:
                out[name] = col
            else:
                for i in range(col.shape[1]):
                    out[f"{name}_{i}"] = col[:, i]
        return out

    def to_pandas(self):
        """The samples as a pandas DataFrame indexed by step (columns as in :attr:`columns`)."""
        import pandas as pd

        cols = self.columns
        frame = pd.DataFrame({k: v for k, v in cols.items() if k != "step"}, index=pd.Index(cols["step"], name="step"))
        frame.attrs.update(self.describe())
        return frame

    def to_arrow(self):
        """The samples as a pyarrow Table; config, scenario and provenance in the schema metadata."""
        import pyarrow as pa

        table = pa.table(self.columns)
        meta = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in self.describe().items()}
        meta["config_toml"] = self.config.to_toml()
        return table.replace_schema_metadata({k.encode(): v.encode() for k, v in meta.items()})

    def events_frame(self):
        """The events as a pandas DataFrame (vectors truncated to p)."""
        import pandas as pd

        from mrac_telemetry.records import EVENT_KIND_NAMES, reason_names

        rows = []
        for ev in self.events:
            row = {name: ev[name] for name in EVENT_DTYPE.names if EVENT_DTYPE[name].shape == ()}
            row["kind_name"] = EVENT_KIND_NAMES.get(int(ev["kind"]), str(int(ev["kind"])))
            row["reasons"] = ",".join(reason_names(int(ev["reason"])))
            for vec in ("terms",):
                for i, v in enumerate(ev[vec]):
                    row[f"{vec}_{i}"] = v
            for vec in ("theta_before", "theta_after"):
                for i in range(self.p):
                    row[f"{vec}_{i}"] = ev[vec][i]
            rows.append(row)
        return pd.DataFrame(rows)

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
            "labels": [label.to_dict() for label in self.labels],
            "reconstructed": dict(self.reconstructed),
            "damage": None if self.damage is None else self.damage.statement,
        }

    # ------------------------------------------------------------------ simulated runs

    def exogenous(self) -> np.ndarray:
        """The recorded exogenous inputs of a simulated run, one EXO_DTYPE row per step."""
        if not self.simulated:
            raise LogFormatError("the log holds no exogenous inputs (not a simulated run)", path=self.source)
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
    def from_recorded(cls, run: RecordedRun, fmt: str) -> "RunLog":
        """Wrap a reader's RecordedRun (MCAP or RRD)."""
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


# ============================================================================ seed CSV

_NUMBER_CHARS = frozenset("0123456789+-.eE")


def parse_number(text: str) -> float:
    """One CSV field of any of the seed's programs as a float; ValueError when it is not one.

    Accepts Python ``repr``, C/Java/MATLAB ``%g`` forms, Mathematica's ``0.`` and
    ``1.2*^-9`` exponent form, and the non-finite spellings nan/NaN, inf/Inf/Infinity.
    """
    s = text.strip()
    if "*^" in s:
        s = s.replace("*^", "e", 1)
    if not s:
        raise ValueError("empty field")
    if not _NUMBER_CHARS.issuperset(s):
        low = s.lstrip("+-").lower()
        if low not in ("nan", "inf", "infinity"):
            raise ValueError(s)
    return float(s)


def _split_lines(data: bytes) -> list[tuple[int, bytes, bool]]:
    """(byte offset, line without terminator, terminated?) for every line."""
    out = []
    pos = 0
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        if end < 0:
            out.append((pos, data[pos:].rstrip(b"\r"), False))
            break
        out.append((pos, data[pos:end].rstrip(b"\r"), True))
        pos = end + 1
    return out


def _header_fields(line: str) -> list[str]:
    import csv

    return [f.strip() for f in next(csv.reader([line]))]


def _seed_labels(steps: int, cfg: Config) -> tuple[Label, ...]:
    from mrac_telemetry.scenarios import make_scenario

    scenario = make_scenario("seed", cfg)
    return tuple(scenario.labels) if steps == scenario.steps else ()


def read_seed_csv(
    path: str | Path,
    config: Config | None = None,
    labels: Sequence[Label] | None = None,
) -> RunLog:
    """Load a seed 15-column CSV (any of the five programs' float formats) as a RunLog.

    Raises LogFormatError naming the file, line and column for a wrong header, a field
    that is not a number, a row with the wrong number of fields, or a time column that
    is not k·dt. A last line cut short without its line terminator (an interrupted write)
    is dropped and reported in ``damage``; every complete row is kept.
    """
    path = Path(path)
    cfg = builtin("seed") if config is None else config
    src = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"cannot read: {exc.strerror or exc}", path=src) from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    lines = _split_lines(data)
    while lines and not lines[-1][1].strip():
        lines.pop()  # trailing blank lines
    if not lines:
        raise LogFormatError("empty file (expected the seed's 15-column header)", path=src, offset=0)

    def text_of(offset: int, raw: bytes, line_no: int) -> str:
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise LogFormatError(f"line {line_no}: not UTF-8 text ({exc.reason})", path=src, offset=offset + exc.start) from None

    header_offset, header_raw, _ = lines[0]
    header = _header_fields(text_of(header_offset, header_raw, 1))
    expected = list(SEED_CSV_COLUMNS)
    if header != expected:
        for i, (got, want) in enumerate(zip(header, expected)):
            if got != want:
                raise LogFormatError(
                    f"line 1, column {i + 1}: expected header field {want!r}, got {got!r} "
                    f"(the seed's header is {','.join(expected)})",
                    path=src, offset=header_offset,
                )
        raise LogFormatError(
            f"line 1: expected the seed's {len(expected)} header fields, got {len(header)} "
            f"(the seed's header is {','.join(expected)})",
            path=src, offset=header_offset,
        )

    ncol = len(expected)
    rows: list[list[float]] = []
    damage = None
    body = lines[1:]
    for index, (offset, raw, terminated) in enumerate(body):
        line_no = index + 2
        text = text_of(offset, raw, line_no)
        fields = text.split(",")
        if len(fields) != ncol:
            last = index == len(body) - 1
            if last and not terminated and len(fields) < ncol:
                damage = Damage(
                    statement=(
                        f"line {line_no} is cut short ({len(fields)} of {ncol} fields, no line end): "
                        f"an interrupted write; that 1 sample (step {index}) is lost, the {index} rows before it are intact"
                    ),
                    bytes_lost=len(raw),
                    samples_lost=1,
                    first_bad_offset=offset,
                )
                break
            raise LogFormatError(f"line {line_no}: expected {ncol} fields, got {len(fields)}", path=src, offset=offset)
        values = []
        col_offset = offset
        for c, field in enumerate(fields):
            try:
                values.append(parse_number(field))
            except ValueError:
                raise LogFormatError(
                    f"line {line_no}, column {c + 1} ({expected[c]}): expected a number, got {field.strip()!r}",
                    path=src, offset=col_offset,
                ) from None
            col_offset += len(field.encode("utf-8")) + 1
        rows.append(values)
    if not rows:
        raise LogFormatError("no data rows after the header", path=src, offset=len(data))

    table = np.array(rows, dtype=np.float64)
    cols = {name: table[:, i] for i, name in enumerate(expected)}
    _check_csv_columns(cols, cfg, src, body)
    return _csv_runlog(src, cols, cfg, labels, damage)


def _check_csv_columns(cols: dict[str, np.ndarray], cfg: Config, src: str, body) -> None:
    n = len(cols["time"])
    expected_t = np.arange(n) * cfg.dt
    tol = 1e-9 * np.maximum(1.0, np.abs(expected_t))
    bad = np.flatnonzero(~(np.abs(cols["time"] - expected_t) <= tol))
    if len(bad):
        k = int(bad[0])
        raise LogFormatError(
            f"line {k + 2}, column 1 (time): expected {float(expected_t[k])!r} (step {k} at dt = {cfg.dt!r}), "
            f"got {float(cols['time'][k])!r}",
            path=src, offset=body[k][0],
        )
    for c, name in ((14, "alarm"), (15, "frozen")):
        bad = np.flatnonzero((cols[name] != 0.0) & (cols[name] != 1.0))
        if len(bad):
            k = int(bad[0])
            raise LogFormatError(
                f"line {k + 2}, column {c} ({name}): expected 0 or 1, got {float(cols[name][k])!r}",
                path=src, offset=body[k][0],
            )


def _freeze_entering(frozen: np.ndarray) -> np.ndarray:
    """Counter entering step k = length of the run of frozen rows starting at row k-1."""
    n = len(frozen)
    remaining = np.zeros(n + 1, np.int64)  # remaining[i]: frozen run length starting at row i
    for i in range(n - 1, -1, -1):
        remaining[i] = remaining[i + 1] + 1 if frozen[i] else 0
    out = np.zeros(n, np.int64)
    out[1:] = remaining[: n - 1]
    return out


def _csv_runlog(src, cols, cfg: Config, labels, damage) -> RunLog:
    from .runner import forced_replay

    p = cfg.adaptation.dimension
    if p != 2:
        raise LogFormatError(
            f"the seed CSV holds 2 parameters (kx_hat, kr_hat); the config has {p} "
            f"(adaptation.regressor {cfg.adaptation.regressor!r})",
            path=src,
        )
    n = len(cols["time"])
    s = np.zeros(n, sample_dtype(p))
    s["step"] = np.arange(n)
    s["t"] = np.arange(n) * cfg.dt
    s["r"] = cols["reference"]
    s["x_m"] = cols["x_model"]
    s["e"] = cols["tracking_error"]
    s["y"] = cols["tracking_error"] + cols["x_model"]
    s["phi"][:, 0] = s["y"]
    s["phi"][:, 1] = s["r"]
    s["u_act"] = cols["control"]
    s["theta"][:, 0] = cols["kx_hat"]
    s["theta"][:, 1] = cols["kr_hat"]
    s["J"] = cols["monitor_score"]
    s["E"] = cols["error_rms"] ** 2
    s["B"] = cols["parameter_ratio"]
    s["lambda_min"] = cols["lambda_min_gramian"]
    s["S"] = cols["saturation_ewma"]
    s["alarm"] = cols["alarm"].astype(np.uint8)
    s["frozen"] = cols["frozen"].astype(np.uint8)
    s["u_limit"] = math.inf
    s["age"] = 0.0
    s["x"] = cols["x"]
    for name in ("a_p", "b_p", "bias", "noise", "disturbance", "x_actuator", "x_sensor"):
        s[name] = math.nan

    theta_in = np.empty((n, p))
    theta_in[0] = cfg.theta_safe
    theta_in[1:] = s["theta"][:-1]
    freeze_in = _freeze_entering(s["frozen"].astype(bool))

    events = _csv_reset_events(s, cfg)
    log = RunLog(
        source=src,
        format="csv",
        samples=s,
        events=events,
        config=cfg,
        scenario={"name": "seed-csv", "dt": cfg.dt, "steps": n, "actuator_tau": 0.0, "sensor_tau": 0.0},
        metadata={"simulated": False, "source": src, "columns": list(SEED_CSV_COLUMNS)},
        labels=tuple(labels) if labels is not None else _seed_labels(n, cfg),
        simulated=False,
        recorded=CSV_RECORDED,
        reconstructed=dict(CSV_RECONSTRUCTED),
        theta_entering=theta_in,
        freeze_entering=freeze_in,
        damage=damage,
    )
    # the law's and monitors' values the file does not hold, from the kernel itself
    replayed = forced_replay(log, cfg)
    for name in CSV_RECONSTRUCTED:
        if name in ("step", "t", "y", "phi", "E", "u_limit", "age", "overrun"):
            continue
        s[name] = replayed.samples[name]
    return log


def _csv_reset_events(s: np.ndarray, cfg: Config) -> np.ndarray:
    alarm = s["alarm"].astype(bool)
    rising = np.flatnonzero(alarm & ~np.concatenate(([False], alarm[:-1])))
    events = np.zeros(len(rising), EVENT_DTYPE)
    p = cfg.adaptation.dimension
    for ev, k in zip(events, rising):
        row = s[k]
        ev["step"] = k
        ev["t"] = row["t"]
        ev["kind"] = EV_SOFT_RESET
        ev["strategy"] = STRATEGY_CODES["soft"]
        ev["reason"] = R_SCORE
        ev["mode_before"] = MODE_NORMAL
        ev["mode_after"] = MODE_NORMAL
        ev["persistence"] = -1
        ev["dwell"] = -1
        ev["score"] = row["J"]
        ev["terms"][:] = math.nan
        ev["E"] = row["E"]
        ev["R"] = math.nan
        ev["B"] = row["B"]
        ev["lambda_min"] = row["lambda_min"]
        ev["S"] = row["S"]
        ev["y"] = row["y"]
        ev["e"] = row["e"]
        ev["u_before"] = row["u_act"]
        ev["u_after"] = row["u_act"]
        ev["theta_before"][:p] = math.nan
        ev["theta_after"][:p] = row["theta"]
        ev["cov_before"][:] = math.nan
        ev["cov_after"][:] = math.nan
    return events


# ============================================================================ dispatch

CSV_SUFFIXES = (".csv",)


def load(path: str | Path, config: Config | None = None, labels: Sequence[Label] | None = None) -> RunLog:
    """Load any supported log by its suffix (.mcap, .rrd, .csv).

    ``config`` applies to CSV logs only (their config is not in the file; default: seed).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise LogFormatError("no such file", path=str(path))
    if suffix in CSV_SUFFIXES:
        return read_seed_csv(path, config=config, labels=labels)
    if suffix == ".mcap":
        from mrac_telemetry.sinks.mcap import read_mcap

        return RunLog.from_recorded(read_mcap(path), "mcap")
    if suffix == ".rrd":
        from mrac_telemetry.sinks.rerun import read_rrd

        return RunLog.from_recorded(read_rrd(path), "rrd")
    raise LogFormatError(f"unknown log type {suffix or '(no suffix)'!r} (expected .mcap, .rrd or .csv)", path=str(path))
