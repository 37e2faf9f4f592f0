"""Inverse problems on locking sequences as one full-space NLP (the symbolic construction; model layer).

Unknowns (all scaled to order one): the equilibria ``x_{s,e}`` of every step ``e`` of every sequence ``s``
(``z = x / x_scale``: curvatures times ``L``, internal moments over ``E I_total / L``), and, as chosen at
build time, each step's actuator tensions ``tau_{s,e} = tau_s z_tau`` (``tau_s`` the 90-degree tension of
seed VI-C), Young's modulus ``E = E_ref z_E`` and the measurement rotation angles ``(a, b, c)`` [rad],
``R_meas_base = Rz(c) Ry(b) Rx(a)``. A rest state ``x_{s,0}`` (no tension, gravity acting) is an unknown only
where step 1 already has a locked portion (its locked lengths are the rest shape's rod lengths).

Constraints:

* equilibrium of every step, ``r(x_{s,e}, p_{s,e}) = 0`` (the forward model's dimensionless residual), where
  the locked lengths ``ell*_{s,e}`` inside ``p_{s,e}`` are symbolic functions of the previous step's unknowns,
  exactly mirroring :func:`tdcr_nlp.analysis.sequence.next_locked_lengths` (MODEL.md section 5): a portion
  whose two ends were engaged in step ``e-1`` sums the old ``ell*`` it spans, a portion inside an old portion
  splits that ``ell*`` in proportion to ``rod_lengths(q_{s,e-1})``, every other portion takes
  ``rod_lengths(q_{s,e-1})`` summed over its subsegments;
* per-disk squared distances ``|R^T m_{s,j} - O_{s,j}|^2 / L^2`` of every sequence's final step (bounded above
  by the caller: ``inf`` for no constraint, ``tol^2 / L^2`` for a shape tolerance).

Objective (weights are NLP parameters, so one build serves every phase)::

    f = w_shape sum_{s,j} W_{s,j} |R^T m_{s,j} - O_{s,j}|^2 / L^2     (measured/target disk positions m)
      + w_dir |z_tip - z*|^2                                         (tip axis of sequence 0)
      + w_effort sum_{s,e,k} (tau_{s,e,k} / tau_s)^2
      + w_cmi log CMI                                                (final step of sequence 0)

``CMI = |det C_t|`` with ``C_t = -(dO_n/dx) (dr/dx)^{-1} (dr/df_tip)`` the translational tip compliance by the
implicit-function theorem (MODEL.md section 7; the product of the singular values of a 3x3 matrix is the
absolute value of its determinant). With ``compliance_form="solve"`` the inverse is a symbolic linear solve
inside the graph; with ``"lifted"`` the sensitivity ``S = dx/df_tip`` (n_x, 3) is an unknown with the linear
constraints ``(dr/dx) S + dr/df_tip = 0`` (full space again). Both give exact derivatives.

Only this package creates CasADi symbols; the analysis layer gets the NLP dict, bounds layouts and numeric
helper Functions from :class:`SequenceNlp`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.problem import ModelOptions, StaticsProblem, build_statics_problem, geometry_key, locked_portions
from tdcr_nlp.robot import Robot

Layout = tuple[int, ...]
Portion = tuple[int, int]
COMPLIANCE_FORMS = ("solve", "lifted")
CURVATURE_BOUND = 50.0  # |kappa L| bound on the scaled curvatures (kappa < 1/r_b keeps the rod factor finite)


@dataclass(frozen=True)
class VectorLayout:
    """Named slices of a flat vector (decision variables, NLP parameters or constraints)."""

    slices: dict
    size: int

    def get(self, vector: np.ndarray, key) -> np.ndarray:
        """Block ``key`` of ``vector`` (a copy)."""
        return np.array(np.asarray(vector).ravel()[self.slices[key]])

    def set(self, vector: np.ndarray, key, value) -> None:
        """Write ``value`` into block ``key`` of ``vector`` (in place)."""
        vector[self.slices[key]] = np.ravel(value)

    def has(self, key) -> bool:
        """Whether ``key`` is a block of this layout."""
        return key in self.slices


class _Builder:
    """Accumulates named symbolic blocks into one vector and its layout."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.blocks: list = []
        self.slices: dict = {}
        self.size = 0

    def add(self, key, size: int, expr: ca.MX | None = None) -> ca.MX:
        if expr is None:
            expr = ca.MX.sym(f"{self.prefix}_{'_'.join(str(k) for k in (key if isinstance(key, tuple) else (key,)))}", size)
        self.slices[key] = slice(self.size, self.size + size)
        self.size += size
        self.blocks.append(expr)
        return expr

    def vector(self) -> ca.MX:
        return ca.vertcat(*self.blocks) if self.blocks else ca.MX(0, 1)

    def layout(self) -> VectorLayout:
        return VectorLayout(slices=dict(self.slices), size=self.size)


