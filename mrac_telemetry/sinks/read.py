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
#: A file being written (or left by a run that was killed) carries this after its own suffix.
PARTIAL_SUFFIX = ".partial"


def partial_path(path) -> Path:
    """``run.mcap`` -> ``run.mcap.partial``: where a log is written until it is closed."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def log_suffix(path) -> str:
    """The log type's suffix (lower case) of ``path``; ``run.mcap.partial`` is an ``.mcap``."""
    path = Path(path)
    if path.name.lower().endswith(PARTIAL_SUFFIX) and len(path.name) > len(PARTIAL_SUFFIX):
        path = path.with_name(path.name[: -len(PARTIAL_SUFFIX)])
    return path.suffix.lower()


def resolve_log_path(path, prefer: tuple[str, ...] = RUN_FOLDER_LOGS) -> Path:
    """The log file a command should open for PATH: PATH itself, or the run folder's first of ``prefer``.

    Every command that takes a log takes a file or a run folder (``mrac-telemetry run --out``)
    through this one function; it checks existence, not the file type. A folder holding only
    the ``.partial`` files of a run that never closed (killed) resolves to those.
    """
    path = Path(path)
    if path.is_dir():
        candidates = [path / name for name in prefer]
        candidates += [partial_path(p) for p in candidates]
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        raise LogFormatError(f"the folder holds neither {' nor '.join(prefer)}", path=str(path))
    if not path.is_file():
        raise LogFormatError("no such file or folder", path=str(path))
    return path


def read_log(path) -> DecodedLog:
    """Read a run written by mrac-telemetry: a folder (its run.mcap, else run.rrd), an .mcap or an .rrd."""
    path = resolve_log_path(path)
    suffix = log_suffix(path)
    if suffix == ".mcap":
        from .mcap_reader import read_mcap

        return read_mcap(path)
    if suffix == ".rrd":
        from .rerun_reader import read_rrd  # imports the Rerun SDK only when needed

        return read_rrd(path)
    raise LogFormatError(f"expected a .mcap or .rrd file, or a folder holding {MCAP_NAME} / {RRD_NAME}", path=str(path))
