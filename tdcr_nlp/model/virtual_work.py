"""The virtual-work balance of one PCC arc (``balance: virtual_work``; docs/model.md section 4.1).

docs/model.md's balance (``proximal``) equates the elastic moment of arc ``a`` with the moment of the loads beyond
it about the arc's proximal end: first order in the arc length. This variant applies the principle of virtual
work to the same piecewise-constant-curvature (Ritz) discretisation: with ``q_a = (kx, ky, eps)`` the arc's
unknowns and every load beyond the arc held fixed,

    dW_el/dq_a - sum_P [F_P . dx_P/dq_a + M_P . dtheta_P/dq_a] = 0,

``W_el = l_a [E I_c |k|^2 / 2 + sum_b E I_b |k|^2 g(r_b k_b) + G J eps^2 / 2]`` the arc's elastic energy
(``k_b = kx cos psi_b + ky sin psi_b``, ``g(x) = int_0^1 t / (1 - x t) dt``): the work of docs/model.md's moment law
``M_el = E (I_c + sum_b I_b / (1 - r_b k_b)) k`` along the radial path ``t q``, ``t`` from 0 to 1. That law is
not exactly a gradient (its curl is of third order in ``r_b |k|`` for three rods 120 degrees apart), so
``dW_el/dq`` equals it up to that non-conservative part and is hyperelastic. Varying only ``q_a`` moves every disk
beyond the arc rigidly
with the arc's distal frame, so the load term (:func:`arc_load_work`, in closed form) is

    F . dp_a/dq_a + (M - p_a x F) . vee(dR_a/dq_a R_a^T)

with ``(F, M)`` the loads beyond the arc in frame ``a-1`` about ``O_{a-1}`` (what the proximal balance uses)
and ``(R_a, p_a)`` the arc's own transform. The row is written conjugate to ``u = (-ky, kx, eps)`` (like the
proximal row) and divided by ``l_a``, so it is a moment [N m] that equals the proximal row to first order.
Where the loads are conservative the stiffness ``dr/du`` is a Hessian: symmetric.

With ``internal_moment`` locking the internal moment ``m = (mx, my)`` of a locked portion is the multiplier of its
locked-length rows ``c = N^T (ell - ell*) / L`` (``N`` (n_b, 2) the rods' ``(cos psi_b, sin psi_b)``), rescaled:
``lambda = -(L / r_b) S^-1 P^T m`` with ``S = N^T N`` and ``P (a, b) = (-b, a)``, i.e. the locked rods carry the
first-harmonic axial forces ``f = N lambda / L = K m``, ``K = -(1 / r_b) N S^-1 P^T`` [1/m]. Arc ``a``'s row gets
``(1 / l_a) (dc/dq_a)^T lambda = (1 / l_a) (d ell_a/dq_a)^T f`` (conjugate to ``u``): the rows are the stationarity
of ``W_el - W_loads + lambda . c``, a constrained energy minimum, and at the straight state the term is exactly
``m`` (the proximal row's ``R_a M_int``, to first order). ``internal_moment_paper`` keeps ``R_a M_int``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from tdcr_nlp.model.kinematics import TAYLOR_SWITCH, sinc_terms, skew
from tdcr_nlp.model.loads import arc_chord_lengths, exact_rod_lengths
from tdcr_nlp.robot import Robot

if TYPE_CHECKING:
    from tdcr_nlp.model.options import ModelOptions


_SERIES_SWITCH = 0.05  # |x| below which radial_weight uses its series (truncation < 1e-15)


def _horner(x: ca.SX, coefficients: list) -> ca.SX:
    value = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        value = value * x + c
    return value


def radial_weight(x: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``g(x) = int_0^1 t / (1 - x t) dt = (-ln(1 - x) - x) / x^2`` (``g(0) = 1/2``) and ``g'(x) =
    (1 / (1 - x) - 2 g) / x`` for ``x < 1``, smooth through ``x = 0``: ``g'`` by its series ``sum_m (m + 1) x^m /
    (m + 3)`` below ``|x| = 0.05`` (a safe argument in the exact branch), and ``g = (1 / (1 - x) - x g') / 2`` from it
    in both branches (no cancellation: ``x g'`` is ``x / 3`` against 1), one branch fewer than two series."""
    small = ca.fabs(x) < _SERIES_SWITCH
    x_safe = ca.if_else(small, 0.5, x)
    # 1 - x > 0 on every physical state (a rod's curvature |k| / (1 - r_b k_b)); the floor keeps a solver's
    # trial step past it finite (the proximal law's 1 / (1 - x) is finite there too)
    rest = ca.fmax(1 - x_safe, 1e-9)
    g_exact = (-ca.log(rest) - x_safe) / (x_safe * x_safe)
    dg_exact = (1 / rest - 2 * g_exact) / x_safe
    dg_series = _horner(x, [(m + 1.0) / (m + 3) for m in range(10)])
    dg = ca.if_else(small, dg_series, dg_exact)
    return (1 / ca.fmax(1 - x, 1e-9) - x * dg) / 2, dg


