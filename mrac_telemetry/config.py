"""Frozen, validated run configuration, TOML round trip and a stable hash.

A :class:`Config` has one section per concept (``plant``, ``reference_model``,
``adaptation``, ``monitor``, ``supervisor``, ``telemetry``) and uses the seed
lesson's own names wherever it has one. Every value is checked when the object is
built; an error names the dotted field, the rule and the value found, e.g.
``supervisor.score_off must be < supervisor.score_on (got 0.7 >= 0.65)``.

Monitor memories are time constants (seconds), as in the seed's ``exp(-dt/1.0)``.
The built-in ``seed`` config holds exactly the seed's constants.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import attrs

from .errors import ConfigError, ConfigTypeError, SerializationError, UnknownConfigKeyError
from .resources import check_config

REGRESSOR_DIMENSION = {"state_reference": 2, "state_reference_bias": 3}
#: What theta[i] estimates, in the seed's names (its CSV columns kx_hat, kr_hat); kb_hat is
#: the bias gain of the state_reference_bias regressor.
PARAMETER_NAMES = ("kx_hat", "kr_hat", "kb_hat")


# ----------------------------------------------------------------------------- rules


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _path(instance: Any, attribute: attrs.Attribute) -> str:
    return f"{instance._section}.{attribute.name}" if instance._section else attribute.name


def _check_float(path: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, float):
        raise ConfigTypeError(f"{path} must be a number (got {type(value).__name__} {_fmt(value)})")
    if not math.isfinite(value):
        raise ConfigError(f"{path} must be finite (got {_fmt(value)})")


def doc(meaning: str, unit: str, also: str | None = None) -> dict[str, str]:
    """Field metadata read by :func:`explain`: what the key means, its unit ("-" for a word or
    a flag, "dimensionless" for a pure number) and any rule that involves other keys."""
    out = {"meaning": meaning, "unit": unit}
    if also is not None:
        out["also"] = also
    return out


def _ruled(validate, text: str):
    """Attach the rule's wording to a validator, so :func:`explain` can state it."""
    validate.rule = text
    return validate


def _rules_text(rules) -> str:
    return " and ".join(text for text, _ in rules)


def real(*rules: tuple[str, Callable[[float], bool]]):
    """Validator: a finite float that satisfies each named rule."""

    def validate(instance, attribute, value):
        path = _path(instance, attribute)
        _check_float(path, value)
        for text, ok in rules:
            if not ok(value):
                raise ConfigError(f"{path} must be {text} (got {_fmt(value)})")

    return _ruled(validate, "a finite number" + (f" {_rules_text(rules)}" if rules else ""))


def vector(*rules: tuple[str, Callable[[float], bool]], optional: bool = False):
    """Validator: a tuple of finite floats, each satisfying the named rules."""

    def validate(instance, attribute, value):
        path = _path(instance, attribute)
        if value is None and optional:
            return
        if not isinstance(value, tuple) or len(value) == 0:
            raise ConfigTypeError(f"{path} must be a non-empty list of numbers (got {_fmt(value)})")
        for i, item in enumerate(value):
            _check_float(f"{path}[{i}]", item)
            for text, ok in rules:
                if not ok(item):
                    raise ConfigError(f"{path}[{i}] must be {text} (got {_fmt(item)})")

    each = f", each {_rules_text(rules)}" if rules else ""
    return _ruled(validate, ("unset, or " if optional else "") + f"a list of finite numbers{each}")


def integer(*rules: tuple[str, Callable[[int], bool]]):
    def validate(instance, attribute, value):
        path = _path(instance, attribute)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigTypeError(f"{path} must be an integer (got {type(value).__name__} {_fmt(value)})")
        for text, ok in rules:
            if not ok(value):
                raise ConfigError(f"{path} must be {text} (got {_fmt(value)})")

    return _ruled(validate, "an integer" + (f" {_rules_text(rules)}" if rules else ""))


def choice(*options: str):
    def validate(instance, attribute, value):
        path = _path(instance, attribute)
        if not isinstance(value, str):
            raise ConfigTypeError(f"{path} must be a string (got {type(value).__name__} {_fmt(value)})")
        if value not in options:
            listed = ", ".join(repr(o) for o in options)
            raise ConfigError(f"{path} must be one of {listed} (got {_fmt(value)})")

    return _ruled(validate, "one of " + ", ".join(repr(o) for o in options))


