"""The virtual-work balance of one PCC arc (``balance: virtual_work``; docs/model.md section 4b).

MODEL.md's balance (``proximal``) equates the elastic moment of arc ``a`` with the moment of the loads beyond
it about the arc's proximal end: first order in the arc length. This variant applies the principle of virtual
work to the same piecewise-constant-curvature (Ritz) discretisation: with ``q_a = (kx, ky, eps)`` the arc's
unknowns and every load beyond the arc held fixed,

    dW_el/dq_a - sum_P [F_P . dx_P/dq_a + M_P . dtheta_P/dq_a] = 0,

``W_el = l_a [E I_c |k|^2 / 2 + sum_b E I_b |k|^2 g(r_b k_b) + G J eps^2 / 2]`` the arc's elastic energy
(``k_b = kx cos psi_b + ky sin psi_b``, ``g(x) = int_0^1 t / (1 - x t) dt``): the work of MODEL.md's moment law
``M_el = E (I_c + sum_b I_b / (1 - r_b k_b)) k`` along the radial path ``t q``, ``t`` from 0 to 1. That law is
not exactly a gradient (its curl is of third order in ``r_b |k|`` for three rods 120 degrees apart), so
``dW_el/dq`` equals it up to that non-conservative part and is hyperelastic. Varying only ``q_a`` moves every disk beyond the arc rigidly
with the arc's distal frame, so the load term is

    F . dp_a/dq_a + (M - p_a x F) . vee(dR_a/dq_a R_a^T)

with ``(F, M)`` the loads beyond the arc in frame ``a-1`` about ``O_{a-1}`` (what the proximal balance uses)
and ``(R_a, p_a)`` the arc's own transform. The row is written conjugate to ``u = (-ky, kx, eps)`` (like the
proximal row) and divided by ``l_a``, so it is a moment [N m] that equals the proximal row to first order.
Where the loads are conservative the stiffness ``dr/du`` is a Hessian: symmetric.
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca

from tdcr_nlp.model.kinematics import arc_transform
from tdcr_nlp.robot import Robot


def _vee(skew_matrix: ca.SX) -> ca.SX:
    return ca.vertcat(skew_matrix[2, 1], skew_matrix[0, 2], skew_matrix[1, 0])


_SERIES_SWITCH = 0.05  # |x| below which radial_weight uses its series (truncation < 1e-15)


def radial_weight(x: ca.SX) -> ca.SX:
    """``g(x) = int_0^1 t / (1 - x t) dt = (-ln(1 - x) - x) / x^2`` (``g(0) = 1/2``) for ``x < 1``, smooth
    through ``x = 0``: the series ``sum_m x^m / (m + 2)`` below ``|x| = 0.05`` and a safe argument in the exact
    branch."""
    small = ca.fabs(x) < _SERIES_SWITCH
    x_safe = ca.if_else(small, 0.5, x)
    # 1 - x > 0 on every physical state (a rod's curvature |k| / (1 - r_b k_b)); the floor keeps a solver's
    # trial step past it finite (the proximal law's 1 / (1 - x) is finite there too)
    exact = (-ca.log(ca.fmax(1 - x_safe, 1e-9)) - x_safe) / (x_safe * x_safe)
    series = sum(x**m / (m + 2) for m in range(11))
    return ca.if_else(small, series, exact)


@lru_cache(maxsize=64)
def _arc_virtual_work(robot: Robot, arc_length: float) -> ca.Function:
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
    energy_density = youngs * robot.backbone_second_moment * bend_squared / 2
    i_b = robot.rods.second_moment if robot.n_rods else 0.0
    for angle in (robot.rods.angles if robot.n_rods else ()):
        k_b = kx * math.cos(angle) + ky * math.sin(angle)
        energy_density = energy_density + youngs * i_b * bend_squared * radial_weight(robot.rods.radius * k_b)
    j_total = 2.0 * robot.backbone_second_moment + robot.n_rods * 2.0 * i_b
    energy_density = energy_density + shear * j_total * eps * eps / 2
    rotation, position = arc_transform(q, arc_length)
    moment_distal = moment - ca.cross(position, force)
    # the loads' virtual work, loads held fixed: F . dp/dq_i + M_distal . vee(dR/dq_i R^T)
    load_work = ca.SX.zeros(3)
    for i in range(3):
        d_rotation = ca.jacobian(ca.vec(rotation), q[i]).reshape((3, 3))
        spin = _vee(ca.mtimes(d_rotation, rotation.T))
        load_work[i] = ca.dot(force, ca.jacobian(position, q[i])) + ca.dot(moment_distal, spin)
    elastic = ca.gradient(energy_density, q)
    row_q = elastic - load_work / arc_length  # d/dq (kx, ky, eps)
    row_u = ca.vertcat(-row_q[1], row_q[0], row_q[2])  # d/du, u = (-ky, kx, eps)
    return ca.Function("arc_virtual_work", [q, force, moment, youngs, shear], [row_u],
                       ["q", "F", "M", "E", "G"], ["r"])


def virtual_work_row(robot: Robot, arc_length: float, rotation_prev, origin_prev, q_arc, rel_rotation,
                     force, moment, youngs, shear, moment_terms) -> ca.SX:
    """The (3,) virtual-work row of one arc [N m]; arguments as :meth:`tdcr_nlp.model.loads.ArcBalance.row`
    (``force``, ``moment``: the loads beyond the arc, base frame about the base origin). The locked portions'
    internal moments ``moment_terms`` act as in the proximal balance."""
    force_local = ca.mtimes(rotation_prev.T, force)
    moment_local = ca.mtimes(rotation_prev.T, moment - ca.cross(origin_prev, force))
    row = _arc_virtual_work(robot, float(arc_length)).call([q_arc, force_local, moment_local, youngs, shear])[0]
    for mask, m_vec in moment_terms:
        row = row + mask * ca.mtimes(rel_rotation, m_vec)
    return row
