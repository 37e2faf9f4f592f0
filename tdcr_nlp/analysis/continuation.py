"""Continuous loading along a parameter path (docs/model.md sections 8-9), the engine of the sequence runner.

The equilibrium is followed from ``(x0, p_start)`` to ``p_end`` along ``p(l) = p_start + l (p_end - p_start)``.
Continuation is adaptive: a tangent predictor ``dx = -J^{-1} (dr/dp) dp`` (implicit-function theorem) and a
corrector (chord iterations with the last accepted point's Jacobian, else the solver chain's primary method);
a substep is accepted when the corrector converges and moves less than ``corrector_ratio`` times the predicted
step (so the solution stays on the branch reached by continuous loading); otherwise the substep is halved.
Where the path folds (no equilibrium beyond it nearby) the robot snaps: it goes where its overdamped motion
``V dx/dt = -r(x, p)`` from the last equilibrium settles (pseudo-transient continuation, Kelley and Keyes
1998), first under the load just beyond the fold, then under the path's end load. Where no stable equilibrium
is reached the path fails with the reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tdcr_nlp.analysis.stability import stability
from tdcr_nlp.model.problem import StaticsProblem
from tdcr_nlp.solve.backends import SolverChain
from tdcr_nlp.solve.engine import Linearization, ProblemEvaluator, chord_correct, evaluator
from tdcr_nlp.solve.path import ContinuationOptions, follow_path
from tdcr_nlp.solve.results import EquilibriumSolution, SolveStatus


def _tangent(evaluator_: ProblemEvaluator, linearization: Linearization, dp: np.ndarray) -> np.ndarray:
    """``dx/dlambda = -J^{-1} (dr/dp) dp`` at the linearisation's point (zeros where ``J`` is singular)."""
    dr = evaluator_.direction(linearization.x, linearization.p, dp)
    tangent = linearization.solve(-dr)
    if tangent is None or not np.all(np.isfinite(tangent)):
        return np.zeros_like(linearization.x)
    return tangent


@dataclass
class PathReport:
    x: np.ndarray
    success: bool
    message: str
    iterations: int = 0
    substeps: int = 0
    residual_norm: float = float("nan")
    method: str = ""
    snap_at: float | None = None
    stopped_at: float | None = None
    last_x: np.ndarray | None = None  # the last equilibrium on the path (where a failed path stopped)
    linearization: Linearization | None = None  # at the path's last accepted point and load
    path: list = field(default_factory=list)  # every accepted point along the path, in order


def _conditioning(problem: StaticsProblem, x: np.ndarray, p: np.ndarray) -> float:
    """Smallest over largest singular value of the scaled Jacobian at ``(x, p)``."""
    jac = problem.residual_jacobian(x, p)[0].full() * problem.x_scale[None, :]
    singular = np.linalg.svd(jac, compute_uv=False)
    return float(singular[-1] / singular[0]) if singular.size else 1.0


def _regular(problem: StaticsProblem, x: np.ndarray, p: np.ndarray, threshold: float = 1e-8) -> bool:
    return _conditioning(problem, x, p) > threshold


