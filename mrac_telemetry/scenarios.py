"""Scenarios: exogenous inputs, generated block by block, with ground-truth labels.

A scenario is everything outside the controller: reference, sensor bias, measurement
noise, plant disturbance, the true plant's parameter schedule, actuator limit, sensor
dropouts and delay, and unmodeled actuator/sensor poles. Each carries labelled time
intervals saying what the supervisor should do there:

* ``intervene`` -- a fault: a reset or freeze is justified, and none is a missed fault;
* ``tolerate``  -- a condition where intervening is justified but not required;
* ``adapt``     -- a genuine plant change the adaptive law should follow without a reset.

Every scenario is a plan (fault parameters, drawn up front: a few numbers) and an
:class:`ExoSource` that fills the exogenous rows of any run of consecutive steps from it.
The random noise streams are consumed in step order, so the rows of a run generated in
blocks of any size are bit for bit those generated at once (``Scenario.exo``), and a run of
any length needs memory for one block only. ``duration`` lengthens a scenario: its first
episode is the default scenario's, the noise streams continue, and faults repeat every
:data:`REPEAT_PERIOD` seconds (each repetition drawn from its own stream) or, for the
conditions that last to the end of the run, simply persist.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Callable, Iterator
from typing import Any

import attrs
import numpy as np

from .config import Config
from .errors import ScenarioError
from .record_layout import EXO_DTYPE
from .resources import check_steps

#: What a ground-truth label asks of the supervisor, in words (reports print this legend).
EXPECTATION_MEANINGS = {
    "intervene": "a fault: acting is right, not acting misses it",
    "tolerate": "acting is justified but not required",
    "adapt": "a genuine plant change: adapt, a reset there is false",
}
EXPECTATIONS = tuple(EXPECTATION_MEANINGS)
REPEAT_PERIOD = 600.0  # a long run repeats its scenario's faults once per 10 minutes
EPISODE_STREAM = 15  # key of the repeated episodes' random streams: default_rng([seed, 15, episode])
DURATION_UNITS = {"": 1.0, "s": 1.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str | float) -> float:
    """Seconds from ``"10h"``, ``"90min"``, ``"30s"`` or a plain number of seconds."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value, unit = float(text), ""
    else:
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*(s|min|h)?\s*", str(text))
        if match is None:
            raise ScenarioError(f"duration must be a number with an optional unit s, min or h, e.g. 10h (got {text!r})")
        value, unit = float(match.group(1)), match.group(2) or ""
    seconds = value * DURATION_UNITS[unit]
    if not math.isfinite(seconds) or seconds <= 0.0:
        raise ScenarioError(f"duration must be positive and finite (got {text!r})")
    return seconds


@attrs.frozen
class Label:
    """A ground-truth interval [start, end) in seconds."""

    start: float
    end: float
    kind: str
    expect: str = attrs.field(validator=attrs.validators.in_(EXPECTATIONS))

    def to_dict(self) -> dict:
        return {"start": self.start, "end": self.end, "kind": self.kind, "expect": self.expect}


# (exo rows, their times, the noise stream) -> None: fills the rows in place. The rows arrive
# in step order and every block exactly once, so a stream is consumed as by one whole pass.
BlockFill = Callable[[np.ndarray, np.ndarray, Any], None]


@attrs.frozen(eq=False)
class ExoSource:
    """The exogenous rows of ``steps`` steps of ``dt``, produced in order by :meth:`open`."""

    steps: int
    dt: float
    defaults: tuple[float, float]  # the nominal plant (a_p, b_p) of rows without a schedule
    fill: BlockFill
    noise: Callable[[], Any]  # a fresh noise stream, positioned at step 0

    def open(self) -> ExoStream:
        return ExoStream(self)

    def blocks(self, size: int) -> Iterator[tuple[int, np.ndarray]]:
        """(first step, rows) for consecutive blocks of ``size`` steps (the last may be shorter).

        Each block is a new array the caller may keep.
        """
        if size < 1:
            raise ScenarioError(f"block size must be >= 1 (got {size})")
        stream = self.open()
        for k0 in range(0, self.steps, size):
            out = np.empty(min(size, self.steps - k0), EXO_DTYPE)
            stream.fill(out)
            yield k0, out

    def whole(self) -> np.ndarray:
        out = np.empty(self.steps, EXO_DTYPE)
        self.open().fill(out)
        return out


