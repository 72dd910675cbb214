"""Which logs a list of DIR|GLOB arguments names, their run ids and content hashes."""

from __future__ import annotations

import glob
import hashlib
from pathlib import Path

from mrac_telemetry.errors import ConfigError

LOG_SUFFIXES = (".mcap", ".rrd")
RUN_FILES = ("run.mcap", "run.rrd")


def _logs_in(folder: Path) -> list[Path]:
    """Every log under ``folder``: a run folder's run.mcap (its run.rrd only when no MCAP is there)."""
    found = []
    for path in sorted(folder.rglob("*")):
        if not path.is_file() or path.suffix.lower() not in LOG_SUFFIXES:
            continue
        if path.name == "run.rrd" and (path.parent / "run.mcap").exists():
            continue  # the same run recorded twice: the MCAP is read
        found.append(path)
    return found


def expand(specs: list[str]) -> list[Path]:
    """The log files named by folders, files and glob patterns, in order, without duplicates."""
    out: list[Path] = []
    for spec in specs:
        matches = [Path(m) for m in sorted(glob.glob(spec, recursive=True))] if glob.has_magic(spec) else [Path(spec)]
        if not matches or not matches[0].exists():
            raise ConfigError(f"{spec}: no such file, folder or matching path")
        for m in matches:
            out.extend(_logs_in(m) if m.is_dir() else [m])
    seen, unique = set(), []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    if not unique:
        raise ConfigError(f"no .mcap or .rrd log found in {' '.join(specs)}")
    return unique


def run_id_of(path: Path) -> str:
    """A run folder's name for its run.mcap/run.rrd, else the file's stem."""
    return path.parent.name if path.name in RUN_FILES else path.stem


def run_ids(paths: list[Path]) -> list[str]:
    """Run ids, made unique by a numeric suffix where two logs share a name."""
    ids, used = [], {}
    for p in paths:
        base = run_id_of(p)
        n = used.get(base, 0)
        used[base] = n + 1
        ids.append(base if n == 0 else f"{base}~{n}")
    return ids


def content_hash(path: str | Path) -> str:
    """sha256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
