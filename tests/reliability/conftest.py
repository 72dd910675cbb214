"""Fixtures of the reliability suite: pristine logs (sample logs and a fresh uncompressed run) and the corpus."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from reliability import corpus as c


@pytest.fixture(scope="session")
def uncompressed_run(tmp_path_factory) -> Path:
    """A 2000-step bias run recorded with compression off and 64 KiB chunks (14 sample chunks)."""
    return c.fresh_run(tmp_path_factory.mktemp("uncompressed") / "run", *c.UNCOMPRESSED)


@pytest.fixture(scope="session")
def current_rrd(tmp_path_factory) -> Path:
    """The seed sample log's .rrd as the current writer writes it (converted from its MCAP), in its reproducible form.

    The committed sample .rrd predates the writer's integrity property, so a flipped bit in
    a part no reader decodes (a row id) cannot be told from the original: the contract is
    about files the current writer writes.
    """
    from mrac_telemetry.sinks.mcap_reader import read_mcap
    from mrac_telemetry.sinks.rerun_convert import write_rrd
    from mrac_telemetry.sinks.rrd_stream import canonicalize

    path = write_rrd(read_mcap(c.SAMPLE_LOGS / "seed" / "run.mcap"), tmp_path_factory.mktemp("rrd") / "run.rrd")
    # its reproducible form (fixed ids and times, as SOURCE_DATE_EPOCH writes it): the derandomized fuzz then
    # flips the same bits of the same bytes every run (a fresh recording's random ids changed every compressed
    # byte, so each run fuzzed another file)
    canonicalize(path, 1_700_000_000, "reliability")
    return path


@pytest.fixture(scope="session")
def pristine(uncompressed_run, current_rrd):
    """source tag -> (path, bytes, RunLog) of every log the mutations start from."""
    load = c.loader()
    paths = {
        "seed": c.SAMPLE_LOGS / "seed" / "run.mcap",
        "unc": uncompressed_run / "run.mcap",
        "seed-rrd": current_rrd,
    }
    return Pristine({tag: (path, path.read_bytes(), load(path)) for tag, path in paths.items()})


class Pristine(dict):
    """The pristine logs; a short repr, so that Hypothesis's falsifying examples stay readable."""

    def __repr__(self) -> str:
        return f"pristine({', '.join(f'{tag}={path}' for tag, (path, _, _) in self.items())})"


@pytest.fixture(scope="session")
def corpus(pristine, tmp_path_factory) -> dict[str, c.Case]:
    """Every deterministic corpus case by name."""
    folder = tmp_path_factory.mktemp("forged")
    cases = list(c.mcap_cases(pristine["seed"][0], "seed"))
    cases += list(c.mcap_cases(pristine["unc"][0], "unc"))
    cases += list(c.rrd_cases(pristine["seed-rrd"][0], "seed-rrd"))
    cases += [k for k in c.forged_logs(pristine["seed"][0], folder)]
    cases += list(c.csv_cases(c.GOLDEN / "seed_python.csv"))
    out = {}
    for k in cases:
        out[k.name + ("" if k.name.startswith(("seed", "unc", "csv")) else k.suffix.replace(".", "-"))] = k
    return out


@pytest.fixture(scope="session")
def pristine_by_source(pristine):
    """pristine file path -> RunLog (an .rrd's pristine samples are its run's MCAP samples)."""
    out = {}
    for path, _, log in pristine.values():
        out[Path(path)] = log
    # the .rrd's samples are the seed run's
    out[Path(pristine["seed-rrd"][0]).with_suffix(".mcap")] = pristine["seed"][2]
    out[c.GOLDEN / "seed_python.csv"] = c.loader()(c.GOLDEN / "seed_python.csv")
    return out


@pytest.fixture()
def good_run(tmp_path) -> Path:
    """A folder holding a good earlier run (the seed sample log copied)."""
    folder = tmp_path / "earlier"
    shutil.copytree(c.SAMPLE_LOGS / "seed", folder)
    return folder
