"""Adaptive laws (section 4): normalized gradient with leakage and dead zone, RLS, projection.

All functions work on a parameter vector of dimension p <= 8 held in preallocated
state arrays; none allocates. Evaluation order follows the seed's expressions so that
the seed scenario reproduces its reference numbers.
"""

from __future__ import annotations

from ._jit import helper_jit, inline_jit
from .layout import LAW_RLS, PROJ_SMOOTH


@helper_jit
def fill_regressor(q, y, r, phi):
    """phi = [y, r] (or [y, r, 1] with the bias regressor)."""
    phi[0] = y
    phi[1] = r
    if q["bias_regressor"]:
        phi[2] = 1.0


@helper_jit
def regressor_norm(q, phi, p):
    """delta_n + phi'phi, accumulated left to right like the seed's 1.0 + phi0*phi0 + phi1*phi1."""
    m2 = q["normalization"]
    for i in range(p):
        m2 = m2 + phi[i] * phi[i]
    return m2


@helper_jit
def leakage_rate(q, theta, theta_dot, p):
    """theta_dot = -sigma (theta - theta_0): all that is left inside the dead zone."""
    leak = q["leakage"]
    center = q["theta_center"]
    for i in range(p):
        theta_dot[i] = -leak * (theta[i] - center[i])


@helper_jit
def gradient_drive(q, phi, e, m2, drive, p):
    """drive = -Gamma phi e sgn(b) / m2: the gradient law's measurement-driven part."""
    s = e * q["b_sign"]
    gamma = q["gamma"]
    for i in range(p):
        drive[i] = -gamma[i] * phi[i] * s / m2


@helper_jit
def gradient_rate(q, theta, drive, theta_dot, p):
    """theta_dot = -Gamma phi e sgn(b) / m2 - sigma (theta - theta_0), from the drive."""
    leak = q["leakage"]
    center = q["theta_center"]
    for i in range(p):
        theta_dot[i] = drive[i] - leak * (theta[i] - center[i])


@helper_jit
def rls_rate(q, theta, P, phi, e, m2, theta_dot, p_phi, p):
    """Normalized least squares: theta_dot = -P phi e sgn(b)/m2 - sigma (theta - theta_0).

    The covariance is updated in its exact discrete form
    P+ = P - dt P phi phi' P / (m2 + dt phi' P phi), then forgetting and a trace bound,
    which keeps P symmetric positive definite for every step size.
    """
    dt = q["dt"]
    leak = q["leakage"]
    center = q["theta_center"]
    s = e * q["b_sign"]
    quad = 0.0
    for i in range(p):
        acc = 0.0
        for j in range(p):
            acc += P[i, j] * phi[j]
        p_phi[i] = acc
        quad += phi[i] * acc
    for i in range(p):
        theta_dot[i] = -p_phi[i] * s / m2 - leak * (theta[i] - center[i])
    denom = m2 + dt * quad
    grow = 1.0 + dt * q["rls_forgetting"]
    trace = 0.0
    for i in range(p):
        for j in range(i, p):
            v = (P[i, j] - dt * p_phi[i] * p_phi[j] / denom) * grow
            P[i, j] = v
            P[j, i] = v
        trace += P[i, i]
    if trace > q["rls_p_max"]:
        scale = q["rls_p_max"] / trace
        for i in range(p):
            for j in range(p):
                P[i, j] *= scale


@helper_jit
def smooth_projection(q, theta, P, ydot, grad, out, p):
    """Lyapunov-compatible projection Proj(theta, y) for the ellipsoid inscribed in the box.

    f(theta) = (|z|^2 - r0^2) / (1 - r0^2), z_i = (theta_i - c_i)/h_i, r0 = 1 - eps.
    Where f > 0 and y points outward, the outward component is removed in proportion
    to f, using the adaptation gain (diag(gamma), or P for RLS) as the metric, so that
    (theta - theta*)' Gamma^-1 (Proj - y) <= 0 for every theta* with f(theta*) <= 0.
    ``grad`` is scratch. Returns 1 when the operator changed y.
    """
    r0 = 1.0 - q["projection_tolerance"]
    span = 1.0 - r0 * r0
    center = q["center"]
    half = q["half_span"]
    zz = 0.0
    grad_dot_y = 0.0
    for i in range(p):
        z = (theta[i] - center[i]) / half[i]
        zz += z * z
        grad[i] = 2.0 * z / (half[i] * span)
        grad_dot_y += grad[i] * ydot[i]
    f = (zz - r0 * r0) / span
    if f <= 0.0 or grad_dot_y <= 0.0:
        for i in range(p):
            out[i] = ydot[i]
        return 0
    rls = q["law"] == LAW_RLS
    gamma = q["gamma"]
    norm = 0.0
    for i in range(p):  # out = Gamma grad f for now
        if rls:
            acc = 0.0
            for j in range(p):
                acc += P[i, j] * grad[j]
        else:
            acc = gamma[i] * grad[i]
        out[i] = acc
        norm += grad[i] * acc
    scale = f * grad_dot_y / norm
    for i in range(p):
        out[i] = ydot[i] - scale * out[i]
    return 1


@helper_jit
def integrate(q, theta, theta_dot, P, grad, direction, p):
    """theta += dt * Proj(theta_dot), then the seed's componentwise clamp to [lower, upper].

    ``grad`` and ``direction`` are scratch. Returns 1 when a projection acted.
    """
    dt = q["dt"]
    lower = q["lower"]
    upper = q["upper"]
    active = 0
    if q["projection"] == PROJ_SMOOTH:
        active = smooth_projection(q, theta, P, theta_dot, grad, direction, p)
    else:
        for i in range(p):
            direction[i] = theta_dot[i]
    for i in range(p):
        v = theta[i] + dt * direction[i]
        c = max(lower[i], min(upper[i], v))
        if c != v:
            active = 1
        theta[i] = c
    return active


@helper_jit
def measured_law(q, st, e, p):
    """The law's part that the measurement alone determines (not theta, not P).

    Returns ``in_dead_zone``: 1 when |e| is within the dead-zone threshold ``q["dead_zone"]``;
    otherwise stores m2 and, for the gradient law, the drive into the state for :func:`adapt`.
    """
    if abs(e) <= q["dead_zone"]:
        return 1
    m2 = regressor_norm(q, st["phi"], p)
    st["m2"] = m2
    if q["law"] != LAW_RLS:
        gradient_drive(q, st["phi"], e, m2, st["drive"], p)
    return 0


@helper_jit
def adapt(q, st, e, in_dead_zone, theta_dot, p):
    """One step of the configured law after :func:`measured_law`; returns ``adaptation_suppressed``
    (1: the dead zone suppressed it, leakage only)."""
    if in_dead_zone:
        leakage_rate(q, st["theta"], theta_dot, p)
        return 1
    if q["law"] == LAW_RLS:
        rls_rate(q, st["theta"], st["P"], st["phi"], e, st["m2"], theta_dot, st["work"], p)
    else:
        gradient_rate(q, st["theta"], st["drive"], theta_dot, p)
    return 0


# The law's two calls on every step, inlined into the step's compiled body (the same
# Python functions): called, each passed its record and array views through memory, and
# the live loop's step made two calls every sample.
adapt_inline = inline_jit(getattr(adapt, "py_func", adapt))  # plain Python under NUMBA_DISABLE_JIT
integrate_inline = inline_jit(getattr(integrate, "py_func", integrate))
