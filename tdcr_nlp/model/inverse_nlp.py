"""Inverse problems on locking sequences as one full-space NLP (the symbolic construction; model layer).

Unknowns (all scaled to order one): the equilibria ``x_{s,e}`` of every step ``e`` of every sequence ``s``
(``z = x / x_scale``: curvatures times ``L``, internal moments over ``E I_total / L``) and, as chosen at build
time, each step's actuator tensions ``tau_{s,e} = tau_s z_tau`` (``tau_s`` the 90-degree tension of seed VI-C),
Young's modulus ``E = E_ref z_E`` and the measurement rotation angles ``(a, b, c)`` [rad],
``R_meas_base = Rz(c) Ry(b) Rx(a)`` (measured points ``m = R O``). A rest state ``x_{s,0}`` (no tension,
gravity acting) is an unknown only where step 1 already has a locked portion (whose locked lengths are the
rest shape's rod lengths).

Constraints:

* equilibrium of every step, ``r(x_{s,e}, p_{s,e}) = 0`` (the forward model's dimensionless residual), where
  the locked lengths ``ell*_{s,e}`` inside ``p_{s,e}`` are symbolic functions of the previous step's unknowns,
  by the one rule :func:`tdcr_nlp.model.layout.locked_length_rules` (docs/model.md section 7): a portion
  whose two ends were engaged in step ``e-1`` sums the old ``ell*`` it spans, a portion inside an old portion
  splits that ``ell*`` in proportion to ``rod_lengths(q_{s,e-1})``, every other portion takes
  ``rod_lengths(q_{s,e-1})`` summed over its subsegments;
* per-disk squared distances ``|R^T m_{s,j} - O_{s,j}|^2 / L^2`` of every sequence's final step and the tip-axis
  distance ``|z_tip - z*|^2`` of sequence 0 (bounded above by the caller: ``inf`` for no constraint,
  ``(tol / L)^2`` for a shape tolerance);
* with ``compliance_form="lifted"``, the sensitivity equations below.

Objective (the weights are NLP parameters, so one build serves every phase)::

    f = w_shape sum_{s,j} W_{s,j} |R^T m_{s,j} - O_{s,j}|^2 / L^2     (measured/target disk positions m)
      + w_dir |z_tip - z*|^2                                         (tip axis of sequence 0)
      + w_effort sum_{s,e,k} (tau_{s,e,k} / tau_s)^2
      + w_cmi log CMI                                                (final step of sequence 0)

``CMI = |det C_t|`` with ``C_t = -(dO_n/dx) (dr/dx)^{-1} (dr/df_tip)`` the translational tip compliance by the
implicit-function theorem (docs/model.md section 11; the product of the singular values of a 3x3 matrix is the
absolute value of its determinant). ``compliance_form="solve"``: the inverse is a linear solve, by an LU at
evaluation time in ``nlp["f"]`` and symbolic in :meth:`SequenceNlp.differentiable_nlp`; ``"lifted"``:
``S = dx/df_tip`` is an unknown with the linear constraints ``(dr/dx) S + dr/df_tip = 0``.

Lock layouts are NLP parameters (the portion masks and clamp flags of each step, as in the forward model), so
one build serves every sequence with the same *signature*: per step, the number of portions and the rule that
gives each portion's locked lengths (``new``, ``sum`` of old portions, ``split`` of an old portion).

Only this package creates CasADi symbols; the analysis layer gets the NLP dict, the blocks of its vectors and
numeric helper Functions from :class:`SequenceNlp`.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass, replace
from typing import Any
from functools import lru_cache

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.layout import Layout
from tdcr_nlp.model.layout import LockedLengthRule as Rule
from tdcr_nlp.model.layout import layout_masks, locked_length_rules, locked_portions  # noqa: F401 (part of this API)
from tdcr_nlp.model.parameters import VectorBlocks
from tdcr_nlp.model.problem import ModelOptions, StaticsCore, build_core, geometry_key
from tdcr_nlp.model.rotations import rotation_xyz
from tdcr_nlp.model.tip_compliance import (det3, log_cmi, log_cmi_function, tip_compliance_function,
                                           tip_compliance_gradient_function)
from tdcr_nlp.robot import Robot

COMPLIANCE_FORMS = ("solve", "lifted")
CURVATURE_BOUND = 50.0  # bound on |kappa L| (keeps kappa < 1/r_b, where the rod factor is finite)


# ------------------------------------------------------------------------------------------- vector blocks
class _Builder:
    """Accumulates named blocks (new MX symbols or given expressions) into one vector and its :class:`VectorBlocks`."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.blocks: list = []
        self.slices: dict = {}
        self.size = 0

    def add(self, key, size: int, expr: ca.MX | None = None) -> ca.MX:
        if expr is None:
            name = "_".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
            expr = ca.MX.sym(f"{self.prefix}_{name}", size)
        self.slices[key] = slice(self.size, self.size + size)
        self.size += size
        self.blocks.append(expr)
        return expr

    def vector(self) -> ca.MX:
        return ca.vertcat(*self.blocks) if self.blocks else ca.MX(0, 1)

    def named_blocks(self) -> VectorBlocks:
        return VectorBlocks(slices=dict(self.slices), size=self.size)


