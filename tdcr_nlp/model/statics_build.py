"""The symbolic construction of the locked-TDCR static equilibrium: one :class:`StaticsCore` of named CasADi
Functions per robot geometry, model setting and portion count (cached and viewed by :mod:`tdcr_nlp.model.problem`).

Equations (docs/model.md sections 2-6; seed paper Rao et al. 2023, eqs. 4-16; routing and tendon forces of
Rao et al. 2021, Front. Robot. AI 7:223):

Kinematics: ``T_j = T_{j-1} [R_j p_j; 0 1]`` with the smooth PCC arc of :mod:`tdcr_nlp.model.kinematics`.

Tendon ``k`` (angle ``psi_k``, radius ``r_k``, end disk ``e_k``), holes ``h_j = O_j + Q_j b_k``,
piece tensions ``t_j`` (piece ``j`` between disks ``j-1`` and ``j``), ``a(x) = x / |x|``:

    f = t_j a(h_{j-1} - h_j) + [j < e_k] t_{j+1} a(h_{j+1} - h_j)
    pass-through (j < e_k):  F = f - (z_j . f) z_j - (t_j - t_{j+1}) z_j
    terminating  (j = e_k):  F = f

Capstan friction at every hole the tendon passes (base included, entering along the base z axis):
``t_out = t_in exp(-s mu beta)``, ``beta`` the (smoothed) angle between the incoming and outgoing pieces,
``s`` = +1 pull / -1 release.

Gravity ``m_j g`` at ``O_j``; point wrenches at ``O_j``. For subsegment ``j`` (moments about ``O_{j-1}``,
frame ``j-1``):

    M_net,j = Q_{j-1}^T sum_{i>=j} [ sum_P (x_P - O_{j-1}) x F_P + sum M_P ]
    M_el,j  = E (I_c + sum_k I_b / (1 - r_b (kx cos psi_b,k + ky sin psi_b,k))) (-ky, kx, 0)
              + G (J_c + sum_k J_b) eps R_j e_3
    M_el,j + g(j) R_j M_int,i - M_net,j = 0

Locking (docs/model.md section 6), rod lengths by ``w`` chords per subsegment,
``ell_j,k = sum_m |P(s_m) - P(s_{m-1})|`` with ``P(s) = p(s) + R(s) c_k`` (or, with ``rod_length: exact``,
the arc length of ``P``: :func:`tdcr_nlp.model.loads.exact_rod_lengths`):

* ``internal_moment``: unknown ``M_int,i = (mx, my, 0)`` per locked portion and the two constraints
  ``sum_k (ell_i,k - ell*_i,k) (cos psi_b,k, sin psi_b,k) = 0``.
* ``internal_moment_paper``: the seed's literal form, ``M_int,i = (mx, my, mz)`` and ``ell_i,k = ell*_i,k``
  for every rod (offered for comparison; singular in planar scenes, docs/model.md section 6.4).
* ``rod_axial``: locked rod ``k`` of portion ``(first, last)`` carries ``f = E A_b (ell - ell*) / ell*`` and acts
  on disks ``first..last`` like a frictionless tendon anchored at both ends.

The lock layout is a parameter too: portion membership masks ``m_i,j`` (subsegment ``j`` in portion ``i``)
and clamp flags ``c_j`` (disk ``j`` carries an engaged lock) select where the internal moments act, which rod
lengths are constrained and where rod forces act in full. One symbolic build therefore serves every lock
layout with the same number of portions; :func:`build_statics_problem` returns a cheap view of it with the
layout's masks filled in.

Scaling: moment rows are divided by ``M_s = E I_total / L``, length rows by ``L``; the residual is
dimensionless. A ``residual_offset`` parameter (subtracted from the scaled residual) lets the sequence runner
fade an action continuously (a released portion's action, a layout change) without a rebuild.

Only this package creates CasADi symbols.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.jacobian import JacobianSetup, arc_twists, jacobian_functions, tip_pose_jacobian
from tdcr_nlp.model.kinematics import arc_transform
from tdcr_nlp.model.parameters import VectorBlocks, model_parameters, parameter_blocks
from tdcr_nlp.model.loads import (ArcBalance, Geometry, LoadSpec, base_tensions, disk_loads, node_frames,
                                  subsegment_rod_lengths)
from tdcr_nlp.model.options import ModelOptions, constant_curvature_fits
from tdcr_nlp.model.rod_friction import (portion_extreme_forces, rod_force_scale, rod_friction_symbols,
                                         rod_hole_count, rod_hole_rows, uses_rod_friction)
from tdcr_nlp.model.stick_slip import (HoleSymbols, hole_angles, hole_count, hole_rows, hole_symbols,
                                       material_lengths)
from tdcr_nlp.model.virtual_work import length_multiplier, virtual_work_row
from tdcr_nlp.robot import Robot


# the Functions a build keeps on disk; ``residual_parameter_jacobian`` is derived from
# ``residual_parameter_direction`` on first use (:class:`FunctionTable`; its serialised form grows as n^2), and
# ``disk_frames`` and ``tip_pose_jacobian`` of x from their Functions of the curvatures (:func:`curvature_wrappers`)
FUNCTION_NAMES = (
    "residual",
    "residual_jacobian",
    "residual_parameter_direction",
    "residual_tip_wrench_jacobian",
    "disk_frames_of_curvatures",
    "tip_pose_jacobian_of_curvatures",
    "rod_lengths",
    "tendon_piece_tensions",
    "rod_forces",
    "backbone_curves",
)
# the Functions of x made over the stored Functions of the curvatures (:func:`curvature_wrappers`)
CURVATURE_WRAPPERS = ("disk_frames", "tip_pose_jacobian")


@dataclass(frozen=True, eq=False)
class StaticsCore:
    """The symbolic equilibrium of one robot geometry, model setting and number of locked portions.

    Built once (cached); every lock layout with ``n_portions`` portions is a parameter setting of it.
    """

    n_x: int
    n_portions: int
    n_moment_components: int
    parameter_blocks: VectorBlocks
    x_scale: np.ndarray
    moment_scale: float
    functions: dict
    build_time_s: float
    n_holes: int = 0  # stick-slip hole unknowns at the end of x (0 for the direction rule), rod entries included
    n_rod_holes: int = 0  # of which rod-friction piece forces (docs/model.md section 3.5), the last ones
    # (robot, options, n_portions) of build_core's cached builds, which determine the Functions (so a compiled
    # library can be found by it without generating its C source); None for other builds (a dense reference)
    build_key: tuple | None = None


def uses_stick_slip(robot: Robot, options: ModelOptions) -> bool:
    """Whether the build has stick-slip hole unknowns (``friction_model: stick_slip`` and ``mu > 0``)."""
    return options.friction_model == "stick_slip" and robot.friction_coefficient > 0.0


def function_names(robot: Robot, options: ModelOptions, n_portions: int = 0) -> tuple[str, ...]:
    """The Functions a build keeps on disk (``hole_state`` too with stick-slip, ``rod_hole_state`` and
    ``rod_piece_forces`` with rod friction)."""
    rods = ("rod_hole_state", "rod_piece_forces") if uses_rod_friction(robot, options.locking, n_portions) else ()
    return FUNCTION_NAMES + (("hole_state",) if uses_stick_slip(robot, options) else ()) + rods


def statics_parameter_blocks(robot: Robot, n_portions: int, n_x: int, n_holes: int = 0) -> VectorBlocks:
    n_t, n = len(robot.tendons), robot.n_disks
    holes = [("hole_stuck", n_holes), ("hole_direction", n_holes), ("hole_material", n_holes)] if n_holes else []
    return parameter_blocks([
        ("tensions", n_t), ("friction_direction", n_t), ("friction_coefficient", 1), ("gravity", 3),
        ("disk_masses", n), ("wrenches", 6 * n), ("locked_lengths", n_portions * robot.n_rods),
        ("youngs_modulus", 1), ("portion_masks", n_portions * n), ("clamped", n + 1), ("residual_offset", n_x),
    ] + holes)


CURVE_POINTS_PER_SUBSEGMENT = 8


class DeferredFunction:
    """A Function made when first asked for (``make()``, once; then kept), e.g. deserialised from the build store
    only when a run needs it (a compiled run needs few of a core's VM Functions). ``fallback()``, when given,
    makes it instead if ``make`` fails (the store's entry then proved unusable: build it again)."""

    def __init__(self, make: Callable[[], ca.Function], fallback: Callable[[], ca.Function] | None = None):
        self._make, self.fallback = make, fallback
        self._function: ca.Function | None = None

    def get(self) -> ca.Function:
        if self._function is None:
            try:
                self._function = self._make()
            except KeyboardInterrupt:
                raise
            except Exception:
                if self.fallback is None:
                    raise
                self._function = self.fallback()
        return self._function


class FunctionTable(dict):
    """A core's named Functions; some are made on first use, so that a run pays only for those it calls:

    * a :class:`DeferredFunction` handed over (the build store's, deserialised when first asked for);
    * ``disk_frames`` and ``tip_pose_jacobian`` of x (:func:`curvature_wrappers`), when ``n_x`` is given;
    * ``residual_parameter_jacobian`` from ``residual_parameter_direction`` (tests and offline use only: its map
      over every parameter takes 0.15 s to build at 128 disks, on every load).
    """

    def __init__(self, functions: dict | None = None, n_x: int | None = None):
        functions = functions or {}
        super().__init__({name: f for name, f in functions.items() if not isinstance(f, DeferredFunction)})
        self._deferred = {name: f for name, f in functions.items() if isinstance(f, DeferredFunction)}
        self._n_x = n_x

    def _derivable(self, name: object) -> bool:
        if name == "residual_parameter_jacobian":
            return self._has("residual_parameter_direction")
        if name in CURVATURE_WRAPPERS:
            return self._n_x is not None and self._has("disk_frames_of_curvatures")
        return False

    def _has(self, name: object) -> bool:
        return dict.__contains__(self, name) or name in self._deferred

    def __missing__(self, name: str) -> ca.Function:
        if name in self._deferred:
            function = self[name] = self._deferred.pop(name).get()
            return function
        if not self._derivable(name):
            raise KeyError(name)
        if name == "residual_parameter_jacobian":
            function = self[name] = parameter_jacobian(self["residual_parameter_direction"])
            return function
        assert self._n_x is not None
        function = self[name] = curvature_wrappers(self, self._n_x, (name,))[name]
        return function

    def __contains__(self, name: object) -> bool:
        return self._has(name) or self._derivable(name)

    def entries(self, names: tuple[str, ...]) -> dict:
        """``{name: Function or DeferredFunction}``: the named entries as they are, none made for this."""
        return {name: dict.__getitem__(self, name) if dict.__contains__(self, name) else self._deferred[name]
                for name in names}


def parameter_jacobian(direction: ca.Function) -> ca.Function:
    """``residual_parameter_jacobian(x, p) -> Jp`` (n_x, n_p): the directional derivative mapped over the unit
    directions (linear symbolic size; ``n_p`` forward sweeps per call, for tests and offline use)."""
    n_x, n_p = direction.size1_in(0), direction.size1_in(1)
    x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", n_p)
    columns = direction.map("parameter_directions", "serial", n_p, [0, 1], [])(x, p, ca.DM.eye(n_p))
    return ca.Function("residual_parameter_jacobian", [x, p], [columns], ["x", "p"], ["Jp"])


def backbone_curves(robot: Robot, q_in: ca.SX, q: ca.SX, node_rot: list, *, node_pos: list,
                     arc_len: float) -> ca.Function:
    """Points along the backbone and the rods (the same arc kinematics), for plots: ``per_arc`` points of every
    arc from one SX Function of an arc (its start frame and curvatures), mapped over the arcs, so the stored form
    does not grow with the number of disks beyond the arcs' start frames."""
    n_arcs = q.shape[1]
    per_arc = max(1, CURVE_POINTS_PER_SUBSEGMENT // (n_arcs // robot.n_disks))
    rod_local = []
    if robot.rods is not None:
        rod_local = [ca.DM([robot.rods.radius * math.cos(a), robot.rods.radius * math.sin(a), 0.0])
                     for a in robot.rods.angles]
    r_prev, o_prev, q_arc = ca.SX.sym("R_prev", 3, 3), ca.SX.sym("O_prev", 3), ca.SX.sym("q", 3)
    points, rod_points = [], []
    for m in range(1, per_arc + 1):
        r_s, p_s = arc_transform(q_arc, m * arc_len / per_arc)
        rotation, origin = ca.mtimes(r_prev, r_s), o_prev + ca.mtimes(r_prev, p_s)
        points.append(origin)
        rod_points.append(ca.vertcat(*[origin + ca.mtimes(rotation, c) for c in rod_local]) if rod_local
                          else ca.SX(0, 1))
    arc_points = ca.Function("arc_curve_points", [r_prev, o_prev, q_arc],
                             [ca.horzcat(*points), ca.horzcat(*rod_points)], ["R_prev", "O_prev", "q"],
                             ["backbone", "rods"])
    starts = ca.Function("arc_start_frames", [q_in],
                         [ca.horzcat(*node_rot[:n_arcs]), ca.horzcat(*node_pos[:n_arcs]), q], ["q"],
                         ["R_prev", "O_prev", "q_arcs"])
    q_mx = ca.MX.sym("q", q_in.shape[0])
    backbone, rods = arc_points.map("arc_curves", "serial", n_arcs, [], [])(*starts(q_mx))
    base_rods = ca.DM(ca.vertcat(*rod_local)) if rod_local else ca.DM(0, 1)
    return ca.Function("backbone_curves", [q_mx],
                       [ca.horzcat(ca.DM(node_pos[0]), backbone), ca.horzcat(base_rods, rods)], ["q"],
                       ["backbone", "rods"])


def subsegment_rod_length_function(robot: Robot, options: ModelOptions, arc_len: float,
                                   chords_per_arc: int | None) -> ca.Function:
    """``subsegment_rod_lengths(q) -> ell`` (n_b,) [m] of one subsegment from its ``k`` arcs' curvature unknowns
    (``vec`` of (3, k), or (1, k) planar): :func:`~tdcr_nlp.model.loads.subsegment_rod_lengths` built once and
    called per subsegment, by the residual and by :func:`rod_lengths_function` (a call copies the built graph,
    which is much faster than writing it again per subsegment from Python)."""
    k, n_qc = options.arcs_per_subsegment, 1 if options.planar else 3
    q_local = ca.SX.sym("q", n_qc, k)
    q_arcs = ca.vertcat(q_local, ca.SX.zeros(2, k)) if options.planar else q_local
    return ca.Function("subsegment_rod_lengths", [ca.vec(q_local)],
                       [subsegment_rod_lengths(robot, [q_arcs[:, a] for a in range(k)], arc_len, chords_per_arc)],
                       ["q"], ["ell"])


def rod_lengths_function(one: ca.Function, n_disks: int) -> ca.Function:
    """``rod_lengths(q) -> ell`` (n_b, n) [m]: ``one`` (:func:`subsegment_rod_length_function`) mapped over the
    subsegments."""
    per_subsegment = one.size1_in(0)
    q = ca.MX.sym("q", per_subsegment * n_disks)
    lengths = one.map("rod_lengths_per_subsegment", "serial", n_disks, [], [])(ca.reshape(q, per_subsegment, n_disks))
    return ca.Function("rod_lengths", [q], [lengths], ["q"], ["ell"])


def curvature_wrappers(functions: dict, n_x: int, names: tuple[str, ...] = CURVATURE_WRAPPERS) -> dict:
    """``disk_frames(x) -> T_base_disk`` (4, 4 (n+1)) and ``tip_pose_jacobian(x) -> (pose, J_pose)`` ((12,),
    (12, n_x)) as thin MX Functions of the whole unknown vector over the stored Functions of the curvatures
    ``q = x[:n_q]`` (``*_of_curvatures``): the kinematics depends on the curvatures alone, so every portion count
    of one robot and model shares those (:data:`tdcr_nlp.model.problem.PORTION_FREE_FUNCTIONS`), and ``J_pose``
    is zero in the other columns. ``names``: the wrappers to make (each takes only its own stored Function, so a
    run that never computes a compliance never loads the tip pose's Jacobian)."""
    n_q = functions["disk_frames_of_curvatures"].size1_in(0)
    x = ca.MX.sym("x", n_x)
    wrappers = {}
    if "disk_frames" in names:
        frames_of_q = functions["disk_frames_of_curvatures"]
        wrappers["disk_frames"] = ca.Function("disk_frames", [x], [frames_of_q(x[:n_q])], ["x"], ["T_base_disk"])
    if "tip_pose_jacobian" in names:
        pose, pose_jacobian_q = functions["tip_pose_jacobian_of_curvatures"](x[:n_q])
        pose_jacobian = ca.horzcat(pose_jacobian_q, ca.MX(pose_jacobian_q.size1(), n_x - n_q))
        wrappers["tip_pose_jacobian"] = ca.Function("tip_pose_jacobian", [x], [pose, pose_jacobian], ["x"],
                                                    ["pose", "J_pose"])
    return wrappers


def build_core_uncached(robot: Robot, options: ModelOptions, n_portions: int, functions: dict | None = None,
                dense_reference: bool = False) -> StaticsCore:
    """Build the symbolic equilibrium; with ``functions`` given, only the numeric metadata is assembled.

    Each disk spacing is split into ``k = options.arcs_per_subsegment`` constant-curvature arcs (``k = 1``
    is docs/model.md's PCC model); arc ``a`` balances the moment about its own proximal end of every load on the
    disks beyond it. With ``options.planar`` the unknowns are ``kx`` per arc only and the equations are the
    ``y`` moment components (and the cosine rod-length combination): exact for scenes symmetric about the
    base x-z plane, where ``ky = eps = 0`` and the other components vanish identically.
    """
    start = time.perf_counter()
    n = robot.n_disks
    k_arcs = options.arcs_per_subsegment
    n_arcs = n * k_arcs
    n_rods = robot.n_rods
    locking = options.locking
    paper = locking == "internal_moment_paper"
    planar = options.planar
    n_m = 0 if locking == "rod_axial" else (3 if paper else (1 if planar else 2))
    constant = options.constant_curvature
    if constant and not constant_curvature_fits(robot, n_portions):
        raise ModelError("constant_curvature applies to an unlocked robot whose tendons all end at the tip")
    n_qc = 1 if planar else 3
    n_q = 3 if constant else n_qc * n_arcs
    stick_slip = uses_stick_slip(robot, options)
    n_h = hole_count(robot) if stick_slip else 0
    rod_friction = uses_rod_friction(robot, locking, n_portions)
    if rod_friction and planar:
        raise ModelError("rod friction is built for the full model (not planar)")
    n_r = rod_hole_count(robot) if rod_friction else 0
    n_x = n_q + n_m * n_portions + n_h + n_r
    blocks = statics_parameter_blocks(robot, n_portions, n_x, n_h + n_r)
    arc_len = robot.subsegment_length / k_arcs
    total_length = robot.length
    moment_scale = robot.bending_stiffness_total / total_length
    x_scale = np.concatenate([np.full(n_q, 1.0 / total_length), np.full(n_m * n_portions, moment_scale), np.ones(n_h)]
                             + ([np.full(n_r, rod_force_scale(robot))] if n_r else []))
    if functions is not None:
        functions = FunctionTable(functions, n_x=n_x)  # (the wrappers of the curvatures' Functions on first use)
        return StaticsCore(n_x, n_portions, n_m, blocks, x_scale, moment_scale, functions, time.perf_counter() - start,
                           n_holes=n_h + n_r, n_rod_holes=n_r)

    # ---- symbols
    if constant:
        q_unknown = ca.SX.sym("q", 3, 1)
        q = ca.repmat(q_unknown, 1, n_arcs)
    else:
        q_unknown = ca.SX.sym("q", n_qc, n_arcs)
        q = ca.vertcat(q_unknown, ca.SX.zeros(2, n_arcs)) if planar else q_unknown
    m_int = ca.SX.sym("m_int", n_m, n_portions)
    holes = hole_symbols(robot) if stick_slip else HoleSymbols(ca.SX(0, 1), [])
    rod_unknowns = rod_friction_symbols(robot) if rod_friction else None
    x = ca.vertcat(ca.vec(q_unknown), ca.vec(m_int), *([holes.unknowns] if stick_slip else []),
                   *([rod_unknowns.unknowns] if rod_unknowns is not None else []))
    p = ca.SX.sym("p", blocks.size)

    params = model_parameters(p, blocks, robot, n_portions)
    tensions, gravity, disk_masses, wrenches = params.tensions, params.gravity, params.disk_masses, params.wrenches
    friction_direction, mu = params.friction_direction, params.friction_coefficient
    locked_lengths, masks, clamped = params.locked_lengths, params.masks, params.clamped  # masks[j-1, i]
    youngs, offset = params.youngs_modulus, params.residual_offset
    assert youngs is not None and offset is not None and friction_direction is not None and mu is not None  # PCC
    # the portion masks (n, d) and reference lengths (n_b, d); empty without locked portions
    mask_matrix = masks if masks is not None else ca.SX(n, 0)
    rest_lengths = locked_lengths if locked_lengths is not None else ca.SX(max(n_rods, 1), 0)
    shear = youngs / (2.0 * (1.0 + robot.poisson_ratio))

    # ---- kinematics over arcs; disk j sits at node j k
    node, relative = node_frames(ca.SX.eye(3), ca.SX.zeros(3), [q[:, a] for a in range(n_arcs)], arc_len)
    node_rot = [frame[0] for frame in node]
    node_pos = [frame[1] for frame in node]
    rel_rot = [frame[0] for frame in relative]
    rot = [node_rot[j * k_arcs] for j in range(n + 1)]
    pos = [node_pos[j * k_arcs] for j in range(n + 1)]
    geometry = Geometry({j: (rot[j], pos[j]) for j in range(n + 1)})

    # ---- rod lengths per subsegment (chord sums: w chords per subsegment, split evenly over its arcs; or exact)
    chords_per_arc = None if options.rod_length == "exact" else max(1, math.ceil(options.rod_points / k_arcs))
    rod_length = ca.SX.zeros(max(n_rods, 1), n)
    one_subsegment = None if constant or not n_rods else subsegment_rod_length_function(robot, options, arc_len,
                                                                                         chords_per_arc)
    if n_rods:
        for j in range(n):
            if one_subsegment is not None:
                rod_length[:n_rods, j] = one_subsegment(ca.vec(q_unknown[:, j * k_arcs : (j + 1) * k_arcs]))
            else:  # constant curvature: the three unknowns are every arc's
                arcs = [q[:, a] for a in range(j * k_arcs, (j + 1) * k_arcs)]
                rod_length[:n_rods, j] = subsegment_rod_lengths(robot, arcs, arc_len, chords_per_arc)
    # portion lengths (n_b, 1) each: sum over member subsegments
    portion_lengths = [ca.mtimes(rod_length, mask_matrix[:, i]) for i in range(n_portions)]

    # ---- rod-axial forces: locked rod pieces act like frictionless tendons anchored at engaged locks
    rod_axial = locking == "rod_axial" and n_portions > 0 and n_rods > 0
    rod_force_out = ca.SX.zeros(max(n_rods, 1), max(n_portions, 1))
    rod_pieces: list[Any] = [None] * (n + 2)  # rod_pieces[j] (n_b,): axial force of each rod in piece j
    rod_forces_of: Callable[[list], ca.SX] | None = None
    if rod_axial:
        assert robot.rods is not None  # rod_axial needs rods
        area = robot.rods.area

        def axial_forces(lengths: list) -> ca.SX:
            """Axial forces (n_b, d) [N] of the locked rods at portion lengths ``lengths[i]`` (n_b,)."""
            return ca.horzcat(*[youngs * area * (lengths[i] - rest_lengths[:, i]) / rest_lengths[:, i]
                                for i in range(n_portions)])

        rod_forces_of = axial_forces
        rod_force_out[:n_rods, :n_portions] = axial_forces(portion_lengths)
        if rod_unknowns is not None:  # with rod friction every piece has its own force (section 3.5)
            rod_force_out[:n_rods, :n_portions] = portion_extreme_forces(robot, rod_unknowns, mask_matrix)
        for j in range(1, n + 1):
            if rod_unknowns is not None:
                rod_pieces[j] = rod_unknowns.pieces[j]
                continue
            piece = ca.SX.zeros(n_rods)
            for i in range(n_portions):
                piece = piece + mask_matrix[j - 1, i] * rod_force_out[:n_rods, i]
            rod_pieces[j] = piece

    # ---- loads per disk (tendons with capstan friction, gravity, point wrenches, rod-axial members)
    use_friction = robot.friction_coefficient > 0.0 and not stick_slip
    base_spec = LoadSpec(robot, friction=friction_direction * mu if use_friction else None,
                         smoothing=options.friction_smoothing,
                         hole_log_factors=holes.per_disk[0] if stick_slip else None)
    disk_specs: list[Any] = [None] * (n + 1)
    for j in range(1, n + 1):
        disk_specs[j] = replace(
            base_spec,
            hole_log_factors=holes.per_disk[j] if stick_slip and j < n else None,
            gravity_force=disk_masses[j - 1] * gravity if options.gravity_terms else None,
            wrench=wrenches[:, j - 1] if options.wrench_terms else None,
            rod_pieces=(rod_pieces[j], rod_pieces[j + 1] if j < n else None) if rod_axial else None,
            clamped=clamped[j] if rod_axial else None,
            rod_friction=rod_friction,
        )
    piece_tensions = ca.SX.zeros(len(robot.tendons), n)
    t_piece, _ = base_tensions(base_spec, geometry, tensions)
    disk_tensions: list[Any] = [None] * (n + 1)
    all_loads: list[Any] = [None] * (n + 1)
    for j in range(1, n + 1):
        disk_tensions[j] = list(t_piece)
        loads = disk_loads(disk_specs[j], geometry, j, t_piece)
        all_loads[j] = loads
        for k, tendon in enumerate(robot.tendons):
            if j <= tendon.end_disk:
                piece_tensions[k, j - 1] = t_piece[k]
        t_piece = [loads.next_tensions.get(k, t_piece[k]) for k in range(len(robot.tendons))]

    # ---- moment balance per arc: loads on disks beyond the arc's proximal node
    suffix_force = [ca.SX.zeros(3) for _ in range(n + 2)]
    suffix_moment = [ca.SX.zeros(3) for _ in range(n + 2)]
    for j in range(n, 0, -1):
        suffix_force[j] = suffix_force[j + 1] + all_loads[j].total[:3]
        suffix_moment[j] = suffix_moment[j + 1] + all_loads[j].total[3:]
    balance = ArcBalance.of(robot, youngs, shear)
    virtual_work = options.balance == "virtual_work"
    multiplier = length_multiplier(robot, options, arc_len, chords_per_arc) if virtual_work and n_portions else None
    moment_terms = []
    residual_rows = []
    for a in range(1, n_arcs + 1):
        first_disk = -(-a // k_arcs)  # ceil(a / k): the first disk at or beyond the arc's distal node
        subsegment = first_disk - 1
        terms = []
        for i in range(n_portions if n_m else 0):
            if paper:
                m_vec = m_int[:, i]
            elif planar:
                m_vec = ca.vertcat(0, m_int[0, i], 0)
            else:
                m_vec = ca.vertcat(m_int[:, i], 0)
            terms.append((mask_matrix[subsegment, i], m_vec))
        moment_terms.append(terms)
        if virtual_work:
            row = virtual_work_row(robot, arc_len, node_rot[a - 1], node_pos[a - 1], q_arc=q[:, a - 1],
                                   rel_rotation=rel_rot[a - 1],
                                   force=suffix_force[first_disk], moment=suffix_moment[first_disk], youngs=youngs,
                                   shear=shear, moment_terms=terms, multiplier=multiplier)
        else:
            row = balance.row(node_rot[a - 1], node_pos[a - 1], q[:, a - 1], rel_rot[a - 1],
                              force=suffix_force[first_disk], moment=suffix_moment[first_disk], moment_terms=terms)
        if constant and a > 1:
            continue  # the constant-curvature model balances the moment at the base only
        residual_rows.append((row[1] if planar else row) / moment_scale)
    n_moment_rows = sum(row.numel() for row in residual_rows)
    def length_rows(lengths: list) -> list:
        """The locked-length constraint rows of the portion rod lengths ``lengths[i]`` (n_b,)."""
        rows = []
        if n_m and n_portions:
            assert robot.rods is not None  # locked portions need rods
            cos_b = ca.DM([math.cos(a) for a in robot.rods.angles])
            sin_b = ca.DM([math.sin(a) for a in robot.rods.angles])
            for i in range(n_portions):
                diff = lengths[i] - rest_lengths[:, i]
                if paper:
                    rows.append(diff / total_length)
                elif planar:
                    rows.append(ca.dot(diff, cos_b) / total_length)
                else:
                    rows.append(ca.vertcat(ca.dot(diff, cos_b), ca.dot(diff, sin_b)) / total_length)
        return rows

    residual_rows += length_rows(portion_lengths)
    if stick_slip:  # one row per hole (docs/model.md section 3.4)
        sigma = material_lengths(robot, geometry, piece_tensions)
        beta = hole_angles(robot, geometry, options.friction_smoothing)
        hole_params = [p[blocks.slices[name]] for name in ("hole_stuck", "hole_direction", "hole_material")]
        if n_r:
            hole_params = [block[:n_h] for block in hole_params]
        residual_rows.append(hole_rows(robot, holes.unknowns, sigma, beta, mu, stuck=hole_params[0],
                                       direction=hole_params[1], material_ref=hole_params[2]))
    rod_holes = None
    if rod_unknowns is not None:  # one row per rod and subsegment (docs/model.md section 3.5)
        rod_params = [p[blocks.slices[name]][n_h:] for name in ("hole_stuck", "hole_direction", "hole_material")]
        rod_holes = rod_hole_rows(robot, geometry, rod_unknowns, rod_length=rod_length[:n_rods, :], masks=mask_matrix,
                                  rest_lengths=rest_lengths[:n_rods, :], youngs=youngs, stuck=rod_params[0],
                                  direction=rod_params[1], material_ref=rod_params[2],
                                  smoothing=options.friction_smoothing)
        residual_rows.append(rod_holes.rows)
    r = ca.vertcat(*residual_rows) - offset

    # ---- named Functions
    q_in = ca.vec(q_unknown)
    # the arcs' base-frame twists: the structured Jacobian's and the tip pose's (constant curvature uses AD)
    twists = [] if constant else arc_twists(q, node_rot, node_pos, arc_len)
    functions = FunctionTable()
    functions["residual"] = ca.Function("residual", [x, p], [r], ["x", "p"], ["r"])
    if constant or dense_reference or stick_slip or rod_friction:  # constant curvature: 3 rows and 3 unknowns,
        # the dense AD is small; stick-slip and rod friction: dense AD (the hole unknowns couple every piece tension,
        # the rod forces are unknowns; docs/model.md sections 3.4, 3.5)
        functions["residual_jacobian"] = ca.Function(
            "residual_jacobian", [x, p], [ca.jacobian(r, x), r], ["x", "p"], ["J", "r"]
        )
    else:
        setup = JacobianSetup(
            robot=robot, options=options, arc_length=arc_len, q=q, x=x, p=p, q_unknown=q_unknown, m_int=m_int,
            node_rot=node_rot, node_pos=node_pos, base_spec=base_spec, disk_specs=disk_specs,
            disk_tensions=disk_tensions, all_loads=all_loads, moment_terms=moment_terms, youngs=youngs,
            moment_scale=moment_scale,
            suffix=[ca.vertcat(suffix_force[m], suffix_moment[m]) for m in range(n + 2)],
            r=r, n_moment_rows=n_moment_rows, rod_force=rod_force_out[:n_rods, :] if rod_axial else None,
            masks=masks, rod_chords=chords_per_arc, portion_lengths=portion_lengths, length_rows=length_rows,
            rod_forces_of=rod_forces_of, twists=twists,
        )
        _, functions["residual_jacobian"] = jacobian_functions(setup)  # the factors are its sub-Function
    tip_wrench = p[blocks.slices["wrenches"]][6 * (n - 1) : 6 * n]
    functions["residual_tip_wrench_jacobian"] = ca.Function(
        "residual_tip_wrench_jacobian", [x, p], [ca.jacobian(r, tip_wrench)], ["x", "p"], ["Jw"]
    )
    dp = ca.SX.sym("dp", blocks.size)
    functions["residual_parameter_direction"] = ca.Function(
        "residual_parameter_direction", [x, p, dp], [ca.jtimes(r, p, dp)], ["x", "p", "dp"], ["dr"]
    )
    frames = ca.horzcat(
        *[ca.vertcat(ca.horzcat(rot[j], pos[j]), ca.DM([[0, 0, 0, 1]])) for j in range(n + 1)]
    )
    functions["disk_frames_of_curvatures"] = ca.Function("disk_frames_of_curvatures", [q_in], [frames], ["q"],
                                                         ["T_base_disk"])
    tip_pose = ca.vertcat(pos[n], ca.vec(rot[n]))
    pose_jacobian = (ca.jacobian(tip_pose, q_in) if constant  # 3 unknowns shared by every arc
                     else tip_pose_jacobian(twists, rot[n], pos[n], planar=planar))
    functions["tip_pose_jacobian_of_curvatures"] = ca.Function(
        "tip_pose_jacobian_of_curvatures", [q_in], [tip_pose, pose_jacobian], ["q"], ["pose", "J_pose_q"]
    )
    functions.update(curvature_wrappers(functions, n_x))
    functions["rod_lengths"] = (rod_lengths_function(one_subsegment, n) if one_subsegment is not None
                                else ca.Function("rod_lengths", [q_in], [rod_length], ["q"], ["ell"]))
    functions["tendon_piece_tensions"] = ca.Function(
        "tendon_piece_tensions", [x, p], [piece_tensions], ["x", "p"], ["t"]
    )
    functions["rod_forces"] = ca.Function("rod_forces", [x, p], [rod_force_out], ["x", "p"], ["f"])
    functions["backbone_curves"] = backbone_curves(robot, q_in, q, node_rot, node_pos=node_pos, arc_len=arc_len)
    if stick_slip:
        functions["hole_state"] = ca.Function("hole_state", [x, p], [holes.unknowns, beta, sigma], ["x", "p"],
                                              ["log_ratio", "beta", "sigma"])
    if rod_holes is not None and rod_unknowns is not None:
        functions["rod_hole_state"] = ca.Function("rod_hole_state", [x, p], [rod_holes.change, rod_holes.capacity,
                                                  rod_holes.sigma], ["x", "p"], ["change", "capacity", "sigma"])
        functions["rod_piece_forces"] = ca.Function(
            "rod_piece_forces", [x], [ca.reshape(rod_unknowns.unknowns, n, n_rods).T], ["x"], ["f"])

    return StaticsCore(
        n_x=n_x,
        n_portions=n_portions,
        n_moment_components=n_m,
        parameter_blocks=blocks,
        x_scale=x_scale,
        moment_scale=moment_scale,
        functions=functions,
        build_time_s=time.perf_counter() - start,
        n_holes=n_h + n_r,
        n_rod_holes=n_r,
    )