def arc_spin(q: ca.SX, rotation: ca.SX, arc_length: float) -> ca.SX:
    """``vee(dR/dq_i R^T)`` (3, 3), column ``i``: the spin of the arc's distal frame per unknown, in the
    proximal frame. ``R = exp([theta]) Rz(eps s)`` with ``theta = s (-ky, kx, 0)``: the bending columns are
    the left Jacobian of SO(3), ``J(theta) = I + f2 [theta] + f3 [theta]^2`` (``f2 = (1 - cos t)/t^2``,
    ``f3 = (t - sin t)/t^3``), times ``dtheta/dq``; the twist column is ``s R e3``."""
    s = arc_length
    theta = s * ca.vertcat(-q[1], q[0], 0)
    x = ca.dot(theta, theta)
    _, f2, f3, _, _ = arc_series_terms(x)
    w = skew(theta)
    left = ca.SX.eye(3) + f2 * w + f3 * ca.mtimes(w, w)
    return ca.horzcat(s * left[:, 1], -s * left[:, 0], s * rotation[:, 2])


def arc_series_terms(x: ca.SX) -> tuple[ca.SX, ...]:
    """``(f1, f2, f3, f1', f2')`` of ``x = theta^2``: ``f1 = sin t / t``, ``f2 = (1 - cos t) / t^2``,
    ``f3 = (t - sin t) / t^3`` (``t^2 = x``) and the ``x``-derivatives ``f1' = (f3 - f2) / 2`` and
    ``f2' = (f1 - 2 f2) / (2 x)``; series below :data:`~tdcr_nlp.model.kinematics.TAYLOR_SWITCH` (truncation
    < 1e-15), a safe argument in the exact branch (as :func:`~tdcr_nlp.model.kinematics.sinc_terms`, whose
    ``f1``, ``f2`` these are)."""
    f1, f2 = sinc_terms(x)
    small = x < TAYLOR_SWITCH
    x_safe = ca.if_else(small, 1.0, x)
    t = ca.sqrt(x_safe)
    f3_exact = (t - ca.sin(t)) / (t * x_safe)
    f3_series = 1 / 6 - x / 120 + x**2 / 5040 - x**3 / 362880 + x**4 / 39916800
    f3 = ca.if_else(small, f3_series, f3_exact)
    d2_exact = (f1 - 2 * f2) / (2 * x_safe)
    d2_series = -1 / 24 + x / 360 - x**2 / 13440 + x**3 / 907200 - x**4 / 95800320
    return f1, f2, f3, (f3 - f2) / 2, ca.if_else(small, d2_series, d2_exact)


def arc_load_work(q: ca.SX, force: ca.SX, moment: ca.SX, arc_length: float) -> ca.SX:
    """``dp/dq^T F + spin^T (M - p x F)`` (3,) [N m^2 per unit of q]: the virtual work of a wrench ``(F, M)`` (arc's
    proximal frame, moment about its proximal end) carried by the arc's distal frame, per unknown ``q = (kx, ky,
    eps)``, in closed form. With ``theta = s (-ky, kx, 0)``, ``x = |theta|^2`` and :func:`arc_series_terms`:
    ``p = (kx s^2 f2, ky s^2 f2, s f1)``; the spin columns (:func:`arc_spin`) are ``s J e2``, ``-s J e1`` and ``s R e3``
    with the left Jacobian ``J = I + f2 [theta] + f3 [theta]^2``, ``J e2 = (-f3 s^2 kx ky, 1 - f3 s^2 ky^2, -f2 s ky)``,
    ``J e1 = (1 - f3 s^2 kx^2, -f3 s^2 kx ky, -f2 s kx)``, ``R e3 = (f1 s kx, f1 s ky, 1 - f2 x)``; ``dp/d eps = 0``.
    Equal to the derivatives of :func:`~tdcr_nlp.model.kinematics.arc_transform` to rounding (tested), with half
    its instructions and half those of its Jacobian (docs/benchmarks.md "Second-order PCC: the cost per step")."""
    s = arc_length
    a, b = q[0], q[1]
    x = s * s * (a * a + b * b)
    f1, f2, f3, d1, d2 = arc_series_terms(x)
    position = ca.vertcat(a * s * s * f2, b * s * s * f2, s * f1)
    m = moment - ca.cross(position, force)
    g = s * s * f3
    along_kx = s * (-g * a * b * m[0] + (1 - g * b * b) * m[1] - f2 * s * b * m[2])
    along_ky = -s * ((1 - g * a * a) * m[0] - g * a * b * m[1] - f2 * s * a * m[2])
    along_eps = s * (f1 * s * (a * m[0] + b * m[1]) + (1 - f2 * x) * m[2])
    common = 2 * s * s * (s * s * d2 * (a * force[0] + b * force[1]) + s * d1 * force[2])
    return ca.vertcat(along_kx + s * s * f2 * force[0] + a * common,
                      along_ky + s * s * f2 * force[1] + b * common, along_eps)


