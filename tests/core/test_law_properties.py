"""Properties of the adaptive law, projection, monitors and reset maps (Hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mrac_telemetry.config import builtin
from mrac_telemetry.kernel.controller import reset_covariance, soft_reset
from mrac_telemetry.kernel.law import smooth_projection
from mrac_telemetry.kernel.layout import build_params, initial_state
from mrac_telemetry.kernel.monitors import lambda_min_2x2, lambda_min_jacobi
from mrac_telemetry.loop import simulate
from mrac_telemetry.scenarios import make_scenario

SETTINGS = settings(max_examples=150, deadline=None)
coord = st.floats(-10.0, 10.0, allow_nan=False)


def spd(draw, p):
    a = np.array(draw(st.lists(st.floats(-2.0, 2.0), min_size=p * p, max_size=p * p))).reshape(p, p)
    return a @ a.T + 0.1 * np.eye(p)


@st.composite
def soft_reset_case(draw):
    p = draw(st.integers(2, 3))
    a = np.array(draw(st.lists(coord, min_size=p, max_size=p)))
    b = np.array(draw(st.lists(coord, min_size=p, max_size=p)))
    rho = draw(st.floats(0.01, 0.99))
    return p, a, b, rho, spd(draw, p)


@SETTINGS
@given(soft_reset_case())
def test_soft_reset_identity(case):
    """Problem 3: |z+|_W^2 = (1-rho)|a|_W^2 + rho|b|_W^2 - rho(1-rho)|a-b|_W^2 for the kernel's reset."""
    p, a, b, rho, W = case
    cfg = (
        builtin("recommended")
        if p == 2
        else builtin("recommended").with_overrides(
            {
                "adaptation.regressor": "state_reference_bias",
                "adaptation.gamma": [10.0, 8.0, 1.0],
                "adaptation.lower": [-30.0, -30.0, -30.0],
                "adaptation.upper": [30.0, 30.0, 30.0],
            }
        )
    )
    prm = build_params(cfg)
    prm[0]["theta_safe"][:p] = b
    theta = np.zeros(8)
    theta[:p] = a
    soft_reset(prm[0], theta, rho, p)
    z = theta[:p]
    norm = lambda v: v @ W @ v  # noqa: E731
    rhs = (1 - rho) * norm(a) + rho * norm(b) - rho * (1 - rho) * norm(a - b)
    assert np.isclose(norm(z), rhs, rtol=1e-9, atol=1e-9)


@st.composite
def covariance_case(draw):
    p = draw(st.integers(2, 4))
    return p, spd(draw, p), draw(st.floats(0.01, 10.0)), draw(st.floats(0.0, 1.0))


@SETTINGS
@given(covariance_case())
def test_covariance_reset_keeps_positive_definite(case):
    """Problem 4: P+ = (1-alpha)P- + alpha P0 is symmetric positive definite (kernel's map)."""
    p, P_minus, p0, alpha = case
    cfg = builtin("recommended").with_overrides(
        {"adaptation.law": "rls", "adaptation.rls_p0": p0, "adaptation.rls_p_max": max(100.0, p0)}
    )
    prm = build_params(cfg)
    prm[0]["p"] = p
    st_ = initial_state(cfg, prm)
    st_[0]["P"][:p, :p] = P_minus
    reset_covariance(prm[0], st_[0], alpha, p)
    P_plus = st_[0]["P"][:p, :p]
    assert np.array_equal(P_plus, P_plus.T)
    assert np.allclose(P_plus, (1 - alpha) * P_minus + alpha * p0 * np.eye(p), rtol=1e-14, atol=1e-14)
    assert np.linalg.eigvalsh(P_plus).min() > 0


@st.composite
def projection_case(draw):
    cfg = builtin("recommended").with_overrides({"adaptation.projection": "smooth"})
    q = build_params(cfg)[0]
    lo, hi = q["lower"][:2], q["upper"][:2]
    c, h = (lo + hi) / 2, (hi - lo) / 2
    # theta anywhere in the box, theta* inside the inner ellipsoid, y arbitrary
    u = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2)))
    theta = c + h * u
    v = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2)))
    r0 = 1 - q["projection_tolerance"]
    assume(np.linalg.norm(v) <= 1.0)
    star = c + h * v * r0
    ydot = np.array(draw(st.lists(st.floats(-50.0, 50.0), min_size=2, max_size=2)))
    return q, theta, star, ydot


