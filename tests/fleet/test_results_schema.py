"""docs/fleet-results.md documents every column of the fleet's Parquet results, and nothing else."""

from __future__ import annotations

import re
from pathlib import Path

import pyarrow.dataset as ds
import pytest
from fleet.fleet_support import run_cli

DOC = Path(__file__).parents[2] / "docs" / "fleet-results.md"


def documented() -> dict[str, list[str]]:
    """Table name (the section heading's first code span) -> the columns its table lists, in order."""
    out, name = {}, None
    for line in DOC.read_text("utf-8").splitlines():
        heading = re.match(r"## `([^`]+)`", line)
        if heading:
            name = heading.group(1).removesuffix(".parquet")
            out[name] = []
        cell = re.match(r"\| `([^`]+)` \|", line)
        if cell and name:
            out[name].append(cell.group(1))
    return out


def columns(path: Path) -> list[str]:
    return ds.dataset(path, format="parquet", partitioning="hive").schema.names


@pytest.fixture(scope="module")
def sweep_results(cheap_campaign, tmp_path_factory):
    out = tmp_path_factory.mktemp("schema") / "sw"
    grid = out.parent / "grid.toml"
    grid.write_text('base = "recommended"\n[grid]\n"supervisor.score_on" = [0.45, 0.5]\n')
    log = str(cheap_campaign / "runs" / "bias-s001" / "run.mcap")
    argv = ["fleet", "sweep", log, "--grid", str(grid), "--out", str(out), "--scheduler", "serial", "--quiet"]
    assert run_cli(*argv) == 0
    return out


def test_doc_tables_have_unique_columns():
    """Each documented table names each column once."""
    for name, cols in documented().items():
        assert cols and len(cols) == len(set(cols)), name


@pytest.mark.parametrize("name", ["runs", "decisions", "labels", "scan", "index"])
def test_audit_results_columns_documented(name, serial_results):
    """The fleet audit's datasets hold exactly the documented columns."""
    path = serial_results / ("index.parquet" if name == "index" else name)
    assert sorted(columns(path)) == sorted(documented()[name])


@pytest.mark.parametrize("name", ["sweep", "sweep_summary"])
def test_sweep_results_columns_documented(name, sweep_results):
    """The fleet sweep's dataset and summary hold exactly the documented columns."""
    path = sweep_results / ("sweep_summary.parquet" if name == "sweep_summary" else name)
    assert sorted(columns(path)) == sorted(documented()[name])


def test_manifest_columns_documented(cheap_campaign):
    """The campaign manifest holds exactly the documented columns."""
    assert sorted(columns(cheap_campaign / "manifest.parquet")) == sorted(documented()["manifest"])
