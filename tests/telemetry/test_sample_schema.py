"""Sample schema 2 (``elapsed`` appended): simulated runs record NaN, schema-1 logs still read, unknown ones refused."""

from __future__ import annotations

import numpy as np
import pytest

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks import protobuf as pb
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.telemetry import sink as sink_module
from mrac_telemetry.telemetry.recorder import record_run
from replay.engine import verify
from replay.loader import load

STEPS = 1500


@pytest.fixture(scope="module")
def short_seed(seed_config):
    import attrs

    scenario = make_scenario("seed", seed_config)
    return attrs.evolve(scenario, exo=scenario.exo[:STEPS])


def _record(cfg, scenario, folder, monkeypatch, schema):
    """Record an MCAP as a writer of sample schema ``schema`` would (its wire layout and run record)."""
    current = pb.sample_layout
    monkeypatch.setattr(pb, "sample_layout", lambda p, s=schema: current(p, s))
    monkeypatch.setattr(sink_module, "SAMPLE_SCHEMA_VERSION", schema)
    record_run(cfg, scenario, folder, rrd=False)
    monkeypatch.undo()
    return folder / "run.mcap"


def test_simulated_run_records_elapsed_as_nan(seed_config, short_seed):
    """A simulated step has no measured cycle time: elapsed is NaN in every sample."""
    assert np.isnan(simulate(seed_config, short_seed).samples["elapsed"]).all()


def test_schema_1_log_reads_with_elapsed_nan(seed_config, short_seed, tmp_path, monkeypatch):
    """A schema-1 MCAP (no elapsed) reads back: every other field bit-identical, elapsed NaN; it verifies REPRODUCED."""
    path = _record(seed_config, short_seed, tmp_path / "old", monkeypatch, 1)
    run = read_mcap(path)
    assert run.metadata["sample_schema_version"] == 1 and run.damage is None
    expected = simulate(seed_config, short_seed).samples
    assert run.samples.dtype == expected.dtype
    assert run.samples.tobytes() == expected.tobytes()  # NaN elapsed in both: the same bytes
    assert all(np.isnan(w[0]["elapsed"]).all() for w in run.windows)
    assert verify(load(path)).status == "reproduced"


def test_unknown_schema_refused(seed_config, short_seed, tmp_path, monkeypatch):
    """A log of a sample schema this version does not know is refused, the version named."""
    monkeypatch.setattr(sink_module, "SAMPLE_SCHEMA_VERSION", 3)
    record_run(seed_config, short_seed, tmp_path / "new", rrd=False)
    monkeypatch.undo()
    with pytest.raises(LogFormatError, match="sample schema version 3"):
        read_mcap(tmp_path / "new" / "run.mcap")
