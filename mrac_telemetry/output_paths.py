"""Where a command may write: every output path checked before the work starts, and run files committed at the end.

Rules, the same for every command (``run --out/--csv``, ``convert``, ``sweep --out/--per-log``,
``view --screenshot``):

* an output is never an alias of an input: not the same path, not the same inode (a hard
  link), not a symbolic link to it;
* an output is never written through a symbolic link (the link is refused, even with
  ``--force``), and never is a folder;
* the folder an output goes into must exist (a run folder may be created) and be writable;
* a run folder that holds an earlier run (``run.mcap``, ``run.rrd`` or their ``.partial``
  files) is refused unless ``--force``;
* a run writes ``NAME.partial`` files and renames them when it has closed them; with
  ``--force`` the earlier run's files are all replaced (a run without ``.rrd`` removes the
  old one), only once the new run has been written.

A violation raises :class:`~mrac_telemetry.errors.OutputPathError` (the CLI: one line, exit 2).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import OutputPathError
from .sinks.read import PARTIAL_SUFFIX, RUN_FOLDER_LOGS, partial_path

#: Every file of a run folder a run may write or replace.
RUN_FILES = RUN_FOLDER_LOGS + tuple(name + PARTIAL_SUFFIX for name in RUN_FOLDER_LOGS)


def is_alias(output: Path, source: Path) -> bool:
    """True when writing ``output`` would write ``source``: same path, same inode, or a link to it."""
    output, source = Path(output), Path(source)
    if not os.path.lexists(source):
        return False
    if os.path.lexists(output):
        try:
            if os.path.samefile(output, source):  # follows symlinks, compares inodes: hard links too
                return True
        except OSError:  # a dangling symlink
            pass
    return _resolved(output) == _resolved(source)


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _probe_writable(folder: Path, label: str) -> None:
    """Create and remove a file in ``folder``: the only test of writability that root cannot fool."""
    probe = folder / f".mrac-telemetry-write-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except OSError as exc:
        raise OutputPathError(f"{label}: cannot write into the folder {folder}: {exc.strerror}") from exc
    os.close(fd)
    os.unlink(probe)


def check_output_file(path: str | Path, *, inputs: Iterable[str | Path] = (), label: str = "output") -> Path:
    """The output file ``path``, checked: not an input's alias, not a link, not a folder, in a writable folder."""
    path = Path(path)
    if path.is_symlink():
        raise OutputPathError(
            f"{label} {path} is a symbolic link (to {os.readlink(path)}); refusing to write through it"
        )
    if path.is_dir():
        raise OutputPathError(f"{label} {path} is a folder, not a file")
    for source in inputs:
        if is_alias(path, Path(source)):
            raise OutputPathError(f"{label} {path} is the input {source} (same file); refusing to overwrite an input")
    folder = path.parent
    if not folder.is_dir():
        raise OutputPathError(f"{label} {path}: the folder {folder} does not exist")
    _probe_writable(folder, f"{label} {path}")
    return path


def check_run_folder(
    folder: str | Path, *, force: bool = False, inputs: Iterable[str | Path] = (), label: str = "--out"
) -> Path:
    """The run folder ``folder``, checked, and created if missing (an empty folder changes no earlier data)."""
    folder = Path(folder)
    if os.path.lexists(folder) and not folder.is_dir():
        raise OutputPathError(f"{label} {folder} exists and is not a folder")
    inputs = [Path(p) for p in inputs]
    for name in RUN_FILES:
        path = folder / name
        if path.is_symlink():
            raise OutputPathError(
                f"{label} {folder}: {name} is a symbolic link (to {os.readlink(path)}); "
                "a run never writes through one (remove it)"
            )
        if os.path.lexists(path) and not path.is_file():
            raise OutputPathError(f"{label} {folder}: {name} exists and is not a file")
        for source in inputs:
            if is_alias(path, source):
                raise OutputPathError(f"{label} {folder}: {name} is the input {source}; refusing to overwrite an input")
    earlier = [name for name in RUN_FILES if (folder / name).exists()]
    if earlier and not force:
        raise OutputPathError(
            f"{label} {folder} holds an earlier run ({', '.join(earlier)}); "
            "pass --force to replace it, or choose another folder"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"{label} {folder}: cannot create the folder: {exc.strerror}") from exc
    _probe_writable(folder, f"{label} {folder}")
    return folder


def run_outputs(folder: Path, names: Iterable[str]) -> list[Path]:
    """Check every planned output of a run folder: none is one of the run's own files (e.g. ``--csv D/run.mcap``)."""
    own = [folder / name for name in RUN_FILES]
    return [p for p in map(Path, names) if any(is_alias(p, f) or _resolved(p) == _resolved(f) for f in own)]


def clear_partials(folder: Path) -> None:
    """Remove the ``.partial`` files an earlier, unfinished run left (the caller was allowed to replace it)."""
    for name in RUN_FOLDER_LOGS:
        path = partial_path(folder / name)
        if os.path.lexists(path):
            path.unlink()


def commit_run(folder: Path, written: Iterable[str]) -> None:
    """Rename the run's ``.partial`` files to their names; remove every earlier run file not written now."""
    written = list(written)
    for name in written:
        os.replace(partial_path(folder / name), folder / name)
    for name in RUN_FOLDER_LOGS:
        if name not in written and os.path.lexists(folder / name):
            (folder / name).unlink()  # the earlier run's: left beside the new one, view and events would disagree


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Write ``path`` through ``path.partial``: renamed on success, removed on failure (the target is untouched)."""
    path = Path(path)
    partial = partial_path(path)
    if os.path.lexists(partial):
        partial.unlink()
    try:
        yield partial
    except BaseException:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise
    os.replace(partial, path)
