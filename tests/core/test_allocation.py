"""The compiled kernel allocates nothing per step, in every mode (numba NRT statistics)."""

from __future__ import annotations

import numpy as np
import pytest
from support import AllocationCounter

from mrac_telemetry.config import builtin
from mrac_telemetry.kernel.layout import build_plant
from mrac_telemetry.kernel.loops import replay_block, simulate_block
from mrac_telemetry.loop import ControlLoop
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.step_api import StepController

LONG = 112_000  # > 1e5 steps: the combined scenario (16,000 steps) seven times over

BIAS3 = {
    "adaptation.regressor": "state_reference_bias",
    "adaptation.gamma": [10.0, 8.0, 2.0],
    "adaptation.lower": [-3.0, 0.2, -1.0],
    "adaptation.upper": [1.0, 3.0, 1.0],
}
MODES = {
    "seed": ("seed", {}),
    "hybrid-soft": ("recommended", {}),
    "hybrid-freeze": ("recommended", {"supervisor.reset_strategy": "freeze"}),
    "hybrid-hard-rate-limit": (
        "recommended",
        {"supervisor.reset_strategy": "hard", "supervisor.bumpless": "rate_limit"},
    ),
    "hybrid-fallback": ("recommended", {"supervisor.reset_strategy": "fallback"}),
    "rls-covariance": ("recommended", {"adaptation.law": "rls", "supervisor.reset_strategy": "covariance"}),
    "rls-covariance-soft": ("recommended", {"adaptation.law": "rls", "supervisor.reset_strategy": "covariance_soft"}),
    "rls-covariance-hard": ("recommended", {"adaptation.law": "rls", "supervisor.reset_strategy": "covariance_hard"}),
    "smooth-projection": ("recommended", {"adaptation.projection": "smooth"}),
    "p3-jacobi": ("recommended", BIAS3),
}


def long_exo(cfg):
    combined = make_scenario("combined", cfg, 0)
    return np.tile(combined.exo, LONG // combined.steps), combined


def run_blocks(loop, cfg, exo, n, actuator_tau, sensor_tau):
    pp, ps = build_plant(cfg, actuator_tau, sensor_tau)
    loop.reset()
    ring = np.zeros(1 << 18, loop.sample_dtype)  # larger than LONG: nothing dropped, nothing drained
    events = np.zeros(1 << 14, loop.events.dtype)
    k = simulate_block(
        loop.params, loop.state, pp, ps, exo, 0, n, ring, loop.ring_control, events, loop.event_control, loop.scratch
    )
    assert k == n
    return ring, events


@pytest.mark.parametrize("mode", list(MODES))
def test_simulation_allocates_nothing_per_step(mode):
    """10 steps and 112,000 steps cost the same number of NRT allocations (only argument unboxing)."""
    name, overrides = MODES[mode]
    cfg = builtin(name).with_overrides(overrides)
    exo, combined = long_exo(cfg)
    loop = ControlLoop(cfg)
    run_blocks(loop, cfg, exo, 10, combined.actuator_tau, combined.sensor_tau)  # compile outside the count
    with AllocationCounter() as short:
        run_blocks(loop, cfg, exo, 10, combined.actuator_tau, combined.sensor_tau)
    with AllocationCounter() as long:
        _, events = run_blocks(loop, cfg, exo, len(exo), combined.actuator_tau, combined.sensor_tau)
    assert loop.event_control[0] > 7  # the long run exercised the supervisor
    assert long.allocations == short.allocations


def test_replay_allocates_nothing_per_step():
    """Replay over 112,000 recorded samples allocates nothing per step."""
    cfg = builtin("recommended")
    exo, combined = long_exo(cfg)
    loop = ControlLoop(cfg)
    recorded, _ = run_blocks(loop, cfg, exo, len(exo), combined.actuator_tau, combined.sensor_tau)
    out = np.zeros_like(recorded)
    events = np.zeros(1 << 14, loop.events.dtype)

    def replay(n):
        st = loop.state.copy()
        st[:] = 0
        from mrac_telemetry.kernel.layout import initial_state

        st[:] = initial_state(cfg, loop.params)
        ectl = np.zeros(2, np.int64)
        with AllocationCounter() as c:
            replay_block(loop.params, st, recorded, 0, n, out, events, ectl)
        return c.allocations

    replay(10)
    assert replay(len(exo)) == replay(10)


def test_step_api_allocates_nothing():
    """100,000 externally driven steps make no NRT allocation at all."""
    ctl = StepController(builtin("recommended"))
    ys = np.sin(np.arange(100_000) * 0.01).tolist()
    with AllocationCounter() as c:
        for y in ys:
            ctl.step(y, 0.5)
    assert c.allocations == 0
    assert ctl.steps == 100_000
