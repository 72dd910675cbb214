"""Binary layouts of the kernel's parameters and state, and their construction from a Config.

The compiled kernel takes one-element structured arrays (``params``, ``state``) so that a
call costs the same from the live loop, the step API, replay and the sweep, and so that a
sweep can hold thousands of parameter sets in one array.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import Config
from ..record_layout import MAX_P, STRATEGY_CODES

SUP_SEED = 0
SUP_HYBRID = 1
LAW_GRADIENT = 0
LAW_RLS = 1
PROJ_BOX = 0
PROJ_SMOOTH = 1
BUMPLESS_CODES = {"none": 0, "blend": 1, "rate_limit": 2}
MAX_DELAY_STEPS = 256
COUNT_CAP = 2**31 - 1

PARAM_DTYPE = np.dtype(
    [
        ("dt", "<f8"),
        ("p", "<i8"),
        ("a_m", "<f8"),
        ("b_m", "<f8"),
        ("x_m0", "<f8"),
        ("control_limit", "<f8"),
        # adaptive law
        ("law", "<i8"),
        ("bias_regressor", "<i8"),
        ("b_sign", "<f8"),
        ("gamma", "<f8", (MAX_P,)),
        ("leakage", "<f8"),
        ("dead_zone", "<f8"),
        ("normalization", "<f8"),
        ("lower", "<f8", (MAX_P,)),
        ("upper", "<f8", (MAX_P,)),
        ("center", "<f8", (MAX_P,)),
        ("half_span", "<f8", (MAX_P,)),
        ("projection", "<i8"),
        ("projection_tolerance", "<f8"),
        ("theta_safe", "<f8", (MAX_P,)),
        ("theta_center", "<f8", (MAX_P,)),
        ("rls_p0", "<f8"),
        ("rls_forgetting", "<f8"),
        ("rls_p_max", "<f8"),
        # monitors
        ("beta_e", "<f8"),
        ("beta_r", "<f8"),
        ("beta_s", "<f8"),
        ("beta_g", "<f8"),
        ("error_scale", "<f8"),
        ("rate_scale", "<f8"),
        ("excitation_floor", "<f8"),
        ("w_error", "<f8"),
        ("w_boundary", "<f8"),
        ("w_rate", "<f8"),
        ("w_saturation", "<f8"),
        ("w_excitation", "<f8"),
        ("near_bound_ratio", "<f8"),
        ("near_bound_score", "<f8"),
        ("saturation_tolerance", "<f8"),
        ("sensor_limit", "<f8"),
        ("max_delay", "<f8"),
        ("plausibility_limit", "<f8"),
        ("overrun_budget", "<f8"),
        # supervisor
        ("supervisor", "<i8"),
        ("score_on", "<f8"),
        ("score_off", "<f8"),
        ("release_level", "<f8"),
        ("persistence_time", "<f8"),
        ("persistence_decrement", "<i8"),
        ("dwell_time", "<f8"),
        ("n_persist", "<i8"),
        ("n_dwell", "<i8"),
        ("n_freeze", "<i8"),
        ("n_recovery", "<i8"),
        ("n_invalid", "<i8"),
        ("strategy", "<i8"),
        ("reset_fraction", "<f8"),
        ("covariance_reset_fraction", "<f8"),
        ("fallback_gains", "<f8", (MAX_P,)),
        ("bumpless", "<i8"),
        ("n_blend", "<i8"),
        ("control_rate_limit", "<f8"),
    ]
)

STATE_DTYPE = np.dtype(
    [
        ("k", "<i8"),
        ("x_m", "<f8"),
        ("theta", "<f8", (MAX_P,)),
        ("P", "<f8", (MAX_P, MAX_P)),
        ("E", "<f8"),
        ("R", "<f8"),
        ("S", "<f8"),
        ("G", "<f8", (MAX_P, MAX_P)),
        ("lambda_min", "<f8"),
        ("terms", "<f8", (5,)),
        ("exceed", "<i8"),
        ("alarm", "<i8"),
        ("freeze", "<i8"),
        ("last_reset_time", "<f8"),
        ("since_reset", "<i8"),
        ("since_switch", "<i8"),
        ("mode", "<i8"),
        ("recovery", "<i8"),
        ("invalid_run", "<i8"),
        ("overrun_run", "<i8"),
        ("overflow_run", "<i8"),
        ("blocked_reported", "<i8"),
        ("y_last", "<f8"),
        ("u_prev", "<f8"),
        ("blend_left", "<i8"),
        ("blend_offset", "<f8"),
        ("rate_active", "<i8"),
        ("n_resets", "<i8"),
        # scratch, so that the step never allocates
        ("phi", "<f8", (MAX_P,)),
        ("m2", "<f8"),
        ("drive", "<f8", (MAX_P,)),
        ("theta_dot", "<f8", (MAX_P,)),
        ("work", "<f8", (MAX_P,)),
        ("work2", "<f8", (MAX_P,)),
        ("jacobi", "<f8", (MAX_P, MAX_P)),
    ]
)

PLANT_PARAM_DTYPE = np.dtype(
    [
        ("dt", "<f8"),
        ("x0", "<f8"),
        ("actuator_tau", "<f8"),
        ("sensor_tau", "<f8"),
    ]
)

PLANT_STATE_DTYPE = np.dtype(
    [
        ("x", "<f8"),
        ("x_actuator", "<f8"),
        ("x_sensor", "<f8"),
        ("head", "<i8"),
        ("history", "<f8", (MAX_DELAY_STEPS,)),
    ]
)


def sample_count(duration: float, dt: float) -> int:
    """ceil(duration/dt) (Problem 5), robust to the rounding of the quotient (0.75/0.005 -> 150)."""
    if duration <= 0:
        return 0
    q = duration / dt
    nearest = round(q)
    if abs(q - nearest) <= 1e-9 * max(1.0, abs(q)):
        return int(nearest)
    return int(math.ceil(q))


def _vec(values, fill: float = 0.0) -> np.ndarray:
    out = np.full(MAX_P, fill)
    out[: len(values)] = values
    return out


def build_params(cfg: Config) -> np.ndarray:
    """The kernel's one-element parameter array for ``cfg``."""
    a, m, s = cfg.adaptation, cfg.monitor, cfg.supervisor
    dt = cfg.dt
    prm = np.zeros(1, PARAM_DTYPE)
    q = prm[0]
    q["dt"] = dt
    q["p"] = a.dimension
    q["a_m"] = cfg.reference_model.a_m
    q["b_m"] = cfg.reference_model.b_m
    q["x_m0"] = cfg.reference_model.x_m0
    q["control_limit"] = cfg.plant.control_limit
    q["law"] = LAW_RLS if a.law == "rls" else LAW_GRADIENT
    q["bias_regressor"] = 1 if a.regressor == "state_reference_bias" else 0
    q["b_sign"] = float(a.b_sign)
    q["gamma"] = _vec(a.gamma)
    q["leakage"] = a.leakage
    q["dead_zone"] = a.dead_zone
    q["normalization"] = a.normalization
    lower, upper = _vec(a.lower, -1.0), _vec(a.upper, 1.0)
    q["lower"] = lower
    q["upper"] = upper
    # the seed's own expressions: (lower + upper) / 2 and (upper - lower) / 2
    q["center"] = (lower + upper) / 2.0
    q["half_span"] = (upper - lower) / 2.0
    q["projection"] = PROJ_SMOOTH if a.projection == "smooth" else PROJ_BOX
    q["projection_tolerance"] = a.projection_tolerance
    q["theta_safe"] = _vec(cfg.theta_safe)
    q["theta_center"] = _vec(cfg.leakage_center)
    q["rls_p0"] = a.rls_p0
    q["rls_forgetting"] = a.rls_forgetting
    q["rls_p_max"] = a.rls_p_max
    q["beta_e"] = math.exp(-dt / m.error_time_constant)
    q["beta_r"] = math.exp(-dt / m.rate_time_constant)
    q["beta_s"] = math.exp(-dt / m.saturation_time_constant)
    q["beta_g"] = math.exp(-dt / m.gramian_time_constant)
    q["error_scale"] = m.error_scale
    q["rate_scale"] = m.rate_scale
    q["excitation_floor"] = m.excitation_floor
    q["w_error"] = m.weight_error
    q["w_boundary"] = m.weight_boundary
    q["w_rate"] = m.weight_rate
    q["w_saturation"] = m.weight_saturation
    q["w_excitation"] = m.weight_excitation
    q["near_bound_ratio"] = m.near_bound_ratio
    q["near_bound_score"] = m.near_bound_score
    q["saturation_tolerance"] = m.saturation_tolerance
    q["sensor_limit"] = m.sensor_limit
    q["max_delay"] = m.max_delay
    q["plausibility_limit"] = m.plausibility_limit
    q["overrun_budget"] = m.overrun_budget
    q["supervisor"] = SUP_HYBRID if s.mode == "hybrid" else SUP_SEED
    q["score_on"] = s.score_on
    q["score_off"] = s.score_off
    q["release_level"] = s.persistence_release * s.score_on
    q["persistence_time"] = s.persistence_time
    q["persistence_decrement"] = s.persistence_decrement
    q["dwell_time"] = s.dwell_time
    q["n_persist"] = sample_count(s.persistence_time, dt)
    q["n_dwell"] = sample_count(s.dwell_time, dt)
    # the seed truncates: int(freeze_time / dt)
    q["n_freeze"] = int(s.freeze_time / dt) if s.mode == "seed" else sample_count(s.freeze_time, dt)
    q["n_recovery"] = max(1, sample_count(s.recovery_time, dt))
    q["n_invalid"] = max(1, sample_count(s.max_invalid_time, dt))
    q["strategy"] = STRATEGY_CODES[s.reset_strategy]
    q["reset_fraction"] = s.reset_fraction
    q["covariance_reset_fraction"] = s.covariance_reset_fraction
    q["fallback_gains"] = _vec(cfg.fallback_gains)
    q["bumpless"] = BUMPLESS_CODES[s.bumpless] if s.mode == "hybrid" else 0
    q["n_blend"] = max(1, sample_count(s.blend_time, dt))
    q["control_rate_limit"] = s.control_rate_limit
    return prm


