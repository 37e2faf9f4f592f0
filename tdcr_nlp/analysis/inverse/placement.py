"""Compliance-optimal lock placement (layer 4): :func:`place_locks`."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace
from collections.abc import Sequence

import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.executor import ExecutorOptions, Progress, execute
from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner
from tdcr_nlp.analysis.studies import configuration_steps, shape_tensions
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.analysis.inverse.driver import (
    InverseOptions, check_model_terms, is_complete, verify_forward, with_lock_disks,
)
from tdcr_nlp.analysis.inverse.planning import PlanTarget, PlanTask, plan_inputs, plan_order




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
            {"shape": c.shape, "configuration": c.configuration, "disks": " ".join(str(d) for d in c.disks),
             "d": c.disks[0] if len(c.disks) == 1 else -1, "cmi_m_N": c.cmi, "success": c.success}
            for c in self.candidates
        ]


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


@dataclass(frozen=True)
class PlacementTask:
    """One placement of :func:`place_locks` (a piece for the executor)."""

    robot: Robot
    shape: str
    configuration: int
    disks: tuple
    tau: float
    model: ModelOptions
    solver: SolverOptions | None


def placement_task(robot: Robot, shape: str, configuration: int, disks: Sequence[int], tau: float | None = None, *,
                   model: ModelOptions = ModelOptions(), solver: SolverOptions | None = None) -> PlacementTask:
    """The piece that evaluates one placement: the seed recipe on ``robot`` with a lock mechanism at every disk,
    no friction and (default) the robot's 90-degree tension ``tau`` [N]."""
    study_robot = replace(robot, lock_disks=tuple(range(robot.n_disks + 1)), friction_coefficient=0.0)
    tau = robot.ninety_degree_tension() if tau is None else float(tau)
    return PlacementTask(study_robot, shape, configuration, tuple(disks), tau, model, solver)


def placement_run(task: PlacementTask) -> tuple[list[Step], SequenceResult]:
    """The seed recipe's steps with intermediate locks ``task.disks`` and their solved sequence (no gravity)."""
    tau1, tau2 = shape_tensions(task.shape, task.configuration, task.tau, len(task.robot.tendons))
    steps = placement_steps(task.configuration, task.disks, task.robot.n_disks, tau1, tau2)
    return steps, SequenceRunner(task.robot, task.model, task.solver).run(steps, Environment())


def evaluate_placement(task: PlacementTask) -> PlacementCandidate:
    """The seed recipe's sequence with intermediate locks ``task.disks``, its final CMI."""
    steps, result = placement_run(task)
    ok = is_complete(result, steps)
    cmi = compliance(result.final).cmi if ok else float("nan")
    return PlacementCandidate(task.shape, task.configuration, task.disks, cmi, ok, result.final.tip_position)


