"""What verify compares in a seed CSV: every column the kernel reproduces, each with its own tolerance.

A seed CSV holds 15 columns. The forced replay (:func:`replay.runner.forced_replay`)
re-derives from the file's inputs (reference, measured output, entering estimate) every
controller column: the reference model ``x_model``, ``tracking_error``, ``control``, the
estimate after the step ``kx_hat`` / ``kr_hat``, the monitors ``error_rms``,
``parameter_ratio``, ``lambda_min_gramian``, ``saturation_ewma``, the score and the two
flags. The plant state ``x`` is not the controller's: it is checked against the plant's
Euler step (x_k = x_{k-1} + dt (a_p x_{k-1} + b_p u_k + d_k)) on the seed scenario's
plant schedule, when the file is the seed scenario's run (seed config, at most its length).

Tolerances: the seed's programs print 12 significant digits (C++, Java, MATLAB) or the
shortest round trip (Python, Mathematica), and the replay's entering estimate is the
printed one, so a column agrees when |recorded - replayed| <= atol + rtol * max(|recorded|,
|replayed|). ``rtol`` is 1e-9 everywhere (observed on the five reference files: at most
1.3e-10 relative where the value is not near zero); ``atol`` covers values crossing zero
(observed maxima in brackets: the C++/Java/MATLAB files, the Python file is within 3e-16).
"""

from __future__ import annotations

from typing import Any

import attrs
import numpy as np

from mrac_telemetry.sinks.seed_csv import seed_columns

RTOL = 1e-9


@attrs.frozen
class ColumnTolerance:
    atol: float
    rtol: float
    how: str  # what the recorded column is compared with


#: Per column (observed maximum absolute deviation on tests/golden/*.csv in the comment).
COLUMN_TOLERANCES: dict[str, ColumnTolerance] = {
    "x": ColumnTolerance(1e-9, 0.0, "the plant's Euler step on the seed scenario's plant schedule"),  # 1.0e-11
    "x_model": ColumnTolerance(1e-10, RTOL, "the replayed reference model"),  # 5.3e-12
    "tracking_error": ColumnTolerance(1e-10, RTOL, "the replayed tracking error"),  # 5.3e-12
    "control": ColumnTolerance(1e-10, RTOL, "the replayed control law and limit"),  # 2.6e-11
    "kx_hat": ColumnTolerance(1e-10, RTOL, "the replayed adaptive law"),  # 9.9e-12
    "kr_hat": ColumnTolerance(1e-10, RTOL, "the replayed adaptive law"),  # 9.9e-12
    "monitor_score": ColumnTolerance(1e-9, 0.0, "the replayed composite score"),  # 1.8e-12
    "error_rms": ColumnTolerance(1e-11, RTOL, "the replayed error monitor (sqrt E)"),  # 7.2e-13
    "parameter_ratio": ColumnTolerance(1e-11, RTOL, "the replayed boundary monitor"),  # 3.4e-12
    "lambda_min_gramian": ColumnTolerance(1e-12, RTOL, "the replayed excitation monitor"),  # 9.3e-14
    "saturation_ewma": ColumnTolerance(1e-12, RTOL, "the replayed saturation monitor"),  # 0
    "alarm": ColumnTolerance(0.0, 0.0, "the replayed supervisor"),
    "frozen": ColumnTolerance(0.0, 0.0, "the replayed supervisor"),
}


@attrs.frozen
class ColumnResult:
    column: str
    checked: bool
    max_deviation: float
    first_bad_step: int | None
    recorded: float | None
    replayed: float | None
    tolerance: ColumnTolerance
    detail: str

    def to_dict(self) -> dict[str, Any]:
        out = attrs.asdict(self, recurse=False)
        out["tolerance"] = f"atol {self.tolerance.atol:g} + rtol {self.tolerance.rtol:g}"
        return out


def _compare(name: str, rec: np.ndarray, new: np.ndarray, tol: ColumnTolerance) -> ColumnResult:
    dev = np.abs(rec - new)
    bound = tol.atol + tol.rtol * np.maximum(np.abs(rec), np.abs(new))
    bad = np.flatnonzero(~(dev <= bound) & ~(np.isnan(rec) & np.isnan(new)))
    finite = dev[np.isfinite(dev)]
    worst = float(finite.max()) if len(finite) else 0.0
    if len(bad):
        k = int(bad[0])
        return ColumnResult(
            name,
            True,
            worst,
            k,
            float(rec[k]),
            float(new[k]),
            tol,
            f"{len(bad)} rows outside the tolerance, first at step {k}",
        )
    return ColumnResult(name, True, worst, None, None, None, tol, f"{len(rec)} rows within the tolerance")


def plant_x(x: np.ndarray, u: np.ndarray, exo: np.ndarray, dt: float, x0: float) -> np.ndarray:
    """x predicted one step from the file's own previous x and control (seed plant, no actuator pole)."""
    from mrac_telemetry.kernel.plant import one_step_predictions

    f8 = np.float64
    out = np.empty(len(x))
    one_step_predictions(
        np.ascontiguousarray(x, f8),
        np.ascontiguousarray(u, f8),
        np.ascontiguousarray(exo["a_p"], f8),
        np.ascontiguousarray(exo["b_p"], f8),
        np.ascontiguousarray(exo["disturbance"], f8),
        float(dt),
        float(x0),
        out,
    )
    return out


def check_columns(log, replayed_samples: np.ndarray, n: int, plant_exo: np.ndarray | None) -> list[ColumnResult]:
    """Every reproducible column of a seed CSV against the replay (``plant_exo``: the seed scenario's inputs)."""
    rec = seed_columns(log.samples[:n])
    new = seed_columns(replayed_samples[:n])
    out = []
    for name, tol in COLUMN_TOLERANCES.items():
        if name == "x":
            if plant_exo is None:
                out.append(
                    ColumnResult(
                        name,
                        False,
                        0.0,
                        None,
                        None,
                        None,
                        tol,
                        "not checked: the plant's schedule is known only for the seed scenario",
                    )
                )
                continue
            predicted = plant_x(rec["x"], rec["control"], plant_exo[:n], log.dt, log.config.plant.x0)
            out.append(_compare(name, rec["x"], predicted, tol))
        else:
            out.append(_compare(name, rec[name], new[name], tol))
    return out


def criterion() -> str:
    parts = [
        f"{name} {t.atol:g}+{t.rtol:g}rel" if t.rtol else f"{name} {t.atol:g}" for name, t in COLUMN_TOLERANCES.items()
    ]
    return "seed CSV: every reproducible column within its tolerance (" + ", ".join(parts) + "); identical reset steps"