class ExoStream:
    """One pass over an :class:`ExoSource`: each :meth:`fill` continues where the last stopped."""

    def __init__(self, source: ExoSource):
        self.source = source
        self.position = 0
        self._noise = source.noise()

    def fill(self, out: np.ndarray) -> None:
        """Overwrite every field of ``out`` with the rows of the next ``len(out)`` steps."""
        n = len(out)
        if self.position + n > self.source.steps:
            raise ScenarioError(f"the scenario has {self.source.steps} steps; {self.position + n} requested")
        reset_rows(out, *self.source.defaults)
        t = np.arange(self.position, self.position + n) * self.source.dt
        self.source.fill(out, t, self._noise)
        self.position += n


def reset_rows(exo: np.ndarray, a_p: float, b_p: float) -> None:
    """Rows of a quiet nominal plant (no bias, noise, disturbance or faults)."""
    exo[...] = 0
    exo["a_p"] = a_p
    exo["b_p"] = b_p
    exo["u_limit"] = math.inf


@attrs.frozen(eq=False)
class Scenario:
    """A scenario's inputs (``exo``, whole, or generated from ``source`` on demand) and labels."""

    name: str
    seed: int
    dt: float
    _exo: np.ndarray | None
    labels: tuple[Label, ...]
    description: str = ""
    actuator_tau: float = 0.0
    sensor_tau: float = 0.0
    source: ExoSource | None = None

    def __attrs_post_init__(self):
        if self._exo is None and self.source is None:
            raise ScenarioError(f"scenario {self.name!r} has neither inputs nor a source")

    @property
    def exo(self) -> np.ndarray:
        """Every row at once (generated on first use for a streamed scenario: memory ~ 72 B per step)."""
        if self._exo is None:
            object.__setattr__(self, "_exo", self.source.whole())
        return self._exo

    @property
    def materialized(self) -> bool:
        return self._exo is not None

    @property
    def steps(self) -> int:
        return len(self._exo) if self._exo is not None else self.source.steps

    @property
    def duration(self) -> float:
        return self.steps * self.dt

    def open(self) -> ExoStream | _ArrayStream:
        """A stream of this scenario's rows in step order (from the array when it is held)."""
        return _ArrayStream(self._exo) if self._exo is not None else self.source.open()

    def blocks(self, size: int) -> Iterator[tuple[int, np.ndarray]]:
        """(first step, rows) for consecutive blocks of ``size`` steps."""
        if self._exo is not None:
            for k0 in range(0, self.steps, size):
                yield k0, self._exo[k0 : k0 + size]
        else:
            yield from self.source.blocks(size)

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


class _ArrayStream:
    def __init__(self, exo: np.ndarray):
        self._exo = exo
        self.position = 0

    def fill(self, out: np.ndarray) -> None:
        out[...] = self._exo[self.position : self.position + len(out)]
        self.position += len(out)


def empty_exo(steps: int, cfg: Config) -> np.ndarray:
    """Exogenous rows for a quiet nominal plant (no bias, noise, disturbance or faults)."""
    exo = np.zeros(steps, EXO_DTYPE)
    reset_rows(exo, cfg.plant.a_p, cfg.plant.b_p)
    return exo


def step_count(duration: float, cfg: Config) -> int:
    """The seed's int(final_time / dt), refused (ConfigError on ``dt``) when the run would not fit in memory."""
    steps = duration / cfg.dt
    check_steps(cfg, duration, steps)
    return int(steps)


def seed_reference(t: float) -> float:
    if t < 85.0:
        return math.sin(0.45 * t) + 0.4 * math.sin(1.2 * t)
    return 0.15 * math.sin(0.2 * t)


def _source(cfg: Config, steps: int, fill: BlockFill, noise: Callable[[], Any]) -> ExoSource:
    return ExoSource(steps=steps, dt=cfg.dt, defaults=(cfg.plant.a_p, cfg.plant.b_p), fill=fill, noise=noise)


def _clip_labels(labels, end: float) -> tuple[Label, ...]:
    """Labels of a run cut at ``end`` s (a no-op for the default durations)."""
    return tuple(Label(lb.start, min(lb.end, end), lb.kind, lb.expect) for lb in labels if lb.start < end)


SEED_DURATION = 120.0


