"""Threshold sweep throughput in configuration·samples per second over the seed run.

* ``sweep_cfg_samples_per_s`` -- the production sweep (``replay.sweep.run_kernel``, shared
  trajectories, compiled, one shard of the configurations per thread, split for a thread left
  without work) for a 1,000-point grid of the
  decision thresholds (J_on x J_off x T_p x T_d = 10 x 2 x 10 x 5) over the seed run;
* ``sweep_bruteforce_cfg_samples_per_s`` -- the same grid, every configuration running its
  own full controller step every sample (the reference driver);
* ``sweep_random_cfg_samples_per_s`` -- shared trajectories on 1,000 random configurations
  that also vary score weights, normalizers, monitor memories and the reset fraction (fewer
  configurations share a trajectory: the harder case);
* ``sweep_cfg_samples_per_s_1thread`` -- the production sweep in a subprocess with
  ``NUMBA_NUM_THREADS=1``;
* ``sweep_cfg_samples_per_s_contended`` -- the production sweep (all threads) while the bench
  keeps one core busy with a CPU-bound process of its own (a graceful sweep is then no
  slower than on one thread);
* ``sweep_numpy_cfg_samples_per_s`` -- a plain numpy implementation of the seed controller
  vectorized across configurations (a baseline that lives here only; it re-implements the
  seed's law, monitors and supervisor in numpy, which the product never does). Before it
  is timed it must give the kernel's reset steps for a few configurations.

Only the kernel work is timed (parameter records are built before the clock starts).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np

FIGURES = [
    ("sweep_cfg_samples_per_s", "sweep_numpy_cfg_samples_per_s", "cfg·samples/s", "higher"),
    ("sweep_cfg_samples_per_s_1thread", "sweep_numpy_cfg_samples_per_s", "cfg·samples/s", "higher"),
    ("sweep_cfg_samples_per_s_contended", "sweep_cfg_samples_per_s_1thread", "cfg·samples/s", "higher"),
    ("sweep_bruteforce_cfg_samples_per_s", "sweep_numpy_cfg_samples_per_s", "cfg·samples/s", "higher"),
    ("sweep_random_cfg_samples_per_s", "sweep_numpy_cfg_samples_per_s", "cfg·samples/s", "higher"),
    ("sweep_numpy_cfg_samples_per_s", None, "cfg·samples/s", "higher"),
]


def seed_inputs():
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario

    cfg = builtin("seed")
    run = simulate(cfg, make_scenario("seed", cfg))
    s = run.samples
    inputs = tuple(np.ascontiguousarray(s[n]) for n in ("y", "r", "u_limit", "age", "overrun"))
    return cfg, s.dtype, inputs


def threshold_grid(cfg):
    """1,000 configurations: J_on x J_off x T_p x T_d = 10 x 2 x 10 x 5."""
    out = []
    for on, off, tp, td in itertools.product(
        np.linspace(0.45, 0.8, 10), (0.3, 0.36), np.linspace(0.2, 1.6, 10), (4.0, 8.0, 12.0, 20.0, 30.0)
    ):
        out.append(
            cfg.with_overrides(
                {
                    "supervisor.score_on": float(on),
                    "supervisor.score_off": off,
                    "supervisor.persistence_time": float(tp),
                    "supervisor.dwell_time": td,
                }
            )
        )
    return out


def random_configs(cfg, n=1000, seed=7):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        on = float(rng.uniform(0.45, 0.9))
        out.append(
            cfg.with_overrides(
                {
                    "supervisor.score_on": on,
                    "supervisor.score_off": float(on * rng.uniform(0.4, 0.9)),
                    "supervisor.persistence_time": float(rng.uniform(0.1, 1.5)),
                    "supervisor.dwell_time": float(rng.uniform(2.0, 25.0)),
                    "supervisor.reset_fraction": float(rng.uniform(0.2, 0.9)),
                    "monitor.weight_error": float(rng.uniform(0.2, 0.6)),
                    "monitor.weight_rate": float(rng.uniform(0.1, 0.3)),
                    "monitor.error_scale": float(rng.uniform(0.15, 0.3)),
                    "monitor.error_time_constant": float(rng.choice([0.5, 1.0, 2.0])),
                }
            )
        )
    return out


# ----------------------------------------------------------------------------- numpy baseline


def numpy_sweep(prms: np.ndarray, inputs) -> list[list[int]]:
    """The seed controller (gradient law, box projection, seed supervisor, p = 2) vectorized
    across configurations with numpy, open loop over the recorded inputs; returns each
    configuration's reset steps. Constants come from the kernel's parameter records."""
    from mrac_telemetry.kernel.layout import LAW_GRADIENT, PROJ_BOX, SUP_SEED

    q = prms
    if not (
        np.all(q["p"] == 2)
        and np.all(q["law"] == LAW_GRADIENT)
        and np.all(q["projection"] == PROJ_BOX)
        and np.all(q["supervisor"] == SUP_SEED)
        and np.all(q["bias_regressor"] == 0)
    ):
        raise ValueError("the numpy baseline covers the seed family only (p = 2, gradient law, box, seed supervisor)")
    y, r, u_limit, age, overrun = inputs
    n_cfg = len(q)
    a_m, b_m, dt = float(q["a_m"][0]), float(q["b_m"][0]), float(q["dt"][0])
    for name in ("a_m", "b_m", "dt", "beta_g", "x_m0"):
        if not np.all(q[name] == q[name][0]):
            raise ValueError(f"the numpy baseline needs one {name} for all configurations")
    if not (
        np.all(np.isfinite(y))
        and np.all(np.abs(y) <= q["sensor_limit"].min())
        and np.all(age <= q["max_delay"].min())
        and not overrun.any()
    ):
        raise ValueError("the numpy baseline needs valid measurements throughout")
    gamma0, gamma1 = q["gamma"][:, 0], q["gamma"][:, 1]
    c0, c1 = q["theta_center"][:, 0], q["theta_center"][:, 1]
    lo0, lo1, hi0, hi1 = q["lower"][:, 0], q["lower"][:, 1], q["upper"][:, 0], q["upper"][:, 1]
    ce0, ce1, h0, h1 = q["center"][:, 0], q["center"][:, 1], q["half_span"][:, 0], q["half_span"][:, 1]
    s0, s1 = q["theta_safe"][:, 0], q["theta_safe"][:, 1]
    leak, dz, norm, b_sign = q["leakage"], q["dead_zone"], q["normalization"], q["b_sign"]
    be, br, bs, bg = q["beta_e"], q["beta_r"], q["beta_s"], float(q["beta_g"][0])
    limit = np.minimum(q["control_limit"][:, None], u_limit[None, :]) if np.isfinite(u_limit).any() else None
    ctrl_limit = q["control_limit"]
    th0, th1 = s0.copy(), s1.copy()
    E = np.zeros(n_cfg)
    R = np.zeros(n_cfg)
    S = np.zeros(n_cfg)
    g00 = g01 = g11 = 0.0
    exceed = np.zeros(n_cfg, np.int64)
    alarm = np.zeros(n_cfg, bool)
    freeze = np.zeros(n_cfg, np.int64)
    last_reset = np.full(n_cfg, -1.0e9)
    x_m = float(q["x_m0"][0])
    resets: list[list[int]] = [[] for _ in range(n_cfg)]
    for k in range(len(y)):
        yk, rk = float(y[k]), float(r[k])
        x_m = x_m + dt * (a_m * x_m + b_m * rk)
        e = yk - x_m
        u = th0 * yk + th1 * rk
        lim = ctrl_limit if limit is None else limit[:, k]
        u_act = np.maximum(-lim, np.minimum(lim, u))
        m2 = norm + yk * yk + rk * rk
        frozen = freeze > 0
        sgn = e * b_sign
        dead = abs(e) <= dz
        td0 = np.where(dead, -leak * (th0 - c0), -gamma0 * yk * sgn / m2 - leak * (th0 - c0))
        td1 = np.where(dead, -leak * (th1 - c1), -gamma1 * rk * sgn / m2 - leak * (th1 - c1))
        td0 = np.where(frozen, 0.0, td0)
        td1 = np.where(frozen, 0.0, td1)
        freeze = np.where(frozen, freeze - 1, freeze)
        th0 = np.maximum(lo0, np.minimum(hi0, th0 + dt * td0))
        th1 = np.maximum(lo1, np.minimum(hi1, th1 + dt * td1))
        E = be * E + (1.0 - be) * e * e
        R = br * R + (1.0 - br) * (td0 * td0 + td1 * td1)
        S = bs * S + (1.0 - bs) * (np.abs(u - u_act) > q["saturation_tolerance"])
        g00 = bg * g00 + (1.0 - bg) * yk * yk
        g01 = bg * g01 + (1.0 - bg) * yk * rk
        g11 = bg * g11 + (1.0 - bg) * rk * rk
        d = g00 - g11
        lam = max(0.0, 0.5 * (g00 + g11 - math.sqrt(max(0.0, d * d + 4.0 * g01 * g01))))
        z0 = (th0 - ce0) / h0
        z1 = (th1 - ce1) / h1
        B = np.sqrt((z0 * z0 + z1 * z1) / 2.0)
        deficit = np.maximum(0.0, (q["excitation_floor"] - lam) / q["excitation_floor"])
        J = (
            q["w_error"] * (np.sqrt(E) / q["error_scale"])
            + q["w_boundary"] * B
            + q["w_rate"] * (np.sqrt(R) / q["rate_scale"])
            + q["w_saturation"] * S
            + q["w_excitation"] * deficit
        )
        J = np.where(B > q["near_bound_ratio"], np.maximum(J, q["near_bound_score"]), J)
        up = J > q["score_on"]
        down = ~up & (J < q["release_level"])
        exceed = np.where(up, exceed + 1, np.where(down, np.maximum(0, exceed - q["persistence_decrement"]), exceed))
        t = k * dt
        fire = ~alarm & (exceed * dt >= q["persistence_time"]) & (t - last_reset >= q["dwell_time"])
        if fire.any():
            rho = q["reset_fraction"]
            th0 = np.where(fire, (1.0 - rho) * th0 + rho * s0, th0)
            th1 = np.where(fire, (1.0 - rho) * th1 + rho * s1, th1)
            freeze = np.where(fire, q["n_freeze"], freeze)
            last_reset = np.where(fire, t, last_reset)
            exceed = np.where(fire, 0, exceed)
            alarm = alarm | fire
            for c in np.flatnonzero(fire):
                resets[c].append(k)
        alarm = alarm & ~(J < q["score_off"])
    return resets


# ----------------------------------------------------------------------------- measurement


def _time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)  # the machine is shared: the least-disturbed run is the kernel's cost


def kernel_rate(configs, dtype, inputs, method: str, repeats: int) -> float:
    from replay.sweep import parameter_records, run_kernel

    prms, states = parameter_records(configs)
    run_kernel(prms[:4], states[:4].copy(), tuple(a[:64] for a in inputs), dtype, method=method)  # compile
    best = _time(lambda: run_kernel(prms, states.copy(), inputs, dtype, method=method), repeats)
    return len(configs) * len(inputs[0]) / best


def check_numpy_baseline(configs, dtype, inputs, picks=(0, 137, 512, 999)) -> None:
    """The numpy baseline must reproduce the kernel's reset steps."""
    from replay.sweep import parameter_records, run_kernel

    chosen = [configs[i] for i in picks if i < len(configs)]
    prms, states = parameter_records(chosen)
    dec = run_kernel(prms, states, inputs, dtype)
    mine = numpy_sweep(prms, inputs)
    for c in range(len(chosen)):
        if dec.reset_steps(c) != mine[c]:
            raise AssertionError(
                f"numpy baseline resets {mine[c]} != kernel {dec.reset_steps(c)} for {chosen[c].supervisor}"
            )