# ------------------------------------------------------------------------------------------ locked lengths
def apply_locked_length_rules(rules: tuple[Rule, ...], old_locked_lengths: list, rod_lengths_sub, new_masks: list,
                              old_masks: list) -> list:
    """Locked lengths ``(n_b, 1)`` of each new portion (MX, SX or DM), from :func:`locked_length_rules`.

    ``rod_lengths_sub`` is the ``(n_b, n)`` output of the ``rod_lengths`` Function at step e-1's curvatures;
    ``new_masks[i]`` / ``old_masks[k]`` are the ``(n, 1)`` subsegment masks of the new / old portions.
    """
    out = []
    for i, rule in enumerate(rules):
        span = ca.mtimes(rod_lengths_sub, new_masks[i])
        if rule[0] == "sum":
            terms = [old_locked_lengths[k] for k in rule[1]]
            out.append(sum(terms[1:], terms[0]))
        elif rule[0] == "split":
            parent_span = ca.mtimes(rod_lengths_sub, old_masks[rule[1]])
            out.append(old_locked_lengths[rule[1]] * span / parent_span)
        else:
            out.append(span)
    return out


def sequence_signature(layouts) -> tuple:
    """The structure of a sequence of lock layouts: ``(needs_rest, ((n_portions, rules), ...))``."""
    layouts = [tuple(sorted(set(layout))) for layout in layouts]
    needs_rest = bool(locked_portions(layouts[0]))
    steps = []
    old_layout: Layout = ()
    old_portions: tuple = ()
    for layout in layouts:
        portions = locked_portions(layout)
        steps.append((len(portions), locked_length_rules(old_layout, old_portions, portions)))
        old_layout, old_portions = layout, portions
    return (needs_rest, tuple(steps))


def curvature_count(core: StaticsCore) -> int:
    """Number of curvature unknowns of a core (the rest of ``x`` are internal moments)."""
    return core.n_x - core.n_moment_components * core.n_portions - core.n_holes


# ------------------------------------------------------------------------------------------ the NLP
_GN_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per NLP while it lives (not by id())
_GRADIENT_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per NLP: adjoint -> Function
_DIFFERENTIABLE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per NLP, like _GN_CACHE
_EXPANDED_G_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per NLP, like _GN_CACHE
_JAC_G_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per NLP, like _GN_CACHE


