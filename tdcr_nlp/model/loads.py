"""The loads on one disk of the PCC model (docs/model.md sections 3, 4 and 6), written once for the residual and its
Jacobian.

Disk ``j`` carries, in the base frame, with moments about the base origin:

* tendon ``k`` (``j <= e_k``): ``f = -t_j a(h_j - h_{j-1}) + [j < e_k] t_{j+1} a(h_{j+1} - h_j)`` at the hole
  ``h_j``; pass-through disks keep the in-plane part and the friction difference along the axis,
  ``F = f - (z_j . f) z_j - (t_j - t_{j+1}) z_j``; capstan friction ``t_{j+1} = t_j exp(-s mu beta_j)``
  with ``beta_j`` the smoothed angle between the pieces at hole ``j``;
* gravity ``m_j g`` and the point wrench at ``O_j`` (base-fixed directions);
* ``rod_axial`` locked-rod piece forces, like frictionless tendons anchored at the engaged locks (full
  force at a clamped disk, in-plane part elsewhere).

:class:`Geometry` supplies holes and chords from the disk frames; the residual passes the global frames,
the structured Jacobian (:mod:`tdcr_nlp.model.jacobian`) passes frames built from a few local arcs.
The tendon and rod loads depend only on the frames of disks ``j-1, j, j+1`` (body-attached: a rigid motion
of the three frames moves them rigidly); tendon ``k``'s load is linear and homogeneous in its tensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from tdcr_nlp.model.kinematics import arc_transform, smooth_angle, unit
from tdcr_nlp.robot import Robot

BASE_AXIS = ca.DM([0.0, 0.0, 1.0])


def in_plane(force: ca.SX, axis: ca.SX) -> ca.SX:
    """The part of ``force`` normal to the unit ``axis``."""
    return force - ca.dot(axis, force) * axis


class Geometry:
    """Holes and chords of disks whose frames ``frames[i] = (R_i, O_i)`` (base frame) are known (memoised)."""

    def __init__(self, frames: dict):
        self.frames = frames
        self._holes: dict = {}
        self._chords: dict = {}

    def origin(self, i: int) -> ca.SX:
        """``O_i`` [m]."""
        return self.frames[i][1]

    def axis(self, i: int) -> ca.SX:
        """``z_i``, the disk normal."""
        return self.frames[i][0][:, 2]

    def hole(self, i: int, angle: float, radius: float) -> ca.SX:
        """``O_i + R_i (r cos angle, r sin angle, 0)`` [m]."""
        key = (i, angle, radius)
        if key not in self._holes:
            rotation, origin = self.frames[i]
            local = ca.DM([radius * math.cos(angle), radius * math.sin(angle), 0.0])
            self._holes[key] = origin + ca.mtimes(rotation, local)
        return self._holes[key]

    def chord(self, i: int, angle: float, radius: float) -> ca.SX:
        """Unit chord of piece ``i`` upwards, ``a(h_i - h_{i-1})``."""
        key = (i, angle, radius)
        if key not in self._chords:
            self._chords[key] = unit(self.hole(i, angle, radius) - self.hole(i - 1, angle, radius))
        return self._chords[key]


def node_frames(rotation: ca.SX, origin: ca.SX, arcs: list, arc_length: float) -> tuple[list, list]:
    """Frames ``(R, O)`` after each of ``arcs`` (curvature 3-vectors) starting from ``(rotation, origin)``
    (``len(arcs) + 1`` frames, the start first) and the arcs' relative transforms ``(R_a, p_a)``."""
    frames, relative = [(rotation, origin)], []
    for q in arcs:
        r_a, p_a = arc_transform(q, arc_length)
        r_prev, o_prev = frames[-1]
        frames.append((ca.mtimes(r_prev, r_a), o_prev + ca.mtimes(r_prev, p_a)))
        relative.append((r_a, p_a))
    return frames, relative


def material_length(length, force, axial_stiffness):
    """The unstretched (material) length [m] of a straight elastic piece of ``length`` [m] under axial ``force``
    [N], tension positive: ``l / (1 + f / (E A))``, ``axial_stiffness`` ``E A`` [N]. Works on CasADi symbols and
    numpy arrays alike (the tendon pieces of docs/model.md section 3.4, the rod pieces of section 3.5)."""
    return length / (1.0 + force / axial_stiffness)