POSITIVE = ("> 0", lambda v: v > 0)
NONNEGATIVE = (">= 0", lambda v: v >= 0)
NEGATIVE_HURWITZ = ("< 0 for a Hurwitz reference model", lambda v: v < 0)
NONZERO = ("nonzero", lambda v: v != 0)
OPEN_UNIT = ("in (0, 1)", lambda v: 0 < v < 1)
HALF_OPEN_UNIT = ("in (0, 1]", lambda v: 0 < v <= 1)
CLOSED_UNIT = ("in [0, 1]", lambda v: 0 <= v <= 1)
ONE_OR_MORE = (">= 1", lambda v: v >= 1)


def _fail(message: str) -> None:
    raise ConfigError(message)


# ----------------------------------------------------------------------------- sections


@attrs.frozen(kw_only=True)
class PlantConfig:
    """Nominal first-order plant x' = a_p x + b_p u + d and its actuator limit."""

    _section: ClassVar[str] = "plant"
    a_p: float = attrs.field(
        default=-0.8,
        validator=real(),
        metadata=doc("nominal plant pole a_p in x' = a_p x + b_p u + d", "1/s"),
    )
    b_p: float = attrs.field(
        default=1.1,
        validator=real(NONZERO),
        metadata=doc(
            "nominal plant input gain b_p",
            "1/s per unit of u",
            also="sign of adaptation.b_sign",
        ),
    )
    x0: float = attrs.field(default=0.0, validator=real(), metadata=doc("initial plant state x(0)", "unit of x"))
    control_limit: float = attrs.field(
        default=4.0,
        validator=real(POSITIVE),
        metadata=doc("static actuator limit: |u_act| <= control_limit", "unit of u"),
    )


@attrs.frozen(kw_only=True)
class ReferenceModelConfig:
    """Reference model x_m' = a_m x_m + b_m r (a_m < 0)."""

    _section: ClassVar[str] = "reference_model"
    a_m: float = attrs.field(
        default=-1.5,
        validator=real(NEGATIVE_HURWITZ),
        metadata=doc("reference model pole a_m in x_m' = a_m x_m + b_m r", "1/s"),
    )
    b_m: float = attrs.field(
        default=1.5,
        validator=real(NONZERO),
        metadata=doc("reference model input gain b_m", "1/s"),
    )
    x_m0: float = attrs.field(
        default=0.0,
        validator=real(),
        metadata=doc("initial reference model state x_m(0)", "unit of x"),
    )


