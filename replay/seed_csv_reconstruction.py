"""What a seed CSV log does not hold, rebuilt into a :class:`~replay.run_log.RunLog`.

Reconstruction of a seed CSV (what the file does not hold):

* **config** -- the one given, else the seed's (``builtin("seed")``): the five programs all
  run the seed's constants;
* **step, t** -- the row index k and t = k·dt; the file's ``time`` column must equal k·dt
  (to 1e-9 relative), which also checks that the config's dt is the file's;
* **measured output** -- y = tracking_error + x_model (the programs compute
  tracking_error = measured_x - x_model); phi = [y, r];
* **estimate entering a step** (``theta_entering``) -- the previous row's (kx_hat, kr_hat),
  and theta_safe of the config before the first row: the rows hold the estimate after the
  step (after a reset, when one happened);
* **freeze state entering a step** (``freeze_entering``) -- the freeze counter the programs
  decrement: the number of consecutive ``frozen`` rows starting at the previous row (a
  reset sets the counter to int(freeze_time/dt) and each later step decrements it, so a
  counter of n entering step k leaves exactly rows k-1 .. k+n-2 frozen); 0 when the
  previous row is not frozen;
* **E** -- error_rms squared (the file holds sqrt(E));
* **theta_dot, u_cmd, R, the score terms, dead-zone and projection flags, persistence
  and dwell counters, mode, reason bits** -- from the law and monitors: one forced replay
  of the kernel's own step over the file's inputs, under the log's config, with the two
  entering states above injected (:mod:`mrac_telemetry.kernel.forced`);
* **u_limit = inf, age = 0, no overrun** -- the seed runs have no time-varying actuator
  limit, no measurement delay and no timing overruns;
* **reset events** -- at every rising edge of ``alarm`` (the seed's supervisor raises the
  alarm exactly when it resets): kind soft reset, reason ``score``, the row's score,
  monitors, y, e, control and estimate after the reset; the estimate before the reset and
  the rate monitor are not in the file (NaN);
* **exogenous inputs and true plant parameters** -- not in the file (NaN): a CSV log is not
  ``simulated``, so closed-loop resimulation identifies a plant from it
  (:mod:`replay.identify`). The file's true plant state ``x`` is kept.
* **ground truth** -- the seed scenario's labels (bias 35-65 s, plant change at 75 s, weak
  excitation after 85 s) when the log spans the seed run's duration, else none, unless
  labels are given.
"""

import math

import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.record_layout import (
    EV_SOFT_RESET,
    EVENT_DTYPE,
    MODE_NORMAL,
    R_SCORE,
    STRATEGY_CODES,
    sample_dtype,
)
from mrac_telemetry.scenarios import Label
from mrac_telemetry.sinks.seed_csv import SEED_CSV_COLUMNS

from .run_log import RunLog

CSV_RECONSTRUCTED = {
    "step": "row index",
    "t": "row index x dt (the time column is checked against it)",
    "y": "tracking_error + x_model",
    "phi": "[y, reference]",
    "E": "error_rms squared",
    "theta_dot": "the adaptive law (forced kernel replay)",
    "u_cmd": "the control law before the limit (forced kernel replay)",
    "R": "the rate monitor (forced kernel replay)",
    "c_error": "score term (forced kernel replay)",
    "c_boundary": "score term (forced kernel replay)",
    "c_rate": "score term (forced kernel replay)",
    "c_saturation": "score term (forced kernel replay)",
    "c_excitation": "score term (forced kernel replay)",
    "cov_trace": "forced kernel replay",
    "mode": "forced kernel replay (the seed supervisor has no modes: NORMAL)",
    "persistence": "forced kernel replay",
    "dwell": "forced kernel replay",
    "reason": "forced kernel replay",
    "events": "forced kernel replay",
    "dead_zone": "forced kernel replay",
    "projection": "forced kernel replay",
    "sensor_invalid": "forced kernel replay",
    "override": "forced kernel replay",
    "u_limit": "inf (the seed run has no time-varying actuator limit)",
    "age": "0 (no measurement delay in the seed run)",
    "overrun": "0 (no timing overruns in the seed run)",
}
CSV_RECORDED = frozenset({"r", "x_m", "u_act", "e", "theta", "J", "B", "lambda_min", "S", "alarm", "frozen", "x"})


def _seed_labels(steps: int, cfg: Config) -> tuple[Label, ...]:
    from mrac_telemetry.scenarios import make_scenario

    scenario = make_scenario("seed", cfg)
    return tuple(scenario.labels) if steps == scenario.steps else ()


def _seed_run_length(steps: int, cfg: Config) -> dict:
    """With the seed's config the run's length is the seed scenario's: a shorter file is incomplete.

    ``declared_steps`` is what verify checks against; ``seed_scenario`` says the file is that
    run (so its plant schedule is known and the plant state column can be checked).
    """
    from mrac_telemetry.config import builtin
    from mrac_telemetry.scenarios import make_scenario

    if cfg.hash != builtin("seed").hash:
        return {}
    length = make_scenario("seed", cfg).steps
    if steps > length:
        return {}
    return {"declared_steps": length, "seed_scenario": True}


