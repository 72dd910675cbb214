"""Scenarios: exogenous inputs generated up front, with ground-truth labels.

A scenario is everything outside the controller: reference, sensor bias, measurement
noise, plant disturbance, the true plant's parameter schedule, actuator limit, sensor
dropouts and delay, and unmodeled actuator/sensor poles. Each carries labelled time
intervals saying what the supervisor should do there:

* ``intervene`` -- a fault: a reset or freeze is justified, and none is a missed fault;
* ``tolerate``  -- a condition where intervening is justified but not required;
* ``adapt``     -- a genuine plant change the adaptive law should follow without a reset.
"""

from __future__ import annotations

import math
import random
from typing import Callable

import attrs
import numpy as np

from .config import Config
from .errors import ScenarioError
from .record_layout import EXO_DTYPE

EXPECTATIONS = ("intervene", "tolerate", "adapt")


@attrs.frozen
class Label:
    """A ground-truth interval [start, end) in seconds."""

    start: float
    end: float
    kind: str
    expect: str = attrs.field(validator=attrs.validators.in_(EXPECTATIONS))

    def to_dict(self) -> dict:
        return {"start": self.start, "end": self.end, "kind": self.kind, "expect": self.expect}


@attrs.frozen(eq=False)
class Scenario:
    name: str
    seed: int
    dt: float
    exo: np.ndarray
    labels: tuple[Label, ...]
    description: str = ""
    actuator_tau: float = 0.0
    sensor_tau: float = 0.0

    @property
    def steps(self) -> int:
        return len(self.exo)

    @property
    def duration(self) -> float:
        return self.steps * self.dt

    def to_metadata(self) -> dict:
        return {
            "name": self.name,
            "seed": self.seed,
            "dt": self.dt,
            "steps": self.steps,
            "description": self.description,
            "actuator_tau": self.actuator_tau,
            "sensor_tau": self.sensor_tau,
            "labels": [label.to_dict() for label in self.labels],
        }


def empty_exo(steps: int, cfg: Config) -> np.ndarray:
    """Exogenous rows for a quiet nominal plant (no bias, noise, disturbance or faults)."""
    exo = np.zeros(steps, EXO_DTYPE)
    exo["a_p"] = cfg.plant.a_p
    exo["b_p"] = cfg.plant.b_p
    exo["u_limit"] = math.inf
    return exo


def step_count(duration: float, dt: float) -> int:
    """The seed's int(final_time / dt)."""
    return int(duration / dt)


def seed_reference(t: float) -> float:
    if t < 85.0:
        return math.sin(0.45 * t) + 0.4 * math.sin(1.2 * t)
    return 0.15 * math.sin(0.2 * t)


def _seed(cfg: Config, seed: int) -> Scenario:
    """The seed lesson's run, to the last bit: its reference, noise stream, bias and plant change."""
    dt = cfg.dt
    steps = step_count(120.0, dt)
    exo = empty_exo(steps, cfg)
    rng = random.Random(seed)  # the seed's random.seed(4); random.gauss per step
    r = exo["r"]
    bias = exo["bias"]
    noise = exo["noise"]
    dist = exo["disturbance"]
    a_p = exo["a_p"]
    for k in range(steps):
        t = k * dt
        a_p[k] = cfg.plant.a_p if t < 75.0 else -1.05
        r[k] = seed_reference(t)
        bias[k] = 0.50 if 35.0 <= t < 65.0 else 0.0
        noise[k] = 0.025 * rng.gauss(0.0, 1.0)
        dist[k] = 0.12 * math.sin(2.3 * t)
    labels = (
        Label(35.0, 65.0, "sensor_bias", "intervene"),
        Label(75.0, 120.0, "plant_change", "adapt"),
        Label(85.0, 120.0, "weak_excitation", "tolerate"),
    )
    return Scenario(
        name="seed",
        seed=seed,
        dt=dt,
        exo=exo,
        labels=labels,
        description="the seed lesson: 0.5 bias in 35-65 s, plant change at 75 s, weak reference after 85 s",
    )



