"""Loads any supported log by its suffix into a :class:`~replay.run_log.RunLog`: :func:`load`.

* ``.mcap`` / ``.rrd`` -- the project's own logs, through
  :func:`mrac_telemetry.sinks.read.read_log` (full sample records, kernel events, config,
  scenario, ground truth);
* ``.csv`` -- the seed lesson's 15-column log (:func:`replay.seed_csv_reader.read_seed_csv`);
* an in-memory run needs no loading: :meth:`replay.run_log.RunLog.from_result`.
"""

from collections.abc import Sequence
from pathlib import Path

from mrac_telemetry.config import Config, load_config
from mrac_telemetry.errors import ConfigError, LogFormatError
from mrac_telemetry.scenarios import Label
from mrac_telemetry.sinks.read import OWN_LOG_SUFFIXES, log_suffix, read_log, resolve_log_path

from .run_log import RunLog
from .seed_csv_reader import read_seed_csv

CSV_SUFFIXES = (".csv",)
SCENARIO_PREFIX = "scenario:"  # a log spec that names a library scenario to simulate instead of a file


def load(path: str | Path, config: Config | None = None, labels: Sequence[Label] | None = None) -> RunLog:
    """Load any supported log by its suffix (.mcap, .rrd, .csv), or a run folder (its run.mcap, else run.rrd).

    ``config`` applies to CSV logs only (their config is not in the file; default: seed).
    """
    path = resolve_log_path(path)
    suffix = log_suffix(path)  # run.mcap.partial (a run that never closed) is an .mcap
    if suffix in CSV_SUFFIXES:
        return read_seed_csv(path, config=config, labels=labels)
    if suffix in OWN_LOG_SUFFIXES:
        return RunLog.from_decoded(read_log(path), suffix.lstrip("."))
    raise LogFormatError(f"unknown log type {suffix or '(no suffix)'!r} (expected .mcap, .rrd or .csv)", path=str(path))


def open_log(spec: str, log_config=None, base=None) -> RunLog:
    """A log file, or ``scenario:NAME[:SEED][:DURATION]`` simulated under ``base`` (default: seed).

    DURATION takes a unit (``scenario:drift::2h``: default seed, two hours); the simulated
    log is held in memory, so past ``KEEP_SAMPLES_BUDGET`` steps record it with ``run --out``.
    """
    if spec.startswith(SCENARIO_PREFIX):
        from mrac_telemetry.errors import ScenarioError
        from mrac_telemetry.loop import simulate
        from mrac_telemetry.resources import KEEP_SAMPLES_BUDGET
        from mrac_telemetry.scenarios import make_scenario

        parts = spec[len(SCENARIO_PREFIX) :].split(":")
        if len(parts) > 3:
            raise ConfigError(f"{spec!r}: expected scenario:NAME[:SEED][:DURATION]")
        name = parts[0]
        seed = None
        if len(parts) > 1 and parts[1] != "":
            try:
                seed = int(parts[1])
            except ValueError:
                raise ConfigError(f"{spec!r}: the scenario seed must be an integer (got {parts[1]!r})") from None
        duration = parts[2] if len(parts) > 2 else None
        cfg = base if base is not None else load_config(None)
        scenario = make_scenario(name, cfg, seed, duration, materialize=False)
        if scenario.steps > KEEP_SAMPLES_BUDGET:
            raise ScenarioError(
                f"{spec!r}: {scenario.steps} steps exceed the in-memory budget of {KEEP_SAMPLES_BUDGET}; "
                "record it with 'mrac-telemetry run --duration ... --out DIR' and pass DIR/run.mcap"
            )
        return RunLog.from_result(simulate(cfg, scenario), name=spec)
    return load(spec, config=log_config)