def _short_of_seed_run(steps: int, cfg: Config):
    """A seed-config CSV shorter than the seed run: the rows after the last are missing (cut at a line end)."""
    from mrac_telemetry.telemetry.decoded_log import Damage

    length = _seed_run_length(steps, cfg).get("declared_steps")
    if length is None or steps >= length:
        return None
    return Damage(
        statement=(
            f"the seed run has {length} steps, the file holds {steps} rows: the last {length - steps} are missing "
            "(the file ends at a line boundary, so the cut is not visible in the text)"
        ),
        samples_lost=length - steps,
    )


def _freeze_entering(frozen: np.ndarray) -> np.ndarray:
    """Counter entering step k = length of the run of frozen rows starting at row k-1."""
    n = len(frozen)
    remaining = np.zeros(n + 1, np.int64)  # remaining[i]: frozen run length starting at row i
    for i in range(n - 1, -1, -1):
        remaining[i] = remaining[i + 1] + 1 if frozen[i] else 0
    out = np.zeros(n, np.int64)
    out[1:] = remaining[: n - 1]
    return out


def csv_run_log(src, cols, cfg: Config, labels, damage) -> RunLog:
    from .runner import forced_replay

    p = cfg.adaptation.dimension
    if p != 2:
        raise LogFormatError(
            f"the seed CSV holds 2 parameters (kx_hat, kr_hat); the config has {p} "
            f"(adaptation.regressor {cfg.adaptation.regressor!r})",
            path=src,
        )
    n = len(cols["time"])
    s = np.zeros(n, sample_dtype(p))
    s["step"] = np.arange(n)
    s["t"] = np.arange(n) * cfg.dt
    s["r"] = cols["reference"]
    s["x_m"] = cols["x_model"]
    s["e"] = cols["tracking_error"]
    s["y"] = cols["tracking_error"] + cols["x_model"]
    s["phi"][:, 0] = s["y"]
    s["phi"][:, 1] = s["r"]
    s["u_act"] = cols["control"]
    s["theta"][:, 0] = cols["kx_hat"]
    s["theta"][:, 1] = cols["kr_hat"]
    s["J"] = cols["monitor_score"]
    s["E"] = cols["error_rms"] ** 2
    s["B"] = cols["parameter_ratio"]
    s["lambda_min"] = cols["lambda_min_gramian"]
    s["S"] = cols["saturation_ewma"]
    s["alarm"] = cols["alarm"].astype(np.uint8)
    s["frozen"] = cols["frozen"].astype(np.uint8)
    s["u_limit"] = math.inf
    s["age"] = 0.0
    s["x"] = cols["x"]
    for name in ("a_p", "b_p", "bias", "noise", "disturbance", "x_actuator", "x_sensor"):
        s[name] = math.nan

    theta_in = np.empty((n, p))
    theta_in[0] = cfg.theta_safe
    theta_in[1:] = s["theta"][:-1]
    freeze_in = _freeze_entering(s["frozen"].astype(bool))

    events = _csv_reset_events(s, cfg)
    log = RunLog(
        source=src,
        format="csv",
        samples=s,
        events=events,
        config=cfg,
        scenario={"name": "seed-csv", "dt": cfg.dt, "steps": n, "actuator_tau": 0.0, "sensor_tau": 0.0},
        metadata={"simulated": False, "source": src, "columns": list(SEED_CSV_COLUMNS), **_seed_run_length(n, cfg)},
        labels=tuple(labels) if labels is not None else _seed_labels(n, cfg),
        simulated=False,
        recorded=CSV_RECORDED,
        reconstructed=dict(CSV_RECONSTRUCTED),
        theta_entering=theta_in,
        freeze_entering=freeze_in,
        damage=damage if damage is not None else _short_of_seed_run(n, cfg),
    )
    # the law's and monitors' values the file does not hold, from the kernel itself
    replayed = forced_replay(log, cfg)
    for name in CSV_RECONSTRUCTED:
        if name in ("step", "t", "y", "phi", "E", "u_limit", "age", "overrun"):
            continue
        s[name] = replayed.samples[name]
    return log


def _csv_reset_events(s: np.ndarray, cfg: Config) -> np.ndarray:
    alarm = s["alarm"].astype(bool)
    rising = np.flatnonzero(alarm & ~np.concatenate(([False], alarm[:-1])))
    events = np.zeros(len(rising), EVENT_DTYPE)
    p = cfg.adaptation.dimension
    for ev, k in zip(events, rising):
        row = s[k]
        ev["step"] = k
        ev["t"] = row["t"]
        ev["kind"] = EV_SOFT_RESET
        ev["strategy"] = STRATEGY_CODES["soft"]
        ev["reason"] = R_SCORE
        ev["mode_before"] = MODE_NORMAL
        ev["mode_after"] = MODE_NORMAL
        ev["persistence"] = -1
        ev["dwell"] = -1
        ev["score"] = row["J"]
        ev["terms"][:] = math.nan
        ev["E"] = row["E"]
        ev["R"] = math.nan
        ev["B"] = row["B"]
        ev["lambda_min"] = row["lambda_min"]
        ev["S"] = row["S"]
        ev["y"] = row["y"]
        ev["e"] = row["e"]
        ev["u_before"] = row["u_act"]
        ev["u_after"] = row["u_act"]
        ev["theta_before"][:p] = math.nan
        ev["theta_after"][:p] = row["theta"]
        ev["cov_before"][:] = math.nan
        ev["cov_after"][:] = math.nan
    return events
