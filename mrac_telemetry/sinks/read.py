"""The one entry point for reading the project's own logs back: :func:`read_log`.

It picks the reader by suffix (``.mcap``, ``.rrd``) or, for a run folder, by the file the
folder holds; every reader returns the contract of :mod:`mrac_telemetry.telemetry.decoded_log`.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import LogFormatError
from ..telemetry.decoded_log import DecodedLog

#: The files of a run folder (``mrac-telemetry run --out``), in the order :func:`read_log` prefers them.
MCAP_NAME = "run.mcap"
RRD_NAME = "run.rrd"
RUN_FOLDER_LOGS = (MCAP_NAME, RRD_NAME)
#: Suffixes of the logs this package writes and reads back (lower case).
OWN_LOG_SUFFIXES = (".mcap", ".rrd")


def resolve_log_path(path, prefer: tuple[str, ...] = RUN_FOLDER_LOGS) -> Path:
    """The log file a command should open for PATH: PATH itself, or the run folder's first of ``prefer``.

    Every command that takes a log takes a file or a run folder (``mrac-telemetry run --out``)
    through this one function; it checks existence, not the file type.
    """
    path = Path(path)
    if path.is_dir():
        for name in prefer:
            if (path / name).is_file():
                return path / name
        raise LogFormatError(f"the folder holds neither {' nor '.join(prefer)}", path=str(path))
    if not path.is_file():
        raise LogFormatError("no such file or folder", path=str(path))
    return path


def read_log(path) -> DecodedLog:
    """Read a run written by mrac-telemetry: a folder (its run.mcap, else run.rrd), an .mcap or an .rrd."""
    path = resolve_log_path(path)
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        from .mcap_reader import read_mcap

        return read_mcap(path)
    if suffix == ".rrd":
        from .rerun_reader import read_rrd  # imports the Rerun SDK only when needed

        return read_rrd(path)
    raise LogFormatError(
        f"expected a .mcap or .rrd file, or a folder holding {MCAP_NAME} / {RRD_NAME}", path=str(path)
    )
