"""Coulomb friction of the locked passive rods at the disk holes they slide through (docs/model.md section 3.5).

Only with ``rod_axial`` locking (the rods are axial springs, ``E A_b``) and ``mu_rod > 0``
(``Robot.rod_friction_coefficient``) and at least one locked portion; otherwise nothing here is built and
the model is section 6.3's exactly.

Unknowns: the axial force ``f_j,k`` [N] (tension positive) of every rod ``k`` in every subsegment ``j``
(``n_b n``, rod by rod, ``j = 1..n``): with friction a locked rod's force changes from piece to piece. Entry
``(k, d)``, ``d = j - 1``, belongs to the hole of rod ``k`` on disk ``d`` (the proximal disk of piece ``j``);
the hole is *inner* when subsegments ``d`` and ``d + 1`` lie in one portion (the rod slides there; an engaged
lock clamps it at a portion's ends). With ``c_j = sum_i mask_i,j mask_i,j-1`` (inner hole at disk ``j-1``),
``in_j = sum_i mask_i,j`` and ``s_j = in_j - c_j`` (subsegment ``j`` starts a portion), one row per entry:

    (1 - in_j) f_j / F_s                                 (no portion: the rod piece is free, no force)
    + s_j (sigma_j-1 - ell*_i) S                          (the whole portion's material is the locked length)
    + c_j [ stuck (sigma_j-1 - sigma*_j-1) S              (stuck: the material distal of the hole is kept)
            + (1 - stuck) ((f_j - f_j-1) + d mu_rod N_j-1) / F_s ]   (sliding in direction d: Coulomb)

``m_j = l_j / (1 + f_j / (E A_b))`` is the material (unstretched) length of piece ``j`` of rod length
``l_j`` (section 6.1), ``sigma_d`` the material of the portion's pieces distal of disk ``d``
(``sigma_d = m_d+1 + c_d+2 sigma_d+1``), ``N_d`` the (smoothed) magnitude of the in-plane force the rod's two
pieces put on disk ``d`` (the normal force of the hole), ``F_s`` the 90-degree tension and
``S = E A_b / (L F_s)``. ``d = +1``: the rod slides toward the base through the hole (``sigma`` decreases,
the force drops distally by ``mu_rod N``), ``-1`` the other way. Modes and ``sigma*`` are parameters,
appended to the tendon holes' blocks of :mod:`tdcr_nlp.model.stick_slip` (the entries are hole
"unknowns" of the same active set, :mod:`tdcr_nlp.analysis.stick_slip`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from tdcr_nlp.model.kinematics import unit
from tdcr_nlp.model.loads import Geometry, in_plane, material_length
from tdcr_nlp.robot import Robot


def uses_rod_friction(robot: Robot, locking: str, n_portions: int) -> bool:
    """Whether a build has rod-friction unknowns (``rod_axial``, ``mu_rod > 0``, rods, a locked portion)."""
    return robot.rod_friction_coefficient > 0.0 and locking == "rod_axial" and n_portions > 0 and robot.n_rods > 0


def rod_hole_count(robot: Robot) -> int:
    """Rod-friction entries: one per rod and subsegment, ``n_b n``."""
    return robot.n_rods * robot.n_disks


def rod_force_scale(robot: Robot) -> float:
    """``F_s`` [N], the force scale of the rows: the 90-degree tension (docs/model.md section 1)."""
    return robot.ninety_degree_tension()


@dataclass(frozen=True)
class RodFriction:
    """The rod-friction unknowns ``f`` (n_b n,) [N], rod by rod, and ``pieces[j]`` (n_b,) for j = 1..n (index 0
    unused): the rod forces of subsegment ``j`` that the loads of :mod:`tdcr_nlp.model.loads` take."""

    unknowns: ca.SX
    pieces: list


def rod_friction_symbols(robot: Robot) -> RodFriction:
    """Fresh symbols for the rod piece forces."""
    n = robot.n_disks
    unknowns = ca.SX.sym("rod_piece_force", rod_hole_count(robot))
    pieces = [ca.SX(0, 1)] + [ca.vertcat(*[unknowns[k * n + j - 1] for k in range(robot.n_rods)])
                              for j in range(1, n + 1)]
    return RodFriction(unknowns, pieces)


@dataclass(frozen=True)
class RodHoleRows:
    """The (n_b n,) rows and, per entry, the values the active set reads: ``change`` ``(f_j - f_j-1) / F_s``,
    ``capacity`` ``mu_rod N_j-1 / F_s`` (the cone is ``|change| <= capacity``) and ``sigma`` [m]; for entries
    that are not inner holes ``change = 0``, ``capacity = 1`` and ``sigma = sigma*`` (never switched)."""

    rows: ca.SX
    change: ca.SX
    capacity: ca.SX
    sigma: ca.SX


def rod_hole_rows(robot: Robot, geometry: Geometry, friction: RodFriction, *, rod_length: ca.SX, masks: ca.SX,
                  rest_lengths: ca.SX, youngs, stuck: ca.SX, direction: ca.SX, material_ref: ca.SX,
                  smoothing: float) -> RodHoleRows:
    """The rows of the module docstring. ``rod_length`` (n_b, n) [m] per subsegment, ``masks`` (n, d),
    ``rest_lengths`` (n_b, d) ``ell*`` [m], ``youngs`` E [Pa] (a parameter), ``stuck``/``direction``/
    ``material_ref`` (n_b n,) the modes and ``sigma*`` [m], ``smoothing`` [rad] (times ``F_s``: the smoothing
    of the normal force's magnitude, ``sqrt(|v|^2 + delta^2) - delta``)."""
    rods = robot.rods
    assert rods is not None  # rod friction needs rods
    n, d_count = robot.n_disks, masks.shape[1]
    scale = rod_force_scale(robot)
    material_scale = robot.youngs_modulus * rods.area / (robot.length * scale)
    mu = robot.rod_friction_coefficient
    delta = smoothing * scale
    inside = [ca.SX(0.0)] + [ca.sum2(masks[j - 1, :]) for j in range(1, n + 1)]
    inner = [ca.SX(0.0), ca.SX(0.0)] + [ca.dot(masks[j - 1, :].T, masks[j - 2, :].T) for j in range(2, n + 1)]
    starts = [ca.SX.zeros(1, d_count)] + [masks[0, :]] + [masks[j - 1, :] * (1 - masks[j - 2, :])
                                                           for j in range(2, n + 1)]
    rows, change, capacity, sigma_out = [], [], [], []
    for k, angle in enumerate(rods.angles):
        force = [ca.SX(0.0)] + [friction.pieces[j][k] for j in range(1, n + 1)]
        material = [ca.SX(0.0)] + [material_length(rod_length[k, j - 1], force[j], youngs * rods.area)
                                   for j in range(1, n + 1)]
        sigma = [ca.SX(0.0)] * (n + 1)  # sigma[d]: the portion's material distal of disk d
        sigma[n - 1] = material[n]
        for d in range(n - 2, -1, -1):
            sigma[d] = material[d + 1] + inner[d + 2] * sigma[d + 1]
        for j in range(1, n + 1):
            e = k * n + j - 1
            hole = j - 1
            if hole >= 1:
                on_disk = (force[hole] * unit(geometry.hole(hole - 1, angle, rods.radius)
                                              - geometry.hole(hole, angle, rods.radius))
                           + force[j] * unit(geometry.hole(hole + 1, angle, rods.radius)
                                             - geometry.hole(hole, angle, rods.radius)))
                planar = in_plane(on_disk, geometry.axis(hole))
                normal = ca.sqrt(ca.dot(planar, planar) + delta**2) - delta
                rel = (force[j] - force[hole]) / scale
            else:
                normal, rel = ca.SX(0.0), ca.SX(0.0)
            cap = mu * normal / scale
            rest = ca.dot(starts[j].T, rest_lengths[k, :].T) if d_count else ca.SX(0.0)
            row = ((1 - inside[j]) * force[j] / scale + (inside[j] - inner[j]) * (sigma[hole] - rest) * material_scale
                   + inner[j] * (stuck[e] * (sigma[hole] - material_ref[e]) * material_scale
                                 + (1 - stuck[e]) * (rel + direction[e] * cap)))
            rows.append(row)
            change.append(inner[j] * rel)
            capacity.append(inner[j] * cap + (1 - inner[j]))
            sigma_out.append(inner[j] * sigma[hole] + (1 - inner[j]) * material_ref[e])
    return RodHoleRows(ca.vertcat(*rows), ca.vertcat(*change), ca.vertcat(*capacity), ca.vertcat(*sigma_out))


def portion_extreme_forces(robot: Robot, friction: RodFriction, masks: ca.SX) -> ca.SX:
    """(n_b, d) [N]: per portion and rod, the smallest (most compressive) piece force: what ``rod_forces``
    reports with rod friction (its compression is the one the buckling ratio needs)."""
    n, d_count = robot.n_disks, masks.shape[1]
    out = ca.SX.zeros(robot.n_rods, d_count)
    big = 1e30
    for i in range(d_count):
        for k in range(robot.n_rods):
            least: ca.SX = ca.SX(big)
            for j in range(1, n + 1):
                least = ca.fmin(least, masks[j - 1, i] * friction.pieces[j][k] + (1 - masks[j - 1, i]) * big)
            out[k, i] = least
    return out
