"""The simulated true plant: first-order dynamics (forward Euler, as in the seed), an
optional actuator pole and sensor pole (unmodeled high-frequency dynamics), a measurement
delay line, sensor bias, noise and dropouts. The controller never sees this state."""

from __future__ import annotations

import math

from ._jit import helper_jit, inline_jit, jit
from .layout import MAX_DELAY_STEPS


@helper_jit
def measure(pp, ps, ex):
    """The measured output for this step: delayed (filtered) x + bias + noise, NaN on dropout."""
    source = ps["x_sensor"] if pp["sensor_tau"] > 0.0 else ps["x"]
    head = (ps["head"] + 1) % MAX_DELAY_STEPS
    ps["history"][head] = source
    ps["head"] = head
    delay = min(max(ex["delay"], 0), MAX_DELAY_STEPS - 1)
    delayed = ps["history"][(head - delay) % MAX_DELAY_STEPS]
    y = delayed + ex["bias"] + ex["noise"]
    if ex["dropout"]:
        y = math.nan
    return y


@helper_jit
def advance(pp, ps, u_act, ex):
    """x <- x + dt (a_p x + b_p u + d), with the actuator pole applied to u first."""
    dt = pp["dt"]
    if pp["actuator_tau"] > 0.0:
        u_applied = ps["x_actuator"]
        ps["x_actuator"] = u_applied + dt * (u_act - u_applied) / pp["actuator_tau"]
    else:
        u_applied = u_act
        ps["x_actuator"] = u_act
    x = euler_x(ps["x"], u_applied, ex["a_p"], ex["b_p"], ex["disturbance"], dt)
    ps["x"] = x
    if pp["sensor_tau"] > 0.0:
        ps["x_sensor"] = ps["x_sensor"] + dt * (x - ps["x_sensor"]) / pp["sensor_tau"]
    else:
        ps["x_sensor"] = x


@inline_jit
def euler_x(x, u, a_p, b_p, disturbance, dt):
    """The seed plant's forward Euler step: x + dt (a_p x + b_p u + d)."""
    return x + dt * (a_p * x + b_p * u + disturbance)


@jit
def one_step_predictions(x, u, a_p, b_p, disturbance, dt, x0, out):
    """out[k]: x[k] predicted from the recorded x[k-1] (x0 before the first) and u[k], the plant's own step."""
    prev = x0
    for k in range(len(x)):
        out[k] = euler_x(prev, u[k], a_p[k], b_p[k], disturbance[k], dt)
        prev = x[k]
