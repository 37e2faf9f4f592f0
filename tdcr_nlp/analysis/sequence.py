"""The sequence runner: rest state, then each locking/tension step by continuous loading (docs/model.md sections 7-9).

Before step 1 the robot rests: no tension, no locked portion, gravity growing from zero. Each step ``e``:

1. Locked lengths ``ell*`` of the new layout (docs/model.md section 7): a portion whose two ends were both engaged
   in step ``e-1`` sums the ``ell*`` of the old portions it spans; a portion inside an old portion splits that
   portion's ``ell*`` in proportion to the rod lengths of step ``e-1``'s shape; every other portion takes the
   rod lengths of that shape.
2. Layout change at the old loads: the previous shape is carried over (internal moments of kept or split
   portions too). Whatever residual ``r0`` the new layout leaves there (a released portion's action, a split)
   fades out continuously: ``r(x, p_old) = s r0``, ``s`` from 1 to 0.
3. Loads move linearly from the old to the new values (tensions, wrenches, friction directions).

Continuous loading itself (tangent predictor, chord corrector, folds and snap-through) is
:mod:`tdcr_nlp.analysis.continuation`; the stability tests are :mod:`tdcr_nlp.analysis.stability`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from tdcr_nlp.analysis.continuation import ContinuationOptions, PathReport, continue_along, max_norm
from tdcr_nlp.analysis.stability import Stability, stability
from tdcr_nlp.analysis.rod_friction import carried_hole_state, carried_rod_forces, split_by_material
from tdcr_nlp.analysis.stick_slip import (COMPLEMENTARITY, HoleState, follow_with_memory, initial_hole_state,
                                          rescue_release)
from tdcr_nlp.loading import PULL, Environment, Step, step_friction_direction, wrench_array
from tdcr_nlp.model.layout import Portion, next_locked_lengths, span_lengths
from tdcr_nlp.model.problem import ModelOptions, StaticsProblem, build_statics_problem, core_cache_info
from tdcr_nlp.model.virtual_work import multiplier_rod_forces
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverChain, SolverOptions
from tdcr_nlp.solve.engine import Linearization, evaluator
from tdcr_nlp.solve.results import DiskFramesView

__all__ = ["ContinuationOptions", "SequenceResult", "SequenceRunner", "Stability", "StepResult", "carry_over",
           "continue_along", "load_parameters", "next_locked_lengths", "rod_euler_load", "run_sequence", "stability",
           "step_parameters", "step_problem"]


@dataclass(frozen=True)
class StepResult(DiskFramesView):
    """One solved step of a sequence: plain, frozen data (all SI; arrays are NumPy; no CasADi object).

    What the step was solved with is described by value (``robot``, ``model``, ``locked``); the problem itself
    is :func:`step_problem` and its parameter vector :func:`step_parameters`, for whoever evaluates the model
    again (compliance, figures, direct re-solves).

    Attributes
    ----------
    index : int
        0 for the rest state, then 1..T.
    locked : tuple of int
        Engaged locks.
    portions : tuple of (int, int)
    success : bool
    message : str
    curvatures : ndarray, shape (n_arcs, 3)
        ``(kx, ky, eps)`` per subsegment [1/m].
    internal_moments : ndarray, shape (d, m)
        ``M_int`` per locked portion [N m] (empty for ``rod_axial``).
    disk_frames : ndarray, shape (n+1, 4, 4)
        ``T_base_disk`` [m], base first.
    locked_lengths : ndarray, shape (d, n_b)
        ``ell*`` [m] per locked portion.
    rod_lengths : ndarray, shape (d, n_b)
        Rod lengths [m] of each locked portion at the solution.
    subsegment_rod_lengths : ndarray, shape (n, n_b)
        Rod lengths [m] per subsegment (row ``j-1``: subsegment ``j``) at the solution.
    rod_forces : ndarray, shape (d, n_b)
        Axial rod forces [N], tension positive: ``rod_axial``'s, or with ``balance: virtual_work`` and
        ``internal_moment`` the forces the internal moments stand for as multipliers (first harmonic, summing to
        zero; docs/model.md section 4.1); zeros otherwise.
    rod_euler_load : float
        Euler buckling load [N] of one rod over one disk spacing ``l``, pinned at both disks (the holes hold the
        rod laterally but let it turn): ``pi^2 E I_b / l^2`` (0 without rods).
    rod_compression_ratio : ndarray, shape (d, n_b)
        Each locked rod's compression over ``rod_euler_load`` (where ``rod_forces`` has forces; 0 in tension or
        without them). Above 1 the rod is past its buckling load (``rod_buckling``).
    tendon_tensions : ndarray, shape (n_tendons, n)
        Piece tensions [N] (friction makes them differ from the actuator tensions).
    tensions : ndarray, shape (n_tendons,)
        Actuator tensions [N].
    friction_direction : ndarray, shape (n_tendons,)
    residual_norm : float
    iterations : int
    solve_time_s : float
    substeps : int
        Accepted continuation substeps (layout fade and loading).
    snap_through_at : float or None
        Where continuous loading met a fold (fraction of the step), the step's equilibrium then being the
        stable one beyond it; None for a step reached continuously.
    stability : Stability
    method : str
    robot : Robot
        The robot solved.
    model : ModelOptions
        The model options of the step's problem.
    linearization : Linearization or None
        Residual and Jacobian at ``(x, parameters)`` (the stability test's and compliance's Jacobian; the next
        step's tangent reuses it).
    loading_path : tuple of ndarray
        The unknowns ``x`` at every accepted point of the step's continuous loading (layout fade, then loads),
        in order; the last is ``x`` when the step converged. For drawing the path (``result.html``).
    hole_state : HoleState or None
        Stick-slip friction (``friction_model: stick_slip``): every tendon hole's mode and ``sigma*`` after the
        step, the state the next step starts from; None for the direction rule. With rod friction
        (docs/model.md section 3.5) the rod holes' entries follow the tendon holes'.
    rod_piece_forces : ndarray, shape (n_b, n), or None
        With rod friction: the axial force [N] of every rod in every subsegment (zero outside the locked
        portions); ``rod_forces`` then holds each portion's smallest. None without rod friction.
    """

    index: int
    label: str
    locked: tuple[int, ...]
    portions: tuple[Portion, ...]
    success: bool
    message: str
    x: np.ndarray = field(repr=False)
    curvatures: np.ndarray = field(repr=False)
    internal_moments: np.ndarray = field(repr=False)
    disk_frames: np.ndarray = field(repr=False)
    locked_lengths: np.ndarray = field(repr=False)
    rod_lengths: np.ndarray = field(repr=False)
    subsegment_rod_lengths: np.ndarray = field(repr=False)
    rod_forces: np.ndarray = field(repr=False)
    rod_euler_load: float
    rod_compression_ratio: np.ndarray = field(repr=False)
    tendon_tensions: np.ndarray = field(repr=False)
    tensions: np.ndarray = field(repr=False)
    friction_direction: np.ndarray = field(repr=False)
    wrenches: np.ndarray = field(repr=False)
    gravity: np.ndarray = field(repr=False)
    residual_norm: float
    iterations: int
    solve_time_s: float
    substeps: int
    stability: Stability
    method: str
    robot: Robot = field(repr=False)
    model: ModelOptions = field(repr=False)
    snap_through_at: float | None = None
    linearization: Linearization | None = field(default=None, repr=False)
    loading_path: tuple[np.ndarray, ...] = field(default=(), repr=False)
    hole_state: HoleState | None = field(default=None, repr=False)
    rod_piece_forces: np.ndarray | None = field(default=None, repr=False)

    @property
    def rod_buckling(self) -> bool:
        """A locked rod carries more compression than its Euler load over one disk spacing."""
        return bool(np.any(self.rod_compression_ratio > 1.0))


@dataclass(frozen=True)
class SequenceResult:
    """A solved sequence: the rest state and every step."""

    rest: StepResult
    steps: tuple[StepResult, ...]
    build_time_s: float

    @property
    def success(self) -> bool:
        """Every step (rest included) converged."""
        return self.rest.success and all(s.success for s in self.steps)

    @property
    def final(self) -> StepResult:
        """The last step (the rest state for an empty sequence)."""
        return self.steps[-1] if self.steps else self.rest


# ------------------------------------------------------------------------------------------ helpers
def load_parameters(
    problem: StaticsProblem,
    *,
    tensions: np.ndarray,
    wrenches: np.ndarray,
    gravity: np.ndarray,
    friction_direction: np.ndarray,
    locked_lengths: np.ndarray,
) -> np.ndarray:
    """The parameter vector of ``problem`` for these loads (SI) and locked lengths ``ell*`` (d, n_b) [m];
    everything else (modulus, masses, friction coefficient) from the problem's robot."""
    return problem.parameters(
        tensions=tensions,
        wrenches=wrenches,
        gravity=gravity,
        friction_direction=friction_direction,
        locked_lengths=np.asarray(locked_lengths, dtype=float).ravel() if problem.portions else None,
    )


def step_problem(step: StepResult) -> StaticsProblem:
    """The problem ``step`` was solved with, rebuilt from its description (robot, model options, engaged
    locks): a cached build, cheap after the first."""
    return build_statics_problem(step.robot, step.model, step.locked)


def step_parameters(problem: StaticsProblem, step: StepResult) -> np.ndarray:
    """The parameter vector of ``step``'s equilibrium (its loads and locked lengths) in ``problem``: the step's
    own :func:`step_problem` or another model of the same robot and lock layout. With stick-slip holes the
    step's hole modes and material lengths are part of it."""
    p = load_parameters(problem, tensions=step.tensions, wrenches=step.wrenches, gravity=step.gravity,
                        friction_direction=step.friction_direction, locked_lengths=step.locked_lengths)
    if step.hole_state is not None and problem.n_holes:
        p = step.hole_state.apply(problem, p)
    return p


def rod_euler_load(robot: Robot, youngs_modulus: float) -> float:
    """Euler load [N] of one passive rod over one disk spacing, pinned at both disks: ``pi^2 E I_b / l^2``."""
    if robot.rods is None or robot.n_rods == 0:
        return 0.0
    return math.pi**2 * youngs_modulus * robot.rods.second_moment / robot.subsegment_length**2


def carry_over(old: StaticsProblem, x_old: np.ndarray, new: StaticsProblem) -> np.ndarray:
    """The previous solution in the new layout (kept or split portions keep their internal moment)."""
    _, moments = old.split_x(x_old)
    new_moments = np.zeros((len(new.portions), new.n_moment_components))
    if new.n_moment_components and old.n_moment_components:
        for i, (first, last) in enumerate(new.portions):
            for k, (old_first, old_last) in enumerate(old.portions):
                if old_first <= first and last <= old_last:
                    new_moments[i] = moments[k]
    holes = np.asarray(x_old[old.n_x - old.n_holes :]) if old.n_holes else np.zeros(new.n_holes)
    if old.n_rod_holes or new.n_rod_holes:  # rod friction (docs/model.md section 3.5): tendon holes, then rods
        tendon = holes[: len(holes) - old.n_rod_holes][: new.n_holes - new.n_rod_holes]
        holes = np.concatenate([tendon, carried_rod_forces(old, x_old, new)])
    return np.concatenate([np.asarray(x_old[: old.n_q]), new_moments.ravel(), holes[: new.n_holes]])


# ------------------------------------------------------------------------------------------ runner
class SequenceRunner:
    """Solves sequences for one robot and model setting; problems are built once per lock layout."""

    def __init__(
        self,
        robot: Robot,
        model: ModelOptions = ModelOptions(),
        solver: SolverOptions | None = None,
        continuation: ContinuationOptions = ContinuationOptions(),
    ):
        self.robot = robot
        self.model = model
        self.chain = SolverChain(solver)
        self.continuation = continuation
        self.build_time_s = 0.0

    def problem(self, layout: tuple[int, ...]) -> StaticsProblem:
        """The (cached) problem of a lock layout; symbolic build time is accumulated in ``build_time_s``, with
        the loading of the Functions the runner evaluates (a stored core's are deserialised on first use, a
        compiled library is opened)."""
        before = core_cache_info().misses
        problem = build_statics_problem(self.robot, self.model, tuple(sorted(set(layout))))
        if core_cache_info().misses > before:
            start = time.perf_counter()
            evaluator(problem, self.chain.options.compiled)
            self.build_time_s += problem.build_time_s + time.perf_counter() - start
        return problem

    def ran_compiled(self, step: StepResult) -> bool:
        """Whether the runner's Functions for ``step``'s problem ran as compiled C (``solver.compiled``), False
        where they ran in the CasADi virtual machine (asked for, or no working C compiler)."""
        return evaluator(step_problem(step), self.chain.options.compiled).compiled

    def evaluation(self, result: SequenceResult) -> str:
        """What evaluated the runner's Functions for every state of ``result``: ``"compiled C"`` or ``"CasADi
        virtual machine"`` (also when only some ran compiled)."""
        steps = (result.rest, *result.steps)
        return "compiled C" if all(self.ran_compiled(step) for step in steps) else "CasADi virtual machine"

    def _follow(self, problem: StaticsProblem, x: np.ndarray, p_start: np.ndarray, p_end: np.ndarray, *,
                reuse: Linearization | None, holes: HoleState | None,
                rescue: bool = True) -> tuple[PathReport, HoleState | None]:
        """Continuous loading from ``p_start`` to ``p_end``; with stick-slip holes in increments with the
        active-set iteration (:mod:`tdcr_nlp.analysis.stick_slip`; ``rescue``: its complementarity rescue of a
        failed increment), returning the hole state at the end."""
        if holes is None:
            return continue_along(problem, self.chain, x, p_start, p_end, options=self.continuation,
                                  linearization=reuse), None
        path = follow_with_memory(problem, self.chain, x, p_start, p_end, state=holes, options=self.continuation,
                                  increments=self.continuation.friction_increments, linearization=reuse,
                                  rescue=rescue)
        return path.report, path.state

    def _result(self, index: int, label: str, problem: StaticsProblem, *, x: np.ndarray, p: np.ndarray,
                loads: dict[str, np.ndarray], locked_lengths: np.ndarray, report: PathReport, start: float,
                lyapunov: np.ndarray | None = None, holes: HoleState | None = None) -> StepResult:
        """The step's record: every output from one buffered call, stability and the residual norm from the
        linearisation at ``(x, p)`` (the path's last one when it ended there). ``loads``: the
        :func:`load_parameters` keywords of ``p`` but the locked lengths."""
        robot = self.robot
        if holes is not None:
            p = holes.apply(problem, p)
        evaluator_ = evaluator(problem, self.chain.options.compiled)
        linearization = report.linearization
        if linearization is None or not linearization.at(x, p):
            linearization = evaluator_.linearize(x, p)
        outputs = evaluator_.outputs(x, p)
        q, moments = problem.split_x(x)
        d = len(problem.portions)
        rod_sub = outputs["ell"].T if robot.n_rods else np.zeros((robot.n_disks, 0))
        portion_lengths = np.array([span_lengths(rod_sub, pq) for pq in problem.portions]).reshape(d, robot.n_rods)
        rod_forces = outputs["f"].T[:d, : robot.n_rods] if d else np.zeros((0, robot.n_rods))
        stability_ = stability(problem, x, p, linearization.jacobian, lyapunov)
        if problem.options.locking != "rod_axial":
            multipliers = multiplier_rod_forces(robot, problem.options, moments) if d else None
            rod_forces = np.zeros((d, robot.n_rods)) if multipliers is None else multipliers
        euler = rod_euler_load(robot, float(problem.parameter_blocks.get(p, "youngs_modulus")[0]))
        compression = np.maximum(-rod_forces, 0.0) / euler if euler > 0.0 else np.zeros_like(rod_forces)
        elapsed = time.perf_counter() - start
        return StepResult(
            index=index,
            label=label,
            locked=problem.layout,
            portions=problem.portions,
            success=report.success,
            message=report.message,
            x=x,
            curvatures=q,
            internal_moments=moments,
            disk_frames=outputs["T_base_disk"].reshape(4, robot.n_disks + 1, 4).transpose(1, 0, 2),
            locked_lengths=np.asarray(locked_lengths).reshape(d, robot.n_rods),
            rod_lengths=portion_lengths,
            subsegment_rod_lengths=rod_sub,
            rod_forces=rod_forces,
            rod_euler_load=euler,
            rod_compression_ratio=compression,
            tendon_tensions=outputs["t"],
            tensions=np.array(loads["tensions"]),
            friction_direction=np.array(loads["friction_direction"]),
            wrenches=np.array(loads["wrenches"]),
            gravity=np.array(loads["gravity"]),
            residual_norm=linearization.residual_norm,
            iterations=report.iterations,
            solve_time_s=elapsed,
            substeps=report.substeps,
            stability=stability_,
            method=report.method,
            robot=robot,
            model=problem.options,
            snap_through_at=report.snap_at,
            linearization=linearization,
            loading_path=tuple(report.path),
            hole_state=holes,
            rod_piece_forces=problem.rod_piece_forces(x).full() if problem.n_rod_holes else None,
        )

    def rest_state(self, environment: Environment = Environment()) -> StepResult:
        """Solve the rest state: no tension, no locked portion, gravity growing from zero."""
        robot = self.robot
        problem = self.problem(())
        start = time.perf_counter()
        n_tendons = len(robot.tendons)
        zero = dict(tensions=np.zeros(n_tendons), wrenches=np.zeros((robot.n_disks, 6)), gravity=np.zeros(3),
                    friction_direction=np.full(n_tendons, PULL))
        loads = dict(zero, gravity=np.asarray(environment.gravity, float))
        no_lengths = np.zeros(0)
        p0 = load_parameters(problem, **zero, locked_lengths=no_lengths)
        p1 = load_parameters(problem, **loads, locked_lengths=no_lengths)
        x0 = np.zeros(problem.n_x)
        holes = initial_hole_state(problem, x0, p0) if problem.n_holes else None
        report, holes = self._follow(problem, x0, p0, p1, reuse=None, holes=holes)
        if report.success and report.substeps == 0:  # nothing to load: check the straight state itself
            p_check = holes.apply(problem, p1) if holes is not None else p1
            norm = max_norm(evaluator(problem, self.chain.options.compiled).residual(report.x, p_check))
            report.residual_norm, report.method = norm, "none"
            report.success = norm <= self.chain.tolerance
            report.message = "straight, unloaded" if report.success else "straight state is not an equilibrium"
        return self._result(0, "rest", problem, x=report.x, p=p1, loads=loads, locked_lengths=no_lengths,
                            report=report, start=start, holes=holes)

    def step(self, previous: StepResult, step: Step, index: int, environment: Environment, first: bool) -> StepResult:
        """Solve ``step`` by continuous loading from the solved ``previous`` step."""
        robot = self.robot
        step.check_for(robot.n_disks, len(robot.tendons))
        old_problem = step_problem(previous)
        new_problem = self.problem(step.locked)
        start = time.perf_counter()
        old_locked_lengths = {pq: previous.locked_lengths[i] for i, pq in enumerate(previous.portions)}
        portions = new_problem.portions
        locked_lengths = next_locked_lengths(previous.locked, old_locked_lengths, previous.subsegment_rod_lengths,
                                             portions)
        locked_lengths = split_by_material(previous, locked_lengths, portions)
        lengths = np.concatenate([locked_lengths[pq] for pq in portions]) if portions else np.zeros(0)
        direction = step_friction_direction(step, previous.tensions, previous.friction_direction, first)
        old_loads = dict(tensions=previous.tensions, wrenches=previous.wrenches, gravity=previous.gravity,
                         friction_direction=previous.friction_direction)
        new_loads = dict(
            tensions=np.asarray(step.tensions, dtype=float),
            wrenches=wrench_array(step.loads, robot.n_disks),
            gravity=np.asarray(environment.gravity, dtype=float),
            friction_direction=direction,
        )
        x_init = carry_over(old_problem, previous.x, new_problem)
        holes = previous.hole_state
        p_old = load_parameters(new_problem, **old_loads, locked_lengths=lengths)
        p_new = load_parameters(new_problem, **new_loads, locked_lengths=lengths)
        if new_problem.n_holes or holes is not None:
            holes = carried_hole_state(new_problem, holes, x_init, p_old,
                                       relayout=old_problem.layout != new_problem.layout)
        if holes is not None:
            p_old, p_new = holes.apply(new_problem, p_old), holes.apply(new_problem, p_new)
        evaluator_ = evaluator(new_problem, self.chain.options.compiled)
        # the previous step's Jacobian is this step's first one when neither the layout nor the loads moved
        reuse = previous.linearization if old_problem.core is new_problem.core else None
        # the residual left by the layout change; the previous linearisation has it when it is at the same point
        # (its residual comes from the same expressions, so the value is the same bit for bit)
        offset = (reuse.residual.copy() if reuse is not None and reuse.at(x_init, p_old)
                  else evaluator_.residual(x_init, p_old))
        iterations, substeps = 0, 0
        x = x_init
        report = PathReport(x=x, success=True, message="")
        settled = False  # the release settled directly under the new loads: the step is done
        if max_norm(offset) > 0.1 * self.chain.tolerance:
            # fade the layout change at the old loads: r(x, p_old) = s r0, s from 1 to 0
            faded = new_problem.parameter_blocks.with_block(p_old, "residual_offset", offset)
            carried = holes
            report, holes = self._follow(new_problem, x_init, faded, p_old, reuse=None, holes=holes, rescue=False)
            if not report.success and np.any(p_new != p_old):
                report = self._settle_after_release(new_problem, report, p_new)
                settled = report.success
            if not report.success and carried is not None:
                # stick-slip: the release at the old loads as one complementarity problem (docs/model.md section
                # 3.4, "Rescue"; only where the fade and the settling above both fail)
                rescued = rescue_release(new_problem, self.chain, x_init, p_old, state=carried)
                if rescued is not None:
                    report, holes = rescued
            iterations, substeps, x = report.iterations, report.substeps, report.x
            reuse = report.linearization
        if report.success and not settled:
            snap, faded_path = report.snap_at, report.path
            prefix = ("the release has no path of consistent hole modes and was solved as one complementarity problem "
                      "(docs/model.md section 3.4); then " if report.method == COMPLEMENTARITY
                      else "snap-through while the layout change faded; then ")
            if holes is not None:
                p_old, p_new = holes.apply(new_problem, p_old), holes.apply(new_problem, p_new)
            report, holes = self._follow(new_problem, x, p_old, p_new, reuse=reuse, holes=holes)
            report.iterations += iterations
            report.substeps += substeps
            report.path = faded_path + report.path
            if snap is not None and report.snap_at is None:
                report.snap_at = snap
                report.message = prefix + report.message
        if report.success and report.method == "":
            report.method = "none"
            report.residual_norm = max_norm(evaluator_.residual(report.x, holes.apply(new_problem, p_new)
                                                                if holes is not None else p_new))
            report.success = report.residual_norm <= self.chain.tolerance
            report.message = "unchanged" if report.success else "carried-over state is not an equilibrium"
        return self._result(index, step.label, new_problem, x=report.x, p=p_new, loads=new_loads,
                            locked_lengths=lengths, report=report, start=start, lyapunov=previous.stability.lyapunov,
                            holes=holes)

    def _settle_after_release(self, problem: StaticsProblem, failed: PathReport, p_new: np.ndarray) -> PathReport:
        """The release left no stable equilibrium at the old loads: the robot moves from where the fade stopped
        while the loads take their new values, and settles where its overdamped motion under the new loads
        does (when that is a stable equilibrium; otherwise the fade's failure stands)."""
        assert failed.last_x is not None  # the fade stopped at an equilibrium of its path
        settled = self.chain.settle(problem, failed.last_x, p_new)
        if not (settled.success and stability(problem, settled.x, p_new).stable):
            failed.iterations += settled.iterations
            failed.message += "; nor does the motion under the new loads settle"
            return failed
        return PathReport(
            x=settled.x, success=True, iterations=failed.iterations + settled.iterations, substeps=failed.substeps + 1,
            residual_norm=settled.residual_norm, method=settled.method, snap_at=failed.stopped_at,
            path=failed.path + [settled.x],
            message=(f"snap-through: the release meets a fold at {failed.stopped_at:.4f} of the layout fade with no "
                     f"stable equilibrium beyond it at the old loads; the robot settles in the stable equilibrium "
                     f"of the new loads; {settled.message}"),
        )

    def run(self, steps: tuple[Step, ...] | list[Step], environment: Environment = Environment(),
            solved: tuple[StepResult, ...] = ()) -> SequenceResult:
        """Solve the rest state and every step in order, each from the previous one.

        A failed step is reported (``success=False``) and the following steps are not solved. ``solved``: the rest
        state and the first ``len(solved) - 1`` steps, already solved (successfully) by a runner of the same
        model and solver whose robot differs at most in lock positions those steps do not engage, which gives
        the same results; they are taken as they are.
        """
        rest = solved[0] if solved else self.rest_state(environment)
        results = list(solved[1:])
        previous = results[-1] if results else rest
        if rest.success:
            for index, step in enumerate(steps[len(results):], start=len(results) + 1):
                result = self.step(previous, step, index, environment, first=index == 1)
                results.append(result)
                if not result.success:
                    break
                previous = result
        return SequenceResult(rest=rest, steps=tuple(results), build_time_s=self.build_time_s)


def run_sequence(
    robot: Robot,
    steps: tuple[Step, ...] | list[Step],
    environment: Environment = Environment(),
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
) -> SequenceResult:
    """Solve a locking/tension sequence (see :class:`SequenceRunner`)."""
    return SequenceRunner(robot, model, solver).run(steps, environment)