def subsegment_rod_lengths(robot: Robot, arcs: list, arc_length: float, chords_per_arc: int | None) -> ca.SX:
    """Rod lengths (n_b,) [m] of one subsegment made of ``arcs`` (curvature 3-vectors) of ``arc_length`` [m] each:
    the sum over its arcs of :func:`arc_chord_lengths` (``chords_per_arc`` equal-``s`` chords per arc of each
    rod's curve ``P(s) = p(s) + R(s) c_k``), or with ``chords_per_arc = None`` the arc length of that curve
    (:func:`exact_rod_lengths`; docs/model.md section 6.1)."""
    if chords_per_arc is None:
        return exact_rod_lengths(robot, arcs, arc_length)
    lengths: Any = 0
    for q in arcs:
        lengths = lengths + arc_chord_lengths(robot, q, arc_length, chords_per_arc)
    return lengths


def arc_chord_lengths(robot: Robot, q: ca.SX, arc_length: float, chords: int) -> ca.SX:
    """The rod lengths (n_b,) [m] of one arc (curvature 3-vector ``q`` = ``(kx, ky, eps)``, ``arc_length`` [m])
    as the sum of ``chords`` equal-``s`` chords of each rod's curve ``P(s) = p(s) + R(s) c_k``, written with one
    arc transform per arc (docs/model.md section 6.1). With ``B(s)``, ``p_B(s)`` the arc without its twist
    (docs/model.md section 2: ``R(s) = B(s) Rz(eps s)``, ``p(s) = p_B(s)``), ``B(s + h) = B(s) B(h)`` and
    ``p_B(s + h) = p_B(s) + B(s) p_B(h)``, so chord ``m`` of rod ``k`` is ``B(s_{m-1}) (p_B(h) + B(h) c_m -
    c_{m-1})``, ``c_m = Rz(eps s_m) c_k``, ``h = l / chords``, of the length of the bracket (``B(s_{m-1})`` is a
    rotation). The one chord rule of the project: the residual's, the Jacobian's and ``balance: virtual_work``'s
    rod lengths."""
    rods = robot.rods
    assert rods is not None  # rod lengths exist only for a robot with rods
    h = arc_length / chords
    bend, offset = arc_transform(ca.vertcat(q[0], q[1], 0), h)
    turns = [(ca.cos(q[2] * (m * h)), ca.sin(q[2] * (m * h))) for m in range(chords + 1)]
    lengths = []
    for angle in rods.angles:
        x0, y0 = rods.radius * math.cos(angle), rods.radius * math.sin(angle)
        holes = [ca.vertcat(x0 * c - y0 * s_, y0 * c + x0 * s_) for c, s_ in turns]
        lengths.append(sum(ca.norm_2(offset + ca.mtimes(bend[:, :2], holes[m]) - ca.vertcat(holes[m - 1], 0))
                           for m in range(1, chords + 1)))
    return ca.vertcat(*lengths)


# Gauss-Legendre nodes and weights on [-1, 1] for the twist dependence of the exact rod length
ROD_LENGTH_NODES, ROD_LENGTH_WEIGHTS = (tuple(float(v) for v in a) for a in np.polynomial.legendre.leggauss(4))


def exact_rod_lengths(robot: Robot, arcs: list, arc_length: float) -> ca.SX:
    """Arc lengths (n_b,) [m] of each rod's curve ``P(s) = p(s) + R(s) c_k`` over ``arcs`` (curvature 3-vectors
    ``(kx, ky, eps)``) of ``arc_length`` [m] each (docs/model.md section 6.1, ``rod_length: exact``).

    ``|P'(s)|^2 = (eps r_b)^2 + (1 - r_b (a cos(eps s) + b sin(eps s)))^2`` with ``a = kx cos psi + ky sin psi``,
    ``b = ky cos psi - kx sin psi``: constant (the length is ``l |1 - r_b a|``) without twist; with twist the
    integral over ``s`` is elliptic and is taken by 4-point Gauss-Legendre (exact at ``eps = 0``, relative error
    below 1e-14 for a twist ``|eps| l <= 0.3`` rad and ``r_b |k| <= 0.2``).
    """
    rods = robot.rods
    assert rods is not None  # rod lengths exist only for a robot with rods
    radius = rods.radius
    half = 0.5 * arc_length
    lengths: list[Any] = [0] * len(rods.angles)
    for q in arcs:
        kx, ky, eps = q[0], q[1], q[2]
        turns = [eps * (half * (1.0 + x)) for x in ROD_LENGTH_NODES]
        cosines, sines = [ca.cos(t) for t in turns], [ca.sin(t) for t in turns]
        twist_squared = (eps * radius) ** 2
        for kk, angle in enumerate(rods.angles):
            a = kx * math.cos(angle) + ky * math.sin(angle)
            b = ky * math.cos(angle) - kx * math.sin(angle)
            lengths[kk] = lengths[kk] + sum(
                half * w * ca.sqrt(twist_squared + (1.0 - radius * (a * c + b * s_)) ** 2)
                for w, c, s_ in zip(ROD_LENGTH_WEIGHTS, cosines, sines, strict=True))
    return ca.vertcat(*lengths)