@dataclass(frozen=True)
class SequenceNlpSpec:
    """What one NLP build covers (hashable: it keys the build cache).

    Attributes
    ----------
    robot : Robot
        A :func:`~tdcr_nlp.model.problem.geometry_key` robot (masses and lock layouts are parameters).
    model : ModelOptions
    signatures : tuple
        :func:`sequence_signature` of every sequence.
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
    signatures: tuple
    free_tensions: bool = True
    fit_youngs_modulus: bool = False
    fit_rotation: bool = False
    gravity_in_measurement_frame: bool = False
    compliance: bool = False
    compliance_form: str = "solve"

    def __post_init__(self) -> None:
        if not self.signatures or any(len(sig[1]) == 0 for sig in self.signatures):
            raise ModelError("every sequence needs at least one step")
        if self.compliance and not self.model.wrench_terms:
            raise ModelError("the CMI needs the tip-wrench terms: ModelOptions(wrench_terms=True)")
        if self.free_tensions and self.model.planar:
            raise ModelError("the planar reduction needs tensions symmetric about the x-z plane, which free tensions "
                             "do not keep")
        if self.compliance_form not in COMPLIANCE_FORMS:
            raise ModelError(f"compliance_form must be one of {COMPLIANCE_FORMS}; got {self.compliance_form!r}")
        if self.robot.rod_friction_coefficient > 0.0:
            raise ModelError("the inverse NLPs are not built for rod friction (docs/model.md section 3.5)")

    def constraint_spec(self) -> SequenceNlpSpec:
        """The spec of the NLP with the same unknowns, parameters and constraints ``g`` as this one's.

        With ``compliance_form="solve"`` the CMI enters the objective only, so the NLP without it has the same
        ``w``, ``p`` and ``g`` (built by the same code, expanded to the same SX): their IPOPT solvers can share
        the constraint Jacobian (:func:`tdcr_nlp.analysis.inverse.driver.ipopt_solver`). The lifted form adds
        unknowns and constraints: its own spec.
        """
        if self.compliance and self.compliance_form == "lifted":
            return self
        return replace(self, compliance=False, compliance_form="solve")


def nlp_spec(robot: Robot, model: ModelOptions, sequences, **flags) -> SequenceNlpSpec:
    """The :class:`SequenceNlpSpec` of lock-layout ``sequences`` (one tuple of layouts per sequence)."""
    signatures = tuple(sequence_signature(sequence) for sequence in sequences)
    return SequenceNlpSpec(robot=geometry_key(robot), model=model, signatures=signatures, **flags)


@dataclass(frozen=True, eq=False)
class SequenceNlp:
    """A built full-space NLP (see the module docstring).

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``ca.nlpsol``. A CMI term of the ``solve`` form takes ``C_t`` from an LU at
        evaluation time (:func:`~tdcr_nlp.model.tip_compliance.log_cmi_function`), so ``f`` is not expanded:
        :meth:`differentiable_nlp` is the form a solver that differentiates it gets.
    variables, parameters, constraints : VectorBlocks
        Variables ``("x", s, e)`` (scaled), ``("tau", s, e)`` (over ``tension_scale``), ``"E"`` (over
        ``E_ref``), ``"angles"`` [rad], ``"S"``; parameters ``("tensions", s, e)`` [N] (fixed tensions),
        ``("wrenches", s, e)`` (n, 6 row-major), ``("friction_direction", s, e)``, ``("portion_masks", s, e)``,
        ``("clamped", s, e)``, ``"gravity"``, ``"disk_masses"``, ``"friction_coefficient"``,
        ``"youngs_modulus"`` (``E_ref`` [Pa]),
        ``"angles"`` (fixed rotation), ``("targets", s)`` (3 (n+1), disk-major [m]), ``("weights", s)`` (n+1),
        ``"direction_target"``, ``"w_shape"``, ``"w_direction"``, ``"w_effort"``, ``"w_cmi"``;
        constraints ``("equilibrium", s, e)``, ``("distance", s)`` (n+1), ``"direction"`` (1), ``"sensitivity"``.
    cores : dict
        ``(s, e) -> StaticsCore`` (``e = 0`` the rest state where it is an unknown).
    steps : dict
        ``s -> tuple of step indices`` present.
    tension_scale : float
        ``tau_s`` [N].
    positions : ca.Function
        ``(w, p) -> (3, (n+1) S)`` disk positions [m] of every sequence's final step, base frame.
    cmi : ca.Function or None
        ``(w, p) -> CMI`` of sequence 0's final step.
    shape_residuals : ca.MX
        ``vec(sqrt(W_s) (R^T m_s - O_s)) / L`` of every sequence (least-squares residuals).
    sensitivity_start : ca.Function or None
        ``(w, p) -> S`` (lifted form): the sensitivity unknowns consistent with ``w``'s equilibria (a start).
    cmi_objective : tuple or None
        ``(f without the CMI term, w_cmi, x, p, core)`` of sequence 0's final step (``solve`` form with a CMI
        term): what :meth:`objective_gradient_function` differentiates and :meth:`differentiable_nlp` rebuilds
        with the symbolic solve.
    """

    spec: SequenceNlpSpec
    nlp: dict
    variables: VectorBlocks
    parameters: VectorBlocks
    constraints: VectorBlocks
    cores: dict
    steps: dict
    tension_scale: float
    positions: ca.Function
    cmi: ca.Function | None
    build_time_s: float
    shape_residuals: ca.MX | None = None
    sensitivity_start: ca.Function | None = None
    cmi_objective: tuple | None = None

    @property
    def n_w(self) -> int:
        """Number of decision variables."""
        return self.variables.size

    def equilibrium_rows(self) -> np.ndarray:
        """Indices (int, in constraint order) of the equilibrium constraints ``("equilibrium", s, e)`` in ``g``."""
        return np.concatenate([np.arange(self.constraints.slices[key].start, self.constraints.slices[key].stop)
                               for key in self.constraints.keys("equilibrium")]).astype(int)

    def objective_gradient_function(self, adjoint: ca.Function | None = None) -> ca.Function | None:
        """``(x, p) -> (f, grad_f_x)``: the objective and its exact gradient in ``w``, the CMI term's by its adjoint
        (:func:`tip_compliance_gradient_function`, chained to ``w`` by one reverse sweep through the final step's
        ``x`` and ``p``), in the signature of ``ca.nlpsol``'s ``grad_f`` option; None without a CMI term in the
        ``solve`` form. An MX Function (its linear solves run at evaluation time, so it is not expanded); the
        gradient equals CasADi's reverse mode through :meth:`differentiable_nlp`'s ``f`` to rounding, and ``f``
        equals ``nlp["f"]`` bit for bit (the same LU solve). ``adjoint``: the final core's
        :func:`~tdcr_nlp.model.tip_compliance.tip_compliance_adjoint_function` as given (e.g. its compiled twin;
        the same values), None: built. Cached per NLP and ``adjoint``."""
        if self.cmi_objective is None:
            return None
        per_nlp = _GRADIENT_CACHE.setdefault(self, {})
        slot = None if adjoint is None else hash(adjoint)
        if slot not in per_nlp:
            rest, w_cmi, x_final, p_final, core = self.cmi_objective
            w = self.nlp["x"]
            gradient = tip_compliance_gradient_function(core, self.spec.robot.n_disks, adjoint)
            phi, phi_x, phi_p = gradient(x_final, p_final)
            chained = ca.jtimes(ca.vertcat(x_final, p_final), w, ca.vertcat(phi_x, phi_p), True)
            per_nlp[slot] = ca.Function(
                "nlp_grad_f", [w, self.nlp["p"]], [rest + w_cmi * phi, ca.gradient(rest, w) + w_cmi * chained],
                ["x", "p"], ["f", "grad_f_x"])
        return per_nlp[slot]

    def cmi_core(self) -> StaticsCore | None:
        """The core of the step whose CMI the objective holds (``solve`` form), else None."""
        return None if self.cmi_objective is None else self.cmi_objective[4]

    def differentiable_nlp(self) -> dict:
        """``nlp`` in a form CasADi can expand to SX and differentiate (for solvers that differentiate the objective:
        an exact Hessian, ``cmi_gradient="automatic"``): ``nlp`` itself, except that a CMI term of the ``solve`` form
        takes ``C_t`` from :func:`tip_compliance_function`'s symbolic linear solve instead of ``nlp["f"]``'s LU at
        evaluation time (the same objective to rounding). Built on first use (about 0.4 s at 16 disks), cached per
        NLP."""
        if self.cmi_objective is None:
            return self.nlp
        if self not in _DIFFERENTIABLE_CACHE:
            rest, w_cmi, x_final, p_final, core = self.cmi_objective
            det = det3(tip_compliance_function(core, self.spec.robot.n_disks)(x_final, p_final)[0])
            _DIFFERENTIABLE_CACHE[self] = dict(self.nlp, f=rest + w_cmi * log_cmi(det))
        return _DIFFERENTIABLE_CACHE[self]

    def _expanded_constraints(self) -> ca.Function:
        """The constraints as an SX Function ``(x, p) -> g`` (``g`` expanded, as ``expand`` makes it); cached."""
        if self not in _EXPANDED_G_CACHE:
            _EXPANDED_G_CACHE[self] = ca.Function("nlp_g_expanded", [self.nlp["x"], self.nlp["p"]], [self.nlp["g"]],
                                                  ["x", "p"], ["g"]).expand()
        return _EXPANDED_G_CACHE[self]

    def evaluated_nlp(self) -> dict:
        """``{"x", "p", "f", "g"}`` for a solver given every derivative it needs (``grad_f``, ``jac_g``, no
        Hessian): ``g`` the expanded SX of the constraints, ``f`` as ``nlp`` has it (MX; its CMI term's LU solve
        runs at evaluation time, see :meth:`differentiable_nlp`)."""
        w, p = self.nlp["x"], self.nlp["p"]
        return {"x": w, "p": p, "f": self.nlp["f"], "g": self._expanded_constraints()(w, p)}

    def constraint_jacobian_function(self) -> ca.Function:
        """``nlp_jac_g(x, p) -> (g, jac_g_x)``: the SX Jacobian of the expanded constraints (what ``ca.nlpsol``
        builds from them with ``expand``); built on first use, cached per NLP."""
        if self not in _JAC_G_CACHE:
            w, p = ca.SX.sym("x", self.n_w), ca.SX.sym("p", self.parameters.size)
            g = self._expanded_constraints()(w, p)
            _JAC_G_CACHE[self] = ca.Function("nlp_jac_g", [w, p], [g, ca.jacobian(g, w)], ["x", "p"],
                                             ["g", "jac_g_x"])
        return _JAC_G_CACHE[self]

    def gauss_newton_function(self) -> ca.Function:
        """``(w, p) -> (g_eq, dg_eq/dw, e, de/dw)``: the equilibrium constraints (rows :meth:`equilibrium_rows` of
        ``g``), the least-squares residuals and their exact Jacobians.

        ``e = vec(sqrt(W_s) (R^T m_s - O_s)) / L`` over every sequence (so ``sum e^2`` is the ``w_shape`` term).
        Expanded to SX once per NLP (cached); for Gauss-Newton with implicit-function sensitivities. Only the
        equilibrium rows are differentiated (the distance and direction rows are not used there): the same
        values as those rows of the full ``jacobian(g, w)``, about a third less to build
        (docs/benchmarks.md, "Inverse commands: where the time goes").
        """
        if self not in _GN_CACHE:
            assert self.shape_residuals is not None  # set by build_sequence_nlp
            outer = ca.Function("gn_outer", [self.nlp["x"], self.nlp["p"]],
                                [self.nlp["g"], self.shape_residuals]).expand()
            w = ca.SX.sym("w", self.n_w)
            p = ca.SX.sym("p", self.parameters.size)
            g, e = outer(w, p)
            g_eq = g[[int(i) for i in self.equilibrium_rows()]]
            function = ca.Function(
                "gauss_newton", [w, p], [g_eq, ca.jacobian(g_eq, w), e, ca.jacobian(e, w)], ["w", "p"],
                ["g_eq", "J_eq", "e", "J_e"]
            )
            _GN_CACHE[self] = function
        return _GN_CACHE[self]

    def x_scale(self, s: int, e: int) -> np.ndarray:
        """Scale of the unknowns of step ``(s, e)``."""
        return self.cores[(s, e)].x_scale

    def base_parameters(self, robot: Robot, youngs_modulus: float | None = None) -> np.ndarray:
        """A parameter vector with the robot's disk masses, friction coefficient, ``E_ref`` and all-pull friction
        directions (``robot`` is the full description, not the geometry key the NLP was built for)."""
        p = np.zeros(self.parameters.size)
        self.parameters.set(p, "disk_masses", robot.disk_masses)
        self.parameters.set(p, "friction_coefficient", robot.friction_coefficient)
        self.parameters.set(p, "youngs_modulus", robot.youngs_modulus if youngs_modulus is None else youngs_modulus)
        for key in self.parameters.keys("friction_direction"):
            self.parameters.set(p, key, np.ones(len(robot.tendons)))
        return p

    def set_layouts(self, p: np.ndarray, sequences) -> None:
        """Write the portion masks and clamp flags of lock-layout ``sequences`` into ``p`` (in place).

        Raises ``ModelError`` if a sequence's signature differs from the one this NLP was built for.
        """
        n = self.spec.robot.n_disks
        for s, sequence in enumerate(sequences):
            if sequence_signature(sequence) != self.spec.signatures[s]:
                raise ModelError(f"sequence {s} {list(sequence)} does not have the signature this NLP was built for")
            for e, layout in enumerate(sequence, start=1):
                masks, clamped = layout_masks(tuple(sorted(set(layout))), n)
                if self.parameters.has(("portion_masks", s, e)):
                    self.parameters.set(p, ("portion_masks", s, e), masks)
                self.parameters.set(p, ("clamped", s, e), clamped)

    def variable_bounds(self, max_tension: float, youngs_bounds: tuple[float, float] = (0.2, 5.0),
                        angle_bound: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """``0 <= tau <= max_tension`` [N], ``|kappa L| <= 50``, ``E / E_ref`` in ``youngs_bounds``,
        ``|angle| <= angle_bound`` [rad]; everything else free."""
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        for key, sl in self.variables.slices.items():
            if isinstance(key, tuple) and key[0] == "tau":
                lbx[sl], ubx[sl] = 0.0, max_tension / self.tension_scale
            elif isinstance(key, tuple) and key[0] == "x":
                n_q = curvature_count(self.cores[key[1:]])
                lbx[sl.start : sl.start + n_q] = -CURVATURE_BOUND
                ubx[sl.start : sl.start + n_q] = CURVATURE_BOUND
            elif key == "E":
                lbx[sl], ubx[sl] = youngs_bounds
            elif key == "angles":
                lbx[sl], ubx[sl] = -angle_bound, angle_bound
        return lbx, ubx

    def constraint_bounds(
        self,
        distance_tolerance: float | None = None,
        weights: np.ndarray | None = None,
        direction_tolerance: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Equalities for equilibrium and sensitivities. With ``distance_tolerance`` [m], the disks of sequence 0
        with a positive entry in ``weights`` (n+1,) (all disks if None) must lie within it of their target;
        with ``direction_tolerance`` [rad], the tip axis within that angle of its target."""
        lbg = np.zeros(self.constraints.size)
        ubg = np.zeros(self.constraints.size)
        length = self.spec.robot.length
        for key, sl in self.constraints.slices.items():
            if (isinstance(key, tuple) and key[0] == "distance") or key == "direction":
                lbg[sl], ubg[sl] = -np.inf, np.inf
        if distance_tolerance is not None:
            sl = self.constraints.slices[("distance", 0)]
            active = np.ones(sl.stop - sl.start, bool) if weights is None else np.asarray(weights) > 0
            bound = np.full(sl.stop - sl.start, np.inf)
            bound[active] = (distance_tolerance / length) ** 2
            ubg[sl] = bound
        if direction_tolerance is not None:
            ubg[self.constraints.slices["direction"]] = (2.0 * math.sin(direction_tolerance / 2.0)) ** 2
        return lbg, ubg