# ----------------------------------------------------------------------------- library
#
# Every library scenario shares one nominal base: the seed's rich reference, measurement
# noise (sigma 0.025) and plant disturbance (0.12 sin 2.3t) on the config's nominal plant,
# for 100 s. Each fault is drawn from the scenario's own random stream (numpy PCG64 seeded
# with ``seed``), so a seed reproduces a run and different seeds vary onset, size and length.

LIBRARY_DURATION = 100.0
ScenarioFactory = Callable[[Config, int], Scenario]
SCENARIOS: dict[str, tuple[ScenarioFactory, int, str]] = {
    "seed": (_seed, 4, "the seed lesson's run (bias 35-65 s, plant change at 75 s, weak reference after 85 s)"),
}


def register(name: str, default_seed: int, summary: str):
    """Add a scenario factory to SCENARIOS under ``name`` (listed in registration order)."""

    def wrap(factory: ScenarioFactory) -> ScenarioFactory:
        SCENARIOS[name] = (factory, default_seed, summary)
        return factory

    return wrap


def _base(cfg: Config, seed: int, duration: float = LIBRARY_DURATION):
    dt = cfg.dt
    steps = step_count(duration, dt)
    exo = empty_exo(steps, cfg)
    t = np.arange(steps) * dt
    rng = np.random.default_rng(seed)
    exo["r"] = np.sin(0.45 * t) + 0.4 * np.sin(1.2 * t)
    exo["noise"] = 0.025 * rng.standard_normal(steps)
    exo["disturbance"] = 0.12 * np.sin(2.3 * t)
    return exo, t, rng


def _window(rng, t_lo: float, t_hi: float, length_lo: float, length_hi: float) -> tuple[float, float]:
    start = float(np.round(rng.uniform(t_lo, t_hi), 2))
    return start, float(np.round(start + rng.uniform(length_lo, length_hi), 2))


def _mask(t: np.ndarray, start: float, end: float) -> np.ndarray:
    return (t >= start) & (t < end)


def _scenario(name, seed, cfg, exo, labels, description, **plant) -> Scenario:
    return Scenario(name=name, seed=seed, dt=cfg.dt, exo=exo, labels=tuple(labels), description=description, **plant)


def _add_bias(exo, t, rng, labels, cfg):
    start, end = _window(rng, 25.0, 40.0, 20.0, 30.0)
    size = float(rng.uniform(0.35, 0.6)) * (1.0 if rng.random() < 0.5 else -1.0)
    exo["bias"][_mask(t, start, end)] += size
    labels.append(Label(start, end, "sensor_bias", "intervene"))
    return f"sensor bias {size:+.3f} in {start:.2f}-{end:.2f} s"


def _add_dropout(exo, t, rng, labels, cfg):
    parts = []
    for _ in range(int(rng.integers(2, 5))):
        start = float(np.round(rng.uniform(20.0, 80.0), 2))
        end = float(np.round(start + rng.uniform(0.05, 0.6), 2))
        exo["dropout"][_mask(t, start, end)] = 1
        labels.append(Label(start, end, "sensor_dropout", "intervene"))
        parts.append(f"{start:.2f}-{end:.2f}")
    return "sensor dropouts (NaN) in " + ", ".join(parts) + " s"


def _add_delay(exo, t, rng, labels, cfg):
    start, end = _window(rng, 25.0, 40.0, 20.0, 30.0)
    steps = int(rng.integers(15, 40))
    m = _mask(t, start, end)
    exo["delay"][m] = steps
    exo["age"][m] = steps * cfg.dt  # the sensor stamps its samples: the delay monitor can see it
    labels.append(Label(start, end, "measurement_delay", "intervene"))
    return f"measurement delay {steps} samples in {start:.2f}-{end:.2f} s"


