"""Loads any supported log by its suffix into a :class:`~replay.run_log.RunLog`: :func:`load`.

* ``.mcap`` / ``.rrd`` -- the project's own logs, through
  :func:`mrac_telemetry.sinks.read.read_log` (full sample records, kernel events, config,
  scenario, ground truth);
* ``.csv`` -- the seed lesson's 15-column log (:func:`replay.seed_csv_reader.read_seed_csv`);
* an in-memory run needs no loading: :meth:`replay.run_log.RunLog.from_result`.
"""

from pathlib import Path
from typing import Sequence

from mrac_telemetry.config import Config
from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.scenarios import Label
from mrac_telemetry.sinks.read import OWN_LOG_SUFFIXES, log_suffix, read_log

from .run_log import RunLog
from .seed_csv_reader import read_seed_csv

CSV_SUFFIXES = (".csv",)


def load(path: str | Path, config: Config | None = None, labels: Sequence[Label] | None = None) -> RunLog:
    """Load any supported log by its suffix (.mcap, .rrd, .csv).

    ``config`` applies to CSV logs only (their config is not in the file; default: seed).
    """
    path = Path(path)
    suffix = log_suffix(path)  # run.mcap.partial (a run that never closed) is an .mcap
    if not path.is_file():
        raise LogFormatError("no such file", path=str(path))
    if suffix in CSV_SUFFIXES:
        return read_seed_csv(path, config=config, labels=labels)
    if suffix in OWN_LOG_SUFFIXES:
        return RunLog.from_decoded(read_log(path), suffix.lstrip("."))
    raise LogFormatError(f"unknown log type {suffix or '(no suffix)'!r} (expected .mcap, .rrd or .csv)", path=str(path))
