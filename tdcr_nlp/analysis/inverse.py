"""Inverse problems on locking sequences (layer 4): same shape with other stiffness, actuation planning,
compliance-optimal lock placement and calibration. Every driver returns a frozen result with ``to_dict()``.

All NLPs are the full-space form of :mod:`tdcr_nlp.model.inverse_nlp` (equilibria of every step as equality
constraints, tensions bounded, exact derivatives, exact Hessian where cheap) solved by IPOPT, warm-started from
forward solves, and every answer is **verified** by re-running the forward sequence (:class:`SequenceRunner`,
continuous loading picks the physical branch): both the NLP's and the forward run's errors are reported, and a
disagreement beyond ``InverseOptions.branch_tolerance`` is a failure (``success=False`` with the reason).

* :func:`find_same_shape` - seed VI-B as an NLP: the tensions of a given lock sequence that reproduce a target
  shape (phase 1: least squares on the disk positions); optionally (phase 2) the lowest or highest final CMI with
  every disk within a tolerance of the target (IFT compliance in the graph, limited-memory Hessian).
* :func:`plan_actuation` - a small discrete search over lock-engagement orders; per order an NLP for the
  tensions (reach the target, then minimise ``+-log CMI + w sum (tau/tau_s)^2`` within the tolerance); ranked.
* :func:`place_locks` - exhaustive search over intermediate lock disks for the seed study's C/S recipes
  (the same runs as :func:`~tdcr_nlp.analysis.studies.lock_position_study`), with a local search for large counts.
* :func:`calibrate` - Young's modulus and the measurement rotation from measured disk positions of several
  configurations, by least squares with exact derivatives: Levenberg-Marquardt with implicit-function
  sensitivities through every step (default; one small symbolic build per sequence signature), or one
  full-space IPOPT NLP over all training configurations (its build grows with the number of steps); then
  forward predictions of held-out configurations and seed Table I-style error statistics.

SI units throughout; angles in radians; positions of disks ``0..n`` in rows. Lock disks that a sequence uses but
``robot.lock_disks`` lacks are added (each with ``robot.lock_mass``), the same way in the NLP and in the forward
runs, so that both see the same disk masses.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner
from tdcr_nlp.analysis.studies import configuration_steps, shape_tensions
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import PULL, RELEASE, Environment, Step, wrench_array
from tdcr_nlp.model.inverse_nlp import (
    SequenceNlp,
    build_sequence_nlp,
    nlp_spec,
    rotation_angles,
    rotation_matrix,
)
from tdcr_nlp.model.problem import ModelOptions, locked_portions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions

logger = logging.getLogger(__name__)
Progress = Callable[[int, int, str], None]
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
        IPOPT ``max_iter`` per phase.
    compliance_hessian : str
        ``limited-memory`` (default) or ``exact`` for the CMI phase (exact needs third derivatives of the
        residual: minutes to build at n = 16, see scripts/bench_inverse.py).
    compliance_form : str
        ``solve`` or ``lifted`` (see :mod:`tdcr_nlp.model.inverse_nlp`).
    branch_tolerance : float
        Largest disk-position disagreement [m] between the NLP solution and its forward verification.
    cmi_effort_weight : float
        Weight of ``sum (tau / tau_s)^2`` next to ``log CMI`` in :func:`find_same_shape`'s phase 2 (keeps
        tensions that do not affect the CMI, such as an unlocked step's common mode, from drifting).
    verbose : bool
        IPOPT output on (print_level 5).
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

    def __post_init__(self) -> None:
        if not self.max_tension > 0:
            raise ValueError(f"max_tension must be > 0 N; got {self.max_tension}")
        if self.compliance_hessian not in ("limited-memory", "exact"):
            raise ValueError(f"compliance_hessian must be 'limited-memory' or 'exact'; got {self.compliance_hessian!r}")
        if self.effort_weight < 0:
            raise ValueError(f"effort_weight must be >= 0; got {self.effort_weight}")


_SOLVERS: dict = {}


def _ipopt(nlp: SequenceNlp, options: InverseOptions, hessian: str = "exact") -> tuple[ca.Function, float]:
    """The (cached) IPOPT solver of ``nlp``; returns it and the time its construction took now (0 if cached)."""
    key = (nlp.spec, hessian, options.tolerance, options.max_iterations, options.verbose, options.expand)
    if key in _SOLVERS:
        return _SOLVERS[key][1], 0.0
    start = time.perf_counter()
    opts = {
        "expand": options.expand,
        "print_time": False,
        "ipopt.print_level": 5 if options.verbose else 0,
        "ipopt.sb": "yes",
        "ipopt.tol": options.tolerance,
        "ipopt.constr_viol_tol": options.tolerance,
        "ipopt.acceptable_tol": 1e-7,
        "ipopt.acceptable_constr_viol_tol": 1e-8,
        "ipopt.max_iter": options.max_iterations,
        "ipopt.hessian_approximation": hessian,
    }
    solver = ca.nlpsol(f"inverse_{len(_SOLVERS)}", "ipopt", nlp.nlp, opts)
    _SOLVERS[key] = (nlp, solver)
    return solver, time.perf_counter() - start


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

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "status": self.status,
            "success": self.success,
            "iterations": self.iterations,
            "objective": self.objective,
            "solve_time_s": self.solve_time_s,
            "build_time_s": self.build_time_s,
            "max_equality_violation": self.max_equality_violation,
        }


def _build(spec) -> tuple[SequenceNlp, float]:
    """The (cached) NLP of ``spec`` and the time building it took now (about 0 when cached)."""
    start = time.perf_counter()
    nlp = build_sequence_nlp(spec)
    return nlp, time.perf_counter() - start


RESTART_STATUSES = ("Error_In_Step_Computation", "Restoration_Failed", "Search_Direction_Becomes_Too_Small")


def _run(nlp: SequenceNlp, solver: ca.Function, build_time: float, w0, p, lbx, ubx, lbg, ubg) -> NlpRun:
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


def _run_with_friction(nlp, solver, build_time, w0, p, lbx, ubx, lbg, ubg, robot, steps, rounds: int = 4):
    """Run, and with friction re-run while the found tensions change the pull/release directions.

    The directions are discrete (MODEL.md section 3: the sign of each tension change), so the NLP holds them
    fixed; this fixed-point loop makes them those of the tensions it returns (as the forward run derives them).
    """
    run = _run(nlp, solver, build_time, w0, p, lbx, ubx, lbg, ubg)
    if robot.friction_coefficient == 0.0:
        return run, p
    used = friction_directions(steps)
    for _ in range(rounds):
        found = friction_directions(_replace_tensions(steps, _tensions(nlp, run.w)))
        if all(np.array_equal(a, b) for a, b in zip(found, used)):
            break
        p = np.array(p)
        for e, direction in enumerate(found, start=1):
            nlp.parameters.set(p, ("friction_direction", 0, e), direction)
        used = found
        run = _run(nlp, solver, 0.0, run.w, p, lbx, ubx, lbg, ubg)
    return run, p


# ====================================================================================== sequences and helpers
def _layouts(steps: Sequence[Step]) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(sorted(set(step.locked))) for step in steps)


def _with_locks(robot: Robot, layouts: Iterable[tuple[int, ...]]) -> Robot:
    """The robot with every lock disk the layouts use (a lock added here carries ``robot.lock_mass``)."""
    used = sorted(set(robot.lock_disks) | {d for layout in layouts for d in layout})
    return robot if tuple(used) == tuple(robot.lock_disks) else replace(robot, lock_disks=tuple(used))


def friction_directions(steps: Sequence[Step]) -> list[np.ndarray]:
    """Friction direction of every step as the sequence runner derives it (MODEL.md section 3)."""
    out, previous_t, previous_d = [], None, None
    for index, step in enumerate(steps):
        tensions = np.asarray(step.tensions, dtype=float)
        if step.friction_direction is not None:
            direction = np.asarray(step.friction_direction, dtype=float)
        elif index == 0:
            direction = np.full(len(tensions), PULL)
        else:
            direction = np.array(previous_d, dtype=float)
            direction[tensions > previous_t] = PULL
            direction[tensions < previous_t] = RELEASE
        out.append(direction)
        previous_t, previous_d = tensions, direction
    return out


def _set_steps(nlp: SequenceNlp, p: np.ndarray, s: int, steps: Sequence[Step], robot: Robot, with_tensions: bool) -> None:
    for e, (step, direction) in enumerate(zip(steps, friction_directions(steps)), start=1):
        nlp.parameters.set(p, ("wrenches", s, e), wrench_array(step.loads, robot.n_disks))
        nlp.parameters.set(p, ("friction_direction", s, e), direction)
        if with_tensions:
            nlp.parameters.set(p, ("tensions", s, e), np.asarray(step.tensions, dtype=float))


def _warm_start(nlp: SequenceNlp, w: np.ndarray, s: int, result: SequenceResult | None, tensions: Sequence | None) -> None:
    """Scaled unknowns of sequence ``s`` from a forward result (straight where a step is missing)."""
    solved = {} if result is None else {step.index: step for step in (result.rest, *result.steps)}
    for e in nlp.steps[s]:
        if e in solved and solved[e].x.shape[0] == nlp.cores[(s, e)].n_x:
            nlp.variables.set(w, ("x", s, e), solved[e].x / nlp.x_scale(s, e))
        if e > 0 and tensions is not None and nlp.variables.has(("tau", s, e)):
            nlp.variables.set(w, ("tau", s, e), np.asarray(tensions[e - 1], dtype=float) / nlp.tension_scale)


def _tensions(nlp: SequenceNlp, w: np.ndarray, s: int = 0) -> np.ndarray:
    return np.array([nlp.variables.get(w, ("tau", s, e)) * nlp.tension_scale for e in nlp.steps[s] if e > 0])


def _replace_tensions(steps: Sequence[Step], tensions: np.ndarray) -> list[Step]:
    # IPOPT meets the bound tau >= 0 only to its bound relaxation (about 1e-10 N below zero); a Step rejects a
    # negative tension, so that rounding is clipped
    return [replace(step, tensions=tuple(max(float(t), 0.0) for t in row)) for step, row in zip(steps, tensions)]


def _disk_errors(positions: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(positions) - np.asarray(target), axis=1)


def _as_disk_array(values, n_disks: int, name: str) -> np.ndarray:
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
    result = SequenceRunner(_with_locks(robot, _layouts(steps)), model, solver).run(list(steps), environment)
    if not (result.success and len(result.steps) == len(steps)):
        raise ModelError(f"the target sequence did not converge: {result.final.message}")
    return result.final.disk_positions


def _verify(robot, steps, environment, model, solver) -> SequenceResult:
    return SequenceRunner(_with_locks(robot, _layouts(steps)), model, solver).run(list(steps), environment)


def _complete(result: SequenceResult, steps: Sequence) -> bool:
    return bool(result.success and len(result.steps) == len(steps))


def _check_model(model: ModelOptions, environment: Environment, step_lists: Iterable[Sequence[Step]]) -> None:
    """Refuse model settings that would silently drop loads of the scene (the NLP would then be wrong)."""
    if not model.gravity_terms and np.any(np.asarray(environment.gravity, dtype=float) != 0.0):
        raise ModelError("gravity acts but the model was built without gravity terms (ModelOptions(gravity_terms=True))")
    if not model.wrench_terms and any(step.loads for steps in step_lists for step in steps):
        raise ModelError("a step has point loads but the model was built without wrench terms (ModelOptions(wrench_terms=True))")


# ====================================================================================== 1. same shape
@dataclass(frozen=True)
class SameShapeResult:
    """Tensions of a lock sequence that reproduce a target shape, verified by the forward sequence.

    Attributes
    ----------
    success : bool
        Both NLP phases converged, the forward verification converged and agrees with the NLP, and (phase 2)
        the verified shape lies within ``shape_tolerance``.
    message : str
    layouts : tuple of tuple of int
        Engaged locks of each step.
    tensions : ndarray, shape (T, n_tendons)
        Found actuator tensions [N].
    initial_max_disk_error_m : float
        Largest disk distance to the target of the warm start (the initial tensions, forward-solved).
    nlp_max_disk_error_m, nlp_rms_disk_error_m : float
        Of the NLP solution (over disks with a positive weight).
    verified_max_disk_error_m, verified_rms_disk_error_m : float
        Of the forward re-run with the found tensions.
    branch_gap_m : float
        Largest distance between NLP and forward disk positions.
    cmi : float
        Final CMI of the verified sequence (``compliance()``); nan when it did not converge.
    nlp_cmi : float
        CMI at the phase-2 optimum (nan without phase 2).
    cmi_objective : str or None
        ``min``, ``max`` or None.
    disk_positions : ndarray, shape (n+1, 3)
        Verified final disk positions [m].
    phases : tuple of NlpRun
    verification : SequenceResult
    """

    success: bool
    message: str
    layouts: tuple
    tensions: np.ndarray
    initial_max_disk_error_m: float
    nlp_max_disk_error_m: float
    nlp_rms_disk_error_m: float
    verified_max_disk_error_m: float
    verified_rms_disk_error_m: float
    branch_gap_m: float
    cmi: float
    nlp_cmi: float
    cmi_objective: str | None
    shape_tolerance: float | None
    disk_positions: np.ndarray = field(repr=False)
    phases: tuple = field(repr=False)
    verification: SequenceResult | None = field(repr=False)
    build_time_s: float = 0.0
    solve_time_s: float = 0.0

    def to_dict(self) -> dict:
        """JSON-ready record (SI units in the key names)."""
        return {
            "success": self.success,
            "message": self.message,
            "layouts": [list(layout) for layout in self.layouts],
            "tensions_N": self.tensions.tolist(),
            "initial_max_disk_error_m": self.initial_max_disk_error_m,
            "nlp_max_disk_error_m": self.nlp_max_disk_error_m,
            "nlp_rms_disk_error_m": self.nlp_rms_disk_error_m,
            "verified_max_disk_error_m": self.verified_max_disk_error_m,
            "verified_rms_disk_error_m": self.verified_rms_disk_error_m,
            "branch_gap_m": self.branch_gap_m,
            "cmi_m_N": self.cmi,
            "nlp_cmi_m_N": self.nlp_cmi,
            "cmi_objective": self.cmi_objective,
            "shape_tolerance_m": self.shape_tolerance,
            "disk_positions_m": self.disk_positions.tolist(),
            "phases": [phase.to_dict() for phase in self.phases],
            "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s,
        }


def _weighted_stats(errors: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    active = weights > 0
    if not np.any(active):
        return 0.0, 0.0
    return float(np.max(errors[active])), float(np.sqrt(np.mean(errors[active] ** 2)))


def find_same_shape(
    robot: Robot,
    target_positions: np.ndarray,
    initial_steps: Sequence[Step],
    environment: Environment = Environment(),
    cmi_objective: str | None = None,
    shape_tolerance: float | None = None,
    disk_weights: np.ndarray | None = None,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
) -> SameShapeResult:
    """Tensions of the lock sequence ``initial_steps`` that reproduce ``target_positions`` (seed VI-B as an NLP).

    Parameters
    ----------
    robot : Robot
    target_positions : ndarray, shape (n+1, 3) or (n, 3)
        Target disk centres [m], base frame (e.g. :func:`target_from_sequence`).
    initial_steps : sequence of Step
        The sequence whose tensions are sought: its lock layouts and loads are kept, its tensions are the warm
        start (forward-solved first).
    environment : Environment
        Gravity [m/s^2] (base frame).
    cmi_objective : {None, "min", "max"}
        Phase 2: the lowest / highest final CMI with every weighted disk within ``shape_tolerance`` of the target.
    shape_tolerance : float, optional
        [m]; required with ``cmi_objective``. Without it, success does not depend on how close the shape gets
        (the errors are reported); with it, a verified worst-disk error above it is an infeasibility.
    disk_weights : ndarray, shape (n+1,), optional
        Weights of the squared disk errors (default 1 for every disk).
    """
    n = robot.n_disks
    target = _as_disk_array(target_positions, n, "target_positions")
    weights = np.ones(n + 1) if disk_weights is None else np.asarray(disk_weights, dtype=float)
    if weights.shape != (n + 1,) or np.any(weights < 0):
        raise ModelError(f"disk_weights must be {n + 1} values >= 0")
    if cmi_objective not in (None, "min", "max"):
        raise ModelError(f"cmi_objective must be None, 'min' or 'max'; got {cmi_objective!r}")
    if cmi_objective is not None and not (shape_tolerance is not None and shape_tolerance > 0):
        raise ModelError("cmi_objective needs a shape_tolerance > 0 [m]")
    steps = list(initial_steps)
    if not steps:
        raise ModelError("initial_steps needs at least one step")
    _check_model(model, environment, [steps])
    layouts = _layouts(steps)
    robot = _with_locks(robot, layouts)
    start = time.perf_counter()
    build = 0.0

    warm = _verify(robot, steps, environment, model, solver)
    initial_error = float(np.max(_disk_errors(warm.final.disk_positions, target))) if _complete(warm, steps) else float("nan")

    nlp, t_nlp = _build(nlp_spec(robot, model, (layouts,)))
    ipopt, t_build = _ipopt(nlp, options, "exact")
    build += t_nlp + t_build
    p = _shape_parameters(nlp, robot, environment, steps, target, weights)
    nlp.parameters.set(p, "w_effort", options.effort_weight)
    w0 = np.zeros(nlp.n_w)
    _warm_start(nlp, w0, 0, warm, [s.tensions for s in steps])
    lbx, ubx = nlp.variable_bounds(options.max_tension)
    lbg, ubg = nlp.constraint_bounds()
    phase1, p = _run_with_friction(nlp, ipopt, t_build, w0, p, lbx, ubx, lbg, ubg, robot, steps)
    phases = [phase1]
    best, messages = phase1, []
    if not phase1.success:
        messages.append(f"shape fit did not converge ({phase1.status})")

    nlp_cmi = float("nan")
    active_nlp = nlp
    if cmi_objective is not None and phase1.success:
        cnlp, c_nlp = _build(nlp_spec(robot, model, (layouts,), compliance=True, compliance_form=options.compliance_form))
        c_ipopt, c_build = _ipopt(cnlp, options, options.compliance_hessian)
        build += c_nlp + c_build
        cp = _shape_parameters(cnlp, robot, environment, steps, target, weights)
        _copy_friction(nlp, p, cnlp, cp)
        cnlp.parameters.set(cp, "w_shape", 0.0)
        cnlp.parameters.set(cp, "w_cmi", 1.0 if cmi_objective == "min" else -1.0)
        cnlp.parameters.set(cp, "w_effort", options.cmi_effort_weight)
        cw0 = _transfer(nlp, phase1.w, cnlp, cp)
        fit_error = _weighted_stats(_disk_errors(_positions(nlp, phase1.w, p), target), weights)[0]
        if fit_error > shape_tolerance:
            messages.append(
                f"infeasible: the closest shape found is {fit_error * 1e3:.4g} mm off at its worst disk, more than the "
                f"shape tolerance {shape_tolerance * 1e3:.4g} mm"
            )
        else:
            c_lbx, c_ubx = cnlp.variable_bounds(options.max_tension)
            c_lbg, c_ubg = cnlp.constraint_bounds(distance_tolerance=shape_tolerance, weights=weights)
            phase2 = _run(cnlp, c_ipopt, c_build, cw0, cp, c_lbx, c_ubx, c_lbg, c_ubg)
            phases.append(phase2)
            if phase2.success:
                best, active_nlp, p = phase2, cnlp, cp
                nlp_cmi = float(cnlp.cmi(phase2.w, cp))
            else:
                messages.append(f"CMI phase did not converge ({phase2.status}); the shape-fit tensions are reported")

    tensions = _tensions(active_nlp, best.w)
    nlp_positions = _positions(active_nlp, best.w, p)
    nlp_max, nlp_rms = _weighted_stats(_disk_errors(nlp_positions, target), weights)
    verification = _verify(robot, _replace_tensions(steps, tensions), environment, model, solver)
    ok_forward = _complete(verification, steps)
    if ok_forward:
        verified = verification.final.disk_positions
        ver_max, ver_rms = _weighted_stats(_disk_errors(verified, target), weights)
        gap = float(np.max(_disk_errors(verified, nlp_positions)))
        cmi = compliance(verification.final).cmi
    else:
        verified = np.full((n + 1, 3), np.nan)
        ver_max = ver_rms = gap = cmi = float("nan")
        messages.append(f"forward verification failed: {verification.final.message}")
    if ok_forward and not gap <= options.branch_tolerance:
        messages.append(
            f"the forward sequence lands {gap * 1e3:.3g} mm away from the NLP solution (another equilibrium branch)"
        )
    if ok_forward and shape_tolerance is not None and not ver_max <= shape_tolerance * (1 + 1e-6) + options.branch_tolerance:
        messages.append(
            f"infeasible: the closest shape found is {ver_max * 1e3:.4g} mm off at its worst disk, more than the "
            f"shape tolerance {shape_tolerance * 1e3:.4g} mm"
        )
    success = not messages
    return SameShapeResult(
        success=success,
        message="ok" if success else "; ".join(messages),
        layouts=layouts,
        tensions=tensions,
        initial_max_disk_error_m=initial_error,
        nlp_max_disk_error_m=nlp_max,
        nlp_rms_disk_error_m=nlp_rms,
        verified_max_disk_error_m=ver_max,
        verified_rms_disk_error_m=ver_rms,
        branch_gap_m=gap,
        cmi=cmi,
        nlp_cmi=nlp_cmi,
        cmi_objective=cmi_objective,
        shape_tolerance=shape_tolerance,
        disk_positions=verified,
        phases=tuple(phases),
        verification=verification,
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
    )


def _shape_parameters(nlp, robot, environment, steps, target, weights) -> np.ndarray:
    p = nlp.base_parameters(robot)
    nlp.set_layouts(p, (_layouts(steps),))
    _set_steps(nlp, p, 0, steps, robot, with_tensions=False)
    nlp.parameters.set(p, "gravity", np.asarray(environment.gravity, dtype=float))
    nlp.parameters.set(p, ("targets", 0), np.asarray(target).ravel())
    nlp.parameters.set(p, ("weights", 0), weights)
    nlp.parameters.set(p, "w_shape", 1.0)
    return p


def _positions(nlp: SequenceNlp, w: np.ndarray, p: np.ndarray, s: int = 0) -> np.ndarray:
    n = nlp.spec.robot.n_disks
    return nlp.positions(w, p).full().T[s * (n + 1) : (s + 1) * (n + 1)]


def _copy_friction(source: SequenceNlp, p_source: np.ndarray, target: SequenceNlp, p_target: np.ndarray) -> None:
    """Carry the (fixed-point) friction directions of one phase into the next."""
    for key in source.parameters.keys("friction_direction"):
        if target.parameters.has(key):
            target.parameters.set(p_target, key, source.parameters.get(p_source, key))


def _transfer(source: SequenceNlp, w: np.ndarray, target: SequenceNlp, p_target: np.ndarray) -> np.ndarray:
    """Copy the shared blocks of a solution of ``source`` into a start vector of ``target`` (lifted sensitivities:
    their consistent values, so that the CMI term starts finite)."""
    out = np.zeros(target.n_w)
    for key in source.variables.slices:
        if target.variables.has(key):
            target.variables.set(out, key, source.variables.get(w, key))
    if target.sensitivity_start is not None:
        target.variables.set(out, "S", target.sensitivity_start(out, p_target).full().ravel())
    return out


# ====================================================================================== 2. actuation planning
@dataclass(frozen=True)
class PlanTarget:
    """What a plan must reach (base frame, SI).

    Attributes
    ----------
    tip_position : (3,) [m], optional
    tip_direction : (3,), optional
        Tip disk axis (normalised here).
    disk_positions : (n+1, 3) [m], optional
        A whole target shape (then ``tip_position`` is ignored).
    position_tolerance : float
        [m] on the tip (or on every disk of ``disk_positions``).
    direction_tolerance : float
        [rad] on the tip axis.
    """

    tip_position: tuple | None = None
    tip_direction: tuple | None = None
    disk_positions: np.ndarray | None = None
    position_tolerance: float = 1e-4
    direction_tolerance: float = math.radians(1.0)

    def __post_init__(self) -> None:
        if self.tip_position is None and self.disk_positions is None and self.tip_direction is None:
            raise ModelError("a plan target needs a tip position, a tip direction or disk positions")
        if not self.position_tolerance > 0 or not self.direction_tolerance > 0:
            raise ModelError("plan tolerances must be > 0")


@dataclass(frozen=True)
class PlanAlternative:
    """One candidate lock-engagement order with its tensions, verified by the forward sequence.

    Attributes
    ----------
    rank : int
        1 = best; feasible alternatives first, then by ``score``.
    order : tuple of int
        Lock disks in the order they engage.
    layouts : tuple of tuple of int
        Engaged locks of each step.
    tensions : ndarray, shape (T, n_tendons) [N]
    feasible : bool
        Verified tip (or shape) and direction within tolerance.
    tip_error_m, direction_error_rad, shape_error_m : float
        Verified errors (shape error: largest disk distance, nan without a shape target).
    cmi : float
        Final CMI of the verified sequence.
    effort : float
        ``sum (tau / tau_s)^2``.
    score : float
        ``+-log(cmi) + effort_weight * effort`` (``effort`` alone when stiffness is ``none``); lower is better.
    message : str
    """

    rank: int
    order: tuple
    layouts: tuple
    tensions: np.ndarray
    feasible: bool
    tip_error_m: float
    direction_error_rad: float
    shape_error_m: float
    cmi: float
    effort: float
    score: float
    message: str
    phases: tuple = field(repr=False, default=())

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "rank": self.rank,
            "order": list(self.order),
            "layouts": [list(layout) for layout in self.layouts],
            "tensions_N": self.tensions.tolist(),
            "feasible": self.feasible,
            "tip_error_m": self.tip_error_m,
            "direction_error_rad": self.direction_error_rad,
            "shape_error_m": self.shape_error_m,
            "cmi_m_N": self.cmi,
            "effort": self.effort,
            "score": self.score,
            "message": self.message,
            "phases": [phase.to_dict() for phase in self.phases],
        }


@dataclass(frozen=True)
class PlanResult:
    """Ranked alternatives of an actuation plan; ``best`` is the first feasible one.

    Attributes
    ----------
    success : bool
        At least one alternative is feasible.
    message : str
        With ``success=False``, why (out of reach, needing negative tension, more than ``max_tension``).
    stiffness : str
        ``max`` (lowest CMI), ``min`` (highest CMI) or ``none``.
    alternatives : tuple of PlanAlternative
    """

    success: bool
    message: str
    stiffness: str
    alternatives: tuple
    build_time_s: float
    solve_time_s: float

    @property
    def best(self) -> PlanAlternative | None:
        """The best feasible alternative (None when there is none)."""
        return self.alternatives[0] if self.success else None

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "success": self.success,
            "message": self.message,
            "stiffness": self.stiffness,
            "alternatives": [a.to_dict() for a in self.alternatives],
            "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s,
        }


def engagement_orders(lock_disks: Sequence[int], max_steps: int = 2) -> list[tuple[int, ...]]:
    """Distinct lock-engagement orders of up to ``max_steps`` locks (one more lock per step).

    Step ``e`` engages the first ``e`` locks of the order. Orders whose steps lock the same portions are the same
    plan (a single engaged lock locks nothing), so only the first of each is kept; the empty plan (no lock) is the
    order ``(l,)`` of the lowest lock.
    """
    seen, orders = set(), []
    for count in range(1, max_steps + 1):
        for order in itertools.permutations(sorted(set(lock_disks)), count):
            key = tuple(locked_portions(order[: e + 1]) for e in range(count))
            if count == 1:
                key = ((),)
            if key not in seen:
                seen.add(key)
                orders.append(order)
    return orders


def constant_curvature_tensions(robot: Robot, tip_position: Sequence[float]) -> np.ndarray:
    """Tensions [N] of the constant-curvature arc through ``tip_position`` (warm start of the planner).

    The arc from the base along z with bending plane ``phi = atan2(y, x)`` and angle ``theta = 2 atan2(rho, z)``
    needs the moment ``E I_total theta / L``, shared by the two tendons around ``phi`` (non-negative solution).
    """
    x, y, z = (float(v) for v in tip_position)
    rho = math.hypot(x, y)
    theta = 2.0 * math.atan2(rho, z)
    moment = robot.bending_stiffness_total * theta / robot.length
    phi = math.atan2(y, x)
    want = moment * np.array([math.cos(phi), math.sin(phi)])
    best = np.zeros(len(robot.tendons))
    best_sum = math.inf
    for a, b in itertools.combinations(range(len(robot.tendons)), 2):
        ta, tb = robot.tendons[a], robot.tendons[b]
        matrix = np.array([[ta.radius * math.cos(ta.angle), tb.radius * math.cos(tb.angle)], [ta.radius * math.sin(ta.angle), tb.radius * math.sin(tb.angle)]])
        if abs(np.linalg.det(matrix)) < 1e-15:
            continue
        solution = np.linalg.solve(matrix, want)
        if np.all(solution >= -1e-12) and solution.sum() < best_sum:
            best = np.zeros(len(robot.tendons))
            best[[a, b]] = np.maximum(solution, 0.0)
            best_sum = solution.sum()
    return best


def _infeasibility_reason(nlp: SequenceNlp, run: NlpRun, options: InverseOptions, error_m: float, tolerance: float) -> str:
    """Why the reach phase could not meet the tolerance: active tension bounds (negative / too much tension)."""
    lower, upper = [], []
    for key in nlp.variables.keys("tau"):
        sl = nlp.variables.slices[key]
        z, lam = run.w[sl], run.lam_x[sl]
        limit = options.max_tension / nlp.tension_scale
        for k in range(len(z)):
            if z[k] <= 1e-6 and lam[k] < -1e-9:
                lower.append(f"tendon {k + 1} of step {key[2]}")
            if z[k] >= limit - 1e-6 and lam[k] > 1e-9:
                upper.append(f"tendon {k + 1} of step {key[2]}")
    parts = [f"closest approach {error_m * 1e3:.4g} mm > tolerance {tolerance * 1e3:.4g} mm"]
    if lower:
        parts.append("would need negative tension on " + ", ".join(lower))
    if upper:
        parts.append(f"would need more than max_tension = {options.max_tension:g} N on " + ", ".join(upper))
    if not lower and not upper:
        parts.append("out of reach of this lock order (no tension bound active)")
    return "; ".join(parts)


def plan_actuation(
    robot: Robot,
    target: PlanTarget,
    lock_disks: Sequence[int] | None = None,
    max_steps: int = 2,
    stiffness: str = "max",
    effort_weight: float = 0.01,
    orders: Sequence[Sequence[int]] | None = None,
    environment: Environment = Environment(),
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
    progress: Progress | None = None,
) -> PlanResult:
    """Choose the lock-engagement order and every step's tensions to reach ``target``; ranked alternatives.

    For each order (:func:`engagement_orders` of ``lock_disks``, default the robot's, or ``orders``) the steps are
    ``D_e`` = the first ``e`` locks. Phase A minimises the tip (or shape) and direction errors (exact Hessian);
    when they meet the tolerances, phase B minimises ``+-log CMI + effort_weight sum (tau/tau_s)^2``
    (``stiffness="max"``: ``+``, the stiffest; ``"min"``: ``-``; ``"none"``: effort only) with the tolerances as
    constraints. Each alternative is verified by the forward sequence. Targets no order reaches end with
    ``success=False`` and the reason of the closest one (out of reach, negative or too much tension).
    """
    if stiffness not in ("max", "min", "none"):
        raise ModelError(f"stiffness must be 'max', 'min' or 'none'; got {stiffness!r}")
    _check_model(model, environment, [])
    n = robot.n_disks
    start = time.perf_counter()
    build = 0.0
    locks = tuple(robot.lock_disks if lock_disks is None else lock_disks)
    robot = _with_locks(robot, [locks] + [tuple(o) for o in (orders or [])])
    if orders is None:
        if not locks:
            locks = (0,)
        orders = engagement_orders(locks, max_steps)
    orders = [tuple(order) for order in orders]
    weights = np.zeros(n + 1)
    target_positions = np.zeros((n + 1, 3))
    if target.disk_positions is not None:
        target_positions = _as_disk_array(target.disk_positions, n, "disk_positions")
        weights[1:] = 1.0
    elif target.tip_position is not None:
        target_positions[n] = np.asarray(target.tip_position, dtype=float)
        weights[n] = 1.0
    direction = None
    if target.tip_direction is not None:
        direction = np.asarray(target.tip_direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
    reach_point = target_positions[n] if weights[n] > 0 else None
    guess = constant_curvature_tensions(robot, reach_point) if reach_point is not None else np.full(len(robot.tendons), 0.1)
    alternatives = []
    for index, order in enumerate(orders, start=1):
        layouts = tuple(tuple(sorted(order[: e + 1])) for e in range(len(order)))
        steps = [Step(layout, tuple(guess), label=f"engage {order[e]}") for e, layout in enumerate(layouts)]
        alternative, t_build = _plan_one(robot, order, steps, target, target_positions, weights, direction, stiffness, effort_weight, environment, model, solver, options)
        build += t_build
        alternatives.append(alternative)
        if progress:
            progress(index, len(orders), f"order {list(order)}: {'feasible' if alternative.feasible else 'infeasible'}, {alternative.message}")
    if reach_point is not None and np.linalg.norm(reach_point) > robot.length:
        for k, alt in enumerate(alternatives):
            alternatives[k] = replace(alt, feasible=False, message=f"out of reach: the target is {np.linalg.norm(reach_point):.4g} m from the base, the robot is {robot.length:.4g} m long; " + alt.message)
    ranked = sorted(alternatives, key=lambda a: (not a.feasible, a.score if a.feasible else a.tip_error_m))
    ranked = [replace(a, rank=i + 1) for i, a in enumerate(ranked)]
    success = bool(ranked and ranked[0].feasible)
    message = "ok" if success else ("no lock order reaches the target: " + ranked[0].message if ranked else "no candidate order")
    return PlanResult(
        success=success,
        message=message,
        stiffness=stiffness,
        alternatives=tuple(ranked),
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
    )


def _plan_parameters(nlp, robot, environment, steps, target_positions, weights, direction):
    p = _shape_parameters(nlp, robot, environment, steps, target_positions, weights)
    if direction is not None:
        nlp.parameters.set(p, "direction_target", direction)
        nlp.parameters.set(p, "w_direction", 1.0)
    return p


def _plan_one(robot, order, steps, target, target_positions, weights, direction, stiffness, effort_weight, environment, model, solver, options):
    n = robot.n_disks
    layouts = _layouts(steps)
    build = 0.0
    warm = _verify(robot, steps, environment, model, solver)
    nlp, t_nlp = _build(nlp_spec(robot, model, (layouts,)))
    ipopt, t_build = _ipopt(nlp, options, "exact")
    build += t_nlp + t_build
    p = _plan_parameters(nlp, robot, environment, steps, target_positions, weights, direction)
    nlp.parameters.set(p, "w_effort", options.effort_weight)
    w0 = np.zeros(nlp.n_w)
    _warm_start(nlp, w0, 0, warm, [s.tensions for s in steps])
    lbx, ubx = nlp.variable_bounds(options.max_tension)
    lbg, ubg = nlp.constraint_bounds()
    reach, p = _run_with_friction(nlp, ipopt, t_build, w0, p, lbx, ubx, lbg, ubg, robot, steps)
    phases = [reach]
    position_tol, direction_tol = target.position_tolerance, target.direction_tolerance
    errors = _disk_errors(_positions(nlp, reach.w, p), target_positions)
    reach_error = float(np.max(errors[weights > 0])) if np.any(weights > 0) else 0.0
    reach_direction = _direction_error(nlp, reach, direction)
    messages = []
    best_nlp, best_run, best_p = nlp, reach, p
    reached = reach.success and reach_error <= position_tol and reach_direction <= direction_tol
    if not reach.success:
        messages.append(f"reach phase did not converge ({reach.status})")
    elif not reached:
        tol = position_tol if reach_error > position_tol else direction_tol
        err = reach_error if reach_error > position_tol else reach_direction
        if reach_error > position_tol:
            messages.append(_infeasibility_reason(nlp, reach, options, err, tol))
        else:
            messages.append(f"tip direction off by {math.degrees(reach_direction):.3g} deg > {math.degrees(direction_tol):.3g} deg")
    if reached:
        if stiffness == "none":
            snlp, s_ipopt, s_build = nlp, ipopt, 0.0
            sp = p.copy()
        else:
            snlp, s_nlp = _build(nlp_spec(robot, model, (layouts,), compliance=True, compliance_form=options.compliance_form))
            s_ipopt, s_build = _ipopt(snlp, options, options.compliance_hessian)
            build += s_nlp + s_build
            sp = _plan_parameters(snlp, robot, environment, steps, target_positions, weights, direction)
            _copy_friction(nlp, p, snlp, sp)
            snlp.parameters.set(sp, "w_cmi", 1.0 if stiffness == "max" else -1.0)
        snlp.parameters.set(sp, "w_shape", 0.0)
        snlp.parameters.set(sp, "w_direction", 0.0)
        snlp.parameters.set(sp, "w_effort", effort_weight if stiffness != "none" else 1.0)
        s_lbx, s_ubx = snlp.variable_bounds(options.max_tension)
        s_lbg, s_ubg = snlp.constraint_bounds(
            distance_tolerance=position_tol, weights=weights, direction_tolerance=direction_tol if direction is not None else None
        )
        stiff = _run(snlp, s_ipopt, s_build, _transfer(nlp, reach.w, snlp, sp), sp, s_lbx, s_ubx, s_lbg, s_ubg)
        phases.append(stiff)
        if stiff.success:
            best_nlp, best_run, best_p = snlp, stiff, sp
        else:
            messages.append(f"stiffness phase did not converge ({stiff.status}); reach-phase tensions kept")
    tensions = _tensions(best_nlp, best_run.w)
    verification = _verify(robot, _replace_tensions(steps, tensions), environment, model, solver)
    tip_error = direction_error = shape_error = cmi = float("nan")
    if _complete(verification, steps):
        final = verification.final
        if weights[n] > 0:
            tip_error = float(np.linalg.norm(final.tip_position - target_positions[n]))
        if target.disk_positions is not None:
            shape_error = float(np.max(_disk_errors(final.disk_positions, target_positions)[1:]))
        direction_error = _angle(final.disk_frames[-1, :3, 2], direction) if direction is not None else 0.0
        cmi = compliance(final).cmi
        gap = float(np.max(_disk_errors(final.disk_positions, _positions(best_nlp, best_run.w, best_p))))
        if not gap <= options.branch_tolerance:
            messages.append(f"the forward sequence lands {gap * 1e3:.3g} mm away from the NLP solution")
    else:
        messages.append(f"forward verification failed: {verification.final.message}")
    error_ok = (np.isnan(tip_error) or tip_error <= position_tol * (1 + 1e-6) + options.branch_tolerance) and (
        np.isnan(shape_error) or shape_error <= position_tol * (1 + 1e-6) + options.branch_tolerance
    )
    feasible = bool(reached and not messages and error_ok and direction_error <= direction_tol * (1 + 1e-6))
    effort = float(np.sum((tensions / robot.ninety_degree_tension()) ** 2))
    if stiffness == "none":
        score = effort
    else:
        score = (1.0 if stiffness == "max" else -1.0) * math.log(cmi) + effort_weight * effort if cmi > 0 else math.inf
    alternative = PlanAlternative(
        rank=0,
        order=tuple(order),
        layouts=layouts,
        tensions=tensions,
        feasible=feasible,
        tip_error_m=tip_error,
        direction_error_rad=direction_error,
        shape_error_m=shape_error,
        cmi=cmi,
        effort=effort,
        score=score,
        message="ok" if not messages else "; ".join(messages),
        phases=tuple(phases),
    )
    return alternative, build


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b))))


def _direction_error(nlp: SequenceNlp, run: NlpRun, direction) -> float:
    if direction is None:
        return 0.0
    chord = math.sqrt(max(float(nlp.constraints.get(run.constraints, "direction")[0]), 0.0))
    return 2.0 * math.asin(min(1.0, chord / 2.0))


# ====================================================================================== 3. lock placement
@dataclass(frozen=True)
class PlacementCandidate:
    """One evaluated lock placement."""

    shape: str
    configuration: int
    disks: tuple
    cmi: float
    success: bool
    tip_position: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "shape": self.shape,
            "configuration": self.configuration,
            "disks": list(self.disks),
            "cmi_m_N": self.cmi,
            "success": self.success,
            "tip_position_m": self.tip_position.tolist(),
        }


@dataclass(frozen=True)
class PlacementResult:
    """Compliance-optimal intermediate lock disks per shape and configuration.

    Attributes
    ----------
    objective : str
        ``min`` (stiffest) or ``max`` (most compliant) CMI.
    n_locks : int
        Intermediate locks (besides the fixed end lock of the configuration).
    method : str
        ``exhaustive`` or ``local`` (greedy plus one-disk moves, for large counts).
    optima : dict
        ``(shape, configuration) -> PlacementCandidate``.
    candidates : tuple of PlacementCandidate
        Every evaluation (the landscape).
    """

    objective: str
    n_locks: int
    method: str
    optima: dict
    candidates: tuple
    solve_time_s: float

    @property
    def success(self) -> bool:
        """Every (shape, configuration) has a converged optimum."""
        return bool(self.optima) and all(c.success for c in self.optima.values())

    def rows(self) -> list[dict]:
        """Tidy rows of every candidate (for CSV)."""
        return [
            {"shape": c.shape, "configuration": c.configuration, "disks": " ".join(str(d) for d in c.disks), "d": c.disks[0] if len(c.disks) == 1 else -1, "cmi_m_N": c.cmi, "success": c.success}
            for c in self.candidates
        ]

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "success": self.success,
            "objective": self.objective,
            "n_locks": self.n_locks,
            "method": self.method,
            "optima": [c.to_dict() for c in self.optima.values()],
            "candidates": [c.to_dict() for c in self.candidates],
            "solve_time_s": self.solve_time_s,
        }


def placement_steps(configuration: int, disks: Sequence[int], n: int, tau1: tuple, tau2: tuple) -> list[Step]:
    """The seed study's sequence generalised to several intermediate locks ``disks``.

    Configuration 1: ``({0}, tau1), ({0} + disks, tau2)``; configuration 2: ``({n}, tau1), (disks + {n}, tau2)``.
    With one disk ``d`` these are :func:`~tdcr_nlp.analysis.studies.configuration_steps`.
    """
    disks = tuple(sorted(disks))
    if len(disks) == 1:
        return configuration_steps(configuration, disks[0], n, tau1, tau2)
    if configuration == 1:
        return [Step((0,), tau1, label="bend"), Step((0, *disks), tau2, label="lock proximal")]
    if configuration == 2:
        return [Step((n,), tau1, label="bend"), Step((*disks, n), tau2, label="lock distal")]
    raise ModelError(f"configuration must be 1 or 2; got {configuration}")


def place_locks(
    robot: Robot,
    shapes: Sequence[str] = ("C", "S"),
    configurations: Sequence[int] = (1, 2),
    n_locks: int = 1,
    objective: str = "min",
    tau: float | None = None,
    max_exhaustive: int = 500,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    progress: Progress | None = None,
) -> PlacementResult:
    """The intermediate lock disks (from ``1..n-1``) that minimise (or maximise) the final CMI.

    The tensions follow the seed study (:func:`~tdcr_nlp.analysis.studies.shape_tensions`; C: ``tau1 = tau2 =
    (tau, 0, 0)``, S: ``(tau, 0, 0)`` then ``2 (0, tau, tau)``, swapped for configuration 2), no gravity or friction.
    All ``C(n-1, n_locks)`` placements are evaluated when there are at most ``max_exhaustive``; otherwise a greedy
    build-up followed by one-disk moves to neighbouring disks until no move improves (``method = "local"``).
    """
    if objective not in ("min", "max"):
        raise ModelError(f"objective must be 'min' or 'max'; got {objective!r}")
    n = robot.n_disks
    if not 1 <= n_locks <= n - 1:
        raise ModelError(f"n_locks must lie in 1..{n - 1}; got {n_locks}")
    tau = robot.ninety_degree_tension() if tau is None else float(tau)
    sign = 1.0 if objective == "min" else -1.0
    start = time.perf_counter()
    study_robot = replace(robot, lock_disks=tuple(range(n + 1)), friction_coefficient=0.0)
    runner = SequenceRunner(study_robot, model, solver)
    cache: dict = {}
    evaluations: list[PlacementCandidate] = []

    def evaluate(shape: str, configuration: int, disks: tuple) -> PlacementCandidate:
        key = (shape, configuration, disks)
        if key not in cache:
            tau1, tau2 = shape_tensions(shape, configuration, tau, len(robot.tendons))
            steps = placement_steps(configuration, disks, n, tau1, tau2)
            result = runner.run(steps, Environment())
            ok = _complete(result, steps)
            cmi = compliance(result.final).cmi if ok else float("nan")
            cache[key] = PlacementCandidate(shape, configuration, disks, cmi, ok, result.final.tip_position)
            evaluations.append(cache[key])
        return cache[key]

    def value(c: PlacementCandidate) -> float:
        return sign * c.cmi if c.success and np.isfinite(c.cmi) else math.inf

    interior = list(range(1, n))
    count = math.comb(len(interior), n_locks)
    method = "exhaustive" if count <= max_exhaustive else "local"
    optima = {}
    jobs = [(s, c) for s in shapes for c in configurations]
    for job_index, (shape, configuration) in enumerate(jobs, start=1):
        if method == "exhaustive":
            best = min((evaluate(shape, configuration, disks) for disks in itertools.combinations(interior, n_locks)), key=value)
        else:
            chosen: tuple = ()
            for _ in range(n_locks):  # greedy build-up
                options_ = [tuple(sorted(chosen + (d,))) for d in interior if d not in chosen]
                chosen = min((evaluate(shape, configuration, o) for o in options_), key=value).disks
            best = evaluate(shape, configuration, chosen)
            improved = True
            while improved:  # one-disk moves to a neighbouring free disk
                improved = False
                for i, d in enumerate(best.disks):
                    for move in (d - 1, d + 1):
                        if move in interior and move not in best.disks:
                            trial = evaluate(shape, configuration, tuple(sorted(best.disks[:i] + (move,) + best.disks[i + 1 :])))
                            if value(trial) < value(best):
                                best, improved = trial, True
        optima[(shape, configuration)] = best
        if progress:
            progress(job_index, len(jobs), f"{shape}-shape configuration {configuration}: best disks {list(best.disks)}, CMI {best.cmi:.4g}")
    return PlacementResult(
        objective=objective,
        n_locks=n_locks,
        method=method,
        optima=optima,
        candidates=tuple(evaluations),
        solve_time_s=time.perf_counter() - start,
    )


# ====================================================================================== 4. calibration
MEASUREMENT_COLUMNS = ("config_id", "disk", "x_m", "y_m", "z_m")
CALIBRATION_METHODS = ("gauss_newton", "ipopt")


def measurements_from_records(records: Iterable[Mapping]) -> dict[str, np.ndarray]:
    """Measured disk positions per configuration from CSV-like records.

    Each record has ``config_id`` (str), ``disk`` (int, 0..n) and ``x_m``, ``y_m``, ``z_m`` [m] in the measurement
    frame (strings are converted: ``csv.DictReader`` rows work as they are). Returns
    ``config_id -> array (k, 4)`` of ``(disk, x, y, z)`` rows sorted by disk.

    Raises ``ModelError`` naming the record for a missing column or a bad number.
    """
    grouped: dict[str, list] = {}
    for index, record in enumerate(records):
        missing = [c for c in MEASUREMENT_COLUMNS if c not in record]
        if missing:
            raise ModelError(f"measurement record {index}: missing column(s) {missing}; expected {list(MEASUREMENT_COLUMNS)}")
        try:
            row = [int(record["disk"]), float(record["x_m"]), float(record["y_m"]), float(record["z_m"])]
        except (TypeError, ValueError) as error:
            raise ModelError(f"measurement record {index}: {error}") from error
        grouped.setdefault(str(record["config_id"]), []).append(row)
    return {key: np.array(sorted(rows, key=lambda r: r[0])) for key, rows in grouped.items()}


def measurement_records(measurements: Mapping[str, np.ndarray]) -> list[dict]:
    """The inverse of :func:`measurements_from_records` (rows for a CSV with ``MEASUREMENT_COLUMNS``)."""
    rows = []
    for key, array in measurements.items():
        for disk, x, y, z in np.asarray(array):
            rows.append({"config_id": key, "disk": int(disk), "x_m": float(x), "y_m": float(y), "z_m": float(z)})
    return rows


def synthetic_measurements(
    robot: Robot,
    configurations: Mapping[str, Sequence[Step]],
    youngs_modulus: float,
    angles: Sequence[float],
    noise_std: float = 0.0,
    disks: Sequence[int] | None = None,
    environment: Environment = Environment(),
    gravity_in_measurement_frame: bool = False,
    seed: int = 0,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
) -> dict[str, np.ndarray]:
    """Measurements made by the model: ``m = R(angles) O + N(0, noise_std^2)`` [m] at ``disks`` (default 1..n).

    ``youngs_modulus`` [Pa] replaces the robot's; with ``gravity_in_measurement_frame`` the environment's gravity is
    in the measurement frame (the model sees ``R^T g``). Raises ``ModelError`` if a configuration does not converge.
    """
    rng = np.random.default_rng(seed)
    robot = _with_locks(robot, [layout for steps in configurations.values() for layout in _layouts(steps)])
    n = robot.n_disks
    disks = list(range(1, n + 1)) if disks is None else list(disks)
    rotation = rotation_matrix(angles)
    gravity = np.asarray(environment.gravity, dtype=float)
    env = Environment(tuple(rotation.T @ gravity)) if gravity_in_measurement_frame else environment
    true_robot = replace(robot, youngs_modulus=float(youngs_modulus))
    out = {}
    for key, steps in configurations.items():
        result = _verify(true_robot, list(steps), env, model, solver)
        if not _complete(result, steps):
            raise ModelError(f"configuration {key!r} did not converge: {result.final.message}")
        points = (rotation @ result.final.disk_positions[disks].T).T + noise_std * rng.standard_normal((len(disks), 3))
        out[key] = np.column_stack([np.array(disks, dtype=float), points])
    return out


@dataclass(frozen=True)
class ErrorStatistics:
    """Position-error statistics of one disk over a group of configurations (seed Table I layout)."""

    group: str
    disk: int
    count: int
    mean_pct: float
    median_pct: float
    min_pct: float
    max_pct: float
    mean_m: float
    max_m: float

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class CalibrationResult:
    """Fitted Young's modulus and measurement rotation, with held-out error statistics.

    Attributes
    ----------
    success : bool
        The fit converged and every prediction converged.
    youngs_modulus : float
        [Pa].
    angles : ndarray, shape (3,)
        ``(a, b, c)`` [rad] of ``R_meas_base = Rz(c) Ry(b) Rx(a)``.
    rotation : ndarray, shape (3, 3)
    train_ids, test_ids : tuple of str
    train_rms_m, test_rms_m : float
        RMS disk-position error [m] over all measured disks (forward predictions with the fitted values).
    statistics : tuple of ErrorStatistics
        Held-out (or training, when nothing is held out) errors at ``report_disks``, per group, % of ``L``.
    per_configuration : dict
        ``config_id -> {"rms_m", "max_m", "held_out"}``.
    fit : NlpRun
    """

    success: bool
    message: str
    youngs_modulus: float
    angles: np.ndarray
    rotation: np.ndarray = field(repr=False)
    initial_youngs_modulus: float = 0.0
    initial_angles: np.ndarray = field(repr=False, default=None)
    train_ids: tuple = ()
    test_ids: tuple = ()
    train_rms_m: float = float("nan")
    test_rms_m: float = float("nan")
    statistics: tuple = field(repr=False, default=())
    per_configuration: dict = field(repr=False, default_factory=dict)
    fit: NlpRun | None = field(repr=False, default=None)
    build_time_s: float = 0.0
    solve_time_s: float = 0.0

    def table_markdown(self) -> str:
        """The statistics in seed Table I's layout: one column per (group, disk), rows mean/median/min/max (%)."""
        columns = [(s.group, s.disk) for s in self.statistics]
        by_key = {(s.group, s.disk): s for s in self.statistics}
        head = "| | " + " | ".join(f"{g} disk {d} ({by_key[(g, d)].count})" for g, d in columns) + " |"
        rule = "|---|" + "---|" * len(columns)
        lines = [head, rule]
        for label, attribute in (("Average", "mean_pct"), ("Median", "median_pct"), ("Minimum", "min_pct"), ("Maximum", "max_pct")):
            lines.append(f"| {label} | " + " | ".join(f"{getattr(by_key[c], attribute):.3f}" for c in columns) + " |")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "success": self.success,
            "message": self.message,
            "youngs_modulus_Pa": self.youngs_modulus,
            "angles_rad": self.angles.tolist(),
            "angles_deg": np.degrees(self.angles).tolist(),
            "rotation": self.rotation.tolist(),
            "initial_youngs_modulus_Pa": self.initial_youngs_modulus,
            "initial_angles_rad": None if self.initial_angles is None else np.asarray(self.initial_angles).tolist(),
            "train_ids": list(self.train_ids),
            "test_ids": list(self.test_ids),
            "train_rms_m": self.train_rms_m,
            "test_rms_m": self.test_rms_m,
            "statistics": [s.to_dict() for s in self.statistics],
            "per_configuration": self.per_configuration,
            "fit": None if self.fit is None else self.fit.to_dict(),
            "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s,
        }


