"""The monitors' subnormal fast paths (decay, sqrt_exact) give the IEEE results bit for bit."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from mrac_telemetry.config import builtin
from mrac_telemetry.kernel.monitors import SMALLEST_NORMAL, decay, sqrt_exact
from mrac_telemetry.step_api import StepController


@numba.njit
def _decay_all(beta, xs, out):
    for i in range(xs.shape[0]):
        out[i] = decay(beta, xs[i], 0.0)


@numba.njit
def _sqrt_all(xs, out):
    for i in range(xs.shape[0]):
        out[i] = sqrt_exact(xs[i])


def _subnormals() -> np.ndarray:
    rng = np.random.default_rng(7)
    significands = np.concatenate(
        [np.arange(1, 20_001), rng.integers(1, 2**52, 50_000), 2**52 - np.arange(1, 2_001)]
    ).astype(np.int64)
    xs = significands.view(np.float64)
    assert np.all((xs > 0.0) & (xs < SMALLEST_NORMAL))
    return xs


# time-constant betas, exact halves and quarters (a tie in every other significand), and
# factors next to 0 and 1
BETAS = [np.exp(-0.01 / 0.5), np.exp(-0.01 / 2.0), 0.5, 0.75, 0.0, 1e-300, 1.0 - 2.0**-53, 0.999999, 0.123456789]


@pytest.mark.parametrize("beta", BETAS)
def test_decay_of_a_subnormal_is_the_ieee_product(beta):
    """decay(beta, x, 0) of every sampled subnormal x equals numpy's beta * x + (1 - beta) * 0."""
    xs = _subnormals()
    out = np.empty_like(xs)
    _decay_all(beta, xs, out)
    expected = beta * xs + (1.0 - beta) * 0.0
    assert np.array_equal(out.view(np.int64), expected.view(np.int64))


def test_sqrt_of_a_subnormal_is_the_ieee_root():
    """sqrt_exact of every sampled subnormal equals numpy's sqrt."""
    xs = _subnormals()
    out = np.empty_like(xs)
    _sqrt_all(xs, out)
    assert np.array_equal(out.view(np.int64), np.sqrt(xs).view(np.int64))


def test_parked_rate_monitor_matches_its_recurrence():
    """A step API parked in FALLBACK records R (subnormal most of the time) and c_rate as the IEEE recurrence gives."""
    cfg = builtin("recommended").with_overrides({"telemetry.ring_capacity": 1 << 17})
    ctl = StepController(cfg)
    for y in np.sin(np.arange(100_000) * 0.01).tolist():
        ctl.step(y, 0.5)
    samples, _ = ctl.drain()
    assert len(samples) == 100_000
    R = samples["R"]
    assert np.count_nonzero((R > 0.0) & (R < SMALLEST_NORMAL)) > 20_000  # the fast path ran
    q = ctl._loop.params[0]
    beta, rate_scale, w_rate = np.float64(q["beta_r"]), np.float64(q["rate_scale"]), np.float64(q["w_rate"])
    theta_dot = samples["theta_dot"]
    rate_sq = np.zeros(len(samples))
    for i in range(theta_dot.shape[1]):
        rate_sq = rate_sq + theta_dot[:, i] * theta_dot[:, i]
    expected = np.empty_like(R)
    previous = np.float64(0.0)
    for k in range(len(R)):
        previous = beta * previous + (np.float64(1.0) - beta) * rate_sq[k]
        expected[k] = previous
    assert np.array_equal(R.view(np.int64), expected.view(np.int64))
    expected_rate = w_rate * (np.sqrt(expected) / rate_scale)
    assert np.array_equal(samples["c_rate"].view(np.int64), expected_rate.view(np.int64))
