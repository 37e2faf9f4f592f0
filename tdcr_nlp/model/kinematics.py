"""Smooth piecewise-constant-curvature kinematics in CasADi SX (docs/model.md section 2).

State of subsegment ``j``: ``q_j = (kx, ky, eps)`` [1/m]; angular rate ``u = (-ky, kx, eps)`` in the
proximal frame. Transform of the distal disk in the frame of the proximal disk at arc length ``s``
(seed eq. 4 written without ``atan2``, exact at the straight configuration):

    W      = s [(-ky, kx, 0)]x,             theta^2 = s^2 (kx^2 + ky^2)
    R(s)   = (I + f1 W + f2 W^2) Rz(eps s)   = Rz(phi) Ry(k s) Rz(eps s - phi)
    p(s)   = (kx s^2 f2, ky s^2 f2, s f1)
    f1     = sin(theta) / theta,  f2 = (1 - cos(theta)) / theta^2

``f1`` and ``f2`` are analytic in ``theta^2``: a Taylor branch below ``theta^2 = 1e-2`` and a
"safe argument" in the exact branch keep every value and derivative finite (CasADi differentiates both
branches of ``if_else``, so a NaN in the unused one would reach the Jacobian).
Frame convention: ``T_base_disk[j] = T_base_disk[j-1] @ [[R_j, p_j], [0, 1]]``, ``T_base_disk[0] = I``.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

TAYLOR_SWITCH = 1e-2  # theta^2 below which the series is used (truncation < 1e-15)


def sinc_terms(theta_squared: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Return ``(sin t / t, (1 - cos t) / t^2)`` as smooth functions of ``t^2`` (no NaN at 0)."""
    x = theta_squared
    small = x < TAYLOR_SWITCH
    x_safe = ca.if_else(small, 1.0, x)
    t = ca.sqrt(x_safe)
    f1_exact = ca.sin(t) / t
    half = ca.sin(t / 2) / (t / 2)
    f2_exact = 0.5 * half * half  # (1 - cos t) / t^2 without cancellation
    f1_series = 1 - x / 6 + x**2 / 120 - x**3 / 5040 + x**4 / 362880
    f2_series = 0.5 - x / 24 + x**2 / 720 - x**3 / 40320 + x**4 / 3628800
    return ca.if_else(small, f1_series, f1_exact), ca.if_else(small, f2_series, f2_exact)


def skew(v: ca.SX) -> ca.SX:
    """The 3x3 cross-product matrix ``[v]x``."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def rot_z(angle: ca.SX) -> ca.SX:
    """Rotation about the z axis by ``angle`` [rad]."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


@lru_cache(maxsize=512)
def _arc_function(s: float) -> ca.Function:
    """:func:`arc_transform` at arc length ``s`` as a Function (calling it on SX inlines the same operations,
    much faster than building them again in Python)."""
    q = ca.SX.sym("q", 3)
    rotation, position = _arc_expressions(q, s)
    return ca.Function("arc_transform", [q], [rotation, position], ["q"], ["R", "p"])


def arc_transform(q: ca.SX, s: float) -> tuple[ca.SX, ca.SX]:
    """Rotation and position of the point at arc length ``s`` [m] of a PCC arc with state ``q``.

    Parameters
    ----------
    q : SX, shape (3,)
        ``(kx, ky, eps)`` [1/m].
    s : float
        Arc length from the proximal disk [m].

    Returns
    -------
    R : SX, shape (3, 3)
        Orientation in the proximal frame.
    p : SX, shape (3,)
        Position [m] in the proximal frame.
    """
    rotation, position = _arc_function(float(s)).call([q])
    return rotation, position


def _arc_expressions(q: ca.SX, s: float) -> tuple[ca.SX, ca.SX]:
    kx, ky, eps = q[0], q[1], q[2]
    theta_squared = s * s * (kx * kx + ky * ky)
    f1, f2 = sinc_terms(theta_squared)
    w = skew(ca.vertcat(-ky, kx, 0) * s)
    r_bend = ca.SX.eye(3) + f1 * w + f2 * ca.mtimes(w, w)
    rotation = ca.mtimes(r_bend, rot_z(eps * s))
    position = ca.vertcat(kx * s * s * f2, ky * s * s * f2, s * f1)
    return rotation, position


def unit(v: ca.SX) -> ca.SX:
    """``v / |v|`` (for vectors that never vanish: chords between holes)."""
    return v / ca.norm_2(v)


def smooth_angle(a: ca.SX | ca.DM, b: ca.SX, smoothing: float) -> ca.SX:
    """Angle [rad] between unit vectors ``a`` and ``b``, smoothed near 0.

    ``atan2(sqrt(|a x b|^2 + d^2) - d, a . b)``: exact to within ``d`` [rad], twice differentiable at
    ``a = b`` where the plain angle has a kink (capstan friction at a straight hole).
    """
    c = ca.cross(a, b)
    sin_smooth = ca.sqrt(ca.dot(c, c) + smoothing**2) - smoothing
    return ca.atan2(sin_smooth, ca.dot(a, b))