@attrs.frozen(kw_only=True)
class AdaptationConfig:
    """Adaptive law: normalized gradient (or RLS) with leakage, dead zone and projection."""

    _section: ClassVar[str] = "adaptation"
    law: str = attrs.field(
        default="gradient",
        validator=choice("gradient", "rls"),
        metadata=doc(
            "adaptive law: normalized gradient, or recursive least squares",
            "-",
            also="'gradient' when supervisor.mode is 'seed'",
        ),
    )
    regressor: str = attrs.field(
        default="state_reference",
        validator=choice(*REGRESSOR_DIMENSION),
        metadata=doc("regressor phi: [y, r] (theta = kx_hat, kr_hat) or [y, r, 1] (+ a bias gain)", "-"),
    )
    b_sign: int = attrs.field(
        default=1,
        validator=integer(("+1 or -1", lambda v: v in (1, -1))),
        metadata=doc("known sign of the plant gain b_p", "-"),
    )
    gamma: tuple[float, ...] = attrs.field(
        default=(10.0, 8.0),
        validator=vector(POSITIVE),
        metadata=doc(
            "adaptation gains Gamma, one per parameter (gradient law)",
            "1/s",
            also="p entries (p = 2 for state_reference, 3 for state_reference_bias)",
        ),
    )
    leakage: float = attrs.field(
        default=0.002,
        validator=real(NONNEGATIVE),
        metadata=doc("sigma-leakage pulling theta toward the leakage center", "1/s"),
    )
    dead_zone: float = attrs.field(
        default=0.005,
        validator=real(NONNEGATIVE),
        metadata=doc("dead zone: no adaptation while |e| is below it", "unit of x"),
    )
    normalization: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("normalization constant m^2 in 1 + m^2 |phi|^2 of the gradient law", "dimensionless"),
    )
    lower: tuple[float, ...] = attrs.field(
        default=(-3.0, 0.2),
        validator=vector(),
        metadata=doc(
            "projection box lower bounds of theta, one per parameter",
            "unit of theta",
            also="p entries; each < adaptation.upper",
        ),
    )
    upper: tuple[float, ...] = attrs.field(
        default=(1.0, 3.0),
        validator=vector(),
        metadata=doc(
            "projection box upper bounds of theta, one per parameter",
            "unit of theta",
            also="p entries; each > adaptation.lower",
        ),
    )
    projection: str = attrs.field(
        default="box",
        validator=choice("box", "smooth"),
        metadata=doc("projection: hard box clip, or smooth boundary layer", "-"),
    )
    projection_tolerance: float = attrs.field(
        default=0.1,
        validator=real(OPEN_UNIT),
        metadata=doc("smooth projection: relative width of the boundary layer", "dimensionless"),
    )
    theta_safe: tuple[float, ...] | None = attrs.field(
        default=None,
        validator=vector(optional=True),
        metadata=doc(
            "validated safe estimate theta_s (unset: the nominal plant's ideal gains)",
            "unit of theta",
            also="p entries, inside [lower, upper]",
        ),
    )
    leakage_center: tuple[float, ...] | None = attrs.field(
        default=None,
        validator=vector(optional=True),
        metadata=doc(
            "point leakage pulls toward (unset: theta_s)",
            "unit of theta",
            also="p entries, inside [lower, upper]",
        ),
    )
    rls_p0: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc(
            "RLS: initial covariance P0 = rls_p0 * I",
            "dimensionless",
            also="<= adaptation.rls_p_max",
        ),
    )
    rls_forgetting: float = attrs.field(
        default=0.0,
        validator=real(NONNEGATIVE),
        metadata=doc("RLS: covariance growth (forgetting) rate", "1/s"),
    )
    rls_p_max: float = attrs.field(
        default=100.0,
        validator=real(POSITIVE),
        metadata=doc("RLS: covariance trace bound (P is rescaled above it)", "dimensionless"),
    )

    @property
    def dimension(self) -> int:
        return REGRESSOR_DIMENSION[self.regressor]

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """theta's entries by name: kx_hat, kr_hat (and kb_hat)."""
        return PARAMETER_NAMES[: self.dimension]

    def __attrs_post_init__(self) -> None:
        p = self.dimension
        for name in ("gamma", "lower", "upper", "theta_safe", "leakage_center"):
            value = getattr(self, name)
            if value is not None and len(value) != p:
                _fail(f"adaptation.{name} must have {p} entries for regressor {self.regressor!r} (got {len(value)})")
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper)):
            if not lo < hi:
                _fail(f"adaptation.lower[{i}] must be < adaptation.upper[{i}] (got {lo!r} >= {hi!r})")
        if self.rls_p0 > self.rls_p_max:
            _fail(f"adaptation.rls_p0 must be <= adaptation.rls_p_max (got {self.rls_p0!r} > {self.rls_p_max!r})")
        for name in ("theta_safe", "leakage_center"):
            value = getattr(self, name)
            if value is None:
                continue
            for i, (v, lo, hi) in enumerate(zip(value, self.lower, self.upper)):
                if not lo <= v <= hi:
                    _fail(
                        f"adaptation.{name}[{i}] must lie in [adaptation.lower[{i}], "
                        f"adaptation.upper[{i}]] = [{lo!r}, {hi!r}] (got {v!r})"
                    )


