"""First-order plant identification from a recording, for model-based resimulation.

Model (the seed's plant, forward Euler at the log's dt):

    y[k+1] = y[k] + dt * (a * y[k] + b * u[k] + c + d[k])

fitted by least squares in integrated form over windows of m = round(0.5 s / dt) steps,

    y[k+m] - y[k] = a * dt * sum(y[k..k+m-1]) + b * dt * sum(u[k..k+m-1]) + c * m * dt,

over every window of valid samples (finite y, valid sensor flag, finite u). u is the
applied control ``u_act``. The integrated form is still linear least squares on y and u,
but the measurement noise enters the sums averaged instead of differentiated (a one-step
difference divides the noise by dt and drives R^2 towards 0). The constant c absorbs a
constant sensor bias (-a * bias) and a mean disturbance. d[k] are the one-step residuals
of the fitted model: resimulating with them as the plant disturbance ("residuals held
fixed", the default) reproduces the recorded y for the recorded control and shows how a
different control would have moved it; without them the model runs noise-free. A plant
that changes during the log (a bias switched on, a parameter change) is fitted by one
average model; the report's R^2 and residual RMS say how well it explains the log.
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.record_layout import EXO_DTYPE
from mrac_telemetry.scenarios import Scenario


@attrs.frozen(eq=False)
class PlantFit:
    a: float
    b: float
    c: float
    r_squared: float
    residual_rms: float
    samples_used: int
    dt: float
    y0: float
    residuals: np.ndarray  # one-step d[k] for k = 0..n-2 (0 where a pair was not usable)
    window: int = 1  # steps per fit window

    @property
    def pole(self) -> float:
        return self.a

    def to_dict(self) -> dict:
        return {
            "model": "y[k+1] = y[k] + dt*(a*y[k] + b*u[k] + c + d[k])",
            "method": f"least squares, integrated over {self.window}-step windows",
            "a": self.a,
            "b": self.b,
            "c": self.c,
            "r_squared": self.r_squared,
            "residual_rms": self.residual_rms,
            "samples_used": self.samples_used,
            "dt": self.dt,
            "y0": self.y0,
        }

    def summary(self) -> str:
        return (
            f"identified first-order plant: dy/dt = {self.a:.4f} y {self.b:+.4f} u {self.c:+.4f} "
            f"(R^2 = {self.r_squared:.4f} over {self.samples_used} windows of {self.window} steps; "
            f"one-step residual RMS {self.residual_rms:.4g})"
        )


WINDOW_SECONDS = 0.5


def fit_first_order(samples: np.ndarray, dt: float, source: str = "log") -> PlantFit:
    """Least-squares first-order fit (integrated form) of y against the applied control u_act."""
    y = np.asarray(samples["y"], np.float64)
    u = np.asarray(samples["u_act"], np.float64)
    ok = np.isfinite(y) & np.isfinite(u) & (samples["sensor_invalid"] == 0)
    m = max(1, int(round(WINDOW_SECONDS / dt)))
    n = len(y)
    if n <= m:
        raise LogFormatError(f"too short to identify a plant ({n} samples, a fit window is {m + 1})", path=source)
    ys = np.where(ok, y, 0.0)
    us = np.where(ok, u, 0.0)
    cy = np.concatenate(([0.0], np.cumsum(ys)))
    cu = np.concatenate(([0.0], np.cumsum(us)))
    cbad = np.concatenate(([0], np.cumsum(~ok)))
    k = np.arange(n - m)
    usable = (cbad[k + m + 1] - cbad[k]) == 0  # every sample of the window valid, end included
    if usable.sum() < 3:
        raise LogFormatError(f"too few windows of valid samples to identify a plant ({int(usable.sum())})", path=source)
    k = k[usable]
    lhs = y[k + m] - y[k]
    X = np.column_stack([(cy[k + m] - cy[k]) * dt, (cu[k + m] - cu[k]) * dt, np.full(len(k), m * dt)])
    coef, *_ = np.linalg.lstsq(X, lhs, rcond=None)
    a, b, c = (float(v) for v in coef)
    fitted = lhs - X @ coef
    dev = lhs - lhs.mean()
    ss_tot = float(dev @ dev)
    r2 = 1.0 - float(fitted @ fitted) / ss_tot if ss_tot > 0 else math.nan
    pair = ok[:-1] & ok[1:]
    residuals = np.zeros(n - 1)
    step = (y[1:] - y[:-1]) / dt - a * y[:-1] - b * u[:-1] - c
    residuals[pair] = step[pair]
    rms = math.sqrt(float(residuals[pair] @ residuals[pair]) / max(1, int(pair.sum())))
    y0 = float(y[0]) if np.isfinite(y[0]) else 0.0
    return PlantFit(a, b, c, r2, rms, int(len(k)), dt, y0, residuals, m)


def model_scenario(log, fit: PlantFit, residuals: bool = True) -> Scenario:
    """A scenario whose true plant is the identified model, driven by the log's reference."""
    n = log.contiguous
    s = log.samples[:n]
    exo = np.zeros(n, EXO_DTYPE)
    exo["r"] = s["r"]
    exo["a_p"] = fit.a
    exo["b_p"] = fit.b
    exo["disturbance"] = fit.c
    if residuals:
        exo["disturbance"][: n - 1] += fit.residuals[: n - 1]
    exo["u_limit"] = s["u_limit"]
    exo["age"] = s["age"]
    exo["overrun"] = s["overrun"]
    # recorded sensor dropouts stay dropouts; the model's own measurement is noise-free
    exo["dropout"] = ~np.isfinite(s["y"])
    return Scenario(
        name=f"model:{log.scenario.get('name', 'log')}",
        seed=0,
        dt=log.dt,
        exo=exo,
        labels=log.labels,
        description=f"identified first-order plant of {log.source} (model-based)",
    )