def _snap(
    problem: StaticsProblem, chain: SolverChain, x: np.ndarray, p_here: np.ndarray, *, p_next: np.ndarray,
    p_end: np.ndarray
) -> tuple[EquilibriumSolution, bool, bool]:
    """Where the robot goes when loading cannot continue from the equilibrium ``x`` at ``p_here``.

    First the overdamped motion from ``x`` (:meth:`SolverChain.settle`) under the load just beyond the stop,
    then under the path's end load (the rest of the load change happens while the robot moves); then the chain
    from ``x`` and from ``x`` moved along the Jacobian's weakest direction (the snap direction at a fold) by
    growing amounts, both ways. Only a stable equilibrium counts. Returns the solution (else the attempt of
    smallest residual), whether a stable equilibrium was found, and whether it lies at the path's end.
    """
    best: EquilibriumSolution | None = None
    for target, at_end in ((p_next, False), (p_end, True)):
        trial = chain.settle(problem, x, target)
        if trial.success and stability(problem, trial.x, target).stable:
            return trial, True, at_end
        best = trial if best is None or trial.residual_norm < best.residual_norm else best
    assert best is not None  # the settle loop above ran
    jac = problem.residual_jacobian(x, p_here)[0].full() * problem.x_scale[None, :]
    weakest = np.linalg.svd(jac)[2][-1] * problem.x_scale
    scale = 1.0 / problem.scaled_norm(weakest)
    for amount in (0.0, 0.05, 0.2, 0.5, 1.0):
        for sign in (1.0, -1.0) if amount else (1.0,):
            trial = chain.solve(problem, x + sign * amount * scale * weakest, p_next)
            if trial.success and stability(problem, trial.x, p_next).stable:
                return trial, True, False
            if not best.success and trial.residual_norm < best.residual_norm:
                best = trial
    return best, False, False


def _stop_reason(problem: StaticsProblem, lam: float, x: np.ndarray, p_here: np.ndarray, *, x_before, p_before,
                 rescue) -> str:
    """Why the path stopped at ``lam``: a fold (the Jacobian is, or is fast becoming, singular) or no path with
    a regular Jacobian; whether the motion beyond it settles; and the capstan amplification it shows."""
    here = _conditioning(problem, x, p_here)
    before = _conditioning(problem, x_before, p_before) if x_before is not None else here
    if here < 1e-3 or here < 0.5 * before:
        kind = (f"a fold (the Jacobian's smallest/largest singular value fell to {here:.1e}, from {before:.1e} one "
                "substep before)")
    else:
        kind = f"no path with a regular Jacobian (smallest/largest singular value {here:.1e})"
    if rescue.success:
        beyond = "the equilibrium found beyond it is unstable"
    else:
        beyond = (f"no stable equilibrium beyond it: the overdamped motion from here does not settle, nor does "
                  f"the solver chain converge near here (best: {rescue.method}, residual {rescue.residual_norm:.1e})")
    reason = f"continuation stopped at {lam:.4f} of the step: {kind}; {beyond}"
    tensions = problem.parameter_blocks.get(p_here, "tensions")
    if problem.robot.friction_coefficient > 0.0 and np.max(tensions, initial=0.0) > 0.0:
        pieces = problem.tendon_piece_tensions(x, p_here).full()
        amplification = float(np.max(pieces) / np.max(tensions))
        if amplification > 1.0 + 1e-9:
            reason += ("; capstan friction in the release direction raises a tendon's piece tension to "
                       f"{amplification:.2f} "
                       f"times the largest actuator tension (under docs/model.md's release rule a tendon pulls harder "
                       f"the more the robot bends, and above a friction-dependent tension no equilibrium is left)")
    return reason