def place_locks(
    robot: Robot,
    shapes: Sequence[str] = ("C", "S"),
    configurations: Sequence[int] = (1, 2),
    *,
    n_locks: int = 1,
    objective: str = "min",
    tau: float | None = None,
    max_exhaustive: int = 500,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    progress: Progress | None = None,
    execution: ExecutorOptions | None = None,
) -> PlacementResult:
    """The intermediate lock disks (from ``1..n-1``) that minimise (or maximise) the final CMI.

    The tensions follow the seed study (:func:`~tdcr_nlp.analysis.studies.shape_tensions`; C: ``tau1 = tau2 =
    (tau, 0, 0)``, S: ``(tau, 0, 0)`` then ``2 (0, tau, tau)``, swapped for configuration 2), no gravity or friction.
    All ``C(n-1, n_locks)`` placements are evaluated when there are at most ``max_exhaustive``; otherwise a greedy
    build-up followed by one-disk moves to neighbouring disks until no move improves (``method = "local"``).
    Exhaustive placements run through :func:`~tdcr_nlp.analysis.executor.execute` (``execution``; default this
    process), the local search in this process.
    """
    if objective not in ("min", "max"):
        raise ModelError(f"objective must be 'min' or 'max'; got {objective!r}")
    n = robot.n_disks
    if not 1 <= n_locks <= n - 1:
        raise ModelError(f"n_locks must lie in 1..{n - 1}; got {n_locks}")
    sign = 1.0 if objective == "min" else -1.0
    start = time.perf_counter()
    cache: dict = {}
    evaluations: list[PlacementCandidate] = []

    def task(shape: str, configuration: int, disks: tuple) -> PlacementTask:
        return placement_task(robot, shape, configuration, disks, tau, model=model, solver=solver)

    def evaluate(shape: str, configuration: int, disks: tuple) -> PlacementCandidate:
        key = (shape, configuration, disks)
        if key not in cache:
            cache[key] = evaluate_placement(task(shape, configuration, disks))
            evaluations.append(cache[key])
        return cache[key]

    def value(c: PlacementCandidate) -> float:
        return sign * c.cmi if c.success and np.isfinite(c.cmi) else math.inf

    interior = list(range(1, n))
    count = math.comb(len(interior), n_locks)
    method = "exhaustive" if count <= max_exhaustive else "local"
    optima = {}
    jobs = [(s, c) for s in shapes for c in configurations]
    if method == "exhaustive":  # every placement is an independent piece: run them all through the executor
        keys = [(s, c, disks) for s, c in jobs for disks in itertools.combinations(interior, n_locks)]
        found: dict[int, PlacementCandidate] = {}
        execute(evaluate_placement, [task(*key) for key in keys], options=execution or ExecutorOptions(workers=1),
                on_done=found.__setitem__)
        for index, key in enumerate(keys):
            cache[key] = found[index]
            evaluations.append(found[index])
    for job_index, (shape, configuration) in enumerate(jobs, start=1):
        if method == "exhaustive":
            best = min((evaluate(shape, configuration, disks) for disks in itertools.combinations(interior, n_locks)),
                       key=value)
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
                            trial = evaluate(shape, configuration,
                                             tuple(sorted(best.disks[:i] + (move,) + best.disks[i + 1 :])))
                            if value(trial) < value(best):
                                best, improved = trial, True
        optima[(shape, configuration)] = best
        if progress:
            progress(job_index, len(jobs),
                     f"{shape}-shape configuration {configuration}: best disks {list(best.disks)}, CMI {best.cmi:.4g}")
    return PlacementResult(
        objective=objective,
        n_locks=n_locks,
        method=method,
        optima=optima,
        candidates=tuple(evaluations),
        solve_time_s=time.perf_counter() - start,
    )




# ------------------------------------------------------------------------------ placement for a task of the user's
LOCK_ORDERS = ("proximal_first", "distal_first", "every")
MEASURES = ("cmi", "compliance_along")
TENSION_CHOICES = ("stiffest", "least_effort")
MAX_TASK_LAYOUTS = 455  # C(15, 3): three locks among disks 1..15 of the seed robot


def task_orders(candidates: Sequence[int], n_locks: int, fixed_locks: Sequence[int] = (0,),
                lock_order: str = "proximal_first") -> list[tuple[int, ...]]:
    """Engagement orders of every layout: the fixed locks first (as listed), then ``n_locks`` of the candidate
    disks, nearest the base first (``proximal_first``), nearest the tip first (``distal_first``) or in every
    order (``every``: each permutation is its own candidate)."""
    if lock_order not in LOCK_ORDERS:
        raise ModelError(f"lock_order must be one of {LOCK_ORDERS}; got {lock_order!r}")
    fixed = tuple(fixed_locks)
    free = sorted(set(candidates) - set(fixed))
    orders = []
    for chosen in itertools.combinations(free, n_locks):
        if lock_order == "every":
            orders += [fixed + perm for perm in itertools.permutations(chosen)]
        else:
            orders.append(fixed + (chosen if lock_order == "proximal_first" else tuple(reversed(chosen))))
    return orders


