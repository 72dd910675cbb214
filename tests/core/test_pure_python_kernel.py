"""The kernel also runs as plain Python (NUMBA_DISABLE_JIT=1): the bench's Python baseline and debugging rely on it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from mrac_telemetry.config import builtin
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario

STEPS = 300
CODE = f"""
import json, attrs
from mrac_telemetry.config import builtin
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario
cfg = builtin("seed")
sc = make_scenario("seed", cfg)
sc = attrs.evolve(sc, exo=sc.exo[:{STEPS}])
print(json.dumps(simulate(cfg, sc).samples["theta"].tolist()))
"""


def test_uncompiled_kernel_matches_the_compiled_one():
    """With NUMBA_DISABLE_JIT=1 the seed run's first steps give the compiled kernel's θ (to rounding)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", CI="1")
    done = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    uncompiled = np.array(json.loads(done.stdout.strip().splitlines()[-1]))
    cfg = builtin("seed")
    scenario = make_scenario("seed", cfg)
    import attrs

    compiled = simulate(cfg, attrs.evolve(scenario, exo=scenario.exo[:STEPS])).samples["theta"]
    np.testing.assert_allclose(uncompiled, compiled, rtol=1e-12, atol=1e-15)