def rotation_xyz(angles) -> ca.MX:
    """``Rz(c) Ry(b) Rx(a)`` for ``angles = (a, b, c)`` [rad] (symbolic or numeric)."""
    a, b, c = angles[0], angles[1], angles[2]
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(a), -ca.sin(a)), ca.horzcat(0, ca.sin(a), ca.cos(a)))
    ry = ca.vertcat(ca.horzcat(ca.cos(b), 0, ca.sin(b)), ca.horzcat(0, 1, 0), ca.horzcat(-ca.sin(b), 0, ca.cos(b)))
    rz = ca.vertcat(ca.horzcat(ca.cos(c), -ca.sin(c), 0), ca.horzcat(ca.sin(c), ca.cos(c), 0), ca.horzcat(0, 0, 1))
    return ca.mtimes(rz, ca.mtimes(ry, rx))


def rotation_matrix(angles) -> np.ndarray:
    """Numeric ``Rz(c) Ry(b) Rx(a)`` (3, 3) for ``angles = (a, b, c)`` [rad]."""
    a, b, c = (float(v) for v in angles)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def symbolic_next_locked_lengths(
    old_engaged: Layout,
    old_locked: dict,
    rod_lengths_sub,
    new_portions: tuple[Portion, ...],
) -> dict:
    """The symbolic twin of :func:`tdcr_nlp.analysis.sequence.next_locked_lengths`.

    ``rod_lengths_sub`` is ``(n_b, n)`` (the ``rod_lengths`` Function's output, column ``j-1`` for subsegment
    ``j``); ``old_locked`` maps the old portions to ``(n_b, 1)`` expressions. Works on MX, SX and DM.
    """
    def span(portion: Portion):
        return ca.sum2(rod_lengths_sub[:, portion[0] : portion[1]])

    result = {}
    for portion in new_portions:
        p, q = portion
        if p in old_engaged and q in old_engaged:
            inside = [ell for (a, b), ell in old_locked.items() if p <= a and b <= q]
            result[portion] = sum(inside[1:], inside[0]) if inside else span(portion) * 0
            continue
        parent = next(((a, b) for (a, b) in old_locked if a <= p and q <= b), None)
        if parent is not None:
            result[portion] = old_locked[parent] * span(portion) / span(parent)
        else:
            result[portion] = span(portion)
    return result


@dataclass(frozen=True)
class SequenceNlpSpec:
    """What one NLP build covers (hashable: it keys the build cache).

    Attributes
    ----------
    robot : Robot
        A :func:`~tdcr_nlp.model.problem.geometry_key` robot whose ``lock_disks`` hold every lock used.
    model : ModelOptions
    sequences : tuple of tuple of tuple of int
        Engaged locks of every step of every sequence.
    free_tensions : bool
        Tensions are unknowns (planning, same shape) or NLP parameters (calibration).
    fit_youngs_modulus, fit_rotation : bool
        ``E`` and the measurement rotation angles are unknowns (calibration).
    gravity_in_measurement_frame : bool
        Gravity is given in the measurement frame and enters the model as ``R^T g``.
    compliance : bool
        Build the ``log CMI`` term of sequence 0's final step.
    compliance_form : str
        ``solve`` or ``lifted`` (module docstring).
    """

    robot: Robot
    model: ModelOptions
    sequences: tuple[tuple[Layout, ...], ...]
    free_tensions: bool = True
    fit_youngs_modulus: bool = False
    fit_rotation: bool = False
    gravity_in_measurement_frame: bool = False
    compliance: bool = False
    compliance_form: str = "solve"

    def __post_init__(self) -> None:
        if not self.sequences or any(len(s) == 0 for s in self.sequences):
            raise ModelError("every sequence needs at least one step")
        if self.compliance_form not in COMPLIANCE_FORMS:
            raise ModelError(f"compliance_form must be one of {COMPLIANCE_FORMS}; got {self.compliance_form!r}")