@attrs.frozen(kw_only=True)
class MonitorConfig:
    """Drift monitors (section 5), composite score weights and implementation checks."""

    _section: ClassVar[str] = "monitor"
    error_time_constant: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("memory of the tracking residual E (mean square of e)", "s"),
    )
    rate_time_constant: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("memory of the update rate R (mean square of theta_dot)", "s"),
    )
    saturation_time_constant: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("memory of the saturation fraction S", "s"),
    )
    gramian_time_constant: float = attrs.field(
        default=3.0,
        validator=real(POSITIVE),
        metadata=doc("memory of the information matrix G (lambda_min = its smallest eigenvalue)", "s"),
    )
    error_scale: float = attrs.field(
        default=0.20,
        validator=real(POSITIVE),
        metadata=doc("RMS tracking error at which the error term equals its weight", "unit of x"),
    )
    rate_scale: float = attrs.field(
        default=1.50,
        validator=real(POSITIVE),
        metadata=doc("RMS update rate at which the rate term equals its weight", "unit of theta/s"),
    )
    excitation_floor: float = attrs.field(
        default=0.04,
        validator=real(POSITIVE),
        metadata=doc("lambda_min(G) below which the excitation term grows", "unit of phi^2"),
    )
    weight_error: float = attrs.field(
        default=0.40,
        validator=real(NONNEGATIVE),
        metadata=doc(
            "weight of the error term c_error in J",
            "dimensionless",
            also="the five weights must not all be 0",
        ),
    )
    weight_boundary: float = attrs.field(
        default=0.25,
        validator=real(NONNEGATIVE),
        metadata=doc("weight of the boundary term c_boundary in J", "dimensionless"),
    )
    weight_rate: float = attrs.field(
        default=0.20,
        validator=real(NONNEGATIVE),
        metadata=doc("weight of the rate term c_rate in J", "dimensionless"),
    )
    weight_saturation: float = attrs.field(
        default=0.05,
        validator=real(NONNEGATIVE),
        metadata=doc("weight of the saturation term c_saturation in J", "dimensionless"),
    )
    weight_excitation: float = attrs.field(
        default=0.10,
        validator=real(NONNEGATIVE),
        metadata=doc("weight of the excitation term c_excitation in J", "dimensionless"),
    )
    near_bound_ratio: float = attrs.field(
        default=0.90,
        validator=real(POSITIVE),
        metadata=doc("boundary proximity B above which J is raised to near_bound_score", "dimensionless"),
    )
    near_bound_score: float = attrs.field(
        default=1.10,
        validator=real(NONNEGATIVE),
        metadata=doc("the score J is raised to when B > near_bound_ratio", "dimensionless"),
    )
    saturation_tolerance: float = attrs.field(
        default=1e-12,
        validator=real(NONNEGATIVE),
        metadata=doc("|u_cmd - u_act| above which a sample counts as saturated", "unit of u"),
    )
    sensor_limit: float = attrs.field(
        default=1000.0,
        validator=real(POSITIVE),
        metadata=doc("|y| above which a measurement is invalid", "unit of x"),
    )
    max_delay: float = attrs.field(
        default=0.05,
        validator=real(NONNEGATIVE),
        metadata=doc("measurement age above which a sample is flagged delayed", "s"),
    )
    plausibility_limit: float = attrs.field(
        default=100.0,
        validator=real(POSITIVE),
        metadata=doc("|e| above which the tracking error is implausible", "unit of x"),
    )
    overrun_budget: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("step API: a cycle longer than overrun_budget * dt is a timing overrun", "dimensionless"),
    )

    def __attrs_post_init__(self) -> None:
        weights = (
            self.weight_error,
            self.weight_boundary,
            self.weight_rate,
            self.weight_saturation,
            self.weight_excitation,
        )
        if sum(weights) <= 0:
            _fail(f"monitor weights must not all be 0 (got {_fmt(weights)})")


