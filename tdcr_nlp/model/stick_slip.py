"""Stick-slip friction at the tendon holes (docs/model.md section 3.4): the hole unknowns and their rows.

Tendon ``k`` passes the holes ``j = 0..e_k - 1`` (``j = 0`` on the base disk). The stick-slip model replaces
the capstan rule's fixed direction by one unknown per hole, the log tension ratio across it,

    ell_k,j = log(t_j+1 / t_j)        (t_0 = tau_k, the actuator tension; t_i the tension of piece i),

so ``t_i = tau_k exp(sum_{h < i} ell_k,h)`` and the friction cone is ``|ell_k,j| <= mu beta_k,j``, i.e. the
utilisation ``s_k,j = -ell_k,j / (mu beta_k,j)`` lies in ``[-1, 1]`` (``s = +1``: the seed's pull rule at
that hole, ``-1``: release). The tendon is elastic: piece ``i`` of straight length ``l_i(q) = |h_i -
h_i-1|`` holds the material (unstretched) length ``m_i = l_i / (1 + t_i / (E_t A_t))``, and the material
distal of hole ``j`` is ``sigma_k,j = sum_{i > j} m_i`` (the anchor at the end disk is fixed).

Each hole is in one of two modes, given as parameters (no rebuild when a mode changes):

* stuck (``stuck = 1``): ``sigma_k,j(q, ell) = sigma*_k,j`` (the material distal of the hole is what it was
  when the hole last moved), row ``(sigma - sigma*) E_t A_t / (L tau_ref)``;
* sliding (``stuck = 0``) in direction ``d = +1`` (pull, material moves toward the actuator, sigma
  decreases) or ``-1`` (release): ``ell_k,j + d mu beta_k,j(q) = 0``, the capstan rule at that hole.

Which mode each hole is in is decided outside the equations (the active-set iteration of
:mod:`tdcr_nlp.analysis.stick_slip`). The unknowns ``ell`` follow the curvatures and internal moments in ``x``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from tdcr_nlp.model.loads import Geometry, hole_angle, material_length
from tdcr_nlp.robot import Robot

FRICTION_MODELS = ("direction_rule", "stick_slip")
HOLE_BLOCKS = ("hole_stuck", "hole_direction", "hole_material")


def hole_count(robot: Robot) -> int:
    """Holes every tendon passes, summed over the tendons: ``sum_k e_k``."""
    return sum(tendon.end_disk for tendon in robot.tendons)


def hole_index(robot: Robot) -> list[tuple[int, int]]:
    """``(k, j)`` of every hole in the order of the hole unknowns: tendon by tendon, base hole first."""
    return [(k, j) for k, tendon in enumerate(robot.tendons) for j in range(tendon.end_disk)]


@dataclass(frozen=True)
class HoleSymbols:
    """The hole unknowns ``ell`` (n_h,) and, per disk ``j = 0..n-1``, the (n_tendons,) log factors the loads
    of :mod:`tdcr_nlp.model.loads` take at that disk's holes (zero for a tendon that does not pass it)."""

    unknowns: ca.SX
    per_disk: list


def hole_symbols(robot: Robot) -> HoleSymbols:
    """Fresh symbols for the hole unknowns."""
    unknowns = ca.SX.sym("hole_log_ratio", hole_count(robot))
    n_t, n = len(robot.tendons), robot.n_disks
    per_disk = [[ca.SX(0.0)] * n_t for _ in range(n)]
    for h, (k, j) in enumerate(hole_index(robot)):
        per_disk[j][k] = unknowns[h]
    return HoleSymbols(unknowns, [ca.vertcat(*column) for column in per_disk])


def material_lengths(robot: Robot, geometry: Geometry, piece_tensions: ca.SX) -> ca.SX:
    """``sigma`` (n_h,) [m]: the tendon material distal of each hole, from the piece lengths between holes and
    the piece tensions (n_tendons, n) [N] (``m_i = l_i / (1 + t_i / (E_t A_t))``)."""
    stiffness = robot.tendon_axial_stiffness
    out = []
    for k, tendon in enumerate(robot.tendons):
        material = []
        for i in range(1, tendon.end_disk + 1):
            piece = geometry.hole(i, tendon.angle, tendon.radius) - geometry.hole(i - 1, tendon.angle, tendon.radius)
            material.append(material_length(ca.norm_2(piece), piece_tensions[k, i - 1], stiffness))
        distal: ca.SX = ca.SX(0.0)
        suffix = []
        for m in reversed(material):
            distal = distal + m
            suffix.append(distal)
        out += list(reversed(suffix))  # hole j: the pieces j+1..e_k
    return ca.SX(ca.vertcat(*out))


def hole_angles(robot: Robot, geometry: Geometry, smoothing: float) -> ca.SX:
    """``beta`` (n_h,) [rad]: every hole's smoothed angle between the tendon's pieces."""
    return ca.vertcat(*[hole_angle(geometry, robot.tendons[k], j, smoothing) for k, j in hole_index(robot)])


def hole_rows(robot: Robot, unknowns: ca.SX, sigma: ca.SX, beta: ca.SX, mu, *, stuck: ca.SX, direction: ca.SX,
              material_ref: ca.SX) -> ca.SX:
    """The (n_h,) dimensionless rows: ``stuck (sigma - sigma*) E_t A_t / (L tau_ref) + (1 - stuck) (ell +
    d mu beta)``, ``tau_ref`` the 90-degree tension (so a row's derivative with respect to its ``ell`` is of
    the order of the piece tension over ``tau_ref``)."""
    scale = robot.tendon_axial_stiffness / (robot.length * robot.ninety_degree_tension())
    return stuck * (sigma - material_ref) * scale + (1 - stuck) * (unknowns + direction * mu * beta)
