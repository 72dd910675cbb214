"""The simulated true plant: first-order dynamics (forward Euler, as in the seed), an
optional actuator pole and sensor pole (unmodeled high-frequency dynamics), a measurement
delay line, sensor bias, noise and dropouts. The controller never sees this state."""

from __future__ import annotations

import math

from ._jit import helper_jit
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
    x = ps["x"]
    x = x + dt * (ex["a_p"] * x + ex["b_p"] * u_applied + ex["disturbance"])
    ps["x"] = x
    if pp["sensor_tau"] > 0.0:
        ps["x_sensor"] = ps["x_sensor"] + dt * (x - ps["x_sensor"]) / pp["sensor_tau"]
    else:
        ps["x_sensor"] = x