def _kabsch(model_points: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Rotation ``R`` minimising ``sum |R a - b|^2`` (no translation)."""
    h = model_points.T @ measured
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def calibrate(
    robot: Robot,
    configurations: Mapping[str, Sequence[Step]],
    measurements: Mapping[str, np.ndarray],
    holdout: Sequence[str] = (),
    environment: Environment = Environment(),
    gravity_in_measurement_frame: bool = False,
    fit_youngs_modulus: bool = True,
    fit_rotation: bool = True,
    report_disks: Sequence[int] | None = None,
    groups: Mapping[str, str] | None = None,
    model: ModelOptions = ModelOptions(),
    method: str = "gauss_newton",
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
) -> CalibrationResult:
    """Fit Young's modulus and the measurement rotation to measured disk positions (least squares, exact derivatives).

    Objective ``sum |R^T m - O(x)|^2 / L^2`` over the measured disks of the training configurations (all but
    ``holdout``), subject to the equilibrium of every step (tensions, loads and lock layouts known; the locked
    lengths follow the previous steps' shapes). Unknowns ``theta = (E / E_ref, a, b, c)`` with
    ``m = Rz(c) Ry(b) Rx(a) O``. ``method="gauss_newton"`` (default): Levenberg-Marquardt on ``theta`` with
    the exact reduced Jacobian ``e_theta - e_x g_x^{-1} g_theta`` (implicit-function theorem through the whole
    sequence), states restored by Newton each iteration; ``method="ipopt"``: the same problem in full space
    (one NLP, exact Hessian). Start: ``E_ref`` = the robot's and the rotation that best aligns the nominal
    model's disks with the measurements (Kabsch). The fitted values are then checked by forward runs
    (:class:`SequenceRunner`) of every configuration; errors at ``report_disks`` (default ``n/2`` and ``n``) are
    summarised per ``groups`` label (default one group ``all``) on the held-out configurations (on the training
    ones if none is held out).

    Parameters
    ----------
    configurations : mapping config_id -> sequence of Step
        Tension sequences (the actuator inputs of each measured configuration).
    measurements : mapping config_id -> array (k, 4)
        ``(disk, x, y, z)`` rows [m] in the measurement frame (:func:`measurements_from_records`).
    holdout : sequence of str
        Configurations kept out of the fit (the statistics are about them).
    environment : Environment
        Gravity [m/s^2]: in the base frame, or in the measurement frame with ``gravity_in_measurement_frame``
        (then the model sees ``R^T g``, so a tilted base also tilts gravity).
    report_disks : sequence of int, optional
    groups : mapping config_id -> str, optional
        Column groups of the statistics (the seed's Table I has one per case).
    """
    n = robot.n_disks
    start = time.perf_counter()
    if method not in CALIBRATION_METHODS:
        raise ModelError(f"method must be one of {CALIBRATION_METHODS}; got {method!r}")
    missing = [key for key in configurations if key not in measurements]
    if missing:
        raise ModelError(f"configurations without measurements: {missing}")
    unknown = [key for key in holdout if key not in configurations]
    if unknown:
        raise ModelError(f"holdout ids not among the configurations: {unknown}")
    for key, array in measurements.items():
        array = np.asarray(array)
        if array.ndim != 2 or array.shape[1] != 4 or np.any(array[:, 0] < 0) or np.any(array[:, 0] > n):
            raise ModelError(f"measurements[{key!r}] must be rows (disk 0..{n}, x, y, z); got shape {array.shape}")
    _check_model(model, environment, configurations.values())
    robot = _with_locks(robot, [layout for steps in configurations.values() for layout in _layouts(steps)])
    train = tuple(key for key in configurations if key not in set(holdout))
    test = tuple(key for key in configurations if key in set(holdout))
    if not train:
        raise ModelError("nothing left to fit: every configuration is held out")
    report_disks = (n // 2, n) if report_disks is None else tuple(report_disks)
    gravity = np.asarray(environment.gravity, dtype=float)

    # nominal forward runs (warm start) and the Kabsch start rotation
    nominal_env = environment
    nominal = {key: _verify(robot, list(configurations[key]), nominal_env, model, solver) for key in train}
    model_points, measured_points = [], []
    for key in train:
        if _complete(nominal[key], configurations[key]):
            array = np.asarray(measurements[key])
            model_points.append(nominal[key].final.disk_positions[array[:, 0].astype(int)])
            measured_points.append(array[:, 1:])
    initial_rotation = _kabsch(np.vstack(model_points), np.vstack(measured_points)) if model_points else np.eye(3)
    initial_angles = rotation_angles(initial_rotation) if fit_rotation else np.zeros(3)

    fit_args = (robot, configurations, measurements, train, nominal, environment, gravity_in_measurement_frame, fit_youngs_modulus, fit_rotation, initial_angles, model, options)
    if method == "gauss_newton":
        fit, youngs_scale, angles = _fit_gauss_newton(*fit_args)
    else:
        fit, youngs_scale, angles = _fit_ipopt(*fit_args)
    build = fit.build_time_s
    messages = [] if fit.success else [f"fit did not converge ({fit.status})"]
    youngs = robot.youngs_modulus * youngs_scale
    rotation = rotation_matrix(angles)

    # forward predictions with the fitted values
    fitted = replace(robot, youngs_modulus=youngs)
    env = Environment(tuple(rotation.T @ gravity)) if gravity_in_measurement_frame else environment
    per_config, errors_by_key = {}, {}
    for key, steps in configurations.items():
        result = _verify(fitted, list(steps), env, model, solver)
        array = np.asarray(measurements[key])
        if not _complete(result, steps):
            messages.append(f"prediction of {key!r} did not converge")
            continue
        predicted = (rotation @ result.final.disk_positions[array[:, 0].astype(int)].T).T
        errors = np.linalg.norm(predicted - array[:, 1:], axis=1)
        errors_by_key[key] = dict(zip(array[:, 0].astype(int), errors))
        per_config[key] = {"rms_m": float(np.sqrt(np.mean(errors**2))), "max_m": float(np.max(errors)), "held_out": key in test}

    def rms(keys) -> float:
        values = [e for k in keys if k in errors_by_key for e in errors_by_key[k].values()]
        return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")

    report_keys = test if test else train
    statistics = []
    labels = {key: (groups or {}).get(key, "all") for key in report_keys}
    for group in sorted(set(labels.values())):
        keys = [k for k in report_keys if labels[k] == group]
        for disk in report_disks:
            values = np.array([errors_by_key[k][disk] for k in keys if k in errors_by_key and disk in errors_by_key[k]])
            if values.size == 0:
                continue
            pct = 100.0 * values / robot.length
            statistics.append(
                ErrorStatistics(group, int(disk), int(values.size), float(np.mean(pct)), float(np.median(pct)), float(np.min(pct)), float(np.max(pct)), float(np.mean(values)), float(np.max(values)))
            )
    success = not messages
    return CalibrationResult(
        success=success,
        message="ok" if success else "; ".join(messages),
        youngs_modulus=youngs,
        angles=np.asarray(angles, dtype=float),
        rotation=rotation,
        initial_youngs_modulus=robot.youngs_modulus,
        initial_angles=initial_angles,
        train_ids=train,
        test_ids=test,
        train_rms_m=rms(train),
        test_rms_m=rms(test),
        statistics=tuple(statistics),
        per_configuration=per_config,
        fit=fit,
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
    )


def _calibration_parameters(nlp, robot, s, steps, measured, gravity, p=None):
    n = robot.n_disks
    if p is None:
        p = nlp.base_parameters(robot)
        nlp.parameters.set(p, "gravity", gravity)
        nlp.parameters.set(p, "w_shape", 1.0)
    _set_steps(nlp, p, s, steps, robot, with_tensions=True)
    array = np.asarray(measured)
    targets, weights = np.zeros((n + 1, 3)), np.zeros(n + 1)
    targets[array[:, 0].astype(int)] = array[:, 1:]
    weights[array[:, 0].astype(int)] = 1.0
    nlp.parameters.set(p, ("targets", s), targets.ravel())
    nlp.parameters.set(p, ("weights", s), weights)
    return p


def _fit_ipopt(robot, configurations, measurements, train, nominal, environment, gravity_in_measurement_frame, fit_e, fit_r, initial_angles, model, options):
    """Full space: one NLP over every training configuration, exact Hessian (build time grows with the steps)."""
    gravity = np.asarray(environment.gravity, dtype=float)
    sequences = tuple(_layouts(configurations[key]) for key in train)
    spec = nlp_spec(robot, model, sequences, free_tensions=False, fit_youngs_modulus=fit_e, fit_rotation=fit_r, gravity_in_measurement_frame=gravity_in_measurement_frame)
    nlp, t_nlp = _build(spec)
    ipopt, t_build = _ipopt(nlp, options, "exact")
    p = nlp.base_parameters(robot)
    nlp.set_layouts(p, sequences)
    nlp.parameters.set(p, "gravity", gravity)
    nlp.parameters.set(p, "w_shape", 1.0)
    w0 = np.zeros(nlp.n_w)
    for s, key in enumerate(train):
        _calibration_parameters(nlp, robot, s, list(configurations[key]), measurements[key], gravity, p)
        _warm_start(nlp, w0, s, nominal[key], None)
    if fit_e:
        nlp.variables.set(w0, "E", 1.0)
    if fit_r:
        nlp.variables.set(w0, "angles", initial_angles)
    lbx, ubx = nlp.variable_bounds(options.max_tension)
    lbg, ubg = nlp.constraint_bounds()
    fit = _run(nlp, ipopt, t_nlp + t_build, w0, p, lbx, ubx, lbg, ubg)
    youngs_scale = float(nlp.variables.get(fit.w, "E")[0]) if fit_e else 1.0
    angles = nlp.variables.get(fit.w, "angles") if fit_r else np.zeros(3)
    return fit, youngs_scale, angles


def _fit_gauss_newton(robot, configurations, measurements, train, nominal, environment, gravity_in_measurement_frame, fit_e, fit_r, initial_angles, model, options, max_iterations=60):
    """Levenberg-Marquardt on theta = (E / E_ref, angles) with implicit-function sensitivities.

    Per configuration (one Function per sequence signature): the equilibria of its steps ``g(x, theta) = 0`` are
    restored by Newton on the stacked steps (warm, so the branch is kept), then ``dx/dtheta = -g_x^{-1} g_theta``
    and the residual Jacobian ``e_theta + e_x dx/dtheta`` (exact, CasADi). The step ``(J^T J + lambda diag) d = -J^T e``
    is accepted when the cost decreases; the states follow by the tangent ``x + (dx/dtheta) d`` and a restoration.
    """
    start = time.perf_counter()
    gravity = np.asarray(environment.gravity, dtype=float)
    build = 0.0
    states = []  # (nlp, F, p, w, theta_index, x_index, eq_rows)
    for key in train:
        steps = list(configurations[key])
        layouts = _layouts(steps)
        spec = nlp_spec(robot, model, (layouts,), free_tensions=False, fit_youngs_modulus=fit_e, fit_rotation=fit_r, gravity_in_measurement_frame=gravity_in_measurement_frame)
        t0 = time.perf_counter()
        nlp = build_sequence_nlp(spec)
        function = nlp.gauss_newton_function()
        build += time.perf_counter() - t0
        p = _calibration_parameters(nlp, robot, 0, steps, measurements[key], gravity)
        nlp.set_layouts(p, (layouts,))
        if not fit_r:
            nlp.parameters.set(p, "angles", np.zeros(3))
        w = np.zeros(nlp.n_w)
        _warm_start(nlp, w, 0, nominal[key], None)
        theta_index = np.concatenate([np.arange(nlp.n_w)[nlp.variables.slices[k]] for k in ("E", "angles") if nlp.variables.has(k)])
        x_index = np.setdiff1d(np.arange(nlp.n_w), theta_index)
        eq_rows = np.concatenate([np.arange(nlp.constraints.size)[nlp.constraints.slices[k]] for k in nlp.constraints.keys("equilibrium")])
        states.append([nlp, function, p, w, theta_index, x_index, eq_rows])
    theta = np.concatenate(([np.ones(1)] if fit_e else []) + ([np.asarray(initial_angles, dtype=float)] if fit_r else []))

    def with_theta(state, w, th):
        w = np.array(w)
        w[state[4]] = th
        return w

    def restore(state, w) -> tuple[np.ndarray, bool]:
        _, function, p, _, _, x_index, eq_rows = state
        for _ in range(40):
            g, jac_g, _, _ = function(w, p)
            g = g.full().ravel()[eq_rows]
            norm = float(np.max(np.abs(g), initial=0.0))
            if not np.isfinite(norm):
                return w, False
            if norm <= 1e-12:
                return w, True
            jac = jac_g.full()[np.ix_(eq_rows, x_index)]
            try:
                step = -np.linalg.solve(jac, g)
            except np.linalg.LinAlgError:
                return w, False
            alpha = 1.0
            for _ in range(30):
                trial = np.array(w)
                trial[x_index] += alpha * step
                g_trial = function(trial, p)[0].full().ravel()[eq_rows]
                if np.all(np.isfinite(g_trial)) and np.max(np.abs(g_trial)) < (1 - 0.5 * alpha) * norm:
                    break
                alpha *= 0.5
            w = trial
        g = function(w, p)[0].full().ravel()[eq_rows]
        return w, bool(np.max(np.abs(g), initial=0.0) <= 1e-10)

    def linearise(th):
        """Residuals, reduced Jacobian and tangents at theta (states restored in place)."""
        residuals, jacobians, tangents = [], [], []
        for state in states:
            _, function, p, w, theta_index, x_index, eq_rows = state
            w, ok = restore(state, with_theta(state, w, th))
            if not ok:
                return None
            state[3] = w
            _, jac_g, e, jac_e = function(w, p)
            jac_g, jac_e = jac_g.full()[eq_rows], jac_e.full()
            sensitivity = -np.linalg.solve(jac_g[:, x_index], jac_g[:, theta_index])
            residuals.append(e.full().ravel())
            jacobians.append(jac_e[:, theta_index] + jac_e[:, x_index] @ sensitivity)
            tangents.append(sensitivity)
        return np.concatenate(residuals), np.vstack(jacobians), tangents

    status, iterations = "max_iterations", 0
    current = linearise(theta)
    if current is None:
        status = "restoration_failed"
    damping = None
    while current is not None and iterations < max_iterations:
        residual, jacobian, tangents = current
        cost = float(residual @ residual)
        jtj, grad = jacobian.T @ jacobian, jacobian.T @ residual
        if damping is None:
            damping = 1e-3 * float(np.max(np.diag(jtj)))
        if float(np.max(np.abs(grad))) <= 1e-14 * max(1.0, cost):
            status = "converged"
            break
        accepted = False
        for _ in range(30):
            step = -np.linalg.solve(jtj + damping * np.diag(np.maximum(np.diag(jtj), 1e-300)), grad)
            saved = [np.array(state[3]) for state in states]
            for state, tangent in zip(states, tangents):
                state[3] = np.array(state[3])
                state[3][state[5]] += tangent @ step
            trial = linearise(theta + step)
            if trial is not None and float(trial[0] @ trial[0]) <= cost:
                theta, current, accepted = theta + step, trial, True
                damping = max(damping / 3.0, 1e-300)
                break
            for state, w in zip(states, saved):
                state[3] = w
            damping *= 4.0
        iterations += 1
        if not accepted:
            status = "no_descent" if current is not None else "restoration_failed"
            break
        new_cost = float(current[0] @ current[0])
        if float(np.max(np.abs(step))) <= 1e-10 or cost - new_cost <= 1e-14 * cost:
            status = "converged"
            break
    if current is None:
        current = (np.array([np.nan]), None, None)
    residual = current[0]
    fit = NlpRun(
        w=np.array(theta),
        objective=float(residual @ residual),
        constraints=np.zeros(0),
        lam_x=np.zeros(0),
        status=status,
        success=status in ("converged", "no_descent") and bool(np.all(np.isfinite(residual))),
        iterations=iterations,
        solve_time_s=time.perf_counter() - start - build,
        build_time_s=build,
        max_equality_violation=0.0,
    )
    youngs_scale = float(theta[0]) if fit_e else 1.0
    angles = theta[1 if fit_e else 0 :] if fit_r else np.zeros(3)
    return fit, youngs_scale, np.asarray(angles, dtype=float)