@dataclass(frozen=True)
class LayoutCandidate:
    """One lock layout planned for the task, verified by a forward run.

    Attributes
    ----------
    rank : int
        1 = best; feasible layouts first (by ``measure``), then the infeasible ones (by tip or shape error).
    order : tuple of int
        Lock disks in the order they engage (fixed locks first).
    placed : tuple of int
        The placed lock disks (sorted).
    feasible : bool
        The planned tensions reach the target within its tolerances, verified by the forward sequence.
    reason : str
        ``ok`` or why the layout is infeasible (out of reach, negative or too much tension, no convergence...).
    measure : float
        The ranking value: CMI [m/N] or the tip's translational compliance along ``direction`` [m/N]; nan
        when infeasible.
    cmi : float
        Final CMI [m/N] of the verified sequence (nan when it failed).
    tip_error_m, shape_error_m, direction_error_rad : float
        Verified errors (nan where the target has no such part).
    tensions : ndarray, shape (steps, n_tendons) [N]
    disk_positions : ndarray, shape (n+1, 3) [m] or None
        The verified final shape.
    """

    rank: int
    order: tuple
    placed: tuple
    feasible: bool
    reason: str
    measure: float
    cmi: float
    tip_error_m: float
    shape_error_m: float
    direction_error_rad: float
    tensions: np.ndarray = field(repr=False)
    disk_positions: np.ndarray | None = field(repr=False, default=None)

    def row(self) -> dict:
        """A tidy CSV row."""
        return {"rank": self.rank, "order": " ".join(map(str, self.order)), "placed": " ".join(map(str, self.placed)),
                "feasible": self.feasible, "measure": self.measure, "cmi_m_N": self.cmi,
                "tip_error_m": self.tip_error_m, "shape_error_m": self.shape_error_m,
                "direction_error_deg": math.degrees(self.direction_error_rad),
                "tensions_N": "; ".join(" ".join(f"{v:.6g}" for v in step) for step in self.tensions),
                "reason": self.reason}


@dataclass(frozen=True)
class TaskPlacementResult:
    """Every candidate layout of a task, ranked (:func:`place_locks_for_task`)."""

    measure: str
    objective: str
    n_locks: int
    layouts: tuple
    solve_time_s: float

    @property
    def success(self) -> bool:
        """At least one layout is feasible."""
        return bool(self.layouts) and self.layouts[0].feasible

    @property
    def best(self) -> LayoutCandidate | None:
        """The best feasible layout (None when there is none)."""
        return self.layouts[0] if self.success else None

    def rows(self) -> list[dict]:
        """Tidy rows, ranked."""
        return [layout.row() for layout in self.layouts]


@dataclass(frozen=True)
class TaskLayoutTask:
    """One layout of :func:`place_locks_for_task` (a piece for the executor)."""

    plan: PlanTask
    measure: str
    direction: tuple | None


STIFFNESS_NOTE = "stiffness phase did not converge"


def layout_feasibility(alternative, plan: PlanTask) -> tuple[bool, str]:
    """``(feasible, reason)`` of a planned layout: the verified errors within the target's tolerances. A
    stiffness phase that did not converge leaves the reach phase's (verified) tensions: still feasible, the
    reason says so (its measure is that of the reach-phase tensions)."""
    if alternative.feasible:
        return True, "ok"
    parts = alternative.message.split("; ")
    only_stiffness = parts != ["ok"] and all(p.startswith(STIFFNESS_NOTE) or p == "reach-phase tensions kept"
                                             for p in parts)
    target, slack = plan.target, plan.options.branch_tolerance
    errors = [e for e in (alternative.tip_error_m, alternative.shape_error_m) if not math.isnan(e)]
    within = (all(e <= target.position_tolerance * (1 + 1e-6) + slack for e in errors)
              and alternative.direction_error_rad <= target.direction_tolerance * (1 + 1e-6))
    if only_stiffness and within and not math.isnan(alternative.cmi):
        return True, "feasible with the reach phase's tensions: " + alternative.message
    if parts == ["ok"]:  # every phase converged, the verified error is too large
        return False, (f"verified position error {max(errors):.3g} m exceeds the tolerance "
                       f"{target.position_tolerance:.3g} m"
                       if errors else "verified tip direction outside the tolerance")
    return False, alternative.message


def plan_layout(task: TaskLayoutTask) -> LayoutCandidate:
    """Plan the tensions of one layout (the plan NLP, :func:`~.planning.plan_order`), verify them by a forward
    run and evaluate the ranking measure there."""
    alternative, _ = plan_order(task.plan)
    plan = task.plan
    feasible, reason = layout_feasibility(alternative, plan)
    positions, measure, cmi = None, float("nan"), alternative.cmi
    steps = [Step(layout, tuple(t)) for layout, t in zip(alternative.layouts, alternative.tensions, strict=True)]
    verification = verify_forward(plan.robot, steps, plan.environment, plan.model, plan.solver)
    if is_complete(verification, steps):
        final = verification.final
        positions = final.disk_positions
        if feasible:
            result = compliance(final)
            if task.measure == "cmi":
                measure = result.cmi
            else:
                u = np.asarray(task.direction, dtype=float)
                u = u / np.linalg.norm(u)
                measure = float(u @ result.translational @ u)
    return LayoutCandidate(0, alternative.order, tuple(sorted(plan.order)),
                           feasible, reason, measure, cmi,
                           alternative.tip_error_m, alternative.shape_error_m, alternative.direction_error_rad,
                           alternative.tensions, positions)