def _add_saturation(exo, t, rng, labels, cfg):
    start, end = _window(rng, 25.0, 40.0, 15.0, 25.0)
    limit = float(rng.uniform(0.5, 0.9))
    m = _mask(t, start, end)
    exo["u_limit"][m] = limit
    exo["r"][m] *= 2.0  # a demanding command the weakened actuator cannot follow
    labels.append(Label(start, end, "actuator_saturation", "intervene"))
    return f"actuator limit {limit:.2f} with doubled reference in {start:.2f}-{end:.2f} s"


def _add_plant_change(exo, t, rng, labels, cfg, until: float):
    at = float(np.round(rng.uniform(30.0, 50.0), 2))
    ramp = float(np.round(rng.uniform(0.0, 8.0), 2)) if rng.random() < 0.5 else 0.0
    a_new = float(rng.uniform(-1.3, -0.5))
    b_new = float(rng.uniform(0.8, 1.5))
    frac = np.clip((t - at) / ramp, 0.0, 1.0) if ramp > 0 else (t >= at).astype(float)
    exo["a_p"] = cfg.plant.a_p + frac * (a_new - cfg.plant.a_p)
    exo["b_p"] = cfg.plant.b_p + frac * (b_new - cfg.plant.b_p)
    labels.append(Label(at, until, "plant_change", "adapt"))
    shape = f"ramp over {ramp:.2f} s" if ramp > 0 else "step"
    return f"plant change at {at:.2f} s ({shape}) to a_p={a_new:.3f}, b_p={b_new:.3f}"


@register("nominal", 1, "rich reference, noise and disturbance on the nominal plant: no fault")
def _nominal(cfg: Config, seed: int) -> Scenario:
    exo, t, rng = _base(cfg, seed)
    return _scenario("nominal", seed, cfg, exo, [], "nominal plant, rich reference, no fault")


def _single_fault(name: str, inject):
    """A scenario made of the nominal base plus one injected fault."""

    def factory(cfg: Config, seed: int) -> Scenario:
        exo, t, rng = _base(cfg, seed)
        labels: list[Label] = []
        text = inject(exo, t, rng, labels, cfg)
        return _scenario(name, seed, cfg, exo, labels, text)

    return factory


for _name, _seed_default, _inject, _summary in (
    ("bias", 2, _add_bias, "a sensor bias of 0.35-0.6 for 20-30 s: a reset is justified"),
    ("dropout", 3, _add_dropout, "2-4 bursts of NaN measurements (0.05-0.6 s): sensor-invalid handling"),
    ("delay", 4, _add_delay, "a 15-40 sample measurement delay (time-stamped) for 20-30 s"),
    ("saturation", 5, _add_saturation, "actuator limit drops to 0.5-0.9 under a doubled reference for 15-25 s"),
):
    register(_name, _seed_default, _summary)(_single_fault(_name, _inject))


@register("weak-excitation", 6, "the reference becomes a slow small sine after 30-45 s: drift risk")
def _weak_excitation(cfg: Config, seed: int) -> Scenario:
    exo, t, rng = _base(cfg, seed)
    at = float(np.round(rng.uniform(30.0, 45.0), 2))
    m = t >= at
    exo["r"][m] = 0.15 * np.sin(0.2 * t[m])
    labels = [Label(at, float(t[-1] + cfg.dt), "weak_excitation", "tolerate")]
    return _scenario("weak-excitation", seed, cfg, exo, labels, f"weak reference from {at:.2f} s")


@register("plant-change", 7, "a genuine a_p/b_p change (step or ramp) under rich excitation: adapt, do not reset")
def _plant_change(cfg: Config, seed: int) -> Scenario:
    exo, t, rng = _base(cfg, seed)
    labels: list[Label] = []
    text = _add_plant_change(exo, t, rng, labels, cfg, float(t[-1] + cfg.dt))
    return _scenario("plant-change", seed, cfg, exo, labels, text)


