"""A synthetic in-process rig: the seed's plant (forward Euler, no noise) driven by StepController."""

from __future__ import annotations

import time

import numpy as np

from mrac_telemetry.scenarios import Label, seed_reference

BIAS = 0.5
BIAS_WINDOW = (35.0, 65.0)  # the seed's sensor bias interval (s)
BIAS_LABEL = Label(*BIAS_WINDOW, "sensor_bias", "intervene")


def drive(ctl, cfg, steps: int, *, elapsed=None, pace: float = 0.0, stop_at: int | None = None) -> np.ndarray:
    """Run ``steps`` steps of the seed's plant x' = a_p x + b_p u with a sensor bias in BIAS_WINDOW.

    ``elapsed``: per-step measured cycle times passed to the step (default dt / 2, no overrun);
    ``pace``: seconds slept after each step (a loop with a period); ``stop_at``: raise there.
    Returns the measurements y fed to the controller.
    """
    dt, a, b = cfg.dt, cfg.plant.a_p, cfg.plant.b_p
    cycle = np.full(steps, dt / 2) if elapsed is None else np.asarray(elapsed, float)
    ys = np.zeros(steps)
    x = 0.0
    for k in range(steps):
        if stop_at is not None and k == stop_at:
            raise RuntimeError("rig lost")
        t = k * dt
        y = x + (BIAS if BIAS_WINDOW[0] <= t < BIAS_WINDOW[1] else 0.0)
        ys[k] = y
        u = ctl.step(y, seed_reference(t), float(cycle[k]))
        x = x + dt * (a * x + b * u)
        if pace:
            time.sleep(pace)
    return ys