@lru_cache(maxsize=64)
def arc_virtual_work(robot: Robot, arc_length: float) -> ca.Function:
    """``arc_virtual_work(q, F, M, E, G) -> r`` (3,): the arc's virtual-work row conjugate to ``u`` [N m].

    ``q`` (3,) [1/m]; ``F`` (3,) [N] and ``M`` (3,) [N m]: the loads beyond the arc in the arc's proximal
    frame, moments about its proximal end; ``E``, ``G`` [Pa]."""
    q = ca.SX.sym("q", 3)
    force = ca.SX.sym("F", 3)
    moment = ca.SX.sym("M", 3)
    youngs = ca.SX.sym("E")
    shear = ca.SX.sym("G")
    kx, ky, eps = q[0], q[1], q[2]
    bend_squared = kx * kx + ky * ky
    # dW_el/dq / l: E I_c k + sum_b E I_b (2 g k + |k|^2 r_b n_b g'), n_b = (cos psi_b, sin psi_b), plus G J eps
    bending = robot.backbone_second_moment * ca.vertcat(kx, ky)
    rods = robot.rods if robot.n_rods else None
    i_b = rods.second_moment if rods is not None else 0.0
    angles, radius = (rods.angles, rods.radius) if rods is not None else ((), 0.0)
    for angle in angles:
        direction = ca.DM([math.cos(angle), math.sin(angle)])
        g, dg = radial_weight(radius * (kx * direction[0] + ky * direction[1]))
        bending = bending + i_b * (2 * g * ca.vertcat(kx, ky) + bend_squared * radius * dg * direction)
    j_total = 2.0 * robot.backbone_second_moment + robot.n_rods * 2.0 * i_b
    elastic = ca.vertcat(youngs * bending, shear * j_total * eps)
    # the loads' virtual work, loads held fixed: F . dp/dq_i + M_distal . vee(dR/dq_i R^T)
    load_work = arc_load_work(q, force, moment, arc_length)
    row_q = elastic - load_work / arc_length  # d/dq (kx, ky, eps)
    row_u = ca.vertcat(-row_q[1], row_q[0], row_q[2])  # d/du, u = (-ky, kx, eps)
    return ca.Function("arc_virtual_work", [q, force, moment, youngs, shear], [row_u],
                       ["q", "F", "M", "E", "G"], ["r"])


def rod_force_pattern(robot: Robot, planar: bool) -> np.ndarray:
    """``K`` (n_b, 2) [1/m]: the locked rods' axial forces ``f = K (mx, my)`` [N] (tension positive) that an
    internal moment ``(mx, my)`` [N m] stands for in ``balance: virtual_work`` (docs/model.md section 4.1):
    ``K = -(1 / r_b) N S^-1 P^T``, ``N`` the rods' ``(cos psi_b, sin psi_b)``, ``S = N^T N``, ``P (a, b) = (-b, a)``.
    Planar: only ``my`` and the cosine row exist, ``K[:, 1] = -N[:, 0] / (r_b S_11)``, ``K[:, 0] = 0``."""
    rods = robot.rods
    assert rods is not None and rods.radius > 0.0  # locked portions need rods (validated upstream)
    n = np.array([[math.cos(a), math.sin(a)] for a in rods.angles])
    s = n.T @ n
    if planar:
        pattern = np.zeros((len(rods.angles), 2))
        pattern[:, 1] = -n[:, 0] / (rods.radius * s[0, 0])
        return pattern
    p_transpose = np.array([[0.0, 1.0], [-1.0, 0.0]])
    return -(n @ np.linalg.solve(s, p_transpose)) / rods.radius