@dataclass(frozen=True)
class ArcBalance:
    """The moment balance of one arc (docs/model.md section 4), unscaled [N m]:

    ``M_el(q_a) + sum_i mask_i R_a M_int,i - R_{a-1}^T (M - O_{a-1} x F)``, ``(F, M)`` the loads beyond the arc
    (base frame, about the base origin)."""

    robot: Robot
    youngs: Any  # E [Pa]: a float or an SX parameter
    shear: Any  # G [Pa]: a float or an SX parameter

    @classmethod
    def of(cls, robot: Robot, youngs, shear) -> ArcBalance:
        return cls(robot, youngs, shear)

    def row(self, rotation_prev, origin_prev, q_arc, rel_rotation, *, force, moment, moment_terms) -> ca.SX:
        """The (3,) balance; ``moment_terms``: ``(mask, M_int)`` pairs acting on this arc."""
        robot = self.robot
        net = ca.mtimes(rotation_prev.T, moment - ca.cross(origin_prev, force))
        kx, ky, eps = q_arc[0], q_arc[1], q_arc[2]
        rods = robot.rods if robot.n_rods else None
        i_b = rods.second_moment if rods is not None else 0.0
        j_total = 2.0 * robot.backbone_second_moment + robot.n_rods * 2.0 * i_b
        factor = robot.backbone_second_moment
        if rods is not None:
            for angle in rods.angles:
                factor = factor + i_b / (1.0 - rods.radius * (kx * math.cos(angle) + ky * math.sin(angle)))
        m_el = self.youngs * factor * ca.vertcat(-ky, kx, 0) + self.shear * j_total * eps * rel_rotation[:, 2]
        row = m_el - net
        for mask, m_vec in moment_terms:
            row = row + mask * ca.mtimes(rel_rotation, m_vec)
        return row


@dataclass
class LoadSpec:
    """What the loads on disk ``j`` need besides the geometry (SX parameters or fresh symbols).

    ``friction`` (n_tendons,) ``s_k mu`` or None without friction; ``hole_log_factors`` (n_tendons,): instead
    of the capstan rule, ``log(t_out / t_in)`` at this disk's holes given directly (the stick-slip model's
    unknowns, :mod:`tdcr_nlp.model.stick_slip`), or None; ``gravity_force`` / ``wrench`` (3,) / (6,)
    or None when the terms are not built; ``rod_pieces`` ``(pf_j, pf_{j+1})`` (n_b,) each and ``clamped``
    for ``rod_axial`` with locked portions, else None; ``rod_friction``: the rod pieces' forces differ across a
    pass-through hole (docs/model.md section 3.5), whose disk takes the difference along ``-z_j``.
    """

    robot: Robot
    friction: ca.SX | None = None
    gravity_force: ca.SX | None = None
    wrench: ca.SX | None = None
    rod_pieces: tuple | None = None
    clamped: ca.SX | None = None
    smoothing: float = 1e-6
    hole_log_factors: ca.SX | None = None
    rod_friction: bool = False


@dataclass
class DiskLoads:
    """Loads on one disk: wrenches ``(force, moment)`` (6,) base frame about the base origin."""

    tendon: dict = field(default_factory=dict)  # k -> wrench of tendon k
    rods: ca.SX | None = None  # rod-axial wrench
    base_force: ca.SX | None = None  # gravity + point force at O_j (base-fixed direction)
    total: ca.SX | None = None
    next_tensions: dict = field(default_factory=dict)  # k -> t_{j+1} (tendons passing disk j)
    log_factors: dict = field(default_factory=dict)  # k -> -s mu beta_j (friction, tendons passing disk j)


def hole_angle(geometry: Geometry, tendon, j: int, smoothing: float) -> ca.SX:
    """``beta_j`` [rad], the smoothed angle between the pieces of ``tendon`` at its hole on disk ``j``
    (``j = 0``: the base hole, entering along the base z axis)."""
    incoming = BASE_AXIS if j == 0 else geometry.chord(j, tendon.angle, tendon.radius)
    return smooth_angle(incoming, geometry.chord(j + 1, tendon.angle, tendon.radius), smoothing)