@dataclass(frozen=True, eq=False)
class SequenceNlp:
    """A built full-space NLP (see the module docstring).

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``ca.nlpsol``.
    variables, parameters, constraints : VectorLayout
        Keys: variables ``("x", s, e)``, ``("tau", s, e)``, ``"E"``, ``"angles"``, ``"S"``; parameters
        ``("tensions", s, e)`` (fixed tensions), ``("wrenches", s, e)``, ``("friction_direction", s, e)``,
        ``"gravity"``, ``"disk_masses"``, ``"youngs_modulus"`` (E_ref), ``"angles"`` (fixed rotation),
        ``("targets", s)`` (3 (n+1), disk-major), ``("weights", s)`` (n+1), ``"direction_target"``,
        ``"w_shape"``, ``"w_direction"``, ``"w_effort"``, ``"w_cmi"``; constraints ``("equilibrium", s, e)``,
        ``("distance", s)`` (n+1), ``"sensitivity"``.
    problems : dict
        ``(s, e) -> StaticsProblem`` (``e = 0`` the rest state where it is an unknown).
    steps : dict
        ``s -> tuple of step indices`` present (0 included where the rest state is an unknown).
    tension_scale : float
        ``tau_s`` [N].
    positions : ca.Function
        ``(w, p) -> (3, (n+1) S)`` model disk positions [m] of every sequence's final step, base frame.
    cmi : ca.Function or None
        ``(w, p) -> CMI`` of sequence 0's final step.
    build_time_s : float
    """

    spec: SequenceNlpSpec
    nlp: dict
    variables: VectorLayout
    parameters: VectorLayout
    constraints: VectorLayout
    problems: dict
    steps: dict
    tension_scale: float
    positions: ca.Function
    cmi: ca.Function | None
    build_time_s: float

    @property
    def n_w(self) -> int:
        """Number of decision variables."""
        return self.variables.size

    def variable_bounds(self, max_tension: float, youngs_bounds: tuple[float, float] = (0.2, 5.0), angle_bound: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """Simple bounds: ``0 <= tau <= max_tension`` [N], ``|kappa L| <= 50``, ``E / E_ref`` in
        ``youngs_bounds``, ``|angle| <= angle_bound`` [rad]; everything else free."""
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        for key, sl in self.variables.slices.items():
            if isinstance(key, tuple) and key[0] == "tau":
                lbx[sl], ubx[sl] = 0.0, max_tension / self.tension_scale
            elif isinstance(key, tuple) and key[0] == "x":
                n_q = self.problems[key[1:]].n_q
                lbx[sl.start : sl.start + n_q] = -CURVATURE_BOUND
                ubx[sl.start : sl.start + n_q] = CURVATURE_BOUND
            elif key == "E":
                lbx[sl], ubx[sl] = youngs_bounds
            elif key == "angles":
                lbx[sl], ubx[sl] = -angle_bound, angle_bound
        return lbx, ubx

    def constraint_bounds(self, distance_tolerance: float | None = None, sequences: tuple[int, ...] = (0,), weights: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Equalities for equilibrium (and sensitivities); per-disk distances ``<= tolerance`` [m] on the disks of
        ``sequences`` with a positive weight (``weights[s]``, (n+1,)) when a tolerance is given, else free."""
        lbg = np.zeros(self.constraints.size)
        ubg = np.zeros(self.constraints.size)
        length = self.spec.robot.length
        for key, sl in self.constraints.slices.items():
            if isinstance(key, tuple) and key[0] == "distance":
                lbg[sl] = -np.inf
                ubg[sl] = np.inf
                if distance_tolerance is not None and key[1] in sequences:
                    active = np.ones(sl.stop - sl.start, bool) if weights is None else np.asarray(weights[key[1]]) > 0
                    bound = ubg[sl]
                    bound[active] = (distance_tolerance / length) ** 2
                    ubg[sl] = bound
        return lbg, ubg


def _assemble(problem: StaticsProblem, base: np.ndarray, overrides: dict) -> ca.MX:
    """The parameter vector of ``problem``: numeric ``base`` with symbolic blocks ``overrides``."""
    pieces = []
    for name, sl in sorted(problem.layout.slices.items(), key=lambda item: item[1].start):
        if sl.stop == sl.start:
            continue
        pieces.append(overrides[name] if name in overrides else ca.MX(ca.DM(base[sl])))
    return ca.vertcat(*pieces)


_TIP_CACHE: dict = {}


def tip_compliance_function(problem: StaticsProblem) -> ca.Function:
    """SX Function ``(x, p) -> (C_t, J, J_f, J_tip)`` of a problem's core (cached per core).

    ``J = dr/dx``, ``J_f = dr/df_tip`` (tip force entries of the ``wrenches`` block), ``J_tip = dO_n/dx`` and the
    translational tip compliance ``C_t = -J_tip J^{-1} J_f`` [m/N] (symbolic linear solve).
    """
    core = problem.core
    if id(core) not in _TIP_CACHE:
        n = problem.robot.n_disks
        x = ca.SX.sym("x", core.n_x)
        p = ca.SX.sym("p", core.layout.size)
        r = core.functions["residual"](x, p)
        start = core.layout.slices["wrenches"].start + 6 * (n - 1)
        force = p[start : start + 3]
        pose = core.functions["tip_pose_jacobian"](x)[0]
        j_x, j_f, j_tip = ca.jacobian(r, x), ca.jacobian(r, force), ca.jacobian(pose[0:3], x)
        c_t = -ca.mtimes(j_tip, ca.solve(j_x, j_f))
        function = ca.Function(
            "tip_compliance", [x, p], [c_t, j_x, j_f, j_tip], ["x", "p"], ["C_t", "J", "J_f", "J_tip"]
        )
        _TIP_CACHE[id(core)] = (core, function)
    return _TIP_CACHE[id(core)][1]


def _det3(m) -> ca.MX:
    return (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


@lru_cache(maxsize=32)
def build_sequence_nlp(spec: SequenceNlpSpec) -> SequenceNlp:
    """Build the full-space NLP of ``spec`` (cached; see the module docstring)."""
    start = time.perf_counter()
    robot, model = spec.robot, spec.model
    n, n_t, n_b = robot.n_disks, len(robot.tendons), robot.n_rods
    length = robot.length
    tension_scale = robot.ninety_degree_tension()
    w = _Builder("w")
    par = _Builder("p")
    con = _Builder("g")

    # global parameters and unknowns
    gravity_par = par.add("gravity", 3)
    disk_masses = par.add("disk_masses", n)
    youngs_ref = par.add("youngs_modulus", 1)
    if spec.fit_rotation:
        angles = w.add("angles", 3)
    else:
        angles = par.add("angles", 3)
    if spec.fit_youngs_modulus:
        youngs = youngs_ref * w.add("E", 1)
    else:
        youngs = youngs_ref
    rotation = rotation_xyz(angles)
    gravity = ca.mtimes(rotation.T, gravity_par) if spec.gravity_in_measurement_frame else gravity_par
    w_shape = par.add("w_shape", 1)
    w_direction = par.add("w_direction", 1)
    w_effort = par.add("w_effort", 1)
    w_cmi = par.add("w_cmi", 1)
    direction_target = par.add("direction_target", 3)

    problems, steps_present = {}, {}
    objective_shape, objective_effort = 0, 0
    finals = []
    equilibrium = []
    for s, sequence in enumerate(spec.sequences):
        layouts = [tuple(sorted(set(layout))) for layout in sequence]
        needs_rest = bool(locked_portions(layouts[0]))
        indices = ([0] if needs_rest else []) + list(range(1, len(layouts) + 1))
        steps_present[s] = tuple(indices)
        previous_engaged: Layout = ()
        previous_locked: dict = {}
        previous_q = None  # curvatures of the previous step (its rod lengths lock the new portions)
        for e in indices:
            engaged = () if e == 0 else layouts[e - 1]
            problem = build_statics_problem(robot, model, engaged)
            problems[(s, e)] = problem
            z = w.add(("x", s, e), problem.n_x)
            x = z * ca.DM(problem.x_scale)
            if e == 0:
                tensions = ca.MX.zeros(n_t)
            elif spec.free_tensions:
                tensions = tension_scale * w.add(("tau", s, e), n_t)
                objective_effort = objective_effort + ca.sumsqr(tensions / tension_scale)
            else:
                tensions = par.add(("tensions", s, e), n_t)
            wrenches = par.add(("wrenches", s, e), 6 * n) if e > 0 else ca.MX.zeros(6 * n)
            friction = par.add(("friction_direction", s, e), n_t) if e > 0 else ca.MX.ones(n_t)
            portions = problem.portions
            if portions:
                rod_sub = problems[(s, e - 1)].rod_lengths(previous_q)
                locked = symbolic_next_locked_lengths(previous_engaged, previous_locked, rod_sub, portions)
                locked_vector = ca.vertcat(*[locked[pq] for pq in portions])
            else:
                locked, locked_vector = {}, ca.MX(0, 1)
            overrides = {
                "tensions": tensions,
                "wrenches": wrenches,
                "friction_direction": friction,
                "gravity": gravity,
                "disk_masses": disk_masses,
                "youngs_modulus": youngs,
            }
            if portions:
                overrides["locked_lengths"] = locked_vector
            p_step = _assemble(problem, problem.parameters(np.zeros(n_t)), overrides)
            residual = problem.residual(x, p_step)
            equilibrium.append(con.add(("equilibrium", s, e), problem.n_x, residual))
            previous_engaged, previous_locked, previous_q = engaged, locked, x[: problem.n_q]
            last = (problem, x, p_step)
        finals.append(last)
        problem, x, _ = last
        frames = problem.disk_frames(x)
        positions = frames[0:3, list(range(3, 4 * (n + 1), 4))]  # (3, n+1)
        targets = ca.reshape(par.add(("targets", s), 3 * (n + 1)), 3, n + 1)
        weights = par.add(("weights", s), n + 1)
        error = ca.mtimes(rotation.T, targets) - positions
        squared = ca.sum1(error * error).T / length**2  # (n+1, 1)
        con.add(("distance", s), n + 1, squared)
        objective_shape = objective_shape + ca.dot(weights, squared)
    # tip axis of sequence 0
    problem0, x0, p0 = finals[0]
    frames0 = problem0.disk_frames(x0)
    tip_axis = frames0[0:3, 4 * n + 2]
    objective_direction = ca.sumsqr(tip_axis - direction_target)

    cmi_function = None
    objective_cmi = 0
    if spec.compliance:
        c_t, j_x, j_f, j_tip = tip_compliance_function(problem0)(x0, p0)
        if spec.compliance_form == "lifted":
            s_scaled = w.add("S", problem0.n_x * 3)
            # dx/df in x units: scale rows by x_scale and columns by L / tau_s (m per N scale)
            s_unit = length / tension_scale
            sensitivity = ca.reshape(s_scaled, problem0.n_x, 3) * ca.repmat(ca.DM(problem0.x_scale), 1, 3) * s_unit
            con.add("sensitivity", problem0.n_x * 3, ca.vec(ca.mtimes(j_x, sensitivity) + j_f))
            c_t = ca.mtimes(j_tip, sensitivity)
        det = _det3(c_t)
        cmi_expr = ca.sqrt(det * det)
        objective_cmi = 0.5 * ca.log(det * det + 1e-300)
        cmi_function = ca.Function("cmi", [w.vector(), par.vector()], [cmi_expr], ["w", "p"], ["cmi"])

    f = w_shape * objective_shape + w_direction * objective_direction + w_effort * objective_effort + w_cmi * objective_cmi
    w_vec, p_vec, g_vec = w.vector(), par.vector(), con.vector()
    final_positions = ca.horzcat(*[fin[0].disk_frames(fin[1])[0:3, list(range(3, 4 * (n + 1), 4))] for fin in finals])
    positions_function = ca.Function("final_disk_positions", [w_vec, p_vec], [final_positions], ["w", "p"], ["positions"])
    return SequenceNlp(
        spec=spec,
        nlp={"x": w_vec, "p": p_vec, "f": f, "g": g_vec},
        variables=w.layout(),
        parameters=par.layout(),
        constraints=con.layout(),
        problems=problems,
        steps=steps_present,
        tension_scale=tension_scale,
        positions=positions_function,
        cmi=cmi_function,
        build_time_s=time.perf_counter() - start,
    )


def nlp_spec(
    robot: Robot,
    model: ModelOptions,
    sequences,
    **flags,
) -> SequenceNlpSpec:
    """A :class:`SequenceNlpSpec` whose robot is the geometry key with every used lock disk."""
    used = sorted({lock for sequence in sequences for layout in sequence for lock in layout})
    key = geometry_key(robot)
    from dataclasses import replace

    key = replace(key, lock_disks=tuple(used))
    seqs = tuple(tuple(tuple(sorted(set(layout))) for layout in sequence) for sequence in sequences)
    return SequenceNlpSpec(robot=key, model=model, sequences=seqs, **flags)
