"""Stick-slip friction with memory along a loading path (docs/model.md section 3.4): the hole modes, the
active-set iteration and the state carried from step to step.

The equations are :mod:`tdcr_nlp.model.stick_slip`'s: one unknown per tendon hole (the log tension ratio
``ell`` across it) and one row per hole, stuck (``sigma = sigma*``: the tendon material distal of the hole
does not move) or sliding in a direction ``d`` (the capstan rule at that hole). The modes and ``sigma*`` are
parameters; this module decides them.

A path from ``p_a`` to ``p_b`` (a step's layout fade or its loading) is followed in ``increments`` equal
increments. Each increment is an implicit (backward-Euler) return mapping, as in rate-independent
plasticity: starting from the previous increment's modes, the increment is solved by continuous loading
(:func:`tdcr_nlp.analysis.continuation.continue_along`), then

* a stuck hole outside its friction cone (``|ell| > mu beta``) slides, in the direction of its utilisation;
* a sliding hole whose slip ``sigma - sigma*`` has the wrong sign for its direction sticks;

and the increment is solved again from its start with the new modes, until no mode changes (at most
``MAX_ACTIVE_SET_ITERATIONS``; otherwise the step fails, saying so). A mode change leaves a residual at the
increment's start; it fades out over the increment (the ``residual_offset`` parameter), so every solve starts
from an equilibrium. When a mode set repeats (a cycle), only the worst violation switches from then on. When
the continuation stops inside an increment (a stuck tendon whose tension runs out of its cone before the
increment's end), the modes are revised at the last equilibrium it reached and the increment is solved again.
The accepted increment's ``sigma`` becomes ``sigma*``. A tendon whose tension at either end of the increment
is zero is slack: all its holes slide (pull) and its ``sigma*`` follows the geometry.

Where that fails (the modes do not settle, or the path stops at a fold with consistent modes and no snap
target), the increment's end state is solved as the complementarity problem of the increment
(:func:`settle_complementarity`: the natural-map residual of the cone conditions, followed by the overdamped
motion with every hole's mode picked at the current point); a layout change whose fade and settling fail is
solved the same way at its own loads (:func:`rescue_release`). docs/model.md section 3.4, "Rescue".
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from tdcr_nlp.analysis.continuation import PathReport, continue_along
from tdcr_nlp.analysis.stability import stability
from tdcr_nlp.model.problem import StaticsProblem
from tdcr_nlp.model.stick_slip import hole_index
from tdcr_nlp.solve.backends import PseudoTransientSolver, SolverChain, implicit_euler_step, unstable_time_step
from tdcr_nlp.solve.engine import Linearization, evaluator
from tdcr_nlp.solve.path import ContinuationOptions

MAX_ACTIVE_SET_ITERATIONS = 60
CONE_TOLERANCE = 1e-9  # relative: |ell| <= mu beta (1 + tol) + tol counts as inside the cone
SLIP_TOLERANCE = 1e-12  # [m per m of robot length]: a slip below this is no slip
WANDERING_PASSES = 8  # with rod friction: passes of one increment after which only the worst violation switches
COMPLEMENTARITY_STEPS = 500  # pseudo-time steps of the complementarity rescue (overdamped motion, modes updated)


@dataclass(frozen=True)
class HoleState:
    """The stick-slip state of every hole (order of :func:`tdcr_nlp.model.stick_slip.hole_index`).

    Attributes
    ----------
    stuck : ndarray, shape (n_h,)
        1 where the hole sticks, 0 where it slides.
    direction : ndarray, shape (n_h,)
        Sliding direction ``+1`` (pull) / ``-1`` (release); kept for stuck holes (their last one).
    material : ndarray, shape (n_h,)
        ``sigma*`` [m]: the tendon material distal of the hole at the last accepted point.
    """

    stuck: np.ndarray = field(repr=False)
    direction: np.ndarray = field(repr=False)
    material: np.ndarray = field(repr=False)

    def apply(self, problem: StaticsProblem, p: np.ndarray) -> np.ndarray:
        """``p`` with this state's blocks."""
        blocks = problem.parameter_blocks
        p = blocks.with_block(p, "hole_stuck", self.stuck)
        p = blocks.with_block(p, "hole_direction", self.direction)
        return blocks.with_block(p, "hole_material", self.material)

    def same_modes(self, other: HoleState) -> bool:
        return np.array_equal(self.stuck, other.stuck) and np.array_equal(self.direction, other.direction)


