"""The NLP driver shared by every inverse problem (layer 4): IPOPT settings and solver cache, one run of an
NLP with its status, the friction fixed point, and the bookkeeping between lock sequences and the
full-space NLP of :mod:`tdcr_nlp.model.inverse_nlp` (parameters, warm starts, transfers between phases).

Same-shape (:mod:`.same_shape`) and planning (:mod:`.planning`) both run two phases through it: a
least-squares phase on positions (exact Hessian), then a compliance phase with the first phase's error as a
constraint, started from the first phase's solution (:func:`transfer_solution`, :func:`copy_friction_directions`).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field, replace
from collections.abc import Iterable, Sequence

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner
from tdcr_nlp.bounded_cache import BoundedCache
from tdcr_nlp.errors import ModelError, OptionsError
from tdcr_nlp.loading import Environment, Step, step_friction_direction, wrench_array
from tdcr_nlp.model.inverse_nlp import SequenceNlp, build_sequence_nlp, nlp_spec
from tdcr_nlp.model.tip_compliance import tip_compliance_adjoint_function
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.solve.compiled import BACKGROUND_MAX_DISKS, resolve_compiled, stored_function_library
from tdcr_nlp.solve.disk_cache import (FUNCTION_SUFFIX, build_cache_directory, cache_at, function_key, load_functions,
                                      store_functions)


SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


# ====================================================================================== options, NLP running
@dataclass(frozen=True)
class InverseOptions:
    """Settings of the inverse solvers.

    Attributes
    ----------
    max_tension : float
        Upper bound of every actuator tension [N] (lower bound 0).
    effort_weight : float
        Weight of ``sum (tau / tau_s)^2`` in the shape-fitting phase (a tie-breaker for the common-mode tension,
        which barely changes the shape).
    tolerance : float
        IPOPT ``tol`` (and ``constr_viol_tol``); the constraints are dimensionless residuals.
    max_iterations : int
        IPOPT ``max_iter`` per phase (the CMI phases: :data:`CMI_PHASE_ITERATIONS_FACTOR` times this).
    compliance_hessian : str
        ``limited-memory`` (default) or ``exact`` for the CMI phase (exact needs third derivatives of the
        residual: minutes to build at n = 16, see scripts/bench_inverse.py; with ``compliance_form="lifted"`` the
        plan's two-step stiffness phase took 94 s and 4.8 GB, docs/benchmarks.md "The plan's stiffness phase
        converged"). The limited-memory phase runs with :func:`cmi_phase_ipopt_settings`.
    compliance_form : str
        ``solve`` or ``lifted`` (see :mod:`tdcr_nlp.model.inverse_nlp`).
    branch_tolerance : float
        Largest disk-position disagreement [m] between the NLP solution and its forward verification.
    cmi_effort_weight : float
        Weight of ``sum (tau / tau_s)^2`` next to ``log CMI`` in :func:`find_same_shape`'s phase 2 (keeps
        tensions that do not affect the CMI, such as an unlocked step's common mode, from drifting).
    verbose : bool
        IPOPT output on (print_level 5).
    share_constraint_jacobian : bool
        Solvers of NLPs with the same constraints reuse one constraint Jacobian Function (:func:`ipopt_solver`;
        the same values). False: every solver differentiates its own (for tests that compare the two).
    cmi_gradient : str
        ``adjoint`` (default) or ``automatic``: the gradient of a limited-memory CMI phase's objective by the
        adjoint of the tip compliance (:meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.objective_gradient_function`:
        linear solves with the Jacobian at run time, 2-3x cheaper to evaluate, no symbolic differentiation of the
        compliance's solve when the solver is built), or CasADi's reverse mode through the whole objective. The
        same gradient to rounding (docs/benchmarks.md, "The CMI's gradient by its adjoint").
    """

    max_tension: float = 10.0
    effort_weight: float = 1e-10
    tolerance: float = 1e-10
    max_iterations: int = 500
    compliance_hessian: str = "limited-memory"
    compliance_form: str = "solve"
    branch_tolerance: float = 1e-6
    cmi_effort_weight: float = 1e-4
    expand: bool = True
    verbose: bool = False
    share_constraint_jacobian: bool = True
    cmi_gradient: str = "adjoint"

    def __post_init__(self) -> None:
        if not self.max_tension > 0:
            raise OptionsError(f"max_tension must be > 0 N; got {self.max_tension}")
        if self.compliance_hessian not in ("limited-memory", "exact"):
            raise OptionsError("compliance_hessian must be 'limited-memory' or 'exact'; "
                               f"got {self.compliance_hessian!r}")
        if self.cmi_gradient not in ("adjoint", "automatic"):
            raise OptionsError(f"cmi_gradient must be 'adjoint' or 'automatic'; got {self.cmi_gradient!r}")
        if self.effort_weight < 0:
            raise OptionsError(f"effort_weight must be >= 0; got {self.effort_weight}")


# The process's built NLP objects, bounded (least recently used forgotten first; keys are NLP specs and
# settings, i.e. values): a command needs a few, a worker placing locks over hundreds of layouts or the explorer
# would otherwise keep every one it ever built. A forgotten one is rebuilt (or loaded) when asked for again.
SOLVER_CACHE_SIZE = 16
# (spec, hessian, IPOPT settings) -> (nlp, IPOPT solver)
_SOLVERS: BoundedCache[tuple] = BoundedCache(SOLVER_CACHE_SIZE)
# (constraint spec, expand) -> (variables, parameters, constraints, nlp_jac_g Function) of a built solver
_CONSTRAINT_JACOBIANS: BoundedCache[tuple] = BoundedCache(SOLVER_CACHE_SIZE)
_SOLVER_NUMBERS = itertools.count()  # names of the built solvers: inverse_0, inverse_1, ...


def ipopt_options(options: InverseOptions, hessian: str = "exact",
                  ipopt_settings: tuple[tuple[str, int | float | str], ...] = ()) -> dict:
    """The ``ca.nlpsol`` options of an inverse IPOPT solver (see :func:`ipopt_solver`).

    ``no_nlp_grad``: CasADi makes no ``nlp_grad`` Function (the Lagrangian's gradient in ``x`` and ``p``). It
    serves only ``lam_p``, which nothing reads, and IPOPT's iterates do not use it, so the answers are the same
    bit for bit; for the CMI phases it would be a 2.2M-instruction SX Function (docs/benchmarks.md, "Inverse
    solvers without nlp_grad").
    """
    opts = {
        "expand": options.expand,
        "print_time": False,
        "no_nlp_grad": True,
        "calc_lam_p": False,
        "ipopt.print_level": 5 if options.verbose else 0,
        "ipopt.sb": "yes",
        "ipopt.tol": options.tolerance,
        "ipopt.constr_viol_tol": options.tolerance,
        "ipopt.acceptable_tol": 1e-7,
        "ipopt.acceptable_constr_viol_tol": 1e-8,
        "ipopt.max_iter": options.max_iterations,
        "ipopt.hessian_approximation": hessian,
    }
    opts.update({f"ipopt.{name}": value for name, value in ipopt_settings})
    return opts


def ipopt_solver(nlp: SequenceNlp, options: InverseOptions, hessian: str = "exact", *,
                 ipopt_settings: tuple[tuple[str, int | float | str], ...] = (),
                 compiled: bool | str = False) -> tuple[ca.Function, float]:
    """The (cached) IPOPT solver of ``nlp``; returns it and the time its construction took now (0 if cached).

    ``ipopt_settings``: ``(name, value)`` pairs of IPOPT options that replace the defaults below for this solver
    (the CMI phases: :func:`cmi_phase_ipopt_settings`).

    NLPs with the same constraints (:meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlpSpec.constraint_spec`: the
    shape-fit phase and the CMI phase of same-shape and planning) share one constraint Jacobian: the second
    solver gets the first one's ``nlp_jac_g`` Function (the same SX, so the same values and iterates) instead of
    differentiating ``g`` again (docs/benchmarks.md, "Inverse commands: where the time goes"). A limited-memory
    CMI phase gets its objective's gradient by the adjoint (``options.cmi_gradient``) as ``grad_f``, and then
    differentiates nothing (:func:`_solver_of_given_derivatives`; ``compiled``: the adjoint's compiled twin where
    the cache has one, :func:`cmi_adjoint_function`); every other solver gets
    :meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.differentiable_nlp`.
    """
    start = time.perf_counter()
    by_adjoint = hessian == "limited-memory" and options.cmi_gradient == "adjoint"
    adjoint = cmi_adjoint_function(nlp, compiled) if by_adjoint else None
    key = (nlp.spec, hessian, options.tolerance, options.max_iterations, options.verbose, options.expand,
           options.share_constraint_jacobian, options.cmi_gradient, tuple(ipopt_settings),
           None if adjoint is None else hash(adjoint))
    cached = _SOLVERS.get(key)
    if cached is not None:
        return cached[1], 0.0
    blocks = (nlp.variables, nlp.parameters, nlp.constraints)
    jacobian_key = (nlp.spec.constraint_spec(), options.expand)
    shared = _CONSTRAINT_JACOBIANS.get(jacobian_key) if options.share_constraint_jacobian else None
    opts = ipopt_options(options, hessian, ipopt_settings)
    if shared is not None and shared[:3] == blocks:
        opts["jac_g"] = shared[3]
    gradient = nlp.objective_gradient_function(adjoint) if adjoint is not None else None
    name = f"inverse_{next(_SOLVER_NUMBERS)}"
    if gradient is not None:
        solver = _solver_of_given_derivatives(name, nlp, dict(opts, grad_f=gradient))
    else:
        solver = ca.nlpsol(name, "ipopt", nlp.differentiable_nlp(), opts)
    if options.share_constraint_jacobian and shared is None:
        _CONSTRAINT_JACOBIANS.put(jacobian_key, (*blocks, solver.get_function("nlp_jac_g")))
    _SOLVERS.put(key, (nlp, solver))
    return solver, time.perf_counter() - start


def _solver_of_given_derivatives(name: str, nlp: SequenceNlp, opts: dict) -> ca.Function:
    """A limited-memory IPOPT solver of a CMI NLP whose objective gradient is given (``opts["grad_f"]``): it
    differentiates nothing (:meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.evaluated_nlp`, whose objective keeps
    its LU solve at evaluation time). The constraint Jacobian is ``opts["jac_g"]`` when shared, else
    :meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.constraint_jacobian_function`, the one ``ca.nlpsol`` would
    build. Building it takes milliseconds instead of expanding the objective's symbolic solve (docs/benchmarks.md,
    "The CMI objective's solve at evaluation time")."""
    if "jac_g" not in opts:
        opts = dict(opts, jac_g=nlp.constraint_jacobian_function())
    return ca.nlpsol(name, "ipopt", nlp.evaluated_nlp(), dict(opts, expand=False))


# The CMI phases' IPOPT settings (planning's stiffness phase and same-shape's CMI phase; docs/benchmarks.md, "The
# plan's stiffness phase converged"): a CMI objective can have several local optima (plan_tip.yaml's order
# [0, 8]: log CMI + effort -3.285 and -3.815), and with IPOPT's defaults the limited-memory Hessian (6 pairs for
# about 100 unknowns) wandered between them for hundreds of iterations, so that a rounding-level change of the
# start decided the answer and how the run ended (an acceptable-level stop, the iteration cap, or either
# optimum). A longer memory converged to one optimum from every start tried, in fewer iterations; no
# acceptable-level stop (only ``tol`` ends a run as converged) and a higher cap let every run end at a KKT point.
CMI_PHASE_HISTORY = 100  # limited_memory_max_history
CMI_PHASE_ITERATIONS_FACTOR = 6  # max_iter = this times InverseOptions.max_iterations


def cmi_phase_ipopt_settings(options: InverseOptions) -> tuple[tuple[str, int], ...]:
    """IPOPT settings (``(name, value)`` pairs for :func:`ipopt_solver`) of a CMI phase, the second phase of
    planning and same-shape: ``acceptable_iter = 0`` (no acceptable-level stop), ``limited_memory_max_history`` =
    :data:`CMI_PHASE_HISTORY`, ``max_iter`` = :data:`CMI_PHASE_ITERATIONS_FACTOR` times
    ``options.max_iterations``."""
    return (("acceptable_iter", 0), ("limited_memory_max_history", CMI_PHASE_HISTORY),
            ("max_iter", CMI_PHASE_ITERATIONS_FACTOR * options.max_iterations))


# (kind, description) -> a stored Function (built, loaded or its compiled twin) in this process, bounded like the
# solvers: the Gauss-Newton Functions and the CMI gradients' adjoints
_STORED: BoundedCache[ca.Function] = BoundedCache(SOLVER_CACHE_SIZE)


def _stored_function(kind: str, description, build, compiled: bool | str, load: bool = True) -> ca.Function:
    """The Function ``build()`` makes, kept on disk when the build cache is on (a ``functions/<kind>_*`` entry keyed
    by ``description``, the CasADi version and the model's sources; :func:`tdcr_nlp.solve.disk_cache.function_key`).

    ``compiled`` (``solver.compiled``, where :func:`~tdcr_nlp.solve.compiled.resolve_compiled` says it applies):
    its compiled twin from the cache when there is one, bit for bit the same values (``True``: compiled now when
    there is none; ``"auto"``: noted for the command's background compile,
    :func:`~tdcr_nlp.solve.compiled.stored_function_library`, which compiles it from the stored entry). ``load``:
    a stored entry is loaded instead of built (False where loading takes as long as building: the entry then only
    serves the compile). A damaged entry is removed with a warning and rebuilt (:mod:`tdcr_nlp.solve.disk_cache`).
    """
    remembered = _STORED.get((kind, description))
    if remembered is not None:
        return remembered
    directory = build_cache_directory()
    function = None
    if directory is not None:
        cache, key = cache_at(directory), function_key(kind, description)
        if resolve_compiled(compiled):
            function = stored_function_library(key, kind)
        if function is None:
            loaded = load_functions(cache, "functions", key, (kind,)) if load else None
            if loaded is not None:
                function = loaded[kind]
            else:
                function = build()
                if load or (resolve_compiled(compiled)
                            and cache.lookup("functions", key, (f"{kind}{FUNCTION_SUFFIX}",)) is None):
                    store_functions(cache, "functions", key, {kind: function})
            if compiled is True:
                function = stored_function_library(key, kind, build_missing=True) or function
    else:
        function = build()
    _STORED.put((kind, description), function)
    return function


def gauss_newton_function(nlp: SequenceNlp, compiled: bool | str = False) -> ca.Function:
    """:meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.gauss_newton_function` of ``nlp``, kept on disk when the
    build cache is on (:func:`_stored_function`, keyed by the NLP's spec). The loaded Function is the serialised
    SX of the built one, so it gives the same values; it loads in about half the time it takes to build
    (docs/benchmarks.md, "Inverse commands: where the time goes"). ``compiled``: its compiled twin where the cache
    has one (True: compiled now when there is none, 25-60 s)."""
    return _stored_function("gauss_newton", nlp.spec, nlp.gauss_newton_function, compiled)


def cmi_adjoint_function(nlp: SequenceNlp, compiled: bool | str = False) -> ca.Function | None:
    """The SX adjoint of the CMI gradient of ``nlp``'s final core
    (:func:`~tdcr_nlp.model.tip_compliance.tip_compliance_adjoint_function`), or its compiled twin where the build
    cache has one and ``compiled`` applies (the same values bit for bit, about 3x faster; docs/benchmarks.md, "The
    CMI gradient's adjoint compiled"); None without a CMI term. Building it takes about 0.6 s at 16 disks and
    loading it as long, so it is stored only as the source of the twin's (background) compile. As for the cores'
    libraries, ``compiled="auto"`` compiles it in the background only for robots of at most
    :data:`~tdcr_nlp.solve.compiled.BACKGROUND_MAX_DISKS` disks (its C grows with the disks: 9.8 MB at 16)."""
    core = nlp.cmi_core()
    if core is None:
        return None
    n_disks = nlp.spec.robot.n_disks
    if core.build_key is None or (compiled == "auto" and n_disks > BACKGROUND_MAX_DISKS):
        return tip_compliance_adjoint_function(core, n_disks)  # (a larger robot's compiles only when asked for)
    return _stored_function("tip_compliance_adjoint", (core.build_key, n_disks),
                            lambda: tip_compliance_adjoint_function(core, n_disks), compiled, load=False)


def clear_solver_cache() -> None:
    """Forget this process's IPOPT solvers, shared constraint Jacobians and stored Functions (Gauss-Newton, the CMI
    gradients' adjoints; they are rebuilt, or loaded from the build cache, when next asked for)."""
    _SOLVERS.clear()
    _CONSTRAINT_JACOBIANS.clear()
    _STORED.clear()


@dataclass(frozen=True)
class NlpRun:
    """One IPOPT run: where it ended and how (internal, but part of the results' phase records)."""

    w: np.ndarray = field(repr=False)
    objective: float
    constraints: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    build_time_s: float
    max_equality_violation: float


def build_nlp(spec) -> tuple[SequenceNlp, float]:
    """The (cached) NLP of ``spec`` and the time building it took now (about 0 when cached)."""
    start = time.perf_counter()
    nlp = build_sequence_nlp(spec)
    return nlp, time.perf_counter() - start


RESTART_STATUSES = ("Error_In_Step_Computation", "Restoration_Failed", "Search_Direction_Becomes_Too_Small")


def run_ipopt(nlp: SequenceNlp, solver: ca.Function, build_time: float, w0, p, *, lbx, ubx, lbg, ubg) -> NlpRun:
    """One IPOPT solve; a line search that aborts (``RESTART_STATUSES``) at a finite point is restarted once
    from that point, which resets a limited-memory Hessian's history (the point is still judged as returned)."""
    start = time.perf_counter()
    w0 = np.clip(np.asarray(w0, dtype=float), lbx, ubx)
    sol = solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    stats = solver.stats()
    status = str(stats.get("return_status", ""))
    iterations = int(stats.get("iter_count", 0))
    if status in RESTART_STATUSES and np.all(np.isfinite(sol["x"].full())):
        sol = solver(x0=np.clip(sol["x"].full().ravel(), lbx, ubx), p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = solver.stats()
        status = str(stats.get("return_status", ""))
        iterations += int(stats.get("iter_count", 0))
    elapsed = time.perf_counter() - start
    g = sol["g"].full().ravel()
    equality = lbg == ubg
    violation = float(np.max(np.abs(g[equality] - lbg[equality]), initial=0.0))
    w = sol["x"].full().ravel()
    finite = bool(np.all(np.isfinite(w)) and np.all(np.isfinite(g)))
    return NlpRun(
        w=w,
        objective=float(sol["f"]),
        constraints=g,
        lam_x=sol["lam_x"].full().ravel(),
        status=status,
        success=bool(status in SUCCESS_STATUSES and finite and violation <= 1e-7),
        iterations=iterations,
        solve_time_s=elapsed,
        build_time_s=build_time,
        max_equality_violation=violation,
    )


@dataclass(frozen=True)
class FirstPhase:
    """The first (fitting) phase shared by same-shape and planning: the NLP, its IPOPT solver, the run, the
    parameter vector it ended with (friction directions updated) and the build time [s] it cost now."""

    nlp: SequenceNlp
    solver: ca.Function
    run: NlpRun
    p: np.ndarray = field(repr=False)
    build_time_s: float


def run_first_phase(robot, model, layouts, steps, warm, *, options: InverseOptions, parameters) -> FirstPhase:
    """Build (cached) the one-sequence NLP of ``layouts``, warm-start it from the forward run ``warm`` and solve it
    with the exact Hessian, re-running while the tensions found change the friction directions.
    ``parameters(nlp) -> p``: the phase's target and weights (same-shape or planning)."""
    nlp, t_nlp = build_nlp(nlp_spec(robot, model, (layouts,)))
    solver, t_build = ipopt_solver(nlp, options, "exact")
    p = parameters(nlp)
    nlp.parameters.set(p, "w_effort", options.effort_weight)
    w0 = np.zeros(nlp.n_w)
    warm_start(nlp, w0, 0, warm, [s.tensions for s in steps])
    lbx, ubx = nlp.variable_bounds(options.max_tension)
    lbg, ubg = nlp.constraint_bounds()
    run, p = _run_with_friction(nlp, solver, t_build, w0, p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, robot=robot,
                                steps=steps)
    return FirstPhase(nlp=nlp, solver=solver, run=run, p=p, build_time_s=t_nlp + t_build)


def _run_with_friction(nlp, solver, build_time, w0, p, *, lbx, ubx, lbg, ubg, robot, steps, rounds: int = 4):
    """Run, and with friction re-run while the found tensions change the pull/release directions.

    The directions are discrete (docs/model.md section 3: the sign of each tension change), so the NLP holds them
    fixed; this fixed-point loop makes them those of the tensions it returns (as the forward run derives them).
    """
    run = run_ipopt(nlp, solver, build_time, w0, p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    if robot.friction_coefficient == 0.0:
        return run, p
    used = friction_directions(steps)
    for _ in range(rounds):
        found = friction_directions(replace_tensions(steps, nlp_tensions(nlp, run.w)))
        if all(np.array_equal(a, b) for a, b in zip(found, used, strict=True)):
            break
        p = np.array(p)
        for e, direction in enumerate(found, start=1):
            nlp.parameters.set(p, ("friction_direction", 0, e), direction)
        used = found
        run = run_ipopt(nlp, solver, 0.0, run.w, p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    return run, p


# ====================================================================================== sequences and helpers
def step_layouts(steps: Sequence[Step]) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(sorted(set(step.locked))) for step in steps)


def with_lock_disks(robot: Robot, layouts: Iterable[tuple[int, ...]]) -> Robot:
    """The robot with every lock disk the layouts use (a lock added here carries ``robot.lock_mass``)."""
    used = sorted(set(robot.lock_disks) | {d for layout in layouts for d in layout})
    return robot if tuple(used) == tuple(robot.lock_disks) else replace(robot, lock_disks=tuple(used))


def friction_directions(steps: Sequence[Step]) -> list[np.ndarray]:
    """Friction direction of every step, by the sequence runner's rule
    (:func:`tdcr_nlp.loading.step_friction_direction`)."""
    out: list[np.ndarray] = []
    for index, step in enumerate(steps):
        previous = steps[index - 1].tensions if index else None
        out.append(step_friction_direction(step, None if previous is None else np.asarray(previous, dtype=float),
                                           out[-1] if out else None, first=index == 0))
    return out


def set_step_parameters(nlp: SequenceNlp, p: np.ndarray, s: int, steps: Sequence[Step], robot: Robot,
               *,
               with_tensions: bool) -> None:
    for e, (step, direction) in enumerate(zip(steps, friction_directions(steps), strict=True), start=1):
        nlp.parameters.set(p, ("wrenches", s, e), wrench_array(step.loads, robot.n_disks))
        nlp.parameters.set(p, ("friction_direction", s, e), direction)
        if with_tensions:
            nlp.parameters.set(p, ("tensions", s, e), np.asarray(step.tensions, dtype=float))


def warm_start(nlp: SequenceNlp, w: np.ndarray, s: int, result: SequenceResult | None,
                tensions: Sequence | None) -> None:
    """Scaled unknowns of sequence ``s`` from a forward result (straight where a step is missing)."""
    solved = {} if result is None else {step.index: step for step in (result.rest, *result.steps)}
    for e in nlp.steps[s]:
        if e in solved and solved[e].x.shape[0] == nlp.cores[(s, e)].n_x:
            nlp.variables.set(w, ("x", s, e), solved[e].x / nlp.x_scale(s, e))
        if e > 0 and tensions is not None and nlp.variables.has(("tau", s, e)):
            nlp.variables.set(w, ("tau", s, e), np.asarray(tensions[e - 1], dtype=float) / nlp.tension_scale)


def nlp_tensions(nlp: SequenceNlp, w: np.ndarray, s: int = 0) -> np.ndarray:
    """The tensions [N] of sequence ``s`` at ``w``, (steps, tendons); IPOPT meets the bound tau >= 0 only to its
    bound relaxation (about 1e-10 N below zero), which is clipped (a Step rejects a negative tension)."""
    tau = [nlp.variables.get(w, ("tau", s, e)) * nlp.tension_scale for e in nlp.steps[s] if e > 0]
    return np.maximum(np.array(tau), 0.0)


def replace_tensions(steps: Sequence[Step], tensions: np.ndarray) -> list[Step]:
    # IPOPT meets the bound tau >= 0 only to its bound relaxation (about 1e-10 N below zero); a Step rejects a
    # negative tension, so that rounding is clipped
    return [replace(step, tensions=tuple(max(float(t), 0.0) for t in row))
            for step, row in zip(steps, tensions, strict=True)]


def disk_errors(positions: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(positions) - np.asarray(target), axis=1)


def as_disk_array(values, n_disks: int, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.shape == (n_disks, 3):
        array = np.vstack([np.zeros(3), array])
    if array.shape != (n_disks + 1, 3):
        raise ModelError(f"{name} must have shape ({n_disks + 1}, 3) (disks 0..n) or ({n_disks}, 3); got {array.shape}")
    return array


def target_from_sequence(
    robot: Robot,
    steps: Sequence[Step],
    environment: Environment = Environment(),
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
) -> np.ndarray:
    """Disk positions [m], shape (n+1, 3), of the final step of a forward-solved sequence (a shape target).

    Raises ``ModelError`` if the sequence does not converge.
    """
    result = SequenceRunner(with_lock_disks(robot, step_layouts(steps)), model, solver).run(list(steps), environment)
    if not (result.success and len(result.steps) == len(steps)):
        raise ModelError(f"the target sequence did not converge: {result.final.message}")
    return result.final.disk_positions


def verify_forward(robot, steps, environment, model, solver) -> SequenceResult:
    return SequenceRunner(with_lock_disks(robot, step_layouts(steps)), model, solver).run(list(steps), environment)


def is_complete(result: SequenceResult, steps: Sequence) -> bool:
    return bool(result.success and len(result.steps) == len(steps))


def check_model_terms(model: ModelOptions, environment: Environment, step_lists: Iterable[Sequence[Step]]) -> None:
    """Refuse model settings that would silently drop loads of the scene (the NLP would then be wrong)."""
    if not model.gravity_terms and np.any(np.asarray(environment.gravity, dtype=float) != 0.0):
        raise ModelError("gravity acts but the model was built without gravity terms "
                         "(ModelOptions(gravity_terms=True))")
    if not model.wrench_terms and any(step.loads for steps in step_lists for step in steps):
        raise ModelError("a step has point loads but the model was built without wrench terms "
                         "(ModelOptions(wrench_terms=True))")


def shape_parameters(nlp, robot, environment, steps, *, target, weights) -> np.ndarray:
    p = nlp.base_parameters(robot)
    nlp.set_layouts(p, (step_layouts(steps),))
    set_step_parameters(nlp, p, 0, steps, robot, with_tensions=False)
    nlp.parameters.set(p, "gravity", np.asarray(environment.gravity, dtype=float))
    nlp.parameters.set(p, ("targets", 0), np.asarray(target).ravel())
    nlp.parameters.set(p, ("weights", 0), weights)
    nlp.parameters.set(p, "w_shape", 1.0)
    return p


def nlp_disk_positions(nlp: SequenceNlp, w: np.ndarray, p: np.ndarray, s: int = 0) -> np.ndarray:
    n = nlp.spec.robot.n_disks
    return nlp.positions(w, p).full().T[s * (n + 1) : (s + 1) * (n + 1)]


def copy_friction_directions(source: SequenceNlp, p_source: np.ndarray, target: SequenceNlp,
                             p_target: np.ndarray) -> None:
    """Carry the (fixed-point) friction directions of one phase into the next."""
    for key in source.parameters.keys("friction_direction"):
        if target.parameters.has(key):
            target.parameters.set(p_target, key, source.parameters.get(p_source, key))


def transfer_solution(source: SequenceNlp, w: np.ndarray, target: SequenceNlp, p_target: np.ndarray) -> np.ndarray:
    """Copy the shared blocks of a solution of ``source`` into a start vector of ``target`` (lifted sensitivities:
    their consistent values, so that the CMI term starts finite)."""
    out = np.zeros(target.n_w)
    for key in source.variables.slices:
        if target.variables.has(key):
            target.variables.set(out, key, source.variables.get(w, key))
    if target.sensitivity_start is not None:
        target.variables.set(out, "S", target.sensitivity_start(out, p_target).full().ravel())
    return out