@attrs.frozen(kw_only=True)
class SupervisorConfig:
    """Hybrid supervisor: hysteresis, persistence, dwell, reset strategy, fallback, bumpless."""

    _section: ClassVar[str] = "supervisor"
    mode: str = attrs.field(
        default="seed",
        validator=choice("seed", "hybrid"),
        metadata=doc("supervisor: the seed's (soft reset + freeze) or the hybrid state machine", "-"),
    )
    score_on: float = attrs.field(
        default=0.65,
        validator=real(POSITIVE),
        metadata=doc(
            "alarm threshold J_on: J above it counts toward persistence",
            "dimensionless",
            also="> supervisor.score_off",
        ),
    )
    score_off: float = attrs.field(
        default=0.36,
        validator=real(POSITIVE),
        metadata=doc(
            "release threshold J_off: J below it clears the alarm (hysteresis)",
            "dimensionless",
            also="< supervisor.score_on",
        ),
    )
    persistence_time: float = attrs.field(
        default=0.70,
        validator=real(NONNEGATIVE),
        metadata=doc("how long J must stay above score_on before an intervention", "s"),
    )
    persistence_release: float = attrs.field(
        default=0.75,
        validator=real(HALF_OPEN_UNIT),
        metadata=doc("the persistence counter decays while J < persistence_release * score_on", "dimensionless"),
    )
    persistence_decrement: int = attrs.field(
        default=2,
        validator=integer(NONNEGATIVE),
        metadata=doc("counts the persistence counter loses per step below the release level", "samples"),
    )
    dwell_time: float = attrs.field(
        default=8.0,
        validator=real(NONNEGATIVE),
        metadata=doc("minimum time between two resets T_d", "s"),
    )
    freeze_time: float = attrs.field(
        default=2.0,
        validator=real(NONNEGATIVE),
        metadata=doc("adaptation frozen (HOLD) for this long after a reset", "s"),
    )
    reset_strategy: str = attrs.field(
        default="soft",
        validator=choice("freeze", "soft", "hard", "covariance", "covariance_soft", "covariance_hard", "fallback"),
        metadata=doc(
            "what an intervention does to theta (and P)",
            "-",
            also="'soft' when supervisor.mode is 'seed'; covariance* need adaptation.law = 'rls'",
        ),
    )
    reset_fraction: float = attrs.field(
        default=0.55,
        validator=real(OPEN_UNIT),
        metadata=doc("soft reset: theta <- theta + reset_fraction * (theta_s - theta)", "dimensionless"),
    )
    covariance_reset_fraction: float = attrs.field(
        default=1.0,
        validator=real(CLOSED_UNIT),
        metadata=doc("covariance reset: P <- (1 - alpha) P + alpha P0 with this alpha", "dimensionless"),
    )
    fallback_gains: tuple[float, ...] | None = attrs.field(
        default=None,
        validator=vector(optional=True),
        metadata=doc("fixed validated gains of FALLBACK (unset: theta_s)", "unit of theta", also="p entries"),
    )
    recovery_time: float = attrs.field(
        default=1.0,
        validator=real(POSITIVE),
        metadata=doc("how long the recovery test must pass before FALLBACK returns to HOLD", "s"),
    )
    max_invalid_time: float = attrs.field(
        default=0.1,
        validator=real(POSITIVE),
        metadata=doc("invalid sensor data for this long sends the hybrid supervisor to FALLBACK", "s"),
    )
    bumpless: str = attrs.field(
        default="blend",
        validator=choice("none", "blend", "rate_limit"),
        metadata=doc("bumpless transfer on a gain switch: none, blend, or control-rate limit", "-"),
    )
    blend_time: float = attrs.field(
        default=0.5,
        validator=real(POSITIVE),
        metadata=doc("blend: duration of the control blend after a switch", "s"),
    )
    control_rate_limit: float = attrs.field(
        default=50.0,
        validator=real(POSITIVE),
        metadata=doc("rate_limit: maximum |du/dt| after a switch", "unit of u/s"),
    )

    def __attrs_post_init__(self) -> None:
        if not self.score_off < self.score_on:
            _fail(f"supervisor.score_off must be < supervisor.score_on (got {self.score_off!r} >= {self.score_on!r})")
        if self.mode == "seed" and self.reset_strategy != "soft":
            _fail(
                f"supervisor.reset_strategy must be 'soft' when supervisor.mode is 'seed' (got {self.reset_strategy!r})"
            )


@attrs.frozen(kw_only=True)
class TelemetryConfig:
    """Bounded telemetry: ring sizes, event windows, sink settings."""

    _section: ClassVar[str] = "telemetry"
    ring_capacity: int = attrs.field(
        default=65536,
        validator=integer(("a power of two >= 1024", lambda v: v >= 1024 and v & (v - 1) == 0)),
        metadata=doc("sample ring size (bounded memory; overflow is counted as a gap)", "samples"),
    )
    event_capacity: int = attrs.field(
        default=1024,
        validator=integer(("a power of two >= 16", lambda v: v >= 16 and v & (v - 1) == 0)),
        metadata=doc("event ring size", "events"),
    )
    block_size: int = attrs.field(
        default=2048,
        validator=integer(("a power of two >= 64", lambda v: v >= 64 and v & (v - 1) == 0)),
        metadata=doc(
            "samples the kernel runs per compiled call before sinks are fed",
            "samples",
            also="<= telemetry.ring_capacity / 2",
        ),
    )
    pre_window: float = attrs.field(
        default=2.0,
        validator=real(NONNEGATIVE),
        metadata=doc("signal window kept before each event", "s"),
    )
    post_window: float = attrs.field(
        default=2.0,
        validator=real(NONNEGATIVE),
        metadata=doc("signal window kept after each event", "s"),
    )
    mcap_chunk_size: int = attrs.field(
        default=1 << 20,
        validator=integer(("a size >= 4096 bytes", lambda v: v >= 4096)),
        metadata=doc("MCAP chunk size", "bytes"),
    )
    mcap_compression: str = attrs.field(
        default="zstd",
        validator=choice("zstd", "lz4", "none"),
        metadata=doc("MCAP chunk compression (lz4: reads about twice as fast, files about 20% larger)", "-"),
    )
    # zstd's level for the MCAP chunks. Left out of the canonical form at its default, so older
    # configs keep their hash (the level changes the file's bytes, never what it holds). Negative
    # levels are zstd's fast ones: -1 compresses about 30% and decompresses about 2x faster than 1
    # on sample chunks, for files about 1% larger (python -m bench.profile_telemetry), so it is
    # the default: the writer keeps up with a faster loop and verify reads faster.
    mcap_level: int = attrs.field(
        default=-1,
        validator=integer(("a zstd level in -7..19", lambda v: -7 <= v <= 19)),
        metadata={**doc("zstd level of the MCAP chunks (negative: faster, larger)", "-"), "omit_default": True},
    )
    # What a simulated loop does when its sinks fall behind: wait for them between blocks
    # (``block``: nothing is lost; a simulation has no deadline) or drop and count samples
    # in gap records (``drop``). The externally driven step always drops: a rig has a
    # deadline. Left out of the canonical form at its default, so older configs keep their hash.
    overflow: str = attrs.field(
        default="block",
        validator=choice("block", "drop"),
        metadata={
            **doc("what a simulated loop does when its sinks fall behind: wait (block) or drop and count", "-"),
            "omit_default": True,
        },
    )

    def __attrs_post_init__(self) -> None:
        if self.block_size * 2 > self.ring_capacity:
            _fail(
                "telemetry.block_size must be <= telemetry.ring_capacity / 2 "
                f"(got {self.block_size} > {self.ring_capacity // 2})"
            )


