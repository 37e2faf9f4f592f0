"""Solving the Cosserat reference model (:mod:`tdcr_nlp.model.cosserat`): Newton through the package's solver
chain, load continuation when a direct solve fails, and locking sequences (layer 3).

Full Newton steps first (CasADi's line search stalled on this system: 100 iterations without converging
against 11 full steps); the residual is re-evaluated at the returned point.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step, wrench_array
from tdcr_nlp.model.cosserat import CosseratOptions, CosseratProblem, LockedRods, build_cosserat_problem
from tdcr_nlp.model.layout import locked_portions, next_locked_lengths
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import NewtonSolver, SolverChain, SolverOptions, residual_norm
from tdcr_nlp.solve.path import ContinuationOptions, follow_path
from tdcr_nlp.solve.results import DiskFramesView



@dataclass(frozen=True)
class CosseratSolution(DiskFramesView):
    """A Cosserat equilibrium solve (SI).

    Attributes
    ----------
    success : bool
        Finite and ``residual_norm <= tolerance``, re-evaluated at ``x``.
    residual_norm : float
        Max-norm of the dimensionless residual at ``x``.
    disk_frames : ndarray, shape (n+1, 4, 4)
        ``T_base_disk`` [m], base first (the PCC model's convention).
    iterations : int
        Newton iterations, summed over attempts and continuation substeps.
    solve_time_s : float
        Wall time [s] of the solve (the symbolic build excluded).
    x : ndarray, shape (n_x,)
        Scaled unknowns (a warm start for the same problem).
    message : str
    method : str
        ``direct`` or ``continuation``.
    substeps : int
        Accepted continuation substeps (0 for a direct solve).
    rod_lengths : ndarray, shape (n, n_b)
        Rod lengths [m] per subsegment.
    rod_forces : ndarray, shape (d, n_b)
        Axial forces [N] of the locked rods (tension positive).
    locked : LockedRods or None
        Engaged locks and their locked lengths ``ell*`` (None: unlocked).
    robot : Robot
        The robot solved.
    options : CosseratOptions
        The grid and solver settings the problem was built and solved with.
    tensions : ndarray, shape (n_tendons,)
        Actuator tensions [N].
    wrenches : ndarray, shape (n, 6)
        Point wrenches [N, N m], base frame, row ``j-1`` for disk ``j``.
    gravity : ndarray, shape (3,)
        [m/s^2], base frame.

    Plain, frozen data like :class:`tdcr_nlp.analysis.sequence.StepResult` (NumPy arrays and frozen
    descriptions, no CasADi object): the problem is :func:`solution_problem` and its parameter vector
    :func:`solution_parameters`, rebuilt from these fields for whoever evaluates the model again.
    """

    success: bool
    residual_norm: float
    disk_frames: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    rod_lengths: np.ndarray = field(repr=False)
    rod_forces: np.ndarray = field(repr=False)
    robot: Robot = field(repr=False)
    options: CosseratOptions = field(repr=False)
    tensions: np.ndarray = field(repr=False)
    wrenches: np.ndarray = field(repr=False)
    gravity: np.ndarray = field(repr=False)
    iterations: int = 0
    solve_time_s: float = 0.0
    message: str = ""
    method: str = ""
    substeps: int = 0
    locked: LockedRods | None = field(default=None, repr=False)


def solution_problem(solution: CosseratSolution) -> CosseratProblem:
    """The problem ``solution`` was solved with, rebuilt from its description (robot, options, engaged locks):
    a cached build, cheap after the first."""
    layout = () if solution.locked is None else solution.locked.layout
    return build_cosserat_problem(solution.robot, solution.options, layout)


def solution_parameters(problem: CosseratProblem, solution: CosseratSolution) -> np.ndarray:
    """The parameter vector of ``solution``'s equilibrium (its loads and locked lengths) in ``problem``: its own
    :func:`solution_problem` or another grid of the same robot and lock layout."""
    return problem.parameters(solution.tensions, solution.wrenches, solution.gravity,
                              locked_lengths=None if solution.locked is None else solution.locked.lengths)


def node_states(solution: CosseratSolution) -> tuple[np.ndarray, np.ndarray]:
    """SI states (18, M+1) of ``solution`` along its grid after and before the disk jumps (``p, vec R, n, m``)."""
    problem = solution_problem(solution)
    post, pre = problem.states(solution.x, solution_parameters(problem, solution))
    return post.full(), pre.full()


class PlainNewtonSolver(NewtonSolver):
    """CasADi ``newton`` with full steps (no line search), quiet about NaN trial points.

    On the shooting/collocation systems the max-norm backtracking of CasADi's ``newton`` stalls far from the
    solution (measured: a 90 degree bend of the seed robot from the straight state, collocation d = 2, N = 4:
    no convergence in 100 line-searched iterations, 11 full steps), so full steps come first. Success is
    judged as for every back-end of the package: residual re-evaluated at the returned point, finite and
    below tolerance (a diverging full step that reaches NaN is a failure, not a silent "success").
    """

    name = "newton_full_step"
    line_search = False

    def _build(self, problem):
        opts = {
            # the rod-force rows carry a round-off floor of ~1e-12 (E A_b / ell* times the rounding of ell),
            # so stop at a tenth of the tolerance rather than the package's hundredth
            "abstol": self.tolerance * 1e-1,
            "abstolStep": 1e-14,  # the unknowns are O(1)
            "max_iter": self.max_iterations,
            "error_on_fail": False,
            "line_search": self.line_search,
            "jacobian_function": problem.residual_jacobian,
            "show_eval_warnings": False,  # NaN trial points are expected; the re-evaluated residual says so
        }
        return ca.rootfinder(f"{self.name}_{problem.residual.name()}", "newton", problem.residual, opts)


class LineSearchNewtonSolver(PlainNewtonSolver):
    """CasADi ``newton`` with its backtracking line search (the package's NewtonSolver, quiet)."""

    name = "newton_line_search"
    line_search = True


@lru_cache(maxsize=16)
def _chain(tolerance: float, max_iterations: int, fallback: tuple[str, ...], line_search: bool) -> SolverChain:
    """Full-step Newton, then (``line_search``) line-searched Newton, then ``fallback``, as a SolverChain."""
    settings = SolverOptions(method="newton", tolerance=tolerance, max_iterations=max_iterations, fallback=fallback)
    chain = SolverChain(settings)
    backends = [PlainNewtonSolver(tolerance, max_iterations)]
    if line_search:
        backends.append(LineSearchNewtonSolver(tolerance, max_iterations))
    chain.backends = backends + [b for b in chain.backends if b.name != "newton"]
    return chain


# The Cosserat reference's acceptance in the one continuation loop (the PCC runner's ContinuationOptions default
# is 0.3 and 1e-7). Measured on the speed-accuracy study (6 scenes x 4 grids) and a 4-step locking sequence:
# with 0.3 the disk positions agree to 2.1e-12 m but the Cosserat rows take 2-40 % more Newton iterations, so the
# reference keeps its looser ratio and its study rows stay as they were.
COSSERAT_CORRECTOR_RATIO = 0.5
COSSERAT_ABSOLUTE_MOVE = 1e-8


def continue_in_load(
    problem: CosseratProblem,
    x_start: np.ndarray,
    p_start: np.ndarray,
    p_end: np.ndarray,
    options: CosseratOptions | None = None,
) -> tuple[np.ndarray, bool, int, int, str]:
    """Follow the equilibrium from ``(x_start, p_start)`` to ``p_end`` along ``p(l) = p_start + l (p_end - p_start)``.

    The package's one continuation loop (:func:`tdcr_nlp.solve.path.follow_path`): tangent predictor
    ``x + h dx/dl`` (implicit-function theorem, exact sparse Jacobians) and a Newton corrector; a substep is
    accepted when the corrector converges and moves less than ``COSSERAT_CORRECTOR_RATIO`` times the predicted
    step plus ``COSSERAT_ABSOLUTE_MOVE`` (it stays on the branch), otherwise it is halved down to
    ``min_load_step``; accepted steps double. No snap-through: the reference is only solved where its path is smooth.

    Returns
    -------
    x, success, iterations, substeps, message
    """
    options = options or problem.options
    chain = _chain(options.tolerance, options.continuation_iterations, options.fallback, True)
    p_start, p_end = np.asarray(p_start, float), np.asarray(p_end, float)
    dp = p_end - p_start

    def predict(x: np.ndarray, lam: float, h: float) -> np.ndarray:
        tangent = problem.tangent(x, p_start + lam * dp, dp).full().ravel()
        return x + h * (tangent if np.all(np.isfinite(tangent)) else np.zeros_like(x))

    def correct(x_pred: np.ndarray, lam: float, h: float):
        # a CosseratProblem has every member the chain uses; the chain's hint names only the PCC problem
        return chain.solve(problem, x_pred, p_start + (lam + h) * dp if lam + h < 1.0 else p_end)  # type: ignore[arg-type]

    settings = ContinuationOptions(corrector_ratio=COSSERAT_CORRECTOR_RATIO, absolute_move=COSSERAT_ABSOLUTE_MOVE,
                                   first_substep=options.first_load_step, min_substep=options.min_load_step)
    outcome = follow_path(problem.complete(x_start, p_start), predict=predict, correct=correct,
                          scaled_norm=problem.scaled_norm, options=settings)
    if not outcome.success:
        assert outcome.failed is not None
        return (outcome.failed.x, False, outcome.iterations, outcome.substeps,
                f"continuation stopped at {outcome.lam:.4f} of the load: {outcome.failed.message}")
    return outcome.x, True, outcome.iterations, outcome.substeps, f"continuation in {outcome.substeps} substeps"


def solve_cosserat(
    robot: Robot,
    tensions,
    *,
    wrenches: np.ndarray | None = None,
    gravity=None,
    options: CosseratOptions = CosseratOptions(),
    locked: LockedRods | None = None,
    x0: np.ndarray | None = None,
    start: tuple[np.ndarray, np.ndarray] | None = None,
) -> CosseratSolution:
    """Solve the Cosserat equilibrium of ``robot`` under the given loads.

    Parameters
    ----------
    robot : Robot
        Frictionless (``friction_coefficient == 0``).
    tensions : (n_tendons,) [N]
    wrenches : (n, 6) [N, N m], base frame, at disk centres 1..n (row ``j-1`` for disk ``j``)
    gravity : (3,) [m/s^2], base frame (default none)
    options : CosseratOptions
    locked : LockedRods or None
        Engaged locks and ``ell*`` (``rod_axial``); ``None`` for an unlocked robot.
    x0 : ndarray or None
        Warm start: the ``x`` of a solution on the same grid (any lock layout: the state part is used and
        the rod forces are filled in); default ``start``'s state, else the straight rod.
    start : (x, p) or None
        A known equilibrium ``x`` (same grid) of this problem at parameters ``p`` to continue from when the
        direct solve fails (default: the straight rod at zero load, valid for an unlocked robot).

    Returns
    -------
    CosseratSolution
        First a direct Newton solve from ``x0``; if it fails, continuation in load from ``start``
        (every load ramped linearly: tensions, wrenches, gravity).
    """
    layout = () if locked is None else locked.layout
    if start is None and locked_portions(layout):
        raise ModelError("a locked solve needs a start equilibrium (see cosserat_two_step)")
    problem = build_cosserat_problem(robot, options, layout)
    begin = time.perf_counter()
    tensions = np.array(tensions, dtype=float)
    wrenches = np.zeros((robot.n_disks, 6)) if wrenches is None else np.array(wrenches, dtype=float)
    gravity = np.zeros(3) if gravity is None else np.array(gravity, dtype=float)
    p = problem.parameters(
        tensions=tensions,
        wrenches=wrenches,
        gravity=gravity,
        locked_lengths=None if locked is None else locked.lengths,
    )
    if start is None:
        start = (problem.straight_state(), problem.parameters(tensions=np.zeros(len(robot.tendons))))
    start = (problem.complete(start[0], start[1]), np.asarray(start[1], float))
    x0 = start[0] if x0 is None else problem.complete(x0, p)
    chain = _chain(options.tolerance, options.max_iterations, options.fallback, False)
    sol = chain.solve(problem, x0, p)  # type: ignore[arg-type]  # a CosseratProblem serves the chain (see above)
    x, success, iterations, substeps = sol.x, sol.success, sol.iterations, 0
    method, message = "direct", sol.message
    if not success:
        x, success, more, substeps, message = continue_in_load(problem, start[0], start[1], p, options)
        iterations += more
        method = "continuation"
    norm = residual_norm(problem, x, p)
    success = bool(success and np.isfinite(norm) and norm <= options.tolerance)
    d = len(problem.portions)
    forces = problem.rod_forces(x, p).full()[: robot.n_rods, :d].T if d else np.zeros((0, robot.n_rods))
    return CosseratSolution(
        success=success,
        residual_norm=norm,
        disk_frames=problem.frames(x),
        iterations=iterations,
        solve_time_s=time.perf_counter() - begin,
        x=x,
        message=message,
        method=method,
        substeps=substeps,
        rod_lengths=problem.rod_lengths_per_subsegment(x),
        rod_forces=forces,
        locked=locked,
        robot=robot,
        options=options,
        tensions=tensions,
        wrenches=wrenches,
        gravity=gravity,
    )


def layout_change_wrenches(previous: CosseratSolution, problem: CosseratProblem, p: np.ndarray) -> np.ndarray:
    """Point wrenches (n, 6) [N, N m] (base frame, at disk centres 1..n, row ``j-1`` for disk ``j``) that keep
    ``previous``'s equilibrium one of ``problem`` (another lock layout of the same grid) at parameters ``p``:
    each disk's resultant under ``previous``'s own layout and parameters minus its resultant under ``problem``'s
    (docs/model.md section 9: a released portion's rod forces, whatever a layout change takes away).

    The state part of ``previous.x`` gives the same integrated rod between the disks in both layouts, and the
    disk jumps are the only rows that differ, so with these wrenches added to ``p`` the previous state (completed
    for ``problem``) is an equilibrium of ``problem``: the start a load ramp that removes them continues from.
    """
    old = solution_problem(previous)
    force_old, moment_old = old.disk_loads(previous.x, solution_parameters(old, previous))
    force_new, moment_new = problem.disk_loads(problem.complete(previous.x, p), p)
    return np.vstack([(force_old - force_new).full(), (moment_old - moment_new).full()]).T


def cosserat_steps(
    robot: Robot,
    steps: Sequence[tuple[tuple[int, ...], np.ndarray, np.ndarray]],
    gravity,
    options: CosseratOptions = CosseratOptions(),
) -> list[CosseratSolution]:
    """Solve a locking sequence with the Cosserat model, each step from the previous one, with the locked-length
    rule of every sequence runner (:func:`tdcr_nlp.model.layout.next_locked_lengths`; locked rods as
    ``rod_axial``).

    Parameters
    ----------
    robot : Robot
        Frictionless.
    steps : sequence of ``(layout, tensions (n_tendons,) [N], wrenches (n, 6) [N, N m])``
    gravity : (3,) [m/s^2], base frame, in every step

    Returns
    -------
    list of CosseratSolution
        One per step, up to and including the first that fails. A step starts from the previous step's
        equilibrium at the previous loads (the first from the straight rod at zero load; locked from the start:
        the straight rod's lengths) and is solved directly, by continuation in load where that fails.
    """
    gravity = np.asarray(gravity, dtype=float)
    solutions: list[CosseratSolution] = []
    previous: CosseratSolution | None = None
    layout_prev: tuple[int, ...] = ()
    locked_lengths_prev: dict[tuple[int, int], np.ndarray] = {}
    for index, (layout, tensions, wrenches) in enumerate(steps):
        layout = tuple(sorted(set(layout)))
        portions = locked_portions(layout)
        if previous is None and not portions:
            solution = solve_cosserat(robot, tensions, wrenches=wrenches, gravity=gravity, options=options)
        else:
            if previous is None:  # locked from the start: rod lengths of the straight rod, from zero load
                straight = build_cosserat_problem(robot, options, ())
                x_start = straight.straight_state()
                rod_sub = straight.rod_lengths_per_subsegment(x_start)
                old_tensions, old_wrenches = np.zeros(len(robot.tendons)), None
                start_gravity = None
            else:
                x_start = previous.x
                rod_sub = previous.rod_lengths
                old_tensions, old_wrenches = steps[index - 1][1], steps[index - 1][2]
                start_gravity = gravity
            locked_lengths_prev = next_locked_lengths(layout_prev, locked_lengths_prev, rod_sub, portions)
            lengths = (np.array([locked_lengths_prev[pq] for pq in portions]) if portions
                       else np.zeros((0, robot.n_rods)))
            problem = build_cosserat_problem(robot, options, layout)
            p_start = problem.parameters(old_tensions, old_wrenches, start_gravity,
                                         locked_lengths=lengths if portions else None)
            if previous is not None and layout != layout_prev:
                # the previous equilibrium stays one of the new layout at the old loads, held by the disk loads the
                # layout change takes away (a released portion's rod forces); they fade out with the load ramp
                held = np.zeros((robot.n_disks, 6)) if old_wrenches is None else np.asarray(old_wrenches, float)
                p_start = problem.parameters(old_tensions, held + layout_change_wrenches(previous, problem, p_start),
                                             start_gravity, locked_lengths=lengths if portions else None)
            solution = solve_cosserat(robot, tensions, wrenches=wrenches, gravity=gravity, options=options,
                                      locked=LockedRods(layout, lengths) if portions else None,
                                      x0=x_start, start=(x_start, p_start))
        solutions.append(solution)
        if not solution.success:
            break
        previous, layout_prev = solution, layout
    return solutions


def cosserat_sequence(
    robot: Robot,
    steps: Sequence[Step],
    environment: Environment = Environment(),
    options: CosseratOptions = CosseratOptions(),
) -> list[CosseratSolution]:
    """:func:`cosserat_steps` of a sequence of :class:`~tdcr_nlp.loading.Step` (their locks, tensions and point
    loads) under ``environment``'s gravity (frictionless: the steps' friction directions do not enter)."""
    plan = [(step.locked, np.asarray(step.tensions, dtype=float), wrench_array(step.loads, robot.n_disks))
            for step in steps]
    return cosserat_steps(robot, plan, environment.gravity, options)


def cosserat_two_step(
    robot: Robot,
    tensions_1,
    tensions_2,
    lock: tuple[int, int],
    *,
    wrenches: np.ndarray | None = None,
    gravity=None,
    options: CosseratOptions = CosseratOptions(),
) -> tuple[CosseratSolution, CosseratSolution]:
    """A minimal locking sequence (:func:`cosserat_steps`): step 1 unlocked, step 2 with the rods locked between
    two disks.

    Step 1 solves the unlocked robot at ``tensions_1`` (from the straight state, continuation if needed).
    The locked lengths ``ell*`` of portion ``lock = (first, last)`` are the rod lengths of step 1's shape, so step 1's
    state is an exact equilibrium of the locked system at ``tensions_1``; step 2 is warm-started from it and
    ramps the tensions to ``tensions_2`` (a direct solve first, continuation if it fails). Wrenches and
    gravity act in both steps.

    Returns
    -------
    (step 1, step 2) : CosseratSolution
    """
    layout = tuple(sorted(lock))
    if len(layout) != 2 or layout[0] == layout[1]:
        raise ModelError(f"lock must be two different disks; got {lock}")
    wrenches = np.zeros((robot.n_disks, 6)) if wrenches is None else np.asarray(wrenches, dtype=float)
    solutions = cosserat_steps(robot, [((), np.asarray(tensions_1, dtype=float), wrenches),
                                       (layout, np.asarray(tensions_2, dtype=float), wrenches)],
                               np.zeros(3) if gravity is None else gravity, options)
    first = solutions[0]
    if len(solutions) == 1:
        return first, replace(first, success=False, message="step 1 failed: " + first.message)
    return first, solutions[1]