@dataclass(frozen=True)
class HoleValues:
    """``ell`` (log tension ratio), ``beta`` [rad] and ``sigma`` [m] of every hole at one point; with rod
    friction (docs/model.md section 3.5) the rod entries follow, ``capacity`` is every hole's cone
    (``mu beta`` for a tendon hole; ``|ell| <= capacity``) and a rod entry's ``ell`` is its force change."""

    log_ratio: np.ndarray
    beta: np.ndarray
    sigma: np.ndarray
    capacity: np.ndarray | None = None

    def utilisation(self, mu: float) -> np.ndarray:
        """``s = -ell / (mu beta)`` (the cone is ``|s| <= 1``; 0 at a straight hole with ``ell = 0``)."""
        capacity = mu * self.beta if self.capacity is None else self.capacity
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(capacity > 0.0, -self.log_ratio / np.where(capacity > 0.0, capacity, 1.0), 0.0)
        return np.where((capacity <= 0.0) & (self.log_ratio != 0.0), -np.sign(self.log_ratio) * np.inf, s)


def hole_values(problem: StaticsProblem, x: np.ndarray, p: np.ndarray) -> HoleValues:
    if problem.n_rod_holes:
        return _with_rod_values(problem, x, p)
    ell, beta, sigma = (v.full().ravel() for v in problem.hole_state(x, p))
    return HoleValues(ell, beta, sigma)


def _with_rod_values(problem: StaticsProblem, x: np.ndarray, p: np.ndarray) -> HoleValues:
    """The tendon holes' values (if any) followed by the rod entries' (docs/model.md section 3.5)."""
    change, capacity, sigma = (v.full().ravel() for v in problem.rod_hole_state(x, p))
    if problem.n_holes == problem.n_rod_holes:
        return HoleValues(change, np.zeros_like(change), sigma, capacity)
    ell, beta, tendon_sigma = (v.full().ravel() for v in problem.hole_state(x, p))
    mu = float(problem.robot.friction_coefficient)
    return HoleValues(np.concatenate([ell, change]), np.concatenate([beta, np.zeros_like(change)]),
                      np.concatenate([tendon_sigma, sigma]), np.concatenate([mu * beta, capacity]))


def _slack(problem: StaticsProblem, p: np.ndarray) -> np.ndarray:
    """(n_h,) True for the holes of a tendon without tension in ``p``."""
    tensions = problem.parameter_blocks.get(p, "tensions")
    tendon = [tensions[k] <= 0.0 for k, _ in hole_index(problem.robot)] if problem.n_holes > problem.n_rod_holes else []
    return np.array(tendon + [False] * problem.n_rod_holes, dtype=bool)


def initial_hole_state(problem: StaticsProblem, x: np.ndarray, p: np.ndarray) -> HoleState:
    """Every hole sliding in pull, ``sigma*`` from the geometry at ``(x, p)`` (a slack robot at rest)."""
    n_h = problem.n_holes
    stuck = np.zeros(n_h)
    stuck[n_h - problem.n_rod_holes :] = 1.0  # rod holes stick until the active set slides them (section 3.5)
    state = HoleState(stuck, np.ones(n_h), np.zeros(n_h))
    return replace(state, material=hole_values(problem, x, state.apply(problem, p)).sigma)


def initial_hole_unknowns(problem: StaticsProblem, x: np.ndarray) -> np.ndarray:
    """``x`` with zero hole unknowns appended where ``problem`` has them and ``x`` has not."""
    missing = problem.n_x - len(x)
    return np.concatenate([x, np.zeros(missing)]) if missing > 0 else np.asarray(x)