SECTIONS: dict[str, type] = {
    "plant": PlantConfig,
    "reference_model": ReferenceModelConfig,
    "adaptation": AdaptationConfig,
    "monitor": MonitorConfig,
    "supervisor": SupervisorConfig,
    "telemetry": TelemetryConfig,
}


@attrs.frozen(kw_only=True)
class Config:
    """A complete, validated run configuration."""

    _section: ClassVar[str] = ""
    name: str = attrs.field(
        default="seed",
        validator=attrs.validators.instance_of(str),
        metadata=doc("the config's name, recorded with every run", "-"),
    )
    dt: float = attrs.field(
        default=0.01,
        validator=real(POSITIVE),
        metadata=doc("sample time T_s of the loop (plant, controller, monitors)", "s"),
    )
    plant: PlantConfig = attrs.field(factory=PlantConfig)
    reference_model: ReferenceModelConfig = attrs.field(factory=ReferenceModelConfig)
    adaptation: AdaptationConfig = attrs.field(factory=AdaptationConfig)
    monitor: MonitorConfig = attrs.field(factory=MonitorConfig)
    supervisor: SupervisorConfig = attrs.field(factory=SupervisorConfig)
    telemetry: TelemetryConfig = attrs.field(factory=TelemetryConfig)

    def __attrs_post_init__(self) -> None:
        a, s = self.adaptation, self.supervisor
        if (a.b_sign > 0) != (self.plant.b_p > 0):
            _fail(
                f"plant.b_p must have the sign of adaptation.b_sign (got b_p = {self.plant.b_p!r}, b_sign = {a.b_sign})"
            )
        if s.reset_strategy.startswith("covariance") and a.law != "rls":
            _fail(f"supervisor.reset_strategy {s.reset_strategy!r} needs adaptation.law = 'rls' (got {a.law!r})")
        if s.mode == "seed" and a.law != "gradient":
            _fail(f"adaptation.law must be 'gradient' when supervisor.mode is 'seed' (got {a.law!r})")
        if s.fallback_gains is not None and len(s.fallback_gains) != a.dimension:
            _fail(
                f"supervisor.fallback_gains must have {a.dimension} entries for regressor "
                f"{a.regressor!r} (got {len(s.fallback_gains)})"
            )
        safe = self.theta_safe
        for i, (v, lo, hi) in enumerate(zip(safe, a.lower, a.upper)):
            if not lo <= v <= hi:
                _fail(
                    f"the derived safe estimate theta_safe[{i}] = {v!r} lies outside "
                    f"[adaptation.lower[{i}], adaptation.upper[{i}]] = [{lo!r}, {hi!r}]; "
                    "set adaptation.theta_safe"
                )
        check_config(self)

    # ------------------------------------------------------------------ derived values

    @property
    def theta_safe(self) -> tuple[float, ...]:
        """The validated safe estimate: configured, or the nominal plant's ideal gains."""
        a = self.adaptation
        if a.theta_safe is not None:
            return a.theta_safe
        ideal = (
            (self.reference_model.a_m - self.plant.a_p) / self.plant.b_p,
            self.reference_model.b_m / self.plant.b_p,
        )
        return ideal + (0.0,) * (a.dimension - 2)

    @property
    def leakage_center(self) -> tuple[float, ...]:
        c = self.adaptation.leakage_center
        return self.theta_safe if c is None else c

    @property
    def fallback_gains(self) -> tuple[float, ...]:
        g = self.supervisor.fallback_gains
        return self.theta_safe if g is None else g

    def thresholds(self) -> dict[str, float | int | str]:
        """The decision thresholds in force, as stored with every event."""
        s, m = self.supervisor, self.monitor
        return {
            "score_on": s.score_on,
            "score_off": s.score_off,
            "persistence_time": s.persistence_time,
            "dwell_time": s.dwell_time,
            "freeze_time": s.freeze_time,
            "reset_strategy": s.reset_strategy,
            "reset_fraction": s.reset_fraction,
            "covariance_reset_fraction": s.covariance_reset_fraction,
            "near_bound_ratio": m.near_bound_ratio,
        }

    # ------------------------------------------------------------------ serialization

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (lists for vectors; unset optional vectors omitted)."""
        out: dict[str, Any] = {"name": self.name, "dt": self.dt}
        for section in SECTIONS:
            values = {}
            for f in attrs.fields(type(getattr(self, section))):
                v = getattr(getattr(self, section), f.name)
                if v is None or (f.metadata.get("omit_default") and v == f.default):
                    continue
                values[f.name] = list(v) if isinstance(v, tuple) else v
            out[section] = values
        return out

    def to_toml(self) -> str:
        """TOML text that loads back to an equal config (floats written in shortest repr)."""
        return dict_to_toml(self.to_dict())

    def canonical_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)

    @property
    def hash(self) -> str:
        """sha256 of the canonical JSON form: equal configs have equal hashes."""
        return hashlib.sha256(self.canonical_json().encode("utf-8")).hexdigest()

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "config") -> Config:
        return _build(data, source)

    @classmethod
    def from_toml(cls, text: str, *, source: str = "config") -> Config:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
        return _build(data, source)

    def replace(self, **sections: Any) -> Config:
        return attrs.evolve(self, **sections)

    def with_overrides(self, overrides: dict[str, Any]) -> Config:
        """A new config with dotted keys replaced (``{"supervisor.score_on": 0.7}``), validated."""
        data = self.to_dict()
        for dotted, value in overrides.items():
            parts = dotted.split(".")
            if len(parts) == 1:
                data[parts[0]] = value
            elif len(parts) == 2 and parts[0] in SECTIONS:
                data[parts[0]][parts[1]] = value
            else:
                raise UnknownConfigKeyError(f"unknown key {dotted!r} (expected 'section.key' or 'dt'/'name')")
        return _build(data, "override")


# ----------------------------------------------------------------------------- explanation


@attrs.frozen
class KeyDoc:
    """One config key explained: ``mrac-telemetry config --explain``."""

    key: str  # dotted, as --set takes it
    meaning: str
    unit: str
    default: Any  # None: unset (derived from other keys)
    rule: str

    def to_dict(self) -> dict[str, Any]:
        default = list(self.default) if isinstance(self.default, tuple) else self.default
        return {"key": self.key, "meaning": self.meaning, "unit": self.unit, "default": default, "rule": self.rule}


def _key_doc(key: str, field: attrs.Attribute) -> KeyDoc:
    meta = field.metadata
    rule = getattr(field.validator, "rule", "a string")
    if "also" in meta:
        rule += f"; {meta['also']}"
    default = field.default
    return KeyDoc(key, meta["meaning"], meta["unit"], default, rule)


def key_docs(prefix: str | None = None) -> list[KeyDoc]:
    """Every config key with its meaning, unit, default and rule, from the field metadata;
    ``prefix``: one dotted key or one section (``supervisor``)."""
    out = []
    for f in attrs.fields(Config):
        if f.name in SECTIONS:
            out.extend(_key_doc(f"{f.name}.{g.name}", g) for g in attrs.fields(SECTIONS[f.name]))
        else:
            out.append(_key_doc(f.name, f))
    if prefix is None:
        return out
    chosen = [d for d in out if d.key == prefix or d.key.startswith(prefix + ".")]
    if not chosen:
        raise UnknownConfigKeyError(f"unknown key {prefix!r}{_suggest(prefix, [d.key for d in out] + list(SECTIONS))}")
    return chosen


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise SerializationError(f"cannot write {type(value).__name__} to TOML")


def dict_to_toml(data: dict[str, Any]) -> str:
    """Top-level scalars first, then one table per nested dict; values in exact TOML form."""
    lines = [f"{key} = {_toml_value(value)}" for key, value in data.items() if not isinstance(value, dict)]
    for section, values in data.items():
        if isinstance(values, dict):
            lines.append("")
            lines.append(f"[{section}]")
            lines.extend(f"{key} = {_toml_value(value)}" for key, value in values.items())
    return "\n".join(lines) + "\n"


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value`` with a TOML value (``0.7``, ``'hard'``, ``[1.0, 2.0]``)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, ValueError):  # ValueError: an integer beyond Python's digit limit
        value = raw  # a bare word is taken as a string: reset_strategy=hard
    return key, value


# ----------------------------------------------------------------------------- loading

_TOP_KEYS = {"name", "dt"}


def _suggest(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _coerce(path: str, value: Any, annotation: str) -> Any:
    """TOML value -> field type, with a path-naming message on mismatch."""
    if "tuple" in annotation:
        if not isinstance(value, list):
            raise ConfigTypeError(f"{path} must be a list of numbers (got {type(value).__name__} {_fmt(value)})")
        out = []
        for i, item in enumerate(value):
            out.append(_coerce(f"{path}[{i}]", item, "float"))
        return tuple(out)
    if annotation.startswith("float"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigTypeError(f"{path} must be a number (got {type(value).__name__} {_fmt(value)})")
        try:
            return float(value)
        except OverflowError:  # an integer literal beyond the largest double
            raise ConfigError(
                f"{path} must be a number a double can hold, |x| <= {_fmt(1.7976931348623157e308)} "
                f"(got an integer of {value.bit_length()} bits)"
            ) from None
    if annotation.startswith("int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigTypeError(f"{path} must be an integer (got {type(value).__name__} {_fmt(value)})")
        return value
    if annotation.startswith("str"):
        if not isinstance(value, str):
            raise ConfigTypeError(f"{path} must be a string (got {type(value).__name__} {_fmt(value)})")
        return value
    return value


def _build(data: dict[str, Any], source: str) -> Config:
    if not isinstance(data, dict):
        raise ConfigTypeError(f"{source}: a config must be a table of sections")
    known_top = sorted(_TOP_KEYS | set(SECTIONS))
    for key in data:
        if key not in _TOP_KEYS and key not in SECTIONS:
            raise UnknownConfigKeyError(f"unknown key {key!r}{_suggest(key, known_top)}")
    kwargs: dict[str, Any] = {}
    if "name" in data:
        kwargs["name"] = _coerce("name", data["name"], "str")
    if "dt" in data:
        kwargs["dt"] = _coerce("dt", data["dt"], "float")
    for section, klass in SECTIONS.items():
        values = data.get(section, {})
        if not isinstance(values, dict):
            raise ConfigTypeError(f"{section} must be a table (got {type(values).__name__})")
        fields = {f.name: f for f in attrs.fields(klass)}
        for key in values:
            if key not in fields:
                raise UnknownConfigKeyError(f"unknown key '{section}.{key}'{_suggest(key, sorted(fields))}")
        section_kwargs = {
            key: _coerce(f"{section}.{key}", value, str(fields[key].type)) for key, value in values.items()
        }
        kwargs[section] = klass(**section_kwargs)
    return Config(**kwargs)


BUILTIN_CONFIGS = ("seed", "recommended")


def builtin(name: str) -> Config:
    """A built-in config by name (``seed``: the seed lesson's constants)."""
    if name not in BUILTIN_CONFIGS:
        raise ConfigError(f"unknown built-in config {name!r} (expected one of {', '.join(BUILTIN_CONFIGS)})")
    text = resources.files("mrac_telemetry.configs").joinpath(f"{name}.toml").read_text("utf-8")
    return Config.from_toml(text, source=f"built-in config {name!r}")


def load_config(spec: str | Path | None) -> Config:
    """A built-in name, or a path to a TOML file; ``None`` gives the seed config."""
    if spec is None:
        return builtin("seed")
    text_spec = str(spec)
    if text_spec in BUILTIN_CONFIGS:
        return builtin(text_spec)
    path = Path(text_spec)
    if not path.is_file():
        raise ConfigError(
            f"config {text_spec!r} is neither a built-in ({', '.join(BUILTIN_CONFIGS)}) nor a readable file"
        )
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config: {exc}") from exc
    try:
        return Config.from_toml(text, source=str(path))
    except ConfigError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise type(exc)(f"{path}: {exc}") from None