@SETTINGS
@given(projection_case())
def test_smooth_projection_is_lyapunov_compatible(case):
    """Section 4.4: (theta - theta*)' Gamma^-1 (Proj(theta, y) - y) <= 0 for theta* in Omega_0."""
    q, theta, star, ydot = case
    th = np.zeros(8)
    th[:2] = theta
    y = np.zeros(8)
    y[:2] = ydot
    out = np.zeros(8)
    grad = np.zeros(8)
    smooth_projection(q, th, np.eye(8), y, grad, out, 2)
    gamma_inv = 1.0 / q["gamma"][:2]
    lhs = (theta - star) @ (gamma_inv * (out[:2] - ydot))
    assert lhs <= 1e-9 * (1 + np.abs(ydot).sum())


@pytest.mark.parametrize("projection", ["box", "smooth"])
@pytest.mark.parametrize("scenario", ["saturation", "bias", "combined"])
def test_projection_keeps_theta_inside_bounds(projection, scenario):
    """With a 50x gain, no leakage and a supervisor that never acts, theta still stays in [lower, upper]."""
    cfg = builtin("seed").with_overrides(
        {
            "adaptation.projection": projection,
            "adaptation.gamma": [500.0, 400.0],
            "adaptation.leakage": 0.0,
            "supervisor.score_on": 1e6,
            "supervisor.score_off": 1e5,
        }
    )
    run = simulate(cfg, make_scenario(scenario, cfg, 0))
    theta = run.samples["theta"]
    lower, upper = np.array(cfg.adaptation.lower), np.array(cfg.adaptation.upper)
    assert (theta >= lower).all() and (theta <= upper).all()
    assert run.samples["projection"].any()


@SETTINGS
@given(st.floats(0.0, 5.0), st.floats(-5.0, 5.0), st.floats(0.0, 5.0))
def test_lambda_min_2x2_matches_numpy(a, b, d):
    """The closed-form 2x2 lambda_min equals numpy's eigvalsh (clipped at 0)."""
    G = np.array([[a, b], [b, d]])
    expected = max(0.0, np.linalg.eigvalsh(G).min())
    assert np.isclose(lambda_min_2x2(a, b, d), expected, rtol=1e-9, atol=1e-12)


@st.composite
def symmetric(draw):
    p = draw(st.integers(3, 8))
    a = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=p * p, max_size=p * p))).reshape(p, p)
    return a @ a.T


@SETTINGS
@given(symmetric())
def test_lambda_min_jacobi_matches_numpy(G):
    """Cyclic Jacobi on scratch gives numpy's smallest eigenvalue for p up to 8."""
    p = G.shape[0]
    big = np.zeros((8, 8))
    big[:p, :p] = G
    scratch = np.zeros((8, 8))
    got = lambda_min_jacobi(big, p, scratch)
    assert np.isclose(got, max(0.0, np.linalg.eigvalsh(G).min()), rtol=1e-8, atol=1e-9 * (1 + np.abs(G).max()))
    assert np.array_equal(big[:p, :p], G)  # G is untouched


def test_bias_regressor_runs_with_p3():
    """With phi = [y, r, 1] (p = 3) the loop runs, lambda_min uses Jacobi and theta stays bounded."""
    cfg = builtin("recommended").with_overrides(
        {
            "adaptation.regressor": "state_reference_bias",
            "adaptation.gamma": [10.0, 8.0, 2.0],
            "adaptation.lower": [-3.0, 0.2, -1.0],
            "adaptation.upper": [1.0, 3.0, 1.0],
        }
    )
    run = simulate(cfg, make_scenario("nominal", cfg, 0))
    s = run.samples
    assert s["theta"].shape == (len(s), 3)
    assert (s["phi"][:, 2] == 1.0).all()
    # the recorded lambda_min is the smallest eigenvalue of the recorded regressors' Gramian
    beta = np.exp(-cfg.dt / cfg.monitor.gramian_time_constant)
    G = np.zeros((3, 3))
    for phi in s["phi"]:
        G = beta * G + (1.0 - beta) * np.outer(phi, phi)
    assert np.isclose(s["lambda_min"][-1], np.linalg.eigvalsh(G).min(), rtol=1e-9)
    assert len(run.reset_events) == 0


def test_rls_law_tracks_and_keeps_covariance_bounded():
    """RLS: P stays symmetric positive definite, its trace bounded by rls_p_max, tracking good."""
    cfg = builtin("recommended").with_overrides(
        {"adaptation.law": "rls", "adaptation.rls_p0": 5.0, "adaptation.rls_forgetting": 0.05}
    )
    run = simulate(cfg, make_scenario("plant-change", cfg, 1))
    s = run.samples
    assert (s["cov_trace"] > 0).all() and (s["cov_trace"] <= cfg.adaptation.rls_p_max + 1e-9).all()
    assert np.sqrt(s["E"][-1]) < 0.1
    assert len(run.reset_events) == 0