def _with_slack(problem: StaticsProblem, state: HoleState, slack: np.ndarray) -> HoleState:
    """The ``slack`` holes (n_h,) slide in pull."""
    if not slack.any():
        return state
    return replace(state, stuck=np.where(slack, 0.0, state.stuck), direction=np.where(slack, 1.0, state.direction))


def revise_modes(problem: StaticsProblem, state: HoleState, values: HoleValues, single: bool,
                 slack: np.ndarray) -> HoleState:
    """The modes after one active-set pass at a solved point (see the module docstring); ``single``: switch
    only the largest violation; ``slack`` (n_h,): holes of slack tendons, which keep sliding."""
    mu = float(problem.robot.friction_coefficient)
    capacity = mu * values.beta if values.capacity is None else values.capacity
    outside = np.abs(values.log_ratio) - capacity * (1.0 + CONE_TOLERANCE) - CONE_TOLERANCE
    slip = values.sigma - state.material
    wrong = state.direction * slip - SLIP_TOLERANCE * problem.robot.length
    stuck = state.stuck > 0.5
    violation = np.where(stuck, outside / max(mu, 1e-300), wrong * problem.robot.tendon_axial_stiffness
                         / (problem.robot.length * problem.robot.ninety_degree_tension()))
    violating = np.where(stuck, outside > 0.0, wrong > 0.0) & ~slack
    if single and violating.any():
        worst = int(np.argmax(np.where(violating, violation, -np.inf)))
        violating = np.zeros_like(violating)
        violating[worst] = True
    new_stuck = np.where(violating, np.where(stuck, 0.0, 1.0), state.stuck)
    new_direction = np.where(violating & stuck, -np.sign(values.log_ratio), state.direction)
    new_direction = np.where(new_direction == 0.0, 1.0, new_direction)
    return replace(state, stuck=new_stuck, direction=new_direction)


def _modes_key(state: HoleState) -> bytes:
    return state.stuck.tobytes() + state.direction.tobytes()


def commit(problem: StaticsProblem, state: HoleState, x: np.ndarray, p: np.ndarray) -> HoleState:
    """The state after accepting ``(x, p)``: ``sigma*`` = ``sigma`` there (slack tendons included)."""
    return replace(state, material=hole_values(problem, x, p).sigma)


@dataclass
class FrictionPath:
    """A path followed with stick-slip friction: the continuation's report and the hole state at its end."""

    report: PathReport
    state: HoleState
    active_set_iterations: int = 0