def _assemble(core: StaticsCore, base: np.ndarray, overrides: dict) -> ca.MX:
    """A step's parameter vector: numeric ``base`` with symbolic blocks ``overrides``."""
    pieces = []
    for name, sl in sorted(core.parameter_blocks.slices.items(), key=lambda item: item[1].start):
        if sl.stop == sl.start:
            continue
        pieces.append(overrides[name] if name in overrides else ca.MX(ca.DM(base[sl])))
    return ca.vertcat(*pieces)


@lru_cache(maxsize=64)
def build_sequence_nlp(spec: SequenceNlpSpec) -> SequenceNlp:
    """Build the full-space NLP of ``spec`` (cached; see the module docstring)."""
    start = time.perf_counter()
    robot, model = spec.robot, spec.model
    n, n_t = robot.n_disks, len(robot.tendons)
    length = robot.length
    tension_scale = robot.ninety_degree_tension()
    w = _Builder("w")
    par = _Builder("p")
    con = _Builder("g")

    gravity_par = par.add("gravity", 3)
    disk_masses = par.add("disk_masses", n)
    friction_coefficient = par.add("friction_coefficient", 1)
    youngs_ref = par.add("youngs_modulus", 1)
    angles = w.add("angles", 3) if spec.fit_rotation else par.add("angles", 3)
    youngs = youngs_ref * w.add("E", 1) if spec.fit_youngs_modulus else youngs_ref
    rotation = rotation_xyz(angles)
    gravity = ca.mtimes(rotation.T, gravity_par) if spec.gravity_in_measurement_frame else gravity_par
    w_shape = par.add("w_shape", 1)
    w_direction = par.add("w_direction", 1)
    w_effort = par.add("w_effort", 1)
    w_cmi = par.add("w_cmi", 1)
    direction_target = par.add("direction_target", 3)

    cores, steps_present, finals, residual_blocks = {}, {}, [], []
    objective_shape: Any = 0  # a float, then MX sums
    objective_effort: Any = 0
    for s, (needs_rest, signature) in enumerate(spec.signatures):
        indices = ([0] if needs_rest else []) + list(range(1, len(signature) + 1))
        steps_present[s] = tuple(indices)
        old_locked_lengths: list = []
        old_masks: list = []
        previous: tuple[Any, Any] | None = None  # (core, x) of step e-1
        for e in indices:
            n_portions, rules = (0, ()) if e == 0 else signature[e - 1]
            core = build_core(robot, model, n_portions)
            cores[(s, e)] = core
            z = w.add(("x", s, e), core.n_x)
            x = z * ca.DM(core.x_scale)
            if e == 0:
                tensions = ca.MX.zeros(n_t)
                wrenches, friction = ca.MX.zeros(6 * n), ca.MX.ones(n_t)
                masks_flat, clamped = ca.MX(0, 1), ca.MX.zeros(n + 1)
            else:
                if spec.free_tensions:
                    tensions = tension_scale * w.add(("tau", s, e), n_t)
                    objective_effort = objective_effort + ca.sumsqr(tensions / tension_scale)
                else:
                    tensions = par.add(("tensions", s, e), n_t)
                wrenches = par.add(("wrenches", s, e), 6 * n)
                friction = par.add(("friction_direction", s, e), n_t)
                masks_flat = par.add(("portion_masks", s, e), n_portions * n) if n_portions else ca.MX(0, 1)
                clamped = par.add(("clamped", s, e), n + 1)
            masks = [masks_flat[i * n : (i + 1) * n] for i in range(n_portions)]
            overrides = {
                "tensions": tensions,
                "wrenches": wrenches,
                "friction_direction": friction,
                "gravity": gravity,
                "disk_masses": disk_masses,
                "friction_coefficient": friction_coefficient,
                "youngs_modulus": youngs,
                "clamped": clamped,
            }
            locked_lengths = []
            if n_portions:
                assert previous is not None  # a locked portion needs a step before it
                previous_core, previous_x = previous
                rod_sub = previous_core.functions["rod_lengths"](previous_x[: curvature_count(previous_core)])
                locked_lengths = apply_locked_length_rules(rules, old_locked_lengths, rod_sub, masks, old_masks)
                overrides["locked_lengths"] = ca.vertcat(*locked_lengths)
                overrides["portion_masks"] = masks_flat
            p_step = _assemble(core, core.parameter_blocks.pack(), overrides)
            con.add(("equilibrium", s, e), core.n_x, core.functions["residual"](x, p_step))
            old_locked_lengths, old_masks, previous = locked_lengths, masks, (core, x)
        assert previous is not None  # every sequence has a step
        finals.append((previous[0], previous[1], p_step))
        core, x, _ = finals[-1]
        positions = core.functions["disk_frames"](x)[0:3, list(range(3, 4 * (n + 1), 4))]  # (3, n+1)
        targets = ca.reshape(par.add(("targets", s), 3 * (n + 1)), 3, n + 1)
        weights = par.add(("weights", s), n + 1)
        error = ca.mtimes(rotation.T, targets) - positions
        squared = ca.sum1(error * error).T / length**2
        residual_blocks.append(ca.vec(error * ca.repmat(ca.sqrt(weights).T, 3, 1)) / length)
        con.add(("distance", s), n + 1, squared)
        objective_shape = objective_shape + ca.dot(weights, squared)

    core0, x0, p0 = finals[0]
    tip_axis = core0.functions["disk_frames"](x0)[0:3, 4 * n + 2]
    objective_direction = ca.sumsqr(tip_axis - direction_target)
    con.add("direction", 1, objective_direction)

    cmi_function: ca.Function | None = None
    objective_cmi: Any = 0
    sensitivity_start: tuple | None = None
    if spec.compliance and spec.compliance_form == "lifted":
        _, j_x, j_f, j_tip = tip_compliance_function(core0, n)(x0, p0)
        s_scaled = w.add("S", core0.n_x * 3)
        unit = length / tension_scale  # dx/df in (x_scale * m/N-scale) units
        column_scale = ca.repmat(ca.DM(core0.x_scale), 1, 3) * unit
        sensitivity = ca.reshape(s_scaled, core0.n_x, 3) * column_scale
        con.add("sensitivity", core0.n_x * 3, ca.vec(ca.mtimes(j_x, sensitivity) + j_f))
        det = det3(ca.mtimes(j_tip, sensitivity))
        consistent = ca.vec(-ca.solve(j_x, j_f) / column_scale)  # S where the sensitivity equations hold
        sensitivity_start = (w, par, consistent)
        objective_cmi = log_cmi(det)
        cmi_function = ca.Function("cmi", [w.vector(), par.vector()], [ca.sqrt(det * det)], ["w", "p"], ["cmi"])
    elif spec.compliance:  # the solve form: C_t by an LU at evaluation time (differentiable_nlp: the symbolic one)
        objective_cmi, cmi_value = log_cmi_function(core0)(x0, p0)
        cmi_function = ca.Function("cmi", [w.vector(), par.vector()], [cmi_value], ["w", "p"], ["cmi"])

    objective_rest = w_shape * objective_shape + w_direction * objective_direction + w_effort * objective_effort
    f = objective_rest + w_cmi * objective_cmi
    cmi_objective = None
    if spec.compliance and spec.compliance_form == "solve":
        cmi_objective = (objective_rest, w_cmi, x0, p0, core0)
    w_vec, p_vec, g_vec = w.vector(), par.vector(), con.vector()
    final_positions = ca.horzcat(*[c.functions["disk_frames"](xf)[0:3, list(range(3, 4 * (n + 1), 4))]
                                   for c, xf, _ in finals])
    positions_function = ca.Function("final_disk_positions", [w_vec, p_vec], [final_positions], ["w", "p"],
                                     ["positions"])
    start_function = None
    if sensitivity_start is not None:
        start_function = ca.Function("sensitivity_start", [w_vec, p_vec], [sensitivity_start[2]], ["w", "p"], ["S"])
    return SequenceNlp(
        spec=spec,
        nlp={"x": w_vec, "p": p_vec, "f": f, "g": g_vec},
        variables=w.named_blocks(),
        parameters=par.named_blocks(),
        constraints=con.named_blocks(),
        cores=cores,
        steps=steps_present,
        tension_scale=tension_scale,
        positions=positions_function,
        cmi=cmi_function,
        build_time_s=time.perf_counter() - start,
        shape_residuals=ca.vertcat(*residual_blocks),
        sensitivity_start=start_function,
        cmi_objective=cmi_objective,
    )
