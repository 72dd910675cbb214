"""Drift monitors (section 5) and the composite score (section 5.6).

E_k (tracking residual), R_k (update rate), S_k (saturation) and the information
matrix G_k are exponentially weighted (E and G depend on the measurements alone, R and S
on the controller's state: the two halves of a step, see :mod:`.controller`); B_theta is the normalized boundary proximity;
lambda_min(G) is closed-form for p = 2 and cyclic Jacobi on preallocated scratch for
p up to 8. Expressions keep the seed's evaluation order.

R and S decay geometrically while nothing drives them (R in HOLD and FALLBACK, where theta
does not move; S while the actuator is unsaturated) and settle in the subnormal range: the
rounding of beta * m for a small significand m gives m back. x86 then takes a microcode
assist (~150 cycles) for each arithmetic operation on a subnormal, and a loop parked in
FALLBACK paid ~60 ns per step, forever, for R alone (the externally driven step: 110 ns
instead of 50). :func:`decay` and :func:`sqrt_exact` compute those cases from the
significand in integer and normal-range arithmetic, giving the IEEE result bit for bit
(flush-to-zero would change the recorded R and S).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic, overload

from ..record_layout import R_TERM_BOUNDARY, R_TERM_ERROR, R_TERM_EXCITATION, R_TERM_RATE, R_TERM_SATURATION
from ._jit import helper_jit, inline_jit

JACOBI_SWEEPS = 12

SMALLEST_NORMAL = 2.2250738585072014e-308  # 2^-1022: below it (and above 0) a float64 is subnormal
_TWO_M537 = 2.0**-537  # sqrt(2^-1074), the scale of a subnormal's significand
_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's split of a float64 into two 26-bit halves


@intrinsic
def _bits_of(typingctx, x):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))

    return types.int64(types.float64), codegen


@intrinsic
def _float_of_bits(typingctx, n):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return types.float64(types.int64), codegen


if numba.config.DISABLE_JIT:

    def _bits_of(x):
        return int(np.float64(x).view(np.int64))

    def _float_of_bits(n):
        return float(np.int64(n).view(np.float64))


@helper_jit
def _product_error(a, b, product):
    """a * b - product exactly, for product = fl(a * b) in the normal range (Dekker's TwoProduct)."""
    c = _SPLIT * a
    a_hi = c - (c - a)
    a_lo = a - a_hi
    c = _SPLIT * b
    b_hi = c - (c - b)
    b_lo = b - b_hi
    return ((a_hi * b_hi - product) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


@helper_jit
def _scaled_subnormal(factor, x):
    """fl(factor * x) for a positive subnormal x and 0 <= factor < 1, without subnormal arithmetic.

    x = m * 2^-1074 with m its bit pattern, and so is every float below 2^-1022 (2^-1022 itself,
    reached by rounding up, is 2^52 too): the IEEE product is round-half-even(factor * m) * 2^-1074.
    y = fl(factor * m) < 2^52 decides that rounding unless it is a tie (monotone rounding, and every
    half-integer below 2^52 is a float64); a tie goes by the sign of the exact error of y."""
    m = float(_bits_of(x))
    y = factor * m
    whole = math.floor(y)
    fraction = y - whole
    if fraction > 0.5:
        whole += 1.0
    elif fraction == 0.5:
        error = _product_error(factor, m, y)
        if error > 0.0 or (error == 0.0 and whole % 2.0 == 1.0):
            whole += 1.0
    return _float_of_bits(np.int64(whole))


@helper_jit
def decay(beta, x, drive):
    """beta * x + (1 - beta) * drive, bit for bit; a subnormal x with drive 0 takes no slow path."""
    if drive == 0.0 and 0.0 < x < SMALLEST_NORMAL and 0.0 <= beta < 1.0:
        # (1 - beta) * 0 is +0 and adding +0 to fl(beta * x) >= 0 changes nothing
        return _scaled_subnormal(beta, x)
    return beta * x + (1.0 - beta) * drive


@helper_jit
def sqrt_exact(x):
    """math.sqrt(x) bit for bit; a positive subnormal x is taken as sqrt(m) * 2^-537 (m its bit pattern:
    x = m * 2^-1074, and scaling by a power of two commutes with the rounding of a normal result)."""
    if 0.0 < x < SMALLEST_NORMAL:
        return math.sqrt(float(_bits_of(x))) * _TWO_M537
    return math.sqrt(x)


@helper_jit
def lambda_min_2x2(g00, g01, g11):
    """Smallest eigenvalue of [[g00, g01], [g01, g11]], clipped at 0 like the seed."""
    d = g00 - g11
    discriminant = math.sqrt(max(0.0, d * d + 4.0 * g01 * g01))
    return max(0.0, 0.5 * (g00 + g11 - discriminant))


@helper_jit
def lambda_min_jacobi(G, p, A):
    """Smallest eigenvalue of the symmetric p x p matrix G by cyclic Jacobi rotations.

    ``A`` is a preallocated p x p (or larger) scratch matrix; G is not modified.
    """
    for i in range(p):
        for j in range(p):
            A[i, j] = G[i, j]
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        for i in range(p):
            for j in range(i + 1, p):
                off += A[i, j] * A[i, j]
        if off < 1e-300:
            break
        for a in range(p):
            for b in range(a + 1, p):
                apq = A[a, b]
                if apq == 0.0:
                    continue
                tau = (A[b, b] - A[a, a]) / (2.0 * apq)
                if tau >= 0.0:
                    t = 1.0 / (tau + math.sqrt(1.0 + tau * tau))
                else:
                    t = -1.0 / (-tau + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(p):
                    akp = A[k, a]
                    akq = A[k, b]
                    A[k, a] = c * akp - s * akq
                    A[k, b] = s * akp + c * akq
                for k in range(p):
                    apk = A[a, k]
                    aqk = A[b, k]
                    A[a, k] = c * apk - s * aqk
                    A[b, k] = s * apk + c * aqk
    smallest = A[0, 0]
    for i in range(1, p):
        if A[i, i] < smallest:
            smallest = A[i, i]
    return max(0.0, smallest)


def lambda_min(G, p, scratch):
    """lambda_min(G) of the leading p x p block: closed form for p = 2, Jacobi otherwise."""
    if p == 2:
        return lambda_min_2x2(G[0, 0], G[0, 1], G[1, 1])
    return lambda_min_jacobi(G, p, scratch)


@overload(lambda_min, jit_options={"nogil": True, "error_model": "numpy", "_nrt": False}, prefer_literal=True)
def _lambda_min_for_p(G, p, scratch):
    # chosen when the caller compiles: numba compiles both arms of ``if p == 2`` even for a
    # literal p (its branch pruning knows only None), and Jacobi is a second of compile on
    # every first run at p = 2
    if not isinstance(p, types.IntegerLiteral):
        return lambda_min  # p known at run time only: the run-time choice
    if p.literal_value == 2:

        def closed_form(G, p, scratch):
            return lambda_min_2x2(G[0, 0], G[0, 1], G[1, 1])

        return closed_form

    def jacobi(G, p, scratch):
        return lambda_min_jacobi(G, p, scratch)

    return jacobi


@helper_jit
def update_signal_monitors(q, st, e, phi, use_signal, p):
    """Advance E and G by one sample and refresh lambda_min(G): the monitors that the
    measurements alone drive.

    ``use_signal`` is 0 for an invalid sample: E and G then hold their values (a NaN must
    not enter a memory).
    """
    be = q["beta_e"]
    bg = q["beta_g"]
    if use_signal:
        st["E"] = be * st["E"] + (1.0 - be) * e * e
    G = st["G"]
    if use_signal:
        for i in range(p):
            for j in range(i, p):
                v = bg * G[i, j] + (1.0 - bg) * phi[i] * phi[j]
                G[i, j] = v
                G[j, i] = v
    st["lambda_min"] = lambda_min(G, p, st["jacobi"])


@inline_jit  # with decay's check it outgrew LLVM's inlining threshold: called, the step took ~5 ns more
def update_state_monitors(q, st, theta_dot, u_cmd, u_act, p):
    """Advance R and S by one sample (they advance on invalid samples too); returns the
    saturation indicator of this sample (0.0 or 1.0)."""
    br = q["beta_r"]
    bs = q["beta_s"]
    rate_sq = 0.0
    for i in range(p):
        rate_sq = rate_sq + theta_dot[i] * theta_dot[i]
    st["R"] = decay(br, st["R"], rate_sq)
    saturated = 1.0 if abs(u_cmd - u_act) > q["saturation_tolerance"] else 0.0
    st["S"] = decay(bs, st["S"], saturated)
    return saturated


@helper_jit
def boundary_ratio(q, theta, p):
    """B = sqrt(mean(((theta_i - c_i) / h_i)^2))."""
    center = q["center"]
    half = q["half_span"]
    total = 0.0
    for i in range(p):
        z = (theta[i] - center[i]) / half[i]
        total = total + z * z
    return math.sqrt(total / p)


@helper_jit
def signal_terms(q, E, lam, terms):
    """The score's error and excitation terms (terms[0] and terms[4])."""
    error_metric = math.sqrt(E) / q["error_scale"]
    floor = q["excitation_floor"]
    deficit = max(0.0, (floor - lam) / floor)
    terms[0] = q["w_error"] * error_metric
    terms[4] = q["w_excitation"] * deficit


@helper_jit
def state_score(q, R, B, S, terms):
    """J from terms[0] and terms[4] already formed (:func:`signal_terms`) and the boundary,
    rate and saturation terms formed here; see :func:`score`."""
    rate_metric = sqrt_exact(R) / q["rate_scale"]
    terms[1] = q["w_boundary"] * B
    terms[2] = q["w_rate"] * rate_metric
    terms[3] = q["w_saturation"] * S
    J = terms[0] + terms[1] + terms[2] + terms[3] + terms[4]
    override = 0
    if B > q["near_bound_ratio"]:
        raised = max(J, q["near_bound_score"])
        if raised != J:
            override = 1
        J = raised
    return J, override


@helper_jit
def score(q, E, R, B, S, lam, terms):
    """Composite score J with the near-bound override; fills the 5 weighted terms.

    terms = (error, boundary, rate, saturation, excitation), summed in the seed's order.
    Returns (J, override) where override is 1 when B > near_bound_ratio raised J.
    """
    signal_terms(q, E, lam, terms)
    return state_score(q, R, B, S, terms)


@helper_jit
def crossing_bits(q, terms, B):
    """Reason bits of the score terms that crossed their own scale at a decision.

    Error and rate cross when their normalized metric exceeds 1 (the residual or rate
    equals its normalizer); boundary when B > near_bound_ratio; saturation and
    excitation when their indicator exceeds one half.
    """
    bits = 0
    if q["w_error"] > 0 and terms[0] > q["w_error"]:
        bits |= R_TERM_ERROR
    if B > q["near_bound_ratio"]:
        bits |= R_TERM_BOUNDARY
    if q["w_rate"] > 0 and terms[2] > q["w_rate"]:
        bits |= R_TERM_RATE
    if q["w_saturation"] > 0 and terms[3] > 0.5 * q["w_saturation"]:
        bits |= R_TERM_SATURATION
    if q["w_excitation"] > 0 and terms[4] > 0.5 * q["w_excitation"]:
        bits |= R_TERM_EXCITATION
    return bits