def follow_with_memory(
    problem: StaticsProblem,
    chain: SolverChain,
    x0: np.ndarray,
    p_start: np.ndarray,
    p_end: np.ndarray,
    *,
    state: HoleState,
    options: ContinuationOptions = ContinuationOptions(),
    increments: int = 8,
    linearization: Linearization | None = None,
    rescue: bool = True,
) -> FrictionPath:
    """Follow the equilibrium from ``(x0, p_start)`` to ``p_end`` with stick-slip holes (module docstring).

    ``p_start`` and ``p_end`` are interpolated linearly except for the hole blocks, which come from ``state``
    (updated increment by increment). Returns the combined report (``success=False`` with the reason when an
    increment's continuation or its active set fails) and the state at the last accepted point.

    ``rescue``: where an increment fails (its one-at-a-time active set does not settle, or its path stops at a
    fold with consistent modes and no snap target), its end state is sought as the complementarity problem of
    the increment (:func:`settle_complementarity`) before the path is given up. It acts only where the path
    would otherwise fail.
    """
    evaluator_ = evaluator(problem, chain.options.compiled)
    p_start, p_end = np.asarray(p_start, dtype=float), np.asarray(p_end, dtype=float)
    dp = p_end - p_start
    x = np.asarray(x0, dtype=float)
    total = PathReport(x=x, success=True, message="no load change")
    here = linearization
    active_iterations = 0
    moved = np.any(dp != 0.0)
    count = increments if moved else 1
    rescued_increments: list[int] = []
    for i in range(count):
        p_a = p_start + (i / count) * dp
        p_b = p_start + ((i + 1) / count) * dp if i + 1 < count else p_end
        slack = _slack(problem, p_a) | _slack(problem, p_b)  # slack at either end: taken up by pulling
        trial_state = _with_slack(problem, state, slack)
        seen: set = set()
        single = False
        for _ in range(MAX_ACTIVE_SET_ITERATIONS):
            active_iterations += 1
            seen.add(_modes_key(trial_state))
            a, b = trial_state.apply(problem, p_a), trial_state.apply(problem, p_b)
            if not trial_state.same_modes(state):
                offset = problem.parameter_blocks.get(a, "residual_offset") + evaluator_.residual(x, a)
                a = problem.parameter_blocks.with_block(a, "residual_offset", offset)
            report = continue_along(problem, chain, x, a, b, options=options, linearization=here,
                                    stop_before_snap=_modes_change_at(problem, trial_state, single, slack))
            total.iterations += report.iterations
            if report.success:
                values = hole_values(problem, report.x, b)
            elif report.last_x is not None and report.stopped_at:
                # the path stopped inside the increment (typically a stuck hole's tension running away from
                # its cone): revise the modes where it stopped and solve the increment again
                values = hole_values(problem, report.last_x, a + report.stopped_at * (b - a))
            else:
                values = None
            revised = None if values is None else revise_modes(problem, trial_state, values, single, slack)
            if revised is not None and not report.success and revised.same_modes(trial_state):
                revised = None
            if revised is None:
                starts = [y for y in (report.last_x, x) if y is not None]
                at = (i + (report.stopped_at or 0.0)) / count
                rescued = rescue_increment(problem, chain, starts, p_b, state=state, slack=slack,
                                           at=at) if rescue else None
                if rescued is None:
                    report.iterations, report.substeps = total.iterations, total.substeps + report.substeps
                    report.path = total.path + report.path
                    report.message = f"stick-slip increment {i + 1}/{count}: {report.message}"
                    return FrictionPath(report, state, active_iterations)
                report, trial_state = rescued
                rescued_increments.append(i + 1)
                break
            if report.success and revised.same_modes(trial_state):
                break
            wandering = problem.n_rod_holes > 0 and len(seen) >= WANDERING_PASSES  # rod friction (section 3.5)
            if _modes_key(revised) in seen or (wandering and not single):  # a cycle: from now on only the worst
                # violation switches
                single = True
                assert values is not None  # a revision was made from them
                revised = revise_modes(problem, trial_state, values, True, slack)
            trial_state, here = revised, None
        else:
            rescued = rescue_increment(problem, chain, [x], p_b, state=state, slack=slack,
                                       at=i / count) if rescue else None
            if rescued is None:
                total.success = False
                total.x, total.last_x, total.stopped_at = x, x, i / count
                total.message = (f"stick-slip increment {i + 1}/{count}: the hole modes did not settle in "
                                 f"{MAX_ACTIVE_SET_ITERATIONS} active-set iterations")
                return FrictionPath(total, state, active_iterations)
            report, trial_state = rescued
            rescued_increments.append(i + 1)
        x = report.x
        state = commit(problem, trial_state, x, b)
        total.substeps += report.substeps
        total.path += report.path
        total.snap_at = report.snap_at if total.snap_at is None else total.snap_at
        total.iterations += report.iterations if report.method == COMPLEMENTARITY else 0
        total.message, total.method, total.residual_norm = report.message, report.method, report.residual_norm
        here = _recommitted(evaluator_, report.linearization, state.apply(problem, p_b), problem)
    total.x = x
    total.linearization = here
    if rescued_increments:
        total.message = (f"snap-through: stick-slip increment {', '.join(map(str, rescued_increments))} of {count} "
                         f"solved as the complementarity problem of the increment (docs/model.md section 3.4); then "
                         f"{total.message} ({count} stick-slip increments, {active_iterations} active-set passes)")
    elif total.snap_at is None and moved:
        total.message = f"{total.message} ({count} stick-slip increments, {active_iterations} active-set passes)"
    return FrictionPath(total, state, active_iterations)


