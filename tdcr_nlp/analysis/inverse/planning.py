"""Actuation planning (layer 4): lock-engagement order and tensions that reach a target, :func:`plan_actuation`."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace
from collections.abc import Sequence

import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.executor import ExecutorOptions, Progress, available_cores, execute
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.inverse_nlp import SequenceNlp, nlp_spec, sequence_signature
from tdcr_nlp.model.problem import ModelOptions, locked_portions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.analysis.inverse.driver import (
    InverseOptions, NlpRun, as_disk_array, build_nlp, check_model_terms, cmi_phase_ipopt_settings,
    copy_friction_directions, disk_errors,
    ipopt_solver, is_complete, nlp_disk_positions, nlp_tensions, replace_tensions, run_first_phase, run_ipopt,
    shape_parameters, step_layouts, transfer_solution, verify_forward, with_lock_disks,
)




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
        matrix = np.array([[ta.radius * math.cos(ta.angle), tb.radius * math.cos(tb.angle)],
                           [ta.radius * math.sin(ta.angle), tb.radius * math.sin(tb.angle)]])
        if abs(np.linalg.det(matrix)) < 1e-15:
            continue
        solution = np.linalg.solve(matrix, want)
        if np.all(solution >= -1e-12) and solution.sum() < best_sum:
            best = np.zeros(len(robot.tendons))
            best[[a, b]] = np.maximum(solution, 0.0)
            best_sum = solution.sum()
    return best


def _infeasibility_reason(nlp: SequenceNlp, run: NlpRun, options: InverseOptions, error_m: float,
                          tolerance: float) -> str:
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


def plan_inputs(robot: Robot, target: PlanTarget) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """``(target_positions (n+1, 3) [m], weights (n+1,), unit tip direction or None, tension guess [N])``
    of a plan target: the disks the target constrains and a constant-curvature start for the tensions."""
    n = robot.n_disks
    weights = np.zeros(n + 1)
    target_positions = np.zeros((n + 1, 3))
    if target.disk_positions is not None:
        target_positions = as_disk_array(target.disk_positions, n, "disk_positions")
        weights[1:] = 1.0
    elif target.tip_position is not None:
        target_positions[n] = np.asarray(target.tip_position, dtype=float)
        weights[n] = 1.0
    direction = None
    if target.tip_direction is not None:
        direction = np.asarray(target.tip_direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
    reach_point = target_positions[n] if weights[n] > 0 else None
    guess = (constant_curvature_tensions(robot, reach_point) if reach_point is not None
             else np.full(len(robot.tendons), 0.1))
    return target_positions, weights, direction, guess


@dataclass(frozen=True)
class PlanTask:
    """One lock order of a plan (a piece for the executor): everything :func:`plan_order` needs."""

    robot: Robot
    order: Sequence[int]
    target: PlanTarget
    stiffness: str
    effort_weight: float
    environment: Environment
    model: ModelOptions
    solver: SolverOptions | None
    options: InverseOptions
    guess: np.ndarray


def engagement_layouts(order) -> tuple[tuple[int, ...], ...]:
    """The engaged locks of each step when the locks of ``order`` engage one per step: ``D_e`` = its first ``e``."""
    return tuple(tuple(sorted(order[: e + 1])) for e in range(len(order)))


def plan_order(task: PlanTask) -> tuple[PlanAlternative, float]:
    """Plan the tensions of one lock order (steps ``D_e`` = its first ``e`` locks); ``(alternative, build s)``."""
    target_positions, weights, direction, _ = plan_inputs(task.robot, task.target)
    order = task.order
    layouts = engagement_layouts(order)
    steps = [Step(layout, tuple(task.guess), label=f"engage {order[e]}") for e, layout in enumerate(layouts)]
    return _plan_one(task.robot, order, steps, target=task.target, target_positions=target_positions, weights=weights,
                     direction=direction, stiffness=task.stiffness,
                     effort_weight=task.effort_weight, environment=task.environment, model=task.model,
                     solver=task.solver, options=task.options)


def plan_orders(tasks: Sequence[PlanTask]) -> list[tuple[PlanAlternative, float]]:
    """:func:`plan_order` of each task, in this process (one executor piece of :func:`plan_actuation`: orders
    whose NLPs have one signature, so that its two NLPs and IPOPT solvers are built once for all of them)."""
    return [plan_order(task) for task in tasks]


ORDERS_PER_BUILD = 4  # a plan NLP's two builds cost about the CPU time of this many orders' solves


def order_pieces(orders: Sequence[Sequence[int]], workers: int | None) -> list[list[int]]:
    """Indices of the lock orders each executor piece plans (:func:`plan_actuation`).

    Orders with the same :func:`~tdcr_nlp.model.inverse_nlp.sequence_signature` share their NLPs (lock layouts
    are NLP parameters), which cost more to build than to solve (docs/benchmarks.md, "Inverse commands: where
    the time goes"); a worker process builds them once per piece. So the orders of one signature go together,
    split over at most ``workers`` pieces (``None``: unbounded, a cluster) of at least :data:`ORDERS_PER_BUILD`
    orders each. Pieces are in the order of their first order; each piece keeps its orders' order.
    """
    groups: dict[tuple, list[int]] = {}
    for index, order in enumerate(orders):
        groups.setdefault(sequence_signature(engagement_layouts(tuple(order))), []).append(index)
    pieces = []
    for members in groups.values():
        count = max(1, len(members) // ORDERS_PER_BUILD)
        if workers is not None:
            count = min(count, workers)
        size = -(-len(members) // count)
        pieces += [members[k : k + size] for k in range(0, len(members), size)]
    return sorted(pieces, key=lambda piece: piece[0])


def plan_actuation(
    robot: Robot,
    target: PlanTarget,
    *,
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
    execution: ExecutorOptions | None = None,
) -> PlanResult:
    """Choose the lock-engagement order and every step's tensions to reach ``target``; ranked alternatives.

    For each order (:func:`engagement_orders` of ``lock_disks``, default the robot's, or ``orders``) the steps are
    ``D_e`` = the first ``e`` locks. Phase A minimises the tip (or shape) and direction errors (exact Hessian);
    when they meet the tolerances, phase B minimises ``+-log CMI + effort_weight sum (tau/tau_s)^2``
    (``stiffness="max"``: ``+``, the stiffest; ``"min"``: ``-``; ``"none"``: effort only) with the tolerances as
    constraints (limited-memory Hessian with
    :func:`~tdcr_nlp.analysis.inverse.driver.cmi_phase_ipopt_settings`, docs/scenario.md "Stiffness phase").
    Each alternative is verified by the forward sequence. Targets no order reaches end with
    ``success=False`` and the reason of the closest one (out of reach, negative or too much tension).
    The orders are independent pieces for :func:`~tdcr_nlp.analysis.executor.execute` (``execution``; default
    this process); the answer does not depend on where they ran.
    """
    if stiffness not in ("max", "min", "none"):
        raise ModelError(f"stiffness must be 'max', 'min' or 'none'; got {stiffness!r}")
    check_model_terms(model, environment, [])
    n = robot.n_disks
    start = time.perf_counter()
    build = 0.0
    locks = tuple(robot.lock_disks if lock_disks is None else lock_disks)
    robot = with_lock_disks(robot, [locks] + [tuple(o) for o in (orders or [])])
    if orders is None:
        if not locks:
            locks = (0,)
        orders = engagement_orders(locks, max_steps)
    orders = [tuple(order) for order in orders]
    target_positions, weights, direction, guess = plan_inputs(robot, target)
    reach_point = target_positions[n] if weights[n] > 0 else None
    tasks = [PlanTask(robot, order, target, stiffness, effort_weight, environment, model, solver, options, guess)
             for order in orders]
    found: dict[int, tuple] = {}
    execution = execution or ExecutorOptions(workers=1)
    pieces = order_pieces(orders, None if execution.scheduler else (execution.workers or available_cores()))

    def done(piece: int, outputs: list) -> None:
        for index, output in zip(pieces[piece], outputs, strict=True):
            found[index] = output
            if progress:
                alternative = output[0]
                progress(len(found), len(orders), f"order {list(alternative.order)}: "
                         f"{'feasible' if alternative.feasible else 'infeasible'}, {alternative.message}")

    execute(plan_orders, [tuple(tasks[i] for i in piece) for piece in pieces], options=execution, on_done=done)
    alternatives = [found[i][0] for i in range(len(tasks))]
    build += sum(found[i][1] for i in range(len(tasks)))
    if reach_point is not None and np.linalg.norm(reach_point) > robot.length:
        for k, alt in enumerate(alternatives):
            alternatives[k] = replace(alt, feasible=False,
                                      message=f"out of reach: the target is {np.linalg.norm(reach_point):.4g} m from "
                                              f"the base, the robot is {robot.length:.4g} m long; " + alt.message)
    ranked = sorted(alternatives, key=lambda a: (not a.feasible, a.score if a.feasible else a.tip_error_m))
    ranked = [replace(a, rank=i + 1) for i, a in enumerate(ranked)]
    success = bool(ranked and ranked[0].feasible)
    message = "ok" if success else ("no lock order reaches the target: " + ranked[0].message if ranked
                                    else "no candidate order")
    return PlanResult(
        success=success,
        message=message,
        stiffness=stiffness,
        alternatives=tuple(ranked),
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
    )


def _plan_parameters(nlp, robot, environment, steps, *, target_positions, weights, direction):
    p = shape_parameters(nlp, robot, environment, steps, target=target_positions, weights=weights)
    if direction is not None:
        nlp.parameters.set(p, "direction_target", direction)
        nlp.parameters.set(p, "w_direction", 1.0)
    return p


def _plan_one(robot, order, steps, *, target, target_positions, weights, direction, stiffness, effort_weight,
              environment,
              model, solver, options):
    n = robot.n_disks
    layouts = step_layouts(steps)
    build = 0.0
    warm = verify_forward(robot, steps, environment, model, solver)
    first = run_first_phase(robot, model, layouts, steps, warm, options=options,
                            parameters=lambda nlp: _plan_parameters(nlp, robot, environment, steps,
                                                                    target_positions=target_positions, weights=weights,
                                                         direction=direction))
    nlp, ipopt, reach, p = first.nlp, first.solver, first.run, first.p
    build += first.build_time_s
    phases = [reach]
    position_tol, direction_tol = target.position_tolerance, target.direction_tolerance
    errors = disk_errors(nlp_disk_positions(nlp, reach.w, p), target_positions)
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
            messages.append(f"tip direction off by {math.degrees(reach_direction):.3g} deg > "
                            f"{math.degrees(direction_tol):.3g} deg")
    if reached:
        if stiffness == "none":
            snlp, s_ipopt, s_build = nlp, ipopt, 0.0
            sp = p.copy()
        else:
            snlp, s_nlp = build_nlp(nlp_spec(robot, model, (layouts,), compliance=True,
                                          compliance_form=options.compliance_form))
            s_ipopt, s_build = ipopt_solver(snlp, options, options.compliance_hessian,
                                            ipopt_settings=cmi_phase_ipopt_settings(options),
                                            compiled=solver.compiled if solver is not None else False)
            build += s_nlp + s_build
            sp = _plan_parameters(snlp, robot, environment, steps, target_positions=target_positions, weights=weights,
                                  direction=direction)
            copy_friction_directions(nlp, p, snlp, sp)
            snlp.parameters.set(sp, "w_cmi", 1.0 if stiffness == "max" else -1.0)
        snlp.parameters.set(sp, "w_shape", 0.0)
        snlp.parameters.set(sp, "w_direction", 0.0)
        snlp.parameters.set(sp, "w_effort", effort_weight if stiffness != "none" else 1.0)
        s_lbx, s_ubx = snlp.variable_bounds(options.max_tension)
        s_lbg, s_ubg = snlp.constraint_bounds(
            distance_tolerance=position_tol, weights=weights,
            direction_tolerance=direction_tol if direction is not None else None
        )
        stiff = run_ipopt(snlp, s_ipopt, s_build, transfer_solution(nlp, reach.w, snlp, sp), sp, lbx=s_lbx, ubx=s_ubx,
                          lbg=s_lbg, ubg=s_ubg)
        phases.append(stiff)
        if stiff.success:
            best_nlp, best_run, best_p = snlp, stiff, sp
        else:
            messages.append(f"stiffness phase did not converge ({stiff.status}); reach-phase tensions kept")
    tensions = nlp_tensions(best_nlp, best_run.w)
    verification = verify_forward(robot, replace_tensions(steps, tensions), environment, model, solver)
    tip_error = direction_error = shape_error = cmi = float("nan")
    if is_complete(verification, steps):
        final = verification.final
        if weights[n] > 0:
            tip_error = float(np.linalg.norm(final.tip_position - target_positions[n]))
        if target.disk_positions is not None:
            shape_error = float(np.max(disk_errors(final.disk_positions, target_positions)[1:]))
        direction_error = _angle(final.disk_frames[-1, :3, 2], direction) if direction is not None else 0.0
        cmi = compliance(final).cmi
        gap = float(np.max(disk_errors(final.disk_positions, nlp_disk_positions(best_nlp, best_run.w, best_p))))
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