def place_locks_for_task(
    robot: Robot,
    target: PlanTarget,
    candidates: Sequence[int],
    *,
    n_locks: int = 1,
    fixed_locks: Sequence[int] = (0,),
    lock_order: str = "proximal_first",
    measure: str = "cmi",
    direction: Sequence[float] | None = None,
    objective: str = "min",
    tensions: str = "stiffest",
    effort_weight: float = 0.01,
    environment: Environment = Environment(),
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
    progress: Progress | None = None,
    execution: ExecutorOptions | None = None,
) -> TaskPlacementResult:
    """Where to put ``n_locks`` (1-3) locks among ``candidates`` for a task of the user's.

    Every layout (:func:`task_orders`: the fixed locks, then the placed ones in ``lock_order``; step ``e``
    engages the first ``e`` locks) gets its tensions from the plan NLP (:func:`~.planning.plan_order`: reach the
    target, then the stiffest (``objective="min"``) or most compliant (``"max"``) final CMI within the
    tolerances plus ``effort_weight`` times the tension effort; ``tensions="least_effort"``: the least tension
    effort instead), verified by the forward sequence. Feasible
    layouts are ranked by ``measure``: ``cmi`` or ``compliance_along`` ``direction`` (``u^T C_tt u`` of the
    tip's translational compliance), lowest first for ``objective="min"``. Infeasible layouts keep their reason.
    Exhaustive (at most :data:`MAX_TASK_LAYOUTS` layouts), each layout an independent piece for the executor.
    """
    if not 1 <= n_locks <= 3:
        raise ModelError(f"n_locks must be 1, 2 or 3 for a task placement; got {n_locks}")
    if measure not in MEASURES:
        raise ModelError(f"measure must be one of {MEASURES}; got {measure!r}")
    if measure == "compliance_along" and (direction is None or not np.linalg.norm(direction) > 0):
        raise ModelError("measure compliance_along needs a non-zero direction")
    if objective not in ("min", "max"):
        raise ModelError(f"objective must be 'min' or 'max'; got {objective!r}")
    orders = task_orders(candidates, n_locks, fixed_locks, lock_order)
    if not orders:
        raise ModelError(f"no layout: {len(set(candidates) - set(fixed_locks))} free candidate disks for {n_locks} "
                         "locks")
    if len(orders) > MAX_TASK_LAYOUTS:
        raise ModelError(f"{len(orders)} layouts; at most {MAX_TASK_LAYOUTS} are planned exhaustively")
    start = time.perf_counter()
    robot = with_lock_disks(robot, orders)
    check_model_terms(model, environment, [])
    _, _, _, guess = plan_inputs(robot, target)
    if tensions not in TENSION_CHOICES:
        raise ModelError(f"tensions must be one of {TENSION_CHOICES}; got {tensions!r}")
    stiffness = "none" if tensions == "least_effort" else ("max" if objective == "min" else "min")
    tasks = [TaskLayoutTask(PlanTask(robot, order, target, stiffness, effort_weight, environment, model, solver,
                                     options, guess), measure, None if direction is None else tuple(direction))
             for order in orders]
    found: dict[int, LayoutCandidate] = {}

    def done(index: int, layout: LayoutCandidate) -> None:
        found[index] = layout
        if progress:
            state = f"{layout.measure:.4g} m/N" if layout.feasible else f"infeasible: {layout.reason}"
            progress(len(found), len(tasks), f"locks {list(layout.order)}: {state}")

    execute(plan_layout, tasks, options=execution or ExecutorOptions(workers=1), on_done=done)
    sign = 1.0 if objective == "min" else -1.0
    layouts = [found[i] for i in range(len(tasks))]
    fixed = set(fixed_locks)
    layouts = [replace(c, placed=tuple(sorted(set(c.order) - fixed))) for c in layouts]

    def key(c: LayoutCandidate):
        if c.feasible:
            return (0, sign * c.measure, c.order)
        error = c.shape_error_m if not math.isnan(c.shape_error_m) else c.tip_error_m
        return (1, error if not math.isnan(error) else math.inf, c.order)

    ranked = tuple(replace(c, rank=i + 1) for i, c in enumerate(sorted(layouts, key=key)))
    return TaskPlacementResult(measure, objective, n_locks, ranked, time.perf_counter() - start)