COMPLEMENTARITY = "complementarity"  # the method name of an increment the rescue solved
NATURAL_MAP_RATIOS = (0.1, 0.01)  # rho / (the stuck row's scale) tried in turn (docs/model.md section 3.4, "Rescue")


def _stuck_row_scale(problem: StaticsProblem) -> float:
    """``E_t A_t / (L tau_90)`` [1/m], the stuck row's scale (:func:`tdcr_nlp.model.stick_slip.hole_rows`)."""
    robot = problem.robot
    return robot.tendon_axial_stiffness / (robot.length * robot.ninety_degree_tension())


def natural_modes(problem: StaticsProblem, state: HoleState, values: HoleValues, slack: np.ndarray, *,
                  rho: float) -> HoleState:
    """The modes the natural map of the cone conditions picks at a point (docs/model.md section 3.4, "Rescue"):
    with the slip ``s = sigma - sigma*`` [m] and ``z = ell + rho s`` (``rho`` [1/m] > 0), a hole sticks where
    ``|z| <= mu beta``, slides in release where ``z > mu beta`` and in pull where ``z < -mu beta``; ``slack``
    (n_h,) holes slide in pull. Tendon holes only (no rod friction)."""
    mu = float(problem.robot.friction_coefficient)
    z = values.log_ratio + rho * (values.sigma - state.material)
    stuck = np.abs(z) <= mu * values.beta
    direction = np.where(stuck, state.direction, np.where(z > 0.0, -1.0, 1.0))
    return _with_slack(problem, replace(state, stuck=stuck.astype(float), direction=direction), slack)


def settle_complementarity(problem: StaticsProblem, chain: SolverChain, x0: np.ndarray, p: np.ndarray, *,
                           state: HoleState, slack: np.ndarray):
    """An equilibrium at the loads ``p`` (n_p,) whose hole modes are part of the solution (docs/model.md section
    3.4, "Rescue"), reached by the overdamped motion from ``x0`` with every hole's mode following the motion.

    The unknown is ``x`` alone; the hole conditions are the natural-map equations ``F_j = ell_j - mid(-mu beta_j,
    ell_j + rho s_j, mu beta_j) = 0`` (:func:`natural_modes` picks the piece at ``x``; on it ``F_j`` is the model's
    hole row of that mode, the stuck row scaled by ``rho`` over its own scale and negated), the other rows the
    model's. ``F`` is continuous and piecewise smooth; implicit-Euler pseudo-time steps ``(V / delta + J) dx =
    -F`` (``J`` the Jacobian of the piece at ``x``, a generalised Jacobian, so large ``delta`` is the semismooth
    Newton method) with the time-step rule of :class:`tdcr_nlp.solve.backends.PseudoTransientSolver`. ``rho`` is
    ``NATURAL_MAP_RATIOS`` times the stuck row's scale, in turn. ``state``: ``sigma*`` (the increment's start).

    Returns ``(x, modes, linearisation, steps)`` at a point whose model residual with its own modes is within
    the chain's tolerance, whose modes :func:`revise_modes` keeps (every stuck hole inside its cone, every sliding
    hole slipping its way) and which is stable; None otherwise.
    """
    total = 0
    for ratio in NATURAL_MAP_RATIOS:
        found, steps = _natural_map_motion(problem, chain, x0, p, state=state, slack=slack, ratio=ratio)
        total += steps
        if found is not None:
            x, modes, here, values = found
            consistent = revise_modes(problem, modes, values, False, slack).same_modes(modes)
            if (consistent and here.residual_norm <= chain.tolerance
                    and stability(problem, x, here.p, here.jacobian).stable):
                return x, modes, here, total
    return None


