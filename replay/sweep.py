"""Threshold sweep: many supervisor/monitor configurations over one or many logs.

The search space comes from a TOML file (``--grid``), in the format of :data:`replay.grid_format.GRID_FORMAT`
(shown by ``mrac-telemetry sweep --help`` and in ``docs/sweep-grid.md``).

Every configuration replays every log open-loop (the recorded measurements drive it:
:mod:`mrac_telemetry.kernel.sweep`, compiled, parallel over configurations). Scores per
configuration and log, from the log's ground-truth labels:

* ``resets`` -- interventions (resets, freezes, fallbacks);
* ``justified`` -- interventions inside an ``intervene`` or ``tolerate`` interval;
* ``false_resets`` -- interventions outside them (an ``adapt`` interval is not a fault);
* ``missed_faults`` -- ``intervene`` intervals without an intervention inside;
* ``detection_delay`` -- mean over detected ``intervene`` intervals of (first intervention
  - interval start), NaN when none was detected; ``detection_delay_censored`` counts a
  missed interval as its full length, so that every configuration has a value.

The Pareto front is taken over (false_resets, detection_delay_censored), both minimized,
summed/averaged over the logs. Two reference rows stand beside it: ``always-fire`` (an
intervention at every step: no delay, nothing missed, every step outside a fault a false
reset) and ``never-fire`` (nothing fired: every fault missed).

A log without ground-truth labels adds to ``resets`` only (its false/justified counts are
unknowable and left out). A seed CSV is swept free-running (the forced replay of
:mod:`replay.runner` is per configuration; the free-running replay of the five programs'
CSVs reproduces their scores to about 2e-12 anyway); a log with a telemetry gap is swept
over its samples before the gap.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import attrs
import numpy as np

from mrac_telemetry.config import Config, load_config
from mrac_telemetry.errors import ConfigError, MracTelemetryError, SweepSpecError
from mrac_telemetry.kernel.layout import build_params, initial_state
from mrac_telemetry.kernel.sweep import Inputs, sweep_block
from mrac_telemetry.record_layout import EVENT_KIND_NAMES, INTERVENTION_KINDS, RESET_KINDS

from .run_log import RunLog
from .shared_sweep import config_rows, sweep_shared

INTERVENTION_CODES = np.array(sorted(INTERVENTION_KINDS), np.int32)
DECISION_CAPACITY = 256
BLOCK = 2048


# ============================================================================ search space


@attrs.frozen
class Candidate:
    index: int
    overrides: dict[str, Any]
    config: Config | None
    error: str | None = None


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and not _is_value_spec(value):
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _is_value_spec(value: dict) -> bool:
    return bool(set(value) & {"start", "stop", "num", "step", "low", "high", "log", "values"})


def _tidy(v: float) -> float:
    """0.5750000000000001 -> 0.575: grid points as a person would write them (12 significant digits)."""
    return float(f"{float(v):.12g}")


def _grid_values(source: str, key: str, spec: Any) -> list:
    if isinstance(spec, list):
        if not spec:
            raise SweepSpecError(f"{source}: grid.{key} is an empty list")
        return spec
    if isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num", "step"}
        if unknown:
            raise SweepSpecError(
                f"{source}: grid.{key} has unknown field(s) {sorted(unknown)} (expected start, stop and num or step)"
            )
        try:
            start, stop = float(spec["start"]), float(spec["stop"])
        except KeyError as exc:
            raise SweepSpecError(f"{source}: grid.{key} needs {exc.args[0]!r}") from None
        if "num" in spec:
            num = spec["num"]
            if not isinstance(num, int) or num < 1:
                raise SweepSpecError(f"{source}: grid.{key}.num must be a positive integer (got {num!r})")
            return [_tidy(v) for v in np.linspace(start, stop, num)]
        if "step" in spec:
            step = float(spec["step"])
            if step <= 0:
                raise SweepSpecError(f"{source}: grid.{key}.step must be > 0 (got {step!r})")
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            return [_tidy(start + i * step) for i in range(count)]
        raise SweepSpecError(f"{source}: grid.{key} needs num or step")
    return [spec]


def _random_values(source: str, key: str, spec: Any, rng: np.random.Generator, n: int) -> list:
    if isinstance(spec, list):
        if not spec:
            raise SweepSpecError(f"{source}: random.parameters.{key} is an empty list")
        return [spec[i] for i in rng.integers(0, len(spec), n)]
    if isinstance(spec, dict):
        unknown = set(spec) - {"low", "high", "log", "integer"}
        if unknown or "low" not in spec or "high" not in spec:
            raise SweepSpecError(
                f"{source}: random.parameters.{key} must be a list or {{low, high[, log, integer]}} (got {spec!r})"
            )
        low, high = float(spec["low"]), float(spec["high"])
        if not low < high:
            raise SweepSpecError(f"{source}: random.parameters.{key}: low must be < high (got {low!r}, {high!r})")
        if spec.get("log"):
            if low <= 0:
                raise SweepSpecError(f"{source}: random.parameters.{key}: log sampling needs low > 0 (got {low!r})")
            vals = np.exp(rng.uniform(math.log(low), math.log(high), n))
        else:
            vals = rng.uniform(low, high, n)
        if spec.get("integer"):
            return [int(round(v)) for v in vals]
        return [float(v) for v in vals]
    return [spec] * n


def candidates_from_spec(spec: dict, base: Config, source: str = "grid") -> list[Candidate]:
    """Every configuration of a parsed grid file, validated (invalid ones carry their error)."""
    known = {"base", "grid", "random"}
    unknown = set(spec) - known
    if unknown:
        raise SweepSpecError(f"{source}: unknown key(s) {sorted(unknown)} (expected base, grid or random)")
    has_grid, has_random = "grid" in spec, "random" in spec
    if has_grid == has_random:
        raise SweepSpecError(f"{source}: expected exactly one of the tables [grid] and [random]")
    combos: list[dict[str, Any]]
    if has_grid:
        table = _flatten(spec["grid"])
        if not table:
            raise SweepSpecError(f"{source}: [grid] lists no parameters")
        keys = list(table)
        axes = [_grid_values(source, k, table[k]) for k in keys]
        combos = [dict(zip(keys, values)) for values in itertools.product(*axes)]
    else:
        rnd = dict(spec["random"])
        n = rnd.pop("samples", None)
        seed = rnd.pop("seed", 0)
        params = rnd.pop("parameters", None)
        if rnd:
            raise SweepSpecError(
                f"{source}: [random] has unknown key(s) {sorted(rnd)} (expected samples, seed, parameters)"
            )
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise SweepSpecError(f"{source}: random.samples must be a positive integer (got {n!r})")
        if not isinstance(params, dict) or not params:
            raise SweepSpecError(f"{source}: [random.parameters] lists no parameters")
        table = _flatten(params)
        rng = np.random.default_rng(seed)
        cols = {k: _random_values(source, k, v, rng, n) for k, v in table.items()}
        combos = [{k: cols[k][i] for k in table} for i in range(n)]
    out = []
    for i, overrides in enumerate(combos):
        try:
            out.append(Candidate(i, overrides, base.with_overrides(overrides)))
        except MracTelemetryError as exc:
            out.append(Candidate(i, overrides, None, str(exc)))
    return out


def read_grid(path: str | Path) -> dict:
    """The parsed grid TOML file (checked when its candidates are built)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text("utf-8"))
    except OSError as exc:
        raise SweepSpecError(f"{path}: cannot read grid: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(f"{path}: not valid TOML: {exc}") from exc


def load_grid(path: str | Path, base: Config | None = None) -> tuple[Config, list[Candidate]]:
    """Parse a grid TOML file: (base config, candidates); base: ``base``, else the file's, else seed."""
    spec = read_grid(path)
    if base is None:
        base = load_config(spec.get("base")) if "base" in spec else load_config(None)
    return base, candidates_from_spec(spec, base, str(path))


def choose_base(explicit: Config | None, grid_base: str | None, logs: Sequence[RunLog]) -> tuple[Config, str]:
    """The config every candidate changes, and where it came from.

    In order: the one given (``--config``), the grid file's ``base``, the config the logs
    were recorded with (they must agree), the built-in seed config (scenarios only).
    """
    if explicit is not None:
        return explicit, "given by --config"
    if grid_base is not None:
        return load_config(grid_base), f"the grid file's base = {grid_base!r}"
    recorded = {log.config.hash: log for log in logs}
    if len(recorded) > 1:
        listed = "; ".join(f"{log.name}: {log.config.name} ({h[:12]})" for h, log in recorded.items())
        raise ConfigError(f"the logs were recorded with different configs ({listed}): name the base with --config")
    if recorded:
        log = next(iter(recorded.values()))
        return log.config, f"the recorded config of {log.name}"
    return load_config(None), "the built-in seed config (no log given)"


# ============================================================================ kernel driver


@attrs.frozen(eq=False)
class SweepDecisions:
    """Decisions of every configuration on one log: (step, kind, reason) per configuration."""

    steps: np.ndarray  # (n_cfg, capacity) int64
    kinds: np.ndarray  # (n_cfg, capacity) int32
    reasons: np.ndarray  # (n_cfg, capacity) uint32
    counts: np.ndarray  # (n_cfg,) decisions seen (> capacity: the excess was counted, not stored)
    n_steps: int
    stats: dict = attrs.field(factory=dict)  # kernel work: full, light, base and rebuild steps

    def of(self, c: int) -> list[tuple[int, str]]:
        n = min(int(self.counts[c]), self.steps.shape[1])
        return [(int(self.steps[c, j]), EVENT_KIND_NAMES[int(self.kinds[c, j])]) for j in range(n)]

    def reset_steps(self, c: int) -> list[int]:
        n = min(int(self.counts[c]), self.steps.shape[1])
        return [int(self.steps[c, j]) for j in range(n) if self.kinds[c, j] in RESET_KINDS]


def parameter_records(configs: Sequence[Config]) -> tuple[np.ndarray, np.ndarray]:
    """Stacked kernel parameter and initial-state records, one per configuration."""
    prms = np.concatenate([build_params(c) for c in configs])
    states = np.concatenate([initial_state(c, prms[i : i + 1]) for i, c in enumerate(configs)])
    return prms, states


def _inputs(log: RunLog):
    n = log.contiguous
    s = log.samples
    return Inputs(*(np.ascontiguousarray(s[name][:n]) for name in Inputs._fields))


METHODS = ("shared", "bruteforce")


def sweep_log(
    log: RunLog, configs: Sequence[Config], progress=None, capacity: int = DECISION_CAPACITY, method: str = "shared"
) -> SweepDecisions:
    """Open-loop replay of ``log`` under every configuration (compiled, parallel over configurations)."""
    _check_compatible(log, configs)
    prms, states = parameter_records(configs)
    return run_kernel(prms, states, _inputs(log), log.samples.dtype, progress, capacity, method)


def run_kernel(
    prms,
    states,
    inputs,
    sample_dtype,
    progress=None,
    capacity: int = DECISION_CAPACITY,
    method: str = "shared",
    shards: int | None = None,
) -> SweepDecisions:
    """The compiled sweep: ``shared`` trajectories (default) or every configuration on its own
    (``bruteforce``, the reference); both give the same decisions bit for bit. ``inputs``:
    the recorded y, r, u_limit, age and overrun (:data:`~mrac_telemetry.kernel.sweep.Inputs`).
    ``shards``: the shared sweep's independent shards, one thread each (default: from the
    thread count and the work, see :func:`replay.shared_sweep.sweep_shared`)."""
    if method not in METHODS:
        raise ConfigError(f"unknown sweep method {method!r} (expected one of {', '.join(METHODS)})")
    inputs = Inputs(*inputs)
    n = len(inputs.y)
    if method == "shared":
        dec, stats = sweep_shared(prms, states, sample_dtype, capacity, inputs, progress, shards)
    else:
        cfg, dec = config_rows(prms, states, sample_dtype, capacity)
        for k0 in range(0, n, BLOCK):
            k1 = min(n, k0 + BLOCK)
            sweep_block(cfg, inputs, k0, k1, dec)
            if progress is not None:
                progress.update((k1 - k0) * len(prms))
        stats = {"full_steps": n * len(prms)}
    return SweepDecisions(dec.step, dec.kind, dec.reason, dec.count, n, stats)


def _check_compatible(log: RunLog, configs: Sequence[Config]) -> None:
    for c in configs:
        if c.dt != log.dt:
            raise ConfigError(f"config {c.name!r} has dt = {c.dt!r}, the log {log.name} dt = {log.dt!r}")
        if c.adaptation.dimension != log.p:
            raise ConfigError(f"config {c.name!r} has {c.adaptation.dimension} parameters, the log {log.name} {log.p}")


# ============================================================================ scoring


def _intervals(log: RunLog, expects: tuple[str, ...]) -> list[tuple[float, float]]:
    return [(label.start, label.end) for label in log.labels if label.expect in expects]


def score_decisions(log: RunLog, dec: SweepDecisions) -> dict[str, np.ndarray]:
    """Per-configuration scores of one log (vectorized over configurations)."""
    n_cfg, cap = dec.steps.shape
    stored = np.minimum(dec.counts, cap)
    valid = np.arange(cap)[None, :] < stored[:, None]
    is_int = valid & np.isin(dec.kinds, INTERVENTION_CODES)
    t = np.where(is_int, dec.steps * log.dt, np.nan)
    resets = is_int.sum(axis=1)
    labelled = len(log.labels) > 0
    inside = np.zeros_like(is_int)
    for start, end in _intervals(log, ("intervene", "tolerate")):
        inside |= is_int & (t >= start) & (t < end)
    faults = _intervals(log, ("intervene",))
    missed = np.zeros(n_cfg, np.int64)
    delay_sum = np.zeros(n_cfg)
    detected = np.zeros(n_cfg, np.int64)
    censored_sum = np.zeros(n_cfg)
    for start, end in faults:
        hit = is_int & (t >= start) & (t < end)
        any_hit = hit.any(axis=1)
        first = np.where(hit, t, np.inf).min(axis=1)
        d = np.where(any_hit, first - start, 0.0)
        delay_sum += d
        detected += any_hit
        missed += ~any_hit
        censored_sum += np.where(any_hit, d, end - start)
    return {
        "resets": resets,
        "justified": inside.sum(axis=1) if labelled else np.zeros(n_cfg, np.int64),
        "false_resets": (resets - inside.sum(axis=1)) if labelled else np.zeros(n_cfg, np.int64),
        "missed_faults": missed,
        "faults": np.full(n_cfg, len(faults)),
        "detected": detected,
        "delay_sum": delay_sum,
        "censored_sum": censored_sum,
        "overflow": np.maximum(dec.counts - cap, 0),
    }


def baselines(logs: Sequence[RunLog]) -> list[dict[str, Any]]:
    """The always-fire and never-fire reference rows (analytic)."""
    always = {
        "resets": 0,
        "justified": 0,
        "false_resets": 0,
        "missed_faults": 0,
        "faults": 0,
        "decisions_not_stored": 0,
    }
    never = dict(always)
    censored_never = 0.0
    for log in logs:
        n = log.contiguous
        t = np.arange(n) * log.dt
        inside = np.zeros(n, bool)
        for start, end in _intervals(log, ("intervene", "tolerate")):
            inside |= (t >= start) & (t < end)
        faults = _intervals(log, ("intervene",))
        always["resets"] += n
        never["faults"] += len(faults)
        always["faults"] += len(faults)
        if log.labels:
            always["justified"] += int(inside.sum())
            always["false_resets"] += int(n - inside.sum())
        never["missed_faults"] += len(faults)
        censored_never += sum(end - start for start, end in faults)
    nf = max(1, never["faults"])
    always.update(
        config="always-fire",
        kind="baseline",
        detection_delay=0.0 if always["faults"] else math.nan,
        detection_delay_censored=0.0,
    )
    never.update(
        config="never-fire",
        kind="baseline",
        detection_delay=math.nan,
        detection_delay_censored=censored_never / nf if never["faults"] else 0.0,
    )
    return [always, never]


def pareto_mask(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """True where no other point is <= in both and < in one (both minimized)."""
    n = len(x)
    order = np.lexsort((y, x))
    mask = np.zeros(n, bool)
    best_y = math.inf
    last_x = None
    for i in order:
        if not (np.isfinite(x[i]) and np.isfinite(y[i])):
            continue
        if y[i] < best_y:
            mask[i] = True
            best_y = y[i]
            last_x = x[i]
        elif y[i] == best_y and x[i] == last_x:
            mask[i] = True  # an exact tie with a front point is on the front too
    return mask


class _BarAfterFirstBlock:
    """A progress bar that appears once the first block is done: the first block may include
    the kernel's compilation (tens of seconds, announced on stderr), which would otherwise
    hold the bar at 0 % with an ETA of many minutes."""

    def __init__(self, make):
        self._make = make
        self._bar = None

    def update(self, n: int) -> None:
        if self._bar is None:
            self._bar = self._make(n)
        else:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


@attrs.frozen(eq=False)
class SweepResult:
    frame: Any  # pandas DataFrame: one row per configuration (+ baselines)
    per_log: Any  # pandas DataFrame: one row per (configuration, log)
    invalid: list[Candidate]
    decisions: dict[str, SweepDecisions]

    @property
    def pareto(self):
        f = self.frame
        return f[(f["kind"] == "config") & f["pareto"]]

    def write_parquet(self, path: str | Path) -> Path:
        path = Path(path)
        frame = self.frame.copy()
        for col in frame.columns:
            if frame[col].dtype == object:  # override columns: baseline rows hold None, not NaN
                frame[col] = frame[col].astype(object).where(frame[col].notna(), None)
        frame.to_parquet(path, index=False)
        return path

    def write(self, path: str | Path) -> Path:
        """The configuration rows as CSV (``.csv``) or Parquet (``.parquet``)."""
        return write_table(self.frame, path, parquet=self.write_parquet)


TABLE_SUFFIXES = (".csv", ".parquet")


def check_table_path(path: str | Path, option: str = "output") -> Path:
    """``path`` if its suffix names a table format this module writes, else a ConfigError."""
    path = Path(path)
    if path.suffix.lower() not in TABLE_SUFFIXES:
        raise ConfigError(
            f"{option} {path}: the file name must end in .csv (CSV) or .parquet (Parquet) "
            f"(got {path.suffix or 'no suffix'!r})"
        )
    return path


def write_table(frame, path: str | Path, parquet=None) -> Path:
    """A frame as CSV or Parquet by the suffix of ``path`` (``parquet``: the Parquet writer to use)."""
    path = check_table_path(path)
    if path.suffix.lower() == ".csv":
        frame.to_csv(path, index=False)
    elif parquet is not None:
        parquet(path)
    else:
        frame.to_parquet(path, index=False)
    return path


def run_sweep(
    logs: Sequence[RunLog], candidates: Sequence[Candidate], progress: bool = False, method: str = "shared"
) -> SweepResult:
    """Replay every valid candidate over every log; score, Pareto front and baselines."""
    import pandas as pd
    from tqdm.auto import tqdm

    valid = [c for c in candidates if c.config is not None]
    invalid = [c for c in candidates if c.config is None]
    if not valid:
        raise ConfigError(
            "no valid configuration in the sweep" + (f" (first error: {invalid[0].error})" if invalid else "")
        )
    if not logs:
        raise ConfigError("no logs to sweep")
    configs = [c.config for c in valid]
    total = sum(log.contiguous for log in logs) * len(configs)
    bar = _BarAfterFirstBlock(
        lambda initial: tqdm(
            total=total, initial=initial, unit="cfg·step", unit_scale=True, disable=not progress, desc="sweep"
        )
    )
    per_log_rows = []
    agg = None
    decisions: dict[str, SweepDecisions] = {}
    try:
        for log in logs:
            dec = sweep_log(log, configs, progress=bar, method=method)
            decisions[log.source] = dec
            sc = score_decisions(log, dec)
            for i, cand in enumerate(valid):
                per_log_rows.append({"config": cand.index, "log": log.source, **{k: v[i] for k, v in sc.items()}})
            agg = sc if agg is None else {k: agg[k] + sc[k] for k in agg}
    finally:
        bar.close()
    keys = sorted({k for c in valid for k in c.overrides})
    rows = []
    for i, cand in enumerate(valid):
        detected = int(agg["detected"][i])
        faults = int(agg["faults"][i])
        rows.append(
            {
                "config": str(cand.index),
                "kind": "config",
                **{k: cand.overrides.get(k) for k in keys},
                "config_hash": cand.config.hash,
                "resets": int(agg["resets"][i]),
                "justified": int(agg["justified"][i]),
                "false_resets": int(agg["false_resets"][i]),
                "missed_faults": int(agg["missed_faults"][i]),
                "faults": faults,
                "detection_delay": agg["delay_sum"][i] / detected if detected else math.nan,
                "detection_delay_censored": agg["censored_sum"][i] / faults if faults else 0.0,
                "decisions_not_stored": int(agg["overflow"][i]),
            }
        )
    frame = pd.DataFrame(rows)
    frame["pareto"] = pareto_mask(
        frame["false_resets"].to_numpy(float), frame["detection_delay_censored"].to_numpy(float)
    )
    base_rows = pd.DataFrame(baselines(logs))
    base_rows["pareto"] = False
    frame = pd.concat([frame, base_rows], ignore_index=True)
    per_log = pd.DataFrame(per_log_rows)
    return SweepResult(frame, per_log, invalid, decisions)