def _seed(cfg: Config, seed: int, duration: float = SEED_DURATION) -> Scenario:
    """The seed lesson's run, to the last bit: its reference, noise stream, bias and plant change.

    Longer runs continue its last phase (changed plant, weak reference) to the end.
    """
    dt = cfg.dt
    steps = step_count(duration, cfg)
    a_nominal = cfg.plant.a_p

    def fill(exo, t, rng):
        r = exo["r"]
        bias = exo["bias"]
        noise = exo["noise"]
        dist = exo["disturbance"]
        a_p = exo["a_p"]
        k0 = _first_step(t, dt)
        for i in range(len(exo)):
            tk = (k0 + i) * dt  # the seed's t = k * dt, in Python floats
            a_p[i] = a_nominal if tk < 75.0 else -1.05
            r[i] = seed_reference(tk)
            bias[i] = 0.50 if 35.0 <= tk < 65.0 else 0.0
            noise[i] = 0.025 * rng.gauss(0.0, 1.0)
            dist[i] = 0.12 * math.sin(2.3 * tk)

    labels = (
        Label(35.0, 65.0, "sensor_bias", "intervene"),
        Label(75.0, duration, "plant_change", "adapt"),
        Label(85.0, duration, "weak_excitation", "tolerate"),
    )
    return Scenario(
        name="seed",
        seed=seed,
        dt=dt,
        exo=None,
        labels=_clip_labels(labels, duration),
        description="the seed lesson: 0.5 bias in 35-65 s, plant change at 75 s, weak reference after 85 s",
        source=_source(cfg, steps, fill, lambda: random.Random(seed)),  # the seed's random.seed(4); gauss per step
    )


def _first_step(t: np.ndarray, dt: float) -> int:
    """The step index of a block's first row (its time is that index times dt)."""
    return int(round(float(t[0]) / dt)) if len(t) else 0


# ----------------------------------------------------------------------------- library
#
# Every library scenario shares one nominal base: the seed's rich reference, measurement
# noise (sigma 0.025) and plant disturbance (0.12 sin 2.3t) on the config's nominal plant,
# for 100 s. Each fault is drawn from the scenario's own random stream (numpy PCG64 seeded
# with ``seed``), so a seed reproduces a run and different seeds vary onset, size and length.
# The whole-array generation drew the noise first and the faults after it from the same
# stream: the plan is drawn from a copy that skips the default duration's noise draws.

LIBRARY_DURATION = 100.0
COMBINED_TIMING_DURATION = 130.0
COMBINED_DURATION = 160.0
DRIFT_DURATION = 1800.0
ScenarioFactory = Callable[..., Scenario]
SCENARIOS: dict[str, tuple[ScenarioFactory, int, str]] = {
    "seed": (_seed, 4, "the seed lesson's run (bias 35-65 s, plant change at 75 s, weak reference after 85 s)"),
}
DEFAULT_DURATIONS: dict[str, float] = {"seed": SEED_DURATION}


def register(name: str, default_seed: int, summary: str, duration: float = LIBRARY_DURATION):
    """Add a scenario factory ``(cfg, seed, duration)`` to SCENARIOS under ``name`` (listed in registration order)."""

    def wrap(factory: ScenarioFactory) -> ScenarioFactory:
        SCENARIOS[name] = (factory, default_seed, summary)
        DEFAULT_DURATIONS[name] = duration
        return factory

    return wrap


# A fault is applied to rows given their times: (exo, t) -> None
Fault = Callable[[np.ndarray, np.ndarray], None]

_SKIP_BLOCK = 1 << 16


def _plan_rng(seed: int, default_steps: int) -> np.random.Generator:
    """The stream as the whole-array generation left it after its ``default_steps`` noise draws."""
    rng = np.random.default_rng(seed)
    for k0 in range(0, default_steps, _SKIP_BLOCK):
        rng.standard_normal(min(_SKIP_BLOCK, default_steps - k0))
    return rng


def _base_fill(faults: list[Fault]) -> BlockFill:
    def fill(exo, t, rng):
        exo["r"] = np.sin(0.45 * t) + 0.4 * np.sin(1.2 * t)
        exo["noise"] = 0.025 * rng.standard_normal(len(exo))
        exo["disturbance"] = 0.12 * np.sin(2.3 * t)
        for fault in faults:
            fault(exo, t)

    return fill