def _natural_map_motion(problem: StaticsProblem, chain: SolverChain, x0: np.ndarray, p: np.ndarray, *,
                        state: HoleState, slack: np.ndarray, ratio: float):
    """:func:`settle_complementarity`'s motion for one ``rho = ratio E_t A_t / (L tau_90)``: ``((x, modes,
    model linearisation, hole values), steps)``, or ``(None, steps)`` where it does not settle."""
    evaluator_ = evaluator(problem, chain.options.compiled)
    mass = problem.pseudo_time_matrix()
    moving = np.any(mass != 0.0, axis=0)
    scale = problem.x_scale
    rows = slice(problem.n_x - problem.n_holes, problem.n_x)
    rho = ratio * _stuck_row_scale(problem)

    def at(x: np.ndarray):
        values = hole_values(problem, x, state.apply(problem, p))  # ell, beta, sigma: independent of the modes
        modes = natural_modes(problem, state, values, slack, rho=rho)
        here = evaluator_.linearize(x, modes.apply(problem, p))
        weight = np.ones(problem.n_x)
        weight[rows] = np.where(modes.stuck > 0.5, -ratio, 1.0)  # F: the natural map's pieces
        return values, modes, here, here.residual * weight, here.jacobian * weight[:, None]

    def evaluate(y: np.ndarray):
        trial = at(y)
        return trial, trial[3]

    x = np.asarray(x0, dtype=float)
    point = at(x)
    norm, delta = float(np.linalg.norm(point[3])), 1.0
    for step_count in range(1, COMPLEMENTARITY_STEPS + 1):
        values, modes, here, f, jac = point
        if not (np.isfinite(norm) and np.all(np.isfinite(jac))):
            return None, step_count
        if here.residual_norm <= 1e-2 * chain.tolerance:
            return (x, modes, here, values), step_count
        stiffness = problem.stiffness(x, here.p, here.jacobian)
        if np.all(np.isfinite(stiffness)):
            delta = unstable_time_step(delta, stiffness)
        # the pseudo-transient solver's step rule; the algebraic unknowns' step is damped too (their rows change
        # pieces along it)
        accepted = implicit_euler_step(evaluate, x, f, jac, norm=norm, delta=delta, mass=mass, scale=scale,
                                       moving=moving, largest_move=PseudoTransientSolver.largest_move,
                                       largest_time_step=PseudoTransientSolver.largest_time_step, damping_cut=0.5)
        if accepted is None:
            return None, step_count
        dx, point, norm, delta = accepted
        x = x + dx
    return None, COMPLEMENTARITY_STEPS


def rescue_increment(problem: StaticsProblem, chain: SolverChain, starts: list, p_b: np.ndarray, *,
                     state: HoleState, slack: np.ndarray, at: float) -> tuple[PathReport, HoleState] | None:
    """A failed increment's (or release's) end state by :func:`settle_complementarity` from each of ``starts`` in
    turn (the path's last equilibrium, the increment's start) under the end loads ``p_b``: the report of the
    increment (one substep, a snap at ``at``, the fraction of the path where it failed) and the state with the
    modes found (``sigma*`` still the start's: the caller commits); None where none is found or with rod friction
    (section 3.5)."""
    if problem.n_rod_holes:
        return None
    for x0 in starts:
        found = settle_complementarity(problem, chain, x0, p_b, state=state, slack=slack)
        if found is None:
            continue
        x, modes, here, steps = found
        report = PathReport(
            x=x, success=True, iterations=steps, substeps=1, residual_norm=here.residual_norm, method=COMPLEMENTARITY,
            snap_at=at, path=[x], linearization=here,
            message=(f"converged ({COMPLEMENTARITY}: the end state with every hole's mode following the motion, "
                     f"{steps} pseudo-time steps)"),
        )
        return report, modes
    return None


