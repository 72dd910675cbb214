"""Sample schema 2 appends ``elapsed``: simulated runs record NaN, and a schema-1 log reads with NaN there.

The schema-1 fixture and its other conversions are tested in test_telemetry_schema.py.
"""

from __future__ import annotations

import numpy as np

from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.rerun_reader import read_rrd

from .test_telemetry_schema import V1_LOG, V1_RRD

STEPS = 1500


def test_simulated_run_records_elapsed_as_nan(seed_config):
    """A simulated step has no measured cycle time: elapsed is NaN in every sample."""
    scenario = make_scenario("seed", seed_config)
    import attrs

    short = attrs.evolve(scenario, exo=scenario.exo[:STEPS])
    assert np.isnan(simulate(seed_config, short).samples["elapsed"]).all()


def test_schema_1_mcap_reads_elapsed_as_nan():
    """A schema-1 MCAP (written before elapsed existed) reads with elapsed NaN in samples and windows."""
    run = read_mcap(V1_LOG)
    assert run.metadata["sample_schema_version"] == 1 and "elapsed" in run.samples.dtype.names
    assert np.isnan(run.samples["elapsed"]).all()
    assert run.windows and all(
        np.isnan(pre["elapsed"]).all() and np.isnan(post["elapsed"]).all() for pre, post, _ in run.windows
    )


def test_schema_1_rrd_reads_elapsed_as_nan():
    """A schema-1 .rrd reads with elapsed NaN too."""
    assert np.isnan(read_rrd(V1_RRD).samples["elapsed"]).all()
