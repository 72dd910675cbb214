"""Fixed binary layouts shared by the kernel, the sinks and the readers.

* :func:`sample_dtype` -- one record per control step (schema-versioned, pinned by a test);
* :data:`EVENT_DTYPE` -- one record per supervisor decision or telemetry gap;
* the integer codes for supervisor modes, event kinds, strategies and reason bits.

Vectors (phi, theta, theta_dot) are sub-arrays of length p, the parameter dimension.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from .errors import ConfigError, LogFormatError

# Sample schema 2 (against 1): ``elapsed`` appended (the caller's measured cycle time; NaN in a
# simulated run); ``dwell`` is the dwell steps still blocking a reset (0: none), was the steps since
# the last reset (COUNT_CAP before the first); MCAP: mode and the event codes are protobuf enums,
# event θ/P carry p values. Readers convert version 1 (telemetry/schema_upgrade.py).
SAMPLE_SCHEMA_VERSION = 2
#: The schema versions the readers decode (older ones are converted to the current meaning).
SCHEMA_VERSIONS_READ = (1, 2)
MAX_P = 8

# --- supervisor modes
MODE_NORMAL = 0
MODE_HOLD = 1
MODE_FALLBACK = 2
MODE_NAMES = {MODE_NORMAL: "NORMAL", MODE_HOLD: "HOLD", MODE_FALLBACK: "FALLBACK"}

# --- event kinds
EV_SOFT_RESET = 1
EV_HARD_RESET = 2
EV_COVARIANCE_RESET = 3
EV_FREEZE = 4
EV_FALLBACK = 5
EV_RECOVER = 6
EV_MODE_CHANGE = 7
EV_SENSOR_INVALID = 8
EV_TELEMETRY_GAP = 9
EV_OVERRUN = 10
EV_DWELL_BLOCKED = 11
EVENT_KIND_NAMES = {
    EV_SOFT_RESET: "soft_reset",
    EV_HARD_RESET: "hard_reset",
    EV_COVARIANCE_RESET: "covariance_reset",
    EV_FREEZE: "freeze",
    EV_FALLBACK: "fallback",
    EV_RECOVER: "recover",
    EV_MODE_CHANGE: "mode_change",
    EV_SENSOR_INVALID: "sensor_invalid",
    EV_TELEMETRY_GAP: "telemetry_gap",
    EV_OVERRUN: "overrun",
    EV_DWELL_BLOCKED: "dwell_blocked",
}
RESET_KINDS = frozenset({EV_SOFT_RESET, EV_HARD_RESET, EV_COVARIANCE_RESET, EV_FREEZE})
# events that act on the estimate or the mode (the parameter actions and the fallback)
INTERVENTION_KINDS = frozenset(RESET_KINDS | {EV_FALLBACK})
# events that are the supervisor's decisions; gaps, overruns and sensor flags are not
DECISION_KINDS = frozenset(INTERVENTION_KINDS | {EV_RECOVER, EV_MODE_CHANGE})
# the same set as one bit per kind, for compiled code (numba reads an int global as a constant)
DECISION_KIND_BITS = sum(1 << kind for kind in DECISION_KINDS)

# --- reset strategies (config supervisor.reset_strategy)
STRATEGY_FREEZE = 0
STRATEGY_SOFT = 1
STRATEGY_HARD = 2
STRATEGY_COVARIANCE = 3
STRATEGY_COVARIANCE_SOFT = 4
STRATEGY_COVARIANCE_HARD = 5
STRATEGY_FALLBACK = 6
STRATEGY_CODES = {
    "freeze": STRATEGY_FREEZE,
    "soft": STRATEGY_SOFT,
    "hard": STRATEGY_HARD,
    "covariance": STRATEGY_COVARIANCE,
    "covariance_soft": STRATEGY_COVARIANCE_SOFT,
    "covariance_hard": STRATEGY_COVARIANCE_HARD,
    "fallback": STRATEGY_FALLBACK,
}
STRATEGY_NAMES = {v: k for k, v in STRATEGY_CODES.items()}

# --- reason bits: why a sample was not used, why a decision was taken
R_SCORE = 1 << 0  # composite score above score_on for the persistence time
R_NEAR_BOUND = 1 << 1  # boundary override active (B > near_bound_ratio)
R_SENSOR_INVALID = 1 << 2  # NaN, inf or |y| > sensor_limit
R_DELAY = 1 << 3  # measurement age > max_delay
R_IMPLAUSIBLE = 1 << 4  # |e| > plausibility_limit
R_OVERRUN = 1 << 5  # externally driven step took longer than its budget
R_OVERFLOW = 1 << 6  # theta became non-finite
R_SCORE_CLEARED = 1 << 7  # score fell below score_off
R_HOLD_EXPIRED = 1 << 8  # hold ended with the score still >= score_off or signals invalid
R_RECOVERY_TEST = 1 << 9  # fallback recovery test passed
R_TELEMETRY = 1 << 10  # samples dropped by the telemetry ring
R_DWELL = 1 << 11  # a reset was due but the dwell time had not elapsed
# score terms whose normalized metric exceeded 1 at the decision
R_TERM_ERROR = 1 << 16
R_TERM_BOUNDARY = 1 << 17
R_TERM_RATE = 1 << 18
R_TERM_SATURATION = 1 << 19
R_TERM_EXCITATION = 1 << 20
REASON_NAMES = {
    R_SCORE: "score",
    R_NEAR_BOUND: "near_bound",
    R_SENSOR_INVALID: "sensor_invalid",
    R_DELAY: "delay",
    R_IMPLAUSIBLE: "implausible",
    R_OVERRUN: "overrun",
    R_OVERFLOW: "overflow",
    R_SCORE_CLEARED: "score_cleared",
    R_HOLD_EXPIRED: "hold_expired",
    R_RECOVERY_TEST: "recovery_test",
    R_TELEMETRY: "telemetry",
    R_DWELL: "dwell",
    R_TERM_ERROR: "term_error",
    R_TERM_BOUNDARY: "term_boundary",
    R_TERM_RATE: "term_rate",
    R_TERM_SATURATION: "term_saturation",
    R_TERM_EXCITATION: "term_excitation",
}
INVALID_MASK = R_SENSOR_INVALID | R_DELAY | R_IMPLAUSIBLE

# the composite score's terms, in the order of EVENT_DTYPE's "terms" and the samples' c_* fields
TERM_NAMES = ("error", "boundary", "rate", "saturation", "excitation")


def check_schema_version(version, path: str | None = None) -> int:
    """``version`` when the readers decode it, else LogFormatError naming it (and the file)."""
    if isinstance(version, bool) or not isinstance(version, int) or version not in SCHEMA_VERSIONS_READ:
        raise LogFormatError(
            f"sample schema version {version!r} is not one this mrac-telemetry reads (it reads "
            f"{', '.join(map(str, SCHEMA_VERSIONS_READ))}): the log was written by another version",
            path=path,
        )
    return version


def reason_names(bits: int) -> list[str]:
    return [name for bit, name in REASON_NAMES.items() if bits & bit]


@cache
def sample_dtype(p: int = 2, schema: int = SAMPLE_SCHEMA_VERSION) -> np.dtype:
    """The per-step sample record for parameter dimension ``p`` (layout pinned by tests).

    ``schema`` picks an earlier layout for reading older logs; each schema appends its fields
    at the end, so an earlier record is a byte prefix of the current one (protobuf field
    numbers follow the dtype order and stay the same).
    """
    if not 1 <= p <= MAX_P:
        raise ConfigError(f"parameter dimension must be in [1, {MAX_P}] (got {p})")
    if schema not in SCHEMA_VERSIONS_READ:
        raise ConfigError(
            f"sample schema version {schema!r} is not one this version reads ({', '.join(map(str, SCHEMA_VERSIONS_READ))})"
        )
    fields = _schema_1_fields(p)
    if schema >= 2:
        # the externally driven step's measured cycle time (s) as the caller passed it; a
        # simulated run has none (NaN): its overrun flag is an exogenous input
        fields.append(("elapsed", "<f8"))
    return np.dtype(fields)


def widened_samples(records: np.ndarray, schema: int) -> np.ndarray:
    """Records of an earlier ``schema`` widened to the current layout (fields it lacks: NaN).

    Records already in the current layout are returned as they are. Only the layout changes:
    the meaning of a field that changed between schemas is converted by
    :func:`mrac_telemetry.telemetry.schema_upgrade.upgraded_samples`.
    """
    p = records.dtype["theta"].shape[0]
    if schema == SAMPLE_SCHEMA_VERSION or records.dtype == sample_dtype(p):
        return records
    old, new = sample_dtype(p, schema), sample_dtype(p)
    if records.dtype != old:
        raise ConfigError(f"records are not schema-{schema} samples of dimension {p}")
    out = np.zeros(len(records), new)
    out.view(np.uint8).reshape(len(records), new.itemsize)[:, : old.itemsize] = (
        np.ascontiguousarray(records).view(np.uint8).reshape(len(records), old.itemsize)
    )
    out["elapsed"] = np.nan
    return out


def _schema_1_fields(p: int) -> list:
    """The fields of sample schema 1, in record order."""
    return [
        ("step", "<i8"),
        ("t", "<f8"),
        # controller inputs and outputs
        ("r", "<f8"),
        ("x_m", "<f8"),
        ("y", "<f8"),
        ("u_cmd", "<f8"),
        ("u_act", "<f8"),
        ("e", "<f8"),
        ("phi", "<f8", (p,)),
        ("theta", "<f8", (p,)),
        ("theta_dot", "<f8", (p,)),
        # monitors (section 5)
        ("E", "<f8"),
        ("R", "<f8"),
        ("B", "<f8"),
        ("lambda_min", "<f8"),
        ("S", "<f8"),
        # weighted score contributions and the composite score
        ("c_error", "<f8"),
        ("c_boundary", "<f8"),
        ("c_rate", "<f8"),
        ("c_saturation", "<f8"),
        ("c_excitation", "<f8"),
        ("J", "<f8"),
        ("cov_trace", "<f8"),
        # supervisor
        ("mode", "<i4"),
        ("persistence", "<i4"),
        ("dwell", "<i4"),  # schema 2: dwell steps still blocking a reset, 0 if none (1: steps since the last reset)
        ("reason", "<u4"),
        ("events", "<i4"),
        ("frozen", "u1"),
        ("alarm", "u1"),
        # 1: the dead zone suppressed adaptation this step (leakage only). The name is the log
        # format's and stays; the code calls this flag ``adaptation_suppressed`` and the
        # threshold test that causes it ``in_dead_zone`` (threshold: parameter ``dead_zone``).
        ("dead_zone", "u1"),
        ("projection", "u1"),
        ("sensor_invalid", "u1"),
        ("overrun", "u1"),
        ("override", "u1"),
        ("_pad", "u1"),
        # controller inputs that are not signals of the loop itself
        ("u_limit", "<f8"),
        ("age", "<f8"),
        # simulated runs only: exogenous inputs and the true state (NaN/0 for rig logs)
        ("x", "<f8"),
        ("a_p", "<f8"),
        ("b_p", "<f8"),
        ("bias", "<f8"),
        ("noise", "<f8"),
        ("disturbance", "<f8"),
        ("x_actuator", "<f8"),
        ("x_sensor", "<f8"),
        ("dropout", "u1"),
        ("_pad2", "u1", (3,)),
        ("delay", "<i4"),
    ]


EVENT_DTYPE = np.dtype(
    [
        ("step", "<i8"),
        ("t", "<f8"),
        ("kind", "<i4"),
        ("strategy", "<i4"),
        ("reason", "<u4"),
        ("mode_before", "<i4"),
        ("mode_after", "<i4"),
        ("persistence", "<i4"),
        ("dwell", "<i4"),  # steps since the last reset; COUNT_CAP: none before (MCAP leaves it unset then)
        ("count", "<i8"),  # telemetry gap: samples lost
        ("score", "<f8"),
        ("terms", "<f8", (5,)),
        ("E", "<f8"),
        ("R", "<f8"),
        ("B", "<f8"),
        ("lambda_min", "<f8"),
        ("S", "<f8"),
        ("y", "<f8"),
        ("e", "<f8"),
        ("u_before", "<f8"),
        ("u_after", "<f8"),
        ("theta_before", "<f8", (MAX_P,)),
        ("theta_after", "<f8", (MAX_P,)),
        ("cov_before", "<f8", (MAX_P,)),  # diagonal of P (RLS)
        ("cov_after", "<f8", (MAX_P,)),
    ]
)

# exogenous inputs of a simulated run, one row per step
EXO_DTYPE = np.dtype(
    [
        ("r", "<f8"),
        ("bias", "<f8"),
        ("noise", "<f8"),
        ("disturbance", "<f8"),
        ("a_p", "<f8"),
        ("b_p", "<f8"),
        ("u_limit", "<f8"),
        ("age", "<f8"),
        ("dropout", "u1"),
        ("overrun", "u1"),
        ("_pad", "u1", (2,)),
        ("delay", "<i4"),
    ]
)


#: A rig step's kernel inputs (32 bytes), journalled for the steps whose sample the ring had no room
#: for: with u_limit = inf, age = 0 and the overrun flag derived from ``elapsed`` they are all the
#: externally driven step takes, so a replay re-derives the dropped samples from them.
INPUT_DTYPE = np.dtype([("step", "<i8"), ("y", "<f8"), ("r", "<f8"), ("elapsed", "<f8")])