def multiplier_rod_forces(robot: Robot, options: ModelOptions, moments: np.ndarray) -> np.ndarray | None:
    """The locked rods' axial forces ``f_i = K M_int,i`` (d, n_b) [N] (tension positive) that the internal moments
    ``moments`` (d, m) [N m] (``m = 2``: ``(mx, my)``; planar ``m = 1``: ``my``) stand for where they are the
    multipliers of the locked-length rows (``balance: virtual_work`` with ``internal_moment``; docs/model.md
    section 4.1), else None (the rotated ``R_a M_int`` of the other formulations is no rod force)."""
    if options.balance != "virtual_work" or options.locking != "internal_moment" or not robot.n_rods:
        return None
    moments = np.asarray(moments, dtype=float)
    bending = moments[:, :2] if moments.shape[1] >= 2 else np.column_stack([np.zeros(len(moments)), moments[:, 0]])
    return bending @ rod_force_pattern(robot, options.planar).T


@lru_cache(maxsize=64)
def arc_length_work(robot: Robot, arc_length: float, rod_chords: int | None) -> ca.Function:
    """``arc_length_work(q, f) -> r`` (3,) [N m]: ``(1 / l) (d ell/dq)^T f`` written conjugate to ``u``, with
    ``ell(q)`` (n_b,) the arc's rod lengths (``rod_chords`` chords per arc, or exact with None; docs/model.md
    section 6.1) and ``f`` (n_b,) [N] the locked rods' axial forces: the virtual work of the rod forces per unit
    arc length."""
    q = ca.SX.sym("q", 3)
    force = ca.SX.sym("f", robot.n_rods)
    lengths = (exact_rod_lengths(robot, [q], arc_length) if rod_chords is None
               else arc_chord_lengths(robot, q, arc_length, rod_chords))
    row_q = ca.gradient(ca.dot(force, lengths), q) / arc_length
    row_u = ca.vertcat(-row_q[1], row_q[0], row_q[2])
    return ca.Function("arc_length_work", [q, force], [row_u], ["q", "f"], ["r"])


@dataclass(frozen=True)
class LengthMultiplier:
    """The energy-consistent locking term of ``balance: virtual_work`` with ``internal_moment`` (docs/model.md
    section 4.1): each locked portion's internal moment acts through the rod forces ``K m`` on the arc's rod
    lengths instead of as ``R_a M_int``."""

    work: ca.Function  # arc_length_work
    pattern: np.ndarray  # K (n_b, 2)

    def term(self, q_arc: ca.SX, moment_terms: list) -> ca.SX:
        """The (3,) term [N m] of one arc; ``moment_terms``: its ``(mask, M_int)`` pairs (``M_int`` (3,): the
        bending components first)."""
        pattern = ca.DM(self.pattern)
        force = 0
        for mask, m_vec in moment_terms:
            force = force + mask * ca.mtimes(pattern, m_vec[:2])
        return self.work.call([q_arc, force])[0]


def length_multiplier(robot: Robot, options: ModelOptions, arc_length: float,
                      rod_chords: int | None) -> LengthMultiplier | None:
    """The energy-consistent locking term where it applies (``balance: virtual_work``, ``locking:
    internal_moment``, a robot with rods), else None (the rotated ``R_a M_int``)."""
    if options.balance != "virtual_work" or options.locking != "internal_moment" or not robot.n_rods:
        return None
    return LengthMultiplier(arc_length_work(robot, float(arc_length), rod_chords),
                            rod_force_pattern(robot, options.planar))


def virtual_work_row(robot: Robot, arc_length: float, rotation_prev, origin_prev, *, q_arc, rel_rotation,
                     force, moment, youngs, shear, moment_terms,
                     multiplier: LengthMultiplier | None = None) -> ca.SX:
    """The (3,) virtual-work row of one arc [N m]; arguments as :meth:`tdcr_nlp.model.loads.ArcBalance.row`
    (``force``, ``moment``: the loads beyond the arc, base frame about the base origin). The locked portions'
    internal moments ``moment_terms`` act through ``multiplier`` (:func:`length_multiplier`) or, without one, as
    in the proximal balance (``R_a M_int``)."""
    force_local = ca.mtimes(rotation_prev.T, force)
    moment_local = ca.mtimes(rotation_prev.T, moment - ca.cross(origin_prev, force))
    row = arc_virtual_work(robot, float(arc_length)).call([q_arc, force_local, moment_local, youngs, shear])[0]
    if multiplier is not None:
        return row + multiplier.term(q_arc, moment_terms) if moment_terms else row
    for mask, m_vec in moment_terms:
        row = row + mask * ca.mtimes(rel_rotation, m_vec)
    return row