def rescue_release(problem: StaticsProblem, chain: SolverChain, x0: np.ndarray, p: np.ndarray, *,
                   state: HoleState) -> tuple[PathReport, HoleState] | None:
    """A layout change whose fade failed (docs/model.md section 3.4, "Rescue"): the release at the loads ``p``
    (n_p, no residual offset) as one complementarity problem from the carried state ``x0`` with the carried hole
    ``state`` (:func:`settle_complementarity`). Returns the fade's report (one substep, a snap at 0) and the hole
    state with ``sigma*`` committed at the end, or None."""
    slack = _slack(problem, p)
    rescued = rescue_increment(problem, chain, [x0], p, state=_with_slack(problem, state, slack), slack=slack,
                               at=0.0)
    if rescued is None:
        return None
    report, modes = rescued
    committed = commit(problem, modes, report.x, modes.apply(problem, p))
    report.linearization = _recommitted(evaluator(problem, chain.options.compiled), report.linearization,
                                        committed.apply(problem, p), problem)
    report.message = ("the release has no path of consistent hole modes; the robot moves to the equilibrium of the "
                      "new layout where every hole's mode follows its motion: " + report.message)
    return report, committed


def _modes_change_at(problem: StaticsProblem, state: HoleState, single: bool, slack: np.ndarray):
    """``stop_before_snap`` of an increment's path (:func:`tdcr_nlp.analysis.continuation.continue_along`): where
    the path stalls inside the increment (``lam > 0``) at an equilibrium whose modes the active set would
    revise, the stall is a mode change (a stuck hole whose tension leaves its cone), not a fold: the path
    stops there without trying a snap, and the increment is solved again with the revised modes (which is what
    follows a failed snap anyway; docs/model.md section 3.4)."""

    def stop(x: np.ndarray, lam: float, p: np.ndarray) -> bool:
        if lam <= 0.0:
            return False
        revised = revise_modes(problem, state, hole_values(problem, x, p), single, slack)
        return not revised.same_modes(state)

    return stop


def _recommitted(evaluator_, linearization: Linearization | None, p: np.ndarray, problem: StaticsProblem):
    """The end point's linearisation at the committed ``sigma*`` (the Jacobian does not depend on it; only
    the residual is re-evaluated)."""
    if linearization is None:
        return None
    residual = evaluator_.residual(linearization.x, p)
    return Linearization(x=linearization.x, p=np.array(p), residual=residual, jacobian=linearization.jacobian,
                         inverse=linearization.inverse)


@dataclass(frozen=True)
class HysteresisLoop:
    """Tip positions [m] (k, 3) while one tendon's tension rises through ``tensions`` [N] from rest and then
    falls back through the same values (``unloading[i]`` at ``tensions[i]``)."""

    tensions: np.ndarray
    loading: np.ndarray
    unloading: np.ndarray
    success: bool

    @property
    def width(self) -> float:
        """Largest tip distance [m] between the two branches at equal tension."""
        return float(np.max(np.linalg.norm(self.loading - self.unloading, axis=1), initial=0.0))


def hysteresis_loop(robot, tendon: int, tensions, environment=None, model=None) -> HysteresisLoop:
    """Load tendon ``tendon`` of ``robot`` through ``tensions`` (rising, from rest) and unload it through the
    same values in reverse, one sequence step each (the other tendons slack), with stick-slip friction."""
    from tdcr_nlp.analysis.sequence import SequenceRunner  # the runner imports this module
    from tdcr_nlp.loading import Environment, Step
    from tdcr_nlp.model.problem import ModelOptions

    environment = environment or Environment()
    model = model or ModelOptions(friction_model="stick_slip")
    levels = np.asarray(tensions, dtype=float)
    profile = list(levels) + list(levels[::-1][1:])
    steps = []
    for value in profile:
        values = np.zeros(len(robot.tendons))
        values[tendon] = value
        steps.append(Step((), tuple(float(v) for v in values)))
    result = SequenceRunner(robot, model).run(steps, environment)
    tips = np.array([s.tip_position for s in result.steps])
    count = len(levels)
    if not result.success or len(tips) != len(profile):
        return HysteresisLoop(levels, np.zeros((count, 3)), np.zeros((count, 3)), False)
    loading = tips[:count]
    unloading = np.concatenate([tips[count - 1 :][::-1]])
    return HysteresisLoop(levels, loading, unloading, True)