def _window(rng, t_lo: float, t_hi: float, length_lo: float, length_hi: float) -> tuple[float, float]:
    start = float(np.round(rng.uniform(t_lo, t_hi), 2))
    return start, float(np.round(start + rng.uniform(length_lo, length_hi), 2))


def _mask(t: np.ndarray, start: float, end: float) -> np.ndarray:
    return (t >= start) & (t < end)


def _shift(label: Label, offset: float) -> Label:
    if offset == 0.0:
        return label
    return Label(label.start + offset, label.end + offset, label.kind, label.expect)


def _same_time(t: np.ndarray) -> np.ndarray:
    return t


def _draw_bias(rng, labels, cfg, at, offset: float = 0.0):
    start, end = _window(rng, 25.0, 40.0, 20.0, 30.0)
    size = float(rng.uniform(0.35, 0.6)) * (1.0 if rng.random() < 0.5 else -1.0)
    labels.append(Label(start, end, "sensor_bias", "intervene"))

    def fault(exo, t):
        exo["bias"][_mask(at(t), start + offset, end + offset)] += size

    return fault, f"sensor bias {size:+.3f} in {start:.2f}-{end:.2f} s"


def _draw_dropout(rng, labels, cfg, at, offset: float = 0.0):
    windows = []
    for _ in range(int(rng.integers(2, 5))):
        start = float(np.round(rng.uniform(20.0, 80.0), 2))
        end = float(np.round(start + rng.uniform(0.05, 0.6), 2))
        labels.append(Label(start, end, "sensor_dropout", "intervene"))
        windows.append((start, end))

    def fault(exo, t):
        te = at(t)
        for start, end in windows:
            exo["dropout"][_mask(te, start + offset, end + offset)] = 1

    return fault, "sensor dropouts (NaN) in " + ", ".join(f"{s:.2f}-{e:.2f}" for s, e in windows) + " s"


def _draw_delay(rng, labels, cfg, at, offset: float = 0.0):
    start, end = _window(rng, 25.0, 40.0, 20.0, 30.0)
    steps = int(rng.integers(15, 40))
    labels.append(Label(start, end, "measurement_delay", "intervene"))

    def fault(exo, t):
        m = _mask(at(t), start + offset, end + offset)
        exo["delay"][m] = steps
        exo["age"][m] = steps * cfg.dt  # the sensor stamps its samples: the delay monitor can see it

    return fault, f"measurement delay {steps} samples in {start:.2f}-{end:.2f} s"


def _draw_saturation(rng, labels, cfg, at, offset: float = 0.0):
    start, end = _window(rng, 25.0, 40.0, 15.0, 25.0)
    limit = float(rng.uniform(0.5, 0.9))
    labels.append(Label(start, end, "actuator_saturation", "intervene"))

    def fault(exo, t):
        m = _mask(at(t), start + offset, end + offset)
        exo["u_limit"][m] = limit
        exo["r"][m] *= 2.0  # a demanding command the weakened actuator cannot follow

    return fault, f"actuator limit {limit:.2f} with doubled reference in {start:.2f}-{end:.2f} s"


def _draw_plant_change(rng, labels, cfg, at, until: float):
    change_at = float(np.round(rng.uniform(30.0, 50.0), 2))
    ramp = float(np.round(rng.uniform(0.0, 8.0), 2)) if rng.random() < 0.5 else 0.0
    a_new = float(rng.uniform(-1.3, -0.5))
    b_new = float(rng.uniform(0.8, 1.5))
    labels.append(Label(change_at, until, "plant_change", "adapt"))
    a0, b0 = cfg.plant.a_p, cfg.plant.b_p

    def fault(exo, t):
        te = at(t)
        frac = np.clip((te - change_at) / ramp, 0.0, 1.0) if ramp > 0 else (te >= change_at).astype(float)
        exo["a_p"] = a0 + frac * (a_new - a0)
        exo["b_p"] = b0 + frac * (b_new - b0)

    shape = f"ramp over {ramp:.2f} s" if ramp > 0 else "step"
    return fault, f"plant change at {change_at:.2f} s ({shape}) to a_p={a_new:.3f}, b_p={b_new:.3f}"


def _run_end(steps: int, dt: float) -> float:
    """The end of the last step, as the whole-array generation computed it (t[-1] + dt)."""
    return float(np.float64((steps - 1) * dt) + dt)