def initial_state(cfg: Config, prm: np.ndarray | None = None) -> np.ndarray:
    """The controller state before the first step."""
    if prm is None:
        prm = build_params(cfg)
    q = prm[0]
    st = np.zeros(1, STATE_DTYPE)
    s = st[0]
    s["x_m"] = q["x_m0"]
    s["theta"] = q["theta_safe"]
    p = int(q["p"])
    s["P"][:p, :p] = np.eye(p) * q["rls_p0"]
    s["last_reset_time"] = -1.0e9  # the seed's "never reset"
    s["since_reset"] = COUNT_CAP
    s["since_switch"] = COUNT_CAP
    s["y_last"] = 0.0
    return st


def build_plant(cfg: Config, actuator_tau: float = 0.0, sensor_tau: float = 0.0):
    """Simulated plant parameters and state (the true plant, not the controller's model)."""
    pp = np.zeros(1, PLANT_PARAM_DTYPE)
    pp[0]["dt"] = cfg.dt
    pp[0]["x0"] = cfg.plant.x0
    pp[0]["actuator_tau"] = actuator_tau
    pp[0]["sensor_tau"] = sensor_tau
    ps = np.zeros(1, PLANT_STATE_DTYPE)
    ps[0]["x"] = cfg.plant.x0
    ps[0]["x_sensor"] = cfg.plant.x0
    ps[0]["history"][:] = cfg.plant.x0
    return pp, ps