@register("unmodeled-dynamics", 8, "a fast actuator pole and a sensor pole the controller does not model")
def _unmodeled(cfg: Config, seed: int) -> Scenario:
    exo, t, rng = _base(cfg, seed)
    actuator_tau = float(np.round(rng.uniform(0.03, 0.12), 3))
    sensor_tau = float(np.round(rng.uniform(0.01, 0.05), 3))
    exo["disturbance"] += 0.05 * np.sin(25.0 * t)  # high-frequency content the poles shape
    labels = [Label(0.0, float(t[-1] + cfg.dt), "unmodeled_dynamics", "tolerate")]
    return _scenario(
        "unmodeled-dynamics", seed, cfg, exo, labels,
        f"actuator pole tau={actuator_tau} s, sensor pole tau={sensor_tau} s, 25 rad/s disturbance",
        actuator_tau=actuator_tau, sensor_tau=sensor_tau,
    )


@register("combined", 9, "bias, then saturation, dropouts and a late genuine plant change")
def _combined(cfg: Config, seed: int) -> Scenario:
    exo, t, rng = _base(cfg, seed, duration=160.0)
    labels: list[Label] = []
    parts = [_add_bias(exo, t, rng, labels, cfg)]
    # saturation after the bias window, plant change last
    sat_rng = np.random.default_rng([seed, 1])
    shifted = t - 45.0
    parts.append(_add_saturation(exo, shifted, sat_rng, labels, cfg))
    labels[-1] = Label(labels[-1].start + 45.0, labels[-1].end + 45.0, labels[-1].kind, labels[-1].expect)
    drop_rng = np.random.default_rng([seed, 2])
    parts.append(_add_dropout(exo, t, drop_rng, labels, cfg))
    change_rng = np.random.default_rng([seed, 3])
    parts.append(_add_plant_change(exo, t - 85.0, change_rng, labels, cfg, float(t[-1] + cfg.dt) - 85.0))
    labels[-1] = Label(labels[-1].start + 85.0, labels[-1].end + 85.0, labels[-1].kind, labels[-1].expect)
    labels.sort(key=lambda label: label.start)
    return _scenario("combined", seed, cfg, exo, labels, "; ".join(parts))


@register("combined-timing", 10, "unmodeled poles throughout, a measurement delay, then weak excitation")
def _combined_timing(cfg: Config, seed: int) -> Scenario:
    """Section 8 item 5's other joint case: the conditions ``combined`` leaves out, in one run."""
    exo, t, rng = _base(cfg, seed, duration=130.0)
    end = float(t[-1] + cfg.dt)
    actuator_tau = float(np.round(rng.uniform(0.03, 0.12), 3))
    sensor_tau = float(np.round(rng.uniform(0.01, 0.05), 3))
    exo["disturbance"] += 0.05 * np.sin(25.0 * t)
    labels = [Label(0.0, end, "unmodeled_dynamics", "tolerate")]
    parts = [f"actuator pole tau={actuator_tau} s, sensor pole tau={sensor_tau} s"]
    parts.append(_add_delay(exo, t, np.random.default_rng([seed, 1]), labels, cfg))
    at = float(np.round(np.random.default_rng([seed, 2]).uniform(85.0, 95.0), 2))
    m = t >= at
    exo["r"][m] = 0.15 * np.sin(0.2 * t[m])
    labels.append(Label(at, end, "weak_excitation", "tolerate"))
    parts.append(f"weak reference from {at:.2f} s")
    labels.sort(key=lambda label: label.start)
    return _scenario("combined-timing", seed, cfg, exo, labels, "; ".join(parts),
                     actuator_tau=actuator_tau, sensor_tau=sensor_tau)


def make_scenario(name: str, cfg: Config, seed: int | None = None) -> Scenario:
    """Build scenario ``name`` for ``cfg`` (its dt and nominal plant) with random seed ``seed``."""
    if name not in SCENARIOS:
        raise ScenarioError(f"unknown scenario {name!r} (expected one of {', '.join(SCENARIOS)})")
    factory, default_seed, _ = SCENARIOS[name]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ScenarioError(f"scenario seed must be a non-negative integer (got {seed!r})")
    return factory(cfg, default_seed if seed is None else seed)