def _repeats(duration: float, default: float) -> list[float]:
    """Start times of the repeated fault episodes after the first (each one whole inside the run)."""
    period = max(default, REPEAT_PERIOD)
    return [j * period for j in range(1, int(duration // period) + 1) if j * period + default <= duration]


def _library(name, cfg, seed, duration, default, episode, summary_parts=None, **plant) -> Scenario:
    """A library scenario: the base plus ``episode(rng, labels, at, offset, until) -> (faults, text)``."""
    steps = step_count(duration, cfg)
    until = _run_end(steps, cfg.dt)
    labels: list[Label] = []
    faults, texts = episode(_plan_rng(seed, step_count(default, cfg)), labels, 0.0, until)
    repeats = 0
    for j, offset in enumerate(_repeats(duration, default), start=1):
        more: list[Label] = []
        extra, _ = episode(np.random.default_rng([seed, EPISODE_STREAM, j]), more, offset, until)
        faults += extra
        labels += [_shift(label, offset) for label in more]
        repeats += bool(extra)
    text = "; ".join(texts) + (
        f"; repeated {repeats} times, every {max(default, REPEAT_PERIOD):g} s" if repeats else ""
    )
    return Scenario(
        name=name,
        seed=seed,
        dt=cfg.dt,
        exo=None,
        labels=_clip_labels(labels, until),
        description=text,
        source=_source(cfg, steps, _base_fill(faults), lambda: np.random.default_rng(seed)),
        **plant,
    )


@register("nominal", 1, "rich reference, noise and disturbance on the nominal plant: no fault")
def _nominal(cfg: Config, seed: int, duration: float = LIBRARY_DURATION) -> Scenario:
    return _library(
        "nominal",
        cfg,
        seed,
        duration,
        LIBRARY_DURATION,
        lambda rng, labels, offset, until: ([], ["nominal plant, rich reference, no fault"]),
    )


def _single_fault(name: str, draw):
    """A scenario made of the nominal base plus one injected fault (repeated in long runs)."""

    def factory(cfg: Config, seed: int, duration: float = LIBRARY_DURATION) -> Scenario:
        def episode(rng, labels, offset, until):
            # a repeated episode's windows are its labels' absolute times (start + offset), so
            # mask and label agree to the last row
            fault, text = draw(rng, labels, cfg, _same_time, offset)
            return [fault], [text]

        return _library(name, cfg, seed, duration, LIBRARY_DURATION, episode)

    return factory


for _name, _seed_default, _draw, _summary in (
    ("bias", 2, _draw_bias, "a sensor bias of 0.35-0.6 for 20-30 s: a reset is justified"),
    ("dropout", 3, _draw_dropout, "2-4 bursts of NaN measurements (0.05-0.6 s): sensor-invalid handling"),
    ("delay", 4, _draw_delay, "a 15-40 sample measurement delay (time-stamped) for 20-30 s"),
    ("saturation", 5, _draw_saturation, "actuator limit drops to 0.5-0.9 under a doubled reference for 15-25 s"),
):
    register(_name, _seed_default, _summary)(_single_fault(_name, _draw))


@register("weak-excitation", 6, "the reference becomes a slow small sine after 30-45 s: drift risk")
def _weak_excitation(cfg: Config, seed: int, duration: float = LIBRARY_DURATION) -> Scenario:
    def episode(rng, labels, offset, until):
        if offset:
            return [], []  # the weak reference lasts to the end of the run
        at = float(np.round(rng.uniform(30.0, 45.0), 2))

        def fault(exo, t):
            m = t >= at
            exo["r"][m] = 0.15 * np.sin(0.2 * t[m])

        labels.append(Label(at, until, "weak_excitation", "tolerate"))
        return [fault], [f"weak reference from {at:.2f} s"]

    return _library("weak-excitation", cfg, seed, duration, LIBRARY_DURATION, episode)


@register("plant-change", 7, "a genuine a_p/b_p change (step or ramp) under rich excitation: adapt, do not reset")
def _plant_change(cfg: Config, seed: int, duration: float = LIBRARY_DURATION) -> Scenario:
    def episode(rng, labels, offset, until):
        if offset:
            return [], []  # the changed plant stays changed
        fault, text = _draw_plant_change(rng, labels, cfg, _same_time, until)
        return [fault], [text]

    return _library("plant-change", cfg, seed, duration, LIBRARY_DURATION, episode)


@register("unmodeled-dynamics", 8, "a fast actuator pole and a sensor pole the controller does not model")
def _unmodeled(cfg: Config, seed: int, duration: float = LIBRARY_DURATION) -> Scenario:
    taus = _plan_rng(seed, step_count(LIBRARY_DURATION, cfg))
    actuator_tau = float(np.round(taus.uniform(0.03, 0.12), 3))
    sensor_tau = float(np.round(taus.uniform(0.01, 0.05), 3))

    def episode(rng, labels, offset, until):
        if offset:
            return [], []  # the poles are there all the time

        def fault(exo, t):
            exo["disturbance"] += 0.05 * np.sin(25.0 * t)  # high-frequency content the poles shape

        labels.append(Label(0.0, until, "unmodeled_dynamics", "tolerate"))
        return [fault], [f"actuator pole tau={actuator_tau} s, sensor pole tau={sensor_tau} s, 25 rad/s disturbance"]

    return _library(
        "unmodeled-dynamics",
        cfg,
        seed,
        duration,
        LIBRARY_DURATION,
        episode,
        actuator_tau=actuator_tau,
        sensor_tau=sensor_tau,
    )


@register("combined", 9, "bias, then saturation, dropouts and a late genuine plant change", COMBINED_DURATION)
def _combined(cfg: Config, seed: int, duration: float = COMBINED_DURATION) -> Scenario:
    def episode(rng, labels, offset, until):
        key = (
            [seed]
            if offset == 0.0
            else [seed, EPISODE_STREAM, int(round(offset / max(COMBINED_DURATION, REPEAT_PERIOD)))]
        )
        faults, parts = [], []
        fault, text = _draw_bias(rng, labels, cfg, _same_time, offset)
        faults.append(fault)
        parts.append(text)
        # saturation after the bias window, plant change last
        fault, text = _draw_saturation(np.random.default_rng([*key, 1]), labels, cfg, lambda t: t - 45.0, offset)
        labels[-1] = _shift(labels[-1], 45.0)
        faults.append(fault)
        parts.append(text)
        fault, text = _draw_dropout(np.random.default_rng([*key, 2]), labels, cfg, _same_time, offset)
        faults.append(fault)
        parts.append(text)
        if offset == 0.0:  # one genuine change; the changed plant stays
            fault, text = _draw_plant_change(
                np.random.default_rng([*key, 3]), labels, cfg, lambda t: t - 85.0, until - 85.0
            )
            labels[-1] = _shift(labels[-1], 85.0)
            faults.append(fault)
            parts.append(text)
        labels.sort(key=lambda label: label.start)
        return faults, parts

    return _library("combined", cfg, seed, duration, COMBINED_DURATION, episode)


@register(
    "drift", 10, "slowly growing sensor bias and slowly varying disturbance under weak excitation", DRIFT_DURATION
)
def _drift(cfg: Config, seed: int, duration: float = DRIFT_DURATION) -> Scenario:
    """The seed's section 2: parameter drift as a long-duration problem (bias ramp over the whole run)."""
    steps = step_count(duration, cfg)
    until = _run_end(steps, cfg.dt)
    plan = np.random.default_rng([seed, 1])
    onset = float(np.round(plan.uniform(0.05, 0.2) * duration, 2))
    final = float(plan.uniform(0.4, 0.7)) * (1.0 if plan.random() < 0.5 else -1.0)
    slow_period = float(plan.uniform(1200.0, 3600.0))  # 20-60 min: the disturbance's envelope
    offset_period = float(plan.uniform(1800.0, 5400.0))
    phase = float(plan.uniform(0.0, 2.0 * math.pi))
    span = max(duration - onset, cfg.dt)

    def fill(exo, t, rng):
        exo["r"] = 0.15 * np.sin(0.2 * t)  # the seed's weak reference, all the time
        exo["noise"] = 0.025 * rng.standard_normal(len(exo))
        envelope = 1.0 + 0.5 * np.sin(2.0 * np.pi * t / slow_period + phase)
        exo["disturbance"] = 0.12 * envelope * np.sin(2.3 * t) + 0.05 * np.sin(2.0 * np.pi * t / offset_period)
        exo["bias"] = final * np.clip((t - onset) / span, 0.0, 1.0)

    crossing = float(np.round(onset + 0.35 / abs(final) * span, 2))  # where the bias reaches a bias fault's size
    labels = [
        Label(0.0, until, "weak_excitation", "tolerate"),
        Label(onset, crossing, "sensor_bias_drift", "tolerate"),
        Label(crossing, until, "sensor_bias_drift", "intervene"),
    ]
    text = (
        f"sensor bias ramp from {onset:.2f} s to {final:+.3f} at the end, disturbance envelope period "
        f"{slow_period:.0f} s, offset period {offset_period:.0f} s, weak reference"
    )
    return Scenario(
        name="drift",
        seed=seed,
        dt=cfg.dt,
        exo=None,
        labels=_clip_labels(labels, until),
        description=text,
        source=_source(cfg, steps, fill, lambda: np.random.default_rng(seed)),
    )


@register(
    "combined-timing",
    11,
    "unmodeled poles throughout, a measurement delay, then weak excitation",
    COMBINED_TIMING_DURATION,
)
def _combined_timing(cfg: Config, seed: int, duration: float = COMBINED_TIMING_DURATION) -> Scenario:
    """Section 8 item 5's other joint case: the conditions ``combined`` leaves out, in one run."""
    taus = _plan_rng(seed, step_count(COMBINED_TIMING_DURATION, cfg))
    actuator_tau = float(np.round(taus.uniform(0.03, 0.12), 3))
    sensor_tau = float(np.round(taus.uniform(0.01, 0.05), 3))

    def episode(rng, labels, offset, until):
        key = [seed] if offset == 0.0 else [seed, EPISODE_STREAM, int(round(offset / REPEAT_PERIOD))]
        faults, parts = [], []
        if offset == 0.0:  # the poles are there all the time

            def poles(exo, t):
                exo["disturbance"] += 0.05 * np.sin(25.0 * t)

            faults.append(poles)
            labels.append(Label(0.0, until, "unmodeled_dynamics", "tolerate"))
            parts.append(f"actuator pole tau={actuator_tau} s, sensor pole tau={sensor_tau} s")
        fault, text = _draw_delay(np.random.default_rng([*key, 1]), labels, cfg, _same_time, offset)
        faults.append(fault)
        parts.append(text)
        if offset == 0.0:  # the weak reference lasts to the end of the run
            at = float(np.round(np.random.default_rng([*key, 2]).uniform(85.0, 95.0), 2))

            def weak(exo, t):
                m = t >= at
                exo["r"][m] = 0.15 * np.sin(0.2 * t[m])

            faults.append(weak)
            labels.append(Label(at, until, "weak_excitation", "tolerate"))
            parts.append(f"weak reference from {at:.2f} s")
        labels.sort(key=lambda label: label.start)
        return faults, parts

    return _library(
        "combined-timing",
        cfg,
        seed,
        duration,
        COMBINED_TIMING_DURATION,
        episode,
        actuator_tau=actuator_tau,
        sensor_tau=sensor_tau,
    )


def default_duration(name: str) -> float:
    if name not in SCENARIOS:
        raise ScenarioError(f"unknown scenario {name!r} (expected one of {', '.join(SCENARIOS)})")
    return DEFAULT_DURATIONS[name]


def make_scenario(
    name: str, cfg: Config, seed: int | None = None, duration: float | str | None = None, *, materialize: bool = True
) -> Scenario:
    """Build scenario ``name`` for ``cfg`` (its dt and nominal plant) with random seed ``seed``.

    ``duration`` (seconds, or a string with a unit: ``"10h"``) lengthens or shortens it (default:
    the scenario's own). With ``materialize`` the inputs are generated at once (``scenario.exo``);
    without, they stay a source the loop pulls blocks from, in memory bounded by the block size.
    """
    default = default_duration(name)
    factory, default_seed, _ = SCENARIOS[name]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ScenarioError(f"scenario seed must be a non-negative integer (got {seed!r})")
    seconds = default if duration is None else parse_duration(duration)
    # A --duration shorter than a step is the duration's fault; the default duration's, dt's (step_count)
    if duration is not None and seconds / cfg.dt < 1:
        raise ScenarioError(f"duration {seconds!r} s is shorter than one step of dt = {cfg.dt!r} s")
    scenario = factory(cfg, default_seed if seed is None else seed, seconds)
    if materialize:
        scenario.exo  # noqa: B018 -- generate now, as callers of the whole-array API expect
    return scenario