def _same_bits(a: np.ndarray | None, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` are the same float64 values bit for bit (the sign of a zero included)."""
    return a is not None and a.shape == b.shape and np.asarray(a, float).tobytes() == np.asarray(b, float).tobytes()


@dataclass
class _PathState:
    """What :func:`continue_along`'s hooks keep between substeps."""

    here: Linearization | None = None  # at the last accepted point (None: to be evaluated)
    p_next: np.ndarray | None = None  # the load of the last corrector
    last: EquilibriumSolution | None = None  # the last accepted solve
    x_before: np.ndarray | None = None  # the accepted point before the last one
    lam_before: float = 0.0
    snaps: int = 0
    rescue: EquilibriumSolution | None = None  # the last snap attempt
    stopped_for_caller: bool = False  # the caller's stop_before_snap ended the path


def continue_along(
    problem: StaticsProblem,
    chain: SolverChain,
    x0: np.ndarray,
    p_start: np.ndarray,
    p_end: np.ndarray,
    *,
    options: ContinuationOptions = ContinuationOptions(),
    linearization: Linearization | None = None,
    stop_before_snap: Callable[[np.ndarray, float, np.ndarray], bool] | None = None,
) -> PathReport:
    """Follow the equilibrium from ``(x0, p_start)`` to ``p_end`` along ``p(l) = p_start + l (p_end - p_start)``.

    A substep is accepted when the corrector converges within ``corrector_ratio`` of the predicted step
    (smooth path). At the smallest substeps a corrector move up to 1.5 predicted steps is accepted where the
    Jacobian is regular (the solution is then locally unique, so it lies on the path): this follows the path
    through non-smooth points (the capstan angle is cone-shaped at a straight hole). When the path cannot be
    continued at all (a fold: the Jacobian becomes singular), the robot snaps (:func:`_snap`): the stable
    equilibrium its overdamped motion settles in is where loading continues from (``snap_at`` records the
    first snap; at most ``options.max_snaps`` per path); when there is none, the path fails with the reason.

    One Jacobian is evaluated per accepted point (``linearization``: pass the one at ``(x0, p_start)`` when the
    caller has it), none where the point and load accepted are those of the last one, bit for bit (a path of one
    load that accepts the point it started from). It gives the next tangent and the chord corrector
    (:func:`_correct`); the report carries the last one, at the path's end point.

    ``stop_before_snap(x, lam, p)``, asked at the last equilibrium ``x`` (at ``lam``, load ``p``) where the path
    stalls, before any snap is tried: True ends the path there (``success=False``, ``last_x`` and
    ``stopped_at`` set) without a snap, for a caller that changes the equations at that point (the stick-slip
    active set, :mod:`tdcr_nlp.analysis.stick_slip`).
    """
    evaluator_ = evaluator(problem, chain.options.compiled)
    dp = np.asarray(p_end) - np.asarray(p_start)
    report = PathReport(x=np.asarray(x0, dtype=float), success=True, message="no load change")
    reusable = linearization is not None and linearization.at(report.x, p_start)
    state = _PathState(here=linearization if reusable else None)

    def p_at(lam: float, h: float) -> np.ndarray:  # the load at lam + h (exactly p_end at the end)
        return p_start + (lam + h) * dp if lam + h < 1.0 else np.asarray(p_end)

    def predict(x: np.ndarray, lam: float, h: float) -> np.ndarray:
        if state.here is None:
            state.here = evaluator_.linearize(x, p_start + lam * dp)
        return x + h * _tangent(evaluator_, state.here, dp)

    def correct(x_pred: np.ndarray, lam: float, h: float) -> EquilibriumSolution:
        assert state.here is not None  # set by predict
        state.p_next = p_at(lam, h)
        return _correct(problem, chain, evaluator_, state.here, x_pred=x_pred, p_next=state.p_next,
                        max_iterations=options.corrector_iterations)

    def lenient(sol: EquilibriumSolution, move: float, predicted: float, lam: float, h: float) -> bool:
        # at the smallest substeps, a move up to 1.5 predicted steps where the Jacobian is regular
        if h > 4 * options.min_substep:
            return False
        return move <= 1.5 * predicted + options.absolute_move and _regular(problem, sol.x, p_at(lam, h))

    def accepted(x: np.ndarray, lam: float, sol: EquilibriumSolution) -> None:
        # the last linearisation stays where it was made at the accepted point and load, bit for bit (a path of one
        # load whose corrector did not move: a rest state without gravity, a step that loads nothing)
        here = state.here
        kept = here if here is not None and _same_bits(sol.x, here.x) and _same_bits(state.p_next, here.p) else None
        state.x_before, state.lam_before, state.last, state.here = x, lam, sol, kept
        report.path.append(sol.x)

    def stalled(x: np.ndarray, lam: float, h: float, sol: EquilibriumSolution):
        # the path cannot be continued from here: a fold (snap-through) or a failing method
        if stop_before_snap is not None and stop_before_snap(x, lam, p_start + lam * dp):
            state.stopped_for_caller = True
            return None
        rescue, found, at_end = _snap(problem, chain, x, p_start + lam * dp, p_next=p_at(lam, h),
                                      p_end=np.asarray(p_end))
        report.iterations += rescue.iterations
        state.rescue = rescue
        if not (found and state.snaps < options.max_snaps):
            return None
        report.snap_at = lam if report.snap_at is None else report.snap_at
        state.snaps += 1
        state.x_before, state.last, state.here = None, rescue, None
        report.path.append(rescue.x)
        report.substeps += 1
        return rescue.x, (1.0 if at_end else lam + h), options.min_substep * 16

    outcome = follow_path(report.x, predict=predict, correct=correct, scaled_norm=problem.scaled_norm, options=options,
                          lenient=lenient, accepted=accepted, stalled=stalled)
    report.iterations += outcome.iterations
    report.substeps += outcome.substeps
    x, lam, last, snaps = outcome.x, outcome.lam, state.last, state.snaps
    if not outcome.success and state.stopped_for_caller:
        assert outcome.failed is not None  # the path stalled at a failed corrector
        report.x, report.last_x, report.stopped_at = x, x, lam
        report.success, report.residual_norm = False, outcome.failed.residual_norm
        report.method = outcome.failed.method
        report.message = f"continuation stopped at {lam:.4f} of the step, where the caller changes the equations"
        return report
    if not outcome.success:
        rescue, sol = state.rescue, outcome.failed
        assert rescue is not None and sol is not None  # a path fails only where stalled tried a snap
        report.x = rescue.x if rescue.residual_norm < sol.residual_norm else sol.x
        report.last_x, report.stopped_at = x, lam
        report.success = False
        report.residual_norm = min(rescue.residual_norm, sol.residual_norm)
        report.method = rescue.method
        p_before = p_start + state.lam_before * dp
        report.message = _stop_reason(problem, lam, x, p_start + lam * dp, x_before=state.x_before,
                                      p_before=p_before, rescue=rescue)
        return report
    report.x = x
    here = state.here
    report.linearization = here if here is not None else evaluator_.linearize(x, np.asarray(p_end))
    if last is not None:
        report.message = last.message
        report.residual_norm = last.residual_norm
        report.method = last.method
    if report.snap_at is not None:
        report.message = (f"snap-through: continuous loading meets a fold at {report.snap_at:.4f} of the step; "
                          f"the robot snaps to the stable equilibrium its motion settles in "
                          f"({snaps} snap{'s' if snaps > 1 else ''}) and loading continues; {report.message}")
    return report


CHORD_PRIMARIES = ("newton", "chord")


def _correct(
    problem: StaticsProblem,
    chain: SolverChain,
    evaluator_: ProblemEvaluator,
    linearization: Linearization,
    *,
    x_pred: np.ndarray,
    p_next: np.ndarray,
    max_iterations: int | None = None,
) -> EquilibriumSolution:
    """The corrector of one substep: chord iterations with the last accepted point's Jacobian (for the Newton
    methods), the chain's primary method from ``x_pred`` where they do not converge, with at most
    ``max_iterations`` iterations (``ContinuationOptions.corrector_iterations``). Either way the residual is
    re-evaluated at the returned point and judged against the chain's tolerance."""
    primary = chain.options.method
    if primary in CHORD_PRIMARIES:
        start = time.perf_counter()
        chord = chord_correct(evaluator_, linearization, x_pred, p_next, chain.tolerance)
        if chord.success:
            return EquilibriumSolution(
                success=True, status=SolveStatus.CONVERGED, message=f"converged ({primary})", x=chord.x,
                residual_norm=chord.residual_norm, iterations=chord.iterations,
                solve_time_s=time.perf_counter() - start, method=primary,
            )
    return chain.solve(problem, x_pred, p_next, primary_only=True, max_iterations=max_iterations)


def max_norm(values: np.ndarray) -> float:
    """Max-norm of ``values`` (NaN propagates: a NaN entry makes the result NaN)."""
    return float(np.max(np.abs(values), initial=0.0))