def base_tensions(spec: LoadSpec, geometry: Geometry, tensions) -> tuple[list, list]:
    """Piece-1 tensions: the applied ones after the base hole's capstan friction (entering along ``z_0``),
    and the log factors ``-s mu beta_0`` (None without friction)."""
    out: list[Any] = []
    logs: list[Any] = []
    for k, tendon in enumerate(spec.robot.tendons):
        if spec.hole_log_factors is not None:
            out.append(tensions[k] * ca.exp(spec.hole_log_factors[k]))
            logs.append(spec.hole_log_factors[k])
            continue
        if spec.friction is None:
            out.append(tensions[k])
            logs.append(None)
            continue
        beta = hole_angle(geometry, tendon, 0, spec.smoothing)
        out.append(tensions[k] * ca.exp(-spec.friction[k] * beta))
        logs.append(-spec.friction[k] * beta)
    return out, logs


def disk_loads(spec: LoadSpec, geometry: Geometry, j: int, tensions: list) -> DiskLoads:
    """The loads on disk ``j`` (1..n) given the piece-``j`` tensions ``tensions[k]`` (tendons with ``j <= e_k``)."""
    robot = spec.robot
    n = robot.n_disks
    loads = DiskLoads()
    force_sum, moment_sum = ca.SX.zeros(3), ca.SX.zeros(3)

    def add(force: ca.SX, point: ca.SX) -> ca.SX:
        return ca.vertcat(force, ca.cross(point, force))

    axis = geometry.axis(j)
    for k, tendon in enumerate(robot.tendons):
        end = tendon.end_disk
        if j > end:
            continue
        angle, radius = tendon.angle, tendon.radius
        t_j = tensions[k]
        f = -t_j * geometry.chord(j, angle, radius)
        if j < end:
            outgoing = geometry.chord(j + 1, angle, radius)
            if spec.hole_log_factors is not None:
                t_next = t_j * ca.exp(spec.hole_log_factors[k])
                loads.log_factors[k] = spec.hole_log_factors[k]
            elif spec.friction is not None:
                beta = hole_angle(geometry, tendon, j, spec.smoothing)
                t_next = t_j * ca.exp(-spec.friction[k] * beta)
                loads.log_factors[k] = -spec.friction[k] * beta
            else:
                t_next = t_j
            loads.next_tensions[k] = t_next
            f = f + t_next * outgoing
            force = in_plane(f, axis) - (t_j - t_next) * axis
        else:
            force = f
        wrench = add(force, geometry.hole(j, angle, radius))
        loads.tendon[k] = wrench
        force_sum, moment_sum = force_sum + wrench[:3], moment_sum + wrench[3:]
    base_force = None
    if spec.gravity_force is not None:
        base_force = spec.gravity_force
        w = add(spec.gravity_force, geometry.origin(j))
        force_sum, moment_sum = force_sum + w[:3], moment_sum + w[3:]
    if spec.wrench is not None:
        base_force = spec.wrench[0:3] if base_force is None else base_force + spec.wrench[0:3]
        w = add(spec.wrench[0:3], geometry.origin(j))
        force_sum, moment_sum = force_sum + w[:3], moment_sum + w[3:] + spec.wrench[3:6]
    loads.base_force = base_force
    if spec.rod_pieces is not None:
        rods = robot.rods
        assert rods is not None and spec.clamped is not None  # rod pieces come with rods and the clamp flag
        piece, piece_next = spec.rod_pieces
        rod_sum = ca.SX.zeros(6)
        for kk, angle in enumerate(rods.angles):
            force = piece[kk] * unit(geometry.hole(j - 1, angle, rods.radius) - geometry.hole(j, angle, rods.radius))
            if j < n:
                force = force + piece_next[kk] * unit(
                    geometry.hole(j + 1, angle, rods.radius) - geometry.hole(j, angle, rods.radius))
            free = in_plane(force, axis)
            if spec.rod_friction and j < n:  # the friction difference across the hole (section 3.5)
                free = free - (piece[kk] - piece_next[kk]) * axis
            force = spec.clamped * force + (1 - spec.clamped) * free
            w = add(force, geometry.hole(j, angle, rods.radius))
            rod_sum = rod_sum + w
            force_sum, moment_sum = force_sum + w[:3], moment_sum + w[3:]
        loads.rods = rod_sum
    loads.total = ca.vertcat(force_sum, moment_sum)
    return loads