def numpy_rate(configs, inputs, repeats: int) -> float:
    from replay.sweep import parameter_records

    prms, _ = parameter_records(configs)
    best = _time(lambda: numpy_sweep(prms, inputs), repeats)
    return len(configs) * len(inputs[0]) / best


def grid_rate(repeats: int) -> float:
    """The production sweep's rate on the threshold grid (in this process)."""
    cfg, dtype, inputs = seed_inputs()
    return kernel_rate(threshold_grid(cfg), dtype, inputs, "shared", repeats)


def one_thread_rate(repeats: int) -> float:
    """:func:`grid_rate` in a subprocess with NUMBA_NUM_THREADS=1."""
    code = f"import json, bench.bench_sweep as b; print(json.dumps(b.grid_rate({repeats})))"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


@contextmanager
def busy_core():
    """One CPU-bound process of the bench's own for the duration (it spins until killed).

    It runs in the bench's session. With autogroup scheduling (Linux's default, on here)
    CPU time is shared between sessions first: on an otherwise quiet machine the sweep's
    two threads and the spinner then share both cores; on a machine that other sessions
    keep busy, the spinner takes its share from the sweep's session, so the contended
    figure can then be at most 2/3 of the one-thread figure whatever the sweep does.
    """
    proc = subprocess.Popen([sys.executable, "-c", "while True:\n    pass"])
    try:
        time.sleep(0.3)  # let it start spinning
        yield proc
    finally:
        proc.kill()
        proc.wait()


def measure(quick: bool = False) -> dict[str, float]:
    cfg, dtype, inputs = seed_inputs()
    grid = threshold_grid(cfg)
    rnd = random_configs(cfg)
    check_numpy_baseline(grid, dtype, inputs)
    repeats = 2 if quick else 5
    quiet = kernel_rate(grid, dtype, inputs, "shared", repeats)
    one = one_thread_rate(repeats)
    with busy_core():
        contended = kernel_rate(grid, dtype, inputs, "shared", repeats)
    return {
        "sweep_cfg_samples_per_s": quiet,
        "sweep_cfg_samples_per_s_1thread": one,
        "sweep_cfg_samples_per_s_contended": contended,
        "sweep_bruteforce_cfg_samples_per_s": kernel_rate(grid, dtype, inputs, "bruteforce", max(1, repeats // 2)),
        "sweep_random_cfg_samples_per_s": kernel_rate(rnd, dtype, inputs, "shared", repeats),
        "sweep_numpy_cfg_samples_per_s": numpy_rate(grid, inputs, 1 if quick else 2),
    }
