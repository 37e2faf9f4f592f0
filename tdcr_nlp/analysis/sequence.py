"""The sequence runner: rest state, then each locking/tension step by continuous loading (MODEL.md 5-6).

Before step 1 the robot rests: no tension, no locked portion, gravity growing from zero. Each step ``e``:

1. Locked lengths ``ell*`` of the new layout (MODEL.md section 5): a portion whose two ends were both engaged
   in step ``e-1`` sums the ``ell*`` of the old portions it spans; a portion inside an old portion splits that
   portion's ``ell*`` in proportion to the rod lengths of step ``e-1``'s shape; every other portion takes the
   rod lengths of that shape.
2. Layout change at the old loads: the previous shape is carried over (internal moments of kept or split
   portions too). Whatever residual ``r0`` the new layout leaves there (a released portion's action, a split)
   fades out continuously: ``r(x, p_old) = s r0``, ``s`` from 1 to 0.
3. Loads move linearly from the old to the new values (tensions, wrenches, friction directions).

Where the path folds (no equilibrium beyond it nearby) the robot snaps: it goes where its overdamped motion
``V dx/dt = -r(x, p)`` from the last equilibrium settles (pseudo-transient continuation, Kelley and Keyes
1998), first under the load just beyond the fold, then under the path's end load; loading continues from a
stable equilibrium found so. A release fade that folds with no stable equilibrium left at the old loads
settles under the step's new loads. Where no stable equilibrium is reached the step fails with the reason.

Continuation is adaptive: a tangent predictor ``dx = -J^{-1} (dr/dp) dp`` (implicit-function theorem) and a
corrector from the solver chain; a substep is accepted when the corrector converges and moves less than
``corrector_ratio`` times the predicted step (so the solution stays on the branch reached by continuous
loading); otherwise the substep is halved. One substep is a direct warm-started solve.

Stability (MODEL.md section 6): eigenvalues of the stiffness ``K = dr/du`` (``u = (-ky, kx, eps)``, the
rotation conjugate to the moment balance) at fixed loads; for ``internal_moment`` projected onto the null
space of the locked-length constraints, ``Z^T K Z``. Unstable when an eigenvalue has a real part below
``-1e-9`` times the largest magnitude.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tdcr_nlp.loading import PULL, RELEASE, Environment, LoadCase, Step, wrench_array
from tdcr_nlp.model.problem import ModelOptions, StaticsProblem, build_core, build_statics_problem
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverChain, SolverOptions
from tdcr_nlp.solve.engine import Linearization, ProblemEvaluator, chord_correct, evaluator
from tdcr_nlp.solve.results import EquilibriumSolution, SolveStatus

Portion = tuple[int, int]


@dataclass(frozen=True)
class ContinuationOptions:
    """Settings of the continuation.

    Attributes
    ----------
    corrector_ratio : float
        Largest accepted ratio of the corrector's move to the predicted step.
    min_substep : float
        Smallest load increment (fraction of the step) before the step is reported failed.
    absolute_move : float
        Corrector move (scaled norm) always accepted.
    max_snaps : int
        Snap-throughs allowed along one path.
    """

    corrector_ratio: float = 0.3
    min_substep: float = 1.0 / 4096
    absolute_move: float = 1e-7
    max_snaps: int = 3


@dataclass(frozen=True)
class Stability:
    """Stability of an equilibrium from its stiffness ``K`` (dimensionless; see the module docstring).

    ``stable`` is decided by the cheapest test that suffices, all of them exact sufficient conditions:

    1. ``"symmetric part"``: ``(K + K^T)/2`` is positive definite (a Cholesky factorisation succeeds); then
       every eigenvalue has a positive real part, ``Re(lambda) = v* K_s v / |v|^2``.
    2. ``"Lyapunov matrix"``: with the Lyapunov matrix ``P > 0`` of an earlier stable state of the same size,
       ``K^T P + P K`` is positive definite (Lyapunov's theorem); along a loading path ``K`` changes little, so
       one ``P`` serves many steps.
    3. ``"eigenvalues"``: unstable when an eigenvalue has a real part below ``-1e-9`` times the largest
       magnitude. A stable ``K = V diag(lambda) V^-1`` then gives the ``P = (V V^H)^-1`` that test 2 reuses.

    The eigenvalues are computed only when test 3 runs or they are asked for (``min_real_eigenvalue``,
    ``max_abs_eigenvalue``).

    Attributes
    ----------
    stable : bool
    decided_by : str
    stiffness : ndarray, shape (m, m)
    lyapunov : ndarray or None, shape (m, m)
        ``P`` for later states (None when none is known).
    """

    stable: bool
    decided_by: str
    stiffness: np.ndarray = field(repr=False)
    lyapunov: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def of(cls, stiffness: np.ndarray, lyapunov: np.ndarray | None = None) -> "Stability":
        """The stability of an equilibrium with stiffness ``stiffness``; ``lyapunov``: ``P`` of an earlier state."""
        stiffness = np.asarray(stiffness, dtype=float)
        finite = stiffness.size and np.all(np.isfinite(stiffness))
        if lyapunov is not None and lyapunov.shape != stiffness.shape:
            lyapunov = None
        if finite and _positive_definite(stiffness + stiffness.T):
            return cls(stable=True, decided_by="symmetric part", stiffness=stiffness, lyapunov=lyapunov)
        if finite and lyapunov is not None and _positive_definite(stiffness.T @ lyapunov + lyapunov @ stiffness):
            return cls(stable=True, decided_by="Lyapunov matrix", stiffness=stiffness, lyapunov=lyapunov)
        eigenvalues, vectors = _eigen(stiffness)
        stable = _eigenvalue_verdict(eigenvalues)
        if stable and vectors is not None:
            lyapunov = _lyapunov_matrix(vectors)
        result = cls(stable=stable, decided_by="eigenvalues", stiffness=stiffness, lyapunov=lyapunov)
        result.__dict__["eigenvalues"] = eigenvalues  # the cached_property's value: computed once
        return result

    @cached_property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of the stiffness (complex; NaN when it is not finite)."""
        return _eigenvalues(self.stiffness)

    @property
    def min_real_eigenvalue(self) -> float:
        """Smallest real part of the stiffness eigenvalues."""
        return float(np.min(self.eigenvalues.real, initial=np.inf))

    @property
    def max_abs_eigenvalue(self) -> float:
        """Largest eigenvalue magnitude."""
        return float(np.max(np.abs(self.eigenvalues), initial=0.0))

    def eigenvalue_test(self) -> bool:
        """The full test on the eigenvalues, whatever decided ``stable``."""
        return _eigenvalue_verdict(self.eigenvalues)


def _positive_definite(symmetric: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(symmetric)
    except np.linalg.LinAlgError:
        return False
    return True


def _eigen(stiffness: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    if not stiffness.size:
        return np.zeros(0, dtype=complex), None
    if not np.all(np.isfinite(stiffness)):
        return np.full(len(stiffness), np.nan, dtype=complex), None
    return np.linalg.eig(stiffness)


def _lyapunov_matrix(vectors: np.ndarray) -> np.ndarray | None:
    """``P = (V V^H)^-1`` (real for a real matrix's eigenvectors), or None where ``V`` is (nearly) singular."""
    gram = (vectors @ vectors.conj().T).real
    try:
        lyapunov = np.linalg.inv(gram)
    except np.linalg.LinAlgError:
        return None
    lyapunov = 0.5 * (lyapunov + lyapunov.T)
    return lyapunov if np.all(np.isfinite(lyapunov)) and _positive_definite(lyapunov) else None


def _eigenvalues(stiffness: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(stiffness)):
        return np.full(len(stiffness), np.nan, dtype=complex)
    return np.linalg.eigvals(stiffness) if stiffness.size else np.zeros(0, dtype=complex)


def _eigenvalue_verdict(eigenvalues: np.ndarray) -> bool:
    """Stable: no eigenvalue with a real part below ``-1e-9`` times the largest magnitude (NaN: unstable)."""
    if np.any(np.isnan(eigenvalues)):
        return False
    min_real = float(np.min(eigenvalues.real, initial=np.inf))
    return bool(min_real > -1e-9 * float(np.max(np.abs(eigenvalues), initial=0.0)))


@dataclass(frozen=True)
class StepResult:
    """One solved step of a sequence (all SI; arrays are NumPy).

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
        Axial rod forces [N] (``rod_axial``; zeros otherwise), tension positive.
    rod_euler_load : float
        Euler buckling load [N] of one rod over one disk spacing ``l``, pinned at both disks (the holes hold the
        rod laterally but let it turn): ``pi^2 E I_b / l^2`` (0 without rods).
    rod_compression_ratio : ndarray, shape (d, n_b)
        Each locked rod's compression over ``rod_euler_load`` (``rod_axial``; 0 in tension or without rod
        forces). Above 1 the rod is past its buckling load (``rod_buckling``).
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
    linearization : Linearization or None
        Residual and Jacobian at ``(x, parameters)`` (the stability test's and compliance's Jacobian; the next
        step's tangent reuses it).
    loading_path : tuple of ndarray
        The unknowns ``x`` at every accepted point of the step's continuous loading (layout fade, then loads),
        in order; the last is ``x`` when the step converged. For drawing the path (``result.html``).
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
    problem: StaticsProblem = field(repr=False)
    parameters: np.ndarray = field(repr=False)
    snap_through_at: float | None = None
    linearization: Linearization | None = field(default=None, repr=False)
    loading_path: tuple[np.ndarray, ...] = field(default=(), repr=False)

    @property
    def rod_buckling(self) -> bool:
        """A locked rod carries more compression than its Euler load over one disk spacing."""
        return bool(np.any(self.rod_compression_ratio > 1.0))

    @property
    def tip_position(self) -> np.ndarray:
        """Tip (disk n centre) position [m], base frame, shape (3,)."""
        return self.disk_frames[-1, :3, 3]

    @property
    def disk_positions(self) -> np.ndarray:
        """Disk centres [m], shape (n+1, 3), base first."""
        return self.disk_frames[:, :3, 3]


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
def rod_euler_load(robot: Robot, youngs_modulus: float) -> float:
    """Euler load [N] of one passive rod over one disk spacing, pinned at both disks: ``pi^2 E I_b / l^2``."""
    if robot.rods is None or robot.n_rods == 0:
        return 0.0
    return math.pi**2 * youngs_modulus * robot.rods.second_moment / robot.subsegment_length**2


def _span_length(rod_lengths_sub: np.ndarray, portion: Portion) -> np.ndarray:
    return rod_lengths_sub[portion[0] : portion[1]].sum(axis=0)


def next_locked_lengths(
    old_engaged: tuple[int, ...],
    old_locked: dict[Portion, np.ndarray],
    rod_lengths_sub: np.ndarray,
    new_portions: tuple[Portion, ...],
) -> dict[Portion, np.ndarray]:
    """``ell*`` of each new portion from the previous step (MODEL.md section 5).

    Parameters
    ----------
    old_engaged : engaged locks of step e-1
    old_locked : ``ell*`` [m] (n_b,) of each portion of step e-1
    rod_lengths_sub : (n, n_b) rod lengths [m] per subsegment of step e-1's solved shape
    new_portions : portions of step e
    """
    result = {}
    for portion in new_portions:
        p, q = portion
        if p in old_engaged and q in old_engaged:
            result[portion] = sum(ell for (a, b), ell in old_locked.items() if p <= a and b <= q)
            continue
        parent = next(((a, b) for (a, b) in old_locked if a <= p and q <= b), None)
        if parent is not None:
            ratio = _span_length(rod_lengths_sub, portion) / _span_length(rod_lengths_sub, parent)
            result[portion] = old_locked[parent] * ratio
        else:
            result[portion] = _span_length(rod_lengths_sub, portion)
    return result


def _carry_over(old: StaticsProblem, x_old: np.ndarray, new: StaticsProblem) -> np.ndarray:
    """The previous solution in the new layout (kept or split portions keep their internal moment)."""
    _, moments = old.split_x(x_old)
    new_moments = np.zeros((len(new.portions), new.n_moment_components))
    if new.n_moment_components and old.n_moment_components:
        for i, (p, r) in enumerate(new.portions):
            for k, (a, b) in enumerate(old.portions):
                if a <= p and r <= b:
                    new_moments[i] = moments[k]
    return np.concatenate([np.asarray(x_old[: old.n_q]), new_moments.ravel()])


def _tangent(evaluator_: ProblemEvaluator, linearization: Linearization, dp: np.ndarray) -> np.ndarray:
    """``dx/dlambda = -J^{-1} (dr/dp) dp`` at the linearisation's point (zeros where ``J`` is singular)."""
    dr = evaluator_.direction(linearization.x, linearization.p, dp)
    tangent = linearization.solve(-dr)
    if tangent is None or not np.all(np.isfinite(tangent)):
        return np.zeros_like(linearization.x)
    return tangent


@dataclass
class _PathReport:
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
    problem: StaticsProblem, chain: SolverChain, x: np.ndarray, p_here: np.ndarray, p_next: np.ndarray, p_end: np.ndarray
) -> tuple[EquilibriumSolution, bool, bool]:
    """Where the robot goes when loading cannot continue from the equilibrium ``x`` at ``p_here``.

    First the overdamped motion from ``x`` (:meth:`SolverChain.settle`) under the load just beyond the stop,
    then under the path's end load (the rest of the load change happens while the robot moves); then the chain
    from ``x`` and from ``x`` moved along the Jacobian's weakest direction (the snap direction at a fold) by
    growing amounts, both ways. Only a stable equilibrium counts. Returns the solution (else the attempt of
    smallest residual), whether a stable equilibrium was found, and whether it lies at the path's end.
    """
    best = None
    for target, at_end in ((p_next, False), (p_end, True)):
        trial = chain.settle(problem, x, target)
        if trial.success and stability(problem, trial.x, target).stable:
            return trial, True, at_end
        best = trial if best is None or trial.residual_norm < best.residual_norm else best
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


def _stop_reason(problem: StaticsProblem, lam: float, x: np.ndarray, p_here: np.ndarray, x_before, p_before, rescue) -> str:
    """Why the path stopped at ``lam``: a fold (the Jacobian is, or is fast becoming, singular) or no path with
    a regular Jacobian; whether the motion beyond it settles; and the capstan amplification it shows."""
    here = _conditioning(problem, x, p_here)
    before = _conditioning(problem, x_before, p_before) if x_before is not None else here
    if here < 1e-3 or here < 0.5 * before:
        kind = f"a fold (the Jacobian's smallest/largest singular value fell to {here:.1e}, from {before:.1e} one substep before)"
    else:
        kind = f"no path with a regular Jacobian (smallest/largest singular value {here:.1e})"
    if rescue.success:
        beyond = "the equilibrium found beyond it is unstable"
    else:
        beyond = (f"no stable equilibrium beyond it: the overdamped motion from here does not settle, nor does "
                  f"the solver chain converge near here (best: {rescue.method}, residual {rescue.residual_norm:.1e})")
    reason = f"continuation stopped at {lam:.4f} of the step: {kind}; {beyond}"
    tensions = problem.layout.get(p_here, "tensions")
    if problem.robot.friction_coefficient > 0.0 and np.max(tensions, initial=0.0) > 0.0:
        pieces = problem.tendon_piece_tensions(x, p_here).full()
        amplification = float(np.max(pieces) / np.max(tensions))
        if amplification > 1.0 + 1e-9:
            reason += (f"; capstan friction in the release direction raises a tendon's piece tension to {amplification:.2f} "
                       f"times the largest actuator tension (under MODEL.md's release rule a tendon pulls harder "
                       f"the more the robot bends, and above a friction-dependent tension no equilibrium is left)")
    return reason


def continue_along(
    problem: StaticsProblem,
    chain: SolverChain,
    x0: np.ndarray,
    p_start: np.ndarray,
    p_end: np.ndarray,
    options: ContinuationOptions = ContinuationOptions(),
    linearization: Linearization | None = None,
) -> _PathReport:
    """Follow the equilibrium from ``(x0, p_start)`` to ``p_end`` along ``p(l) = p_start + l (p_end - p_start)``.

    A substep is accepted when the corrector converges within ``corrector_ratio`` of the predicted step
    (smooth path). At the smallest substeps a corrector move up to 1.5 predicted steps is accepted where the
    Jacobian is regular (the solution is then locally unique, so it lies on the path): this follows the path
    through non-smooth points (the capstan angle is cone-shaped at a straight hole). When the path cannot be
    continued at all (a fold: the Jacobian becomes singular), the robot snaps (:func:`_snap`): the stable
    equilibrium its overdamped motion settles in is where loading continues from (``snap_at`` records the
    first snap; at most ``options.max_snaps`` per path); when there is none, the path fails with the reason.

    One Jacobian is evaluated per accepted point (``linearization``: pass the one at ``(x0, p_start)`` when the
    caller has it). It gives the next tangent and the chord corrector (:func:`_correct`); the report carries
    the last one, at the path's end point.
    """
    evaluator_ = evaluator(problem, chain.options.compiled)
    dp = np.asarray(p_end) - np.asarray(p_start)
    x = np.asarray(x0, dtype=float)
    lam, h = 0.0, 1.0
    report = _PathReport(x=x, success=True, message="no load change")
    last: EquilibriumSolution | None = None
    x_before, lam_before, snaps = None, 0.0, 0
    here = linearization if linearization is not None and linearization.at(x, p_start) else None
    while lam < 1.0:
        h = min(h, 1.0 - lam)
        p_here = p_start + lam * dp
        if here is None:
            here = evaluator_.linearize(x, p_here)
        x_pred = x + h * _tangent(evaluator_, here, dp)
        p_next = p_start + (lam + h) * dp if lam + h < 1.0 else np.asarray(p_end)
        sol = _correct(problem, chain, evaluator_, here, x_pred, p_next)
        report.iterations += sol.iterations
        move = problem.scaled_norm(sol.x - x_pred)
        predicted = problem.scaled_norm(x_pred - x)
        on_branch = move <= options.corrector_ratio * predicted + options.absolute_move
        if sol.success and not on_branch and h <= 4 * options.min_substep:
            on_branch = move <= 1.5 * predicted + options.absolute_move and _regular(problem, sol.x, p_next)
        if sol.success and on_branch:
            x_before, lam_before = x, lam
            x, lam, last = sol.x, lam + h, sol
            here = None
            report.path.append(x)
            report.substeps += 1
            h = min(2.0 * h, 1.0)
            continue
        if h > options.min_substep:
            h *= 0.5
            continue
        # the path cannot be continued from here: a fold (snap-through) or a failing method
        rescue, found, at_end = _snap(problem, chain, x, p_here, p_next, np.asarray(p_end))
        report.iterations += rescue.iterations
        if found and snaps < options.max_snaps:
            report.snap_at = lam if report.snap_at is None else report.snap_at
            snaps += 1
            x_before = None
            x, lam, last = rescue.x, (1.0 if at_end else lam + h), rescue
            here = None
            report.path.append(x)
            report.substeps += 1
            h = options.min_substep * 16
            continue
        report.x = rescue.x if rescue.residual_norm < sol.residual_norm else sol.x
        report.last_x, report.stopped_at = x, lam
        report.success = False
        report.residual_norm = min(rescue.residual_norm, sol.residual_norm)
        report.method = rescue.method
        p_before = p_start + lam_before * dp
        report.message = _stop_reason(problem, lam, x, p_here, x_before, p_before, rescue)
        return report
    report.x = x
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
    x_pred: np.ndarray,
    p_next: np.ndarray,
) -> EquilibriumSolution:
    """The corrector of one substep: chord iterations with the last accepted point's Jacobian (for the Newton
    methods), the chain's primary method from ``x_pred`` where they do not converge. Either way the residual
    is re-evaluated at the returned point and judged against the chain's tolerance."""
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
    return chain.solve(problem, x_pred, p_next, primary_only=True)


def stability(
    problem: StaticsProblem, x: np.ndarray, p: np.ndarray, jacobian: np.ndarray | None = None,
    lyapunov: np.ndarray | None = None,
) -> Stability:
    """Stability of the equilibrium ``x`` at parameters ``p`` (see :class:`Stability`); ``jacobian``: the residual
    Jacobian at ``(x, p)`` when the caller has it; ``lyapunov``: an earlier state's Lyapunov matrix."""
    return Stability.of(problem.stiffness(x, p, jacobian), lyapunov)


def _max_norm(values: np.ndarray) -> float:
    return float(np.max(np.abs(values), initial=0.0))


def _friction_direction(step: Step, previous_tensions: np.ndarray, previous_direction: np.ndarray, first: bool) -> np.ndarray:
    if step.friction_direction is not None:
        return np.asarray(step.friction_direction, dtype=float)
    tensions = np.asarray(step.tensions, dtype=float)
    if first:
        return np.full(len(tensions), PULL)
    direction = np.array(previous_direction, dtype=float)
    direction[tensions > previous_tensions] = PULL
    direction[tensions < previous_tensions] = RELEASE
    return direction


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

    def problem(self, engaged: tuple[int, ...]) -> StaticsProblem:
        """The (cached) problem of a lock layout; symbolic build time is accumulated in ``build_time_s``."""
        before = build_core.cache_info().misses
        problem = build_statics_problem(self.robot, self.model, tuple(sorted(set(engaged))))
        if build_core.cache_info().misses > before:
            self.build_time_s += problem.build_time_s
        return problem

    def _result(self, index, label, problem, x, p, loads, locked_lengths, report, start, lyapunov=None) -> StepResult:
        """The step's record: every output from one buffered call, stability and the residual norm from the
        linearisation at ``(x, p)`` (the path's last one when it ended there)."""
        robot = self.robot
        evaluator_ = evaluator(problem, self.chain.options.compiled)
        linearization = report.linearization
        if linearization is None or not linearization.at(x, p):
            linearization = evaluator_.linearize(x, p)
        outputs = evaluator_.outputs(x, p)
        q, moments = problem.split_x(x)
        d = len(problem.portions)
        rod_sub = outputs["ell"].T if robot.n_rods else np.zeros((robot.n_disks, 0))
        portion_lengths = np.array([_span_length(rod_sub, pq) for pq in problem.portions]).reshape(d, robot.n_rods)
        rod_forces = outputs["f"].T[:d, : robot.n_rods] if d else np.zeros((0, robot.n_rods))
        stability_ = stability(problem, x, p, linearization.jacobian, lyapunov)
        if problem.options.locking != "rod_axial":
            rod_forces = np.zeros((d, robot.n_rods))
        euler = rod_euler_load(robot, float(problem.layout.get(p, "youngs_modulus")[0]))
        compression = np.maximum(-rod_forces, 0.0) / euler if euler > 0.0 else np.zeros_like(rod_forces)
        elapsed = time.perf_counter() - start
        return StepResult(
            index=index,
            label=label,
            locked=problem.engaged,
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
            tensions=np.array(loads.tensions),
            friction_direction=np.array(loads.friction_direction),
            wrenches=np.array(loads.wrenches),
            gravity=np.array(loads.gravity),
            residual_norm=linearization.residual_norm,
            iterations=report.iterations,
            solve_time_s=elapsed,
            substeps=report.substeps,
            stability=stability_,
            method=report.method,
            problem=problem,
            parameters=p,
            snap_through_at=report.snap_at,
            linearization=linearization,
            loading_path=tuple(report.path),
        )

    def _params(self, problem: StaticsProblem, loads: LoadCase, locked: dict[Portion, np.ndarray]) -> np.ndarray:
        lengths = np.concatenate([locked[pq] for pq in problem.portions]) if problem.portions else None
        return problem.parameters(
            tensions=loads.tensions,
            wrenches=loads.wrenches,
            gravity=loads.gravity,
            friction_direction=loads.friction_direction,
            locked_lengths=lengths,
        )

    def rest_state(self, environment: Environment = Environment()) -> StepResult:
        """Solve the rest state: no tension, no locked portion, gravity growing from zero."""
        robot = self.robot
        problem = self.problem(())
        start = time.perf_counter()
        zero = LoadCase.zero(robot.n_disks, len(robot.tendons))
        loads = LoadCase(zero.tensions, zero.wrenches, np.asarray(environment.gravity, float), zero.friction_direction)
        p0 = self._params(problem, zero, {})
        p1 = self._params(problem, loads, {})
        report = continue_along(problem, self.chain, np.zeros(problem.n_x), p0, p1, self.continuation)
        if report.success and report.substeps == 0:  # nothing to load: check the straight state itself
            norm = _max_norm(evaluator(problem, self.chain.options.compiled).residual(report.x, p1))
            report.residual_norm, report.method = norm, "none"
            report.success = norm <= self.chain.tolerance
            report.message = "straight, unloaded" if report.success else "straight state is not an equilibrium"
        return self._result(0, "rest", problem, report.x, p1, loads, np.zeros(0), report, start)

    def step(self, previous: StepResult, step: Step, index: int, environment: Environment, first: bool) -> StepResult:
        """Solve ``step`` by continuous loading from the solved ``previous`` step."""
        robot = self.robot
        step.check_for(robot.n_disks, len(robot.tendons))
        old_problem = previous.problem
        new_problem = self.problem(step.locked)
        start = time.perf_counter()
        old_locked = {pq: previous.locked_lengths[i] for i, pq in enumerate(previous.portions)}
        locked = next_locked_lengths(previous.locked, old_locked, previous.subsegment_rod_lengths, new_problem.portions)
        direction = _friction_direction(step, previous.tensions, previous.friction_direction, first)
        old_loads = LoadCase(previous.tensions, previous.wrenches, previous.gravity, previous.friction_direction)
        new_loads = LoadCase(
            np.asarray(step.tensions, dtype=float),
            wrench_array(step.loads, robot.n_disks),
            np.asarray(environment.gravity, dtype=float),
            direction,
        )
        x_init = _carry_over(old_problem, previous.x, new_problem)
        p_old = self._params(new_problem, old_loads, locked)
        p_new = self._params(new_problem, new_loads, locked)
        evaluator_ = evaluator(new_problem, self.chain.options.compiled)
        offset = evaluator_.residual(x_init, p_old)
        iterations, substeps = 0, 0
        x = x_init
        report = _PathReport(x=x, success=True, message="")
        # the previous step's Jacobian is this step's first one when neither the layout nor the loads moved
        reuse = previous.linearization if old_problem.core is new_problem.core else None
        settled = False  # the release settled directly under the new loads: the step is done
        if _max_norm(offset) > 0.1 * self.chain.tolerance:
            # fade the layout change at the old loads: r(x, p_old) = s r0, s from 1 to 0
            faded = new_problem.layout.with_block(p_old, "residual_offset", offset)
            report = continue_along(new_problem, self.chain, x_init, faded, p_old, self.continuation)
            iterations, substeps, x = report.iterations, report.substeps, report.x
            reuse = report.linearization
            if not report.success and np.any(p_new != p_old):
                report = self._settle_after_release(new_problem, report, p_new)
                settled = report.success
        if report.success and not settled:
            snap, faded_path = report.snap_at, report.path
            report = continue_along(new_problem, self.chain, x, p_old, p_new, self.continuation, reuse)
            report.iterations += iterations
            report.substeps += substeps
            report.path = faded_path + report.path
            if snap is not None and report.snap_at is None:
                report.snap_at = snap
                report.message = "snap-through while the layout change faded; then " + report.message
        if report.success and report.method == "":
            report.method = "none"
            report.residual_norm = _max_norm(evaluator_.residual(report.x, p_new))
            report.success = report.residual_norm <= self.chain.tolerance
            report.message = "unchanged" if report.success else "carried-over state is not an equilibrium"
        lengths = np.concatenate([locked[pq] for pq in new_problem.portions]) if new_problem.portions else np.zeros(0)
        return self._result(index, step.label, new_problem, report.x, p_new, new_loads, lengths, report, start,
                            previous.stability.lyapunov)

    def _settle_after_release(self, problem: StaticsProblem, failed: _PathReport, p_new: np.ndarray) -> _PathReport:
        """The release left no stable equilibrium at the old loads: the robot moves from where the fade stopped
        while the loads take their new values, and settles where its overdamped motion under the new loads
        does (when that is a stable equilibrium; otherwise the fade's failure stands)."""
        settled = self.chain.settle(problem, failed.last_x, p_new)
        if not (settled.success and stability(problem, settled.x, p_new).stable):
            failed.iterations += settled.iterations
            failed.message += "; nor does the motion under the new loads settle"
            return failed
        return _PathReport(
            x=settled.x, success=True, iterations=failed.iterations + settled.iterations, substeps=failed.substeps + 1,
            residual_norm=settled.residual_norm, method=settled.method, snap_at=failed.stopped_at,
            path=failed.path + [settled.x],
            message=(f"snap-through: the release meets a fold at {failed.stopped_at:.4f} of the layout fade with no "
                     f"stable equilibrium beyond it at the old loads; the robot settles in the stable equilibrium "
                     f"of the new loads; {settled.message}"),
        )

    def run(self, steps: tuple[Step, ...] | list[Step], environment: Environment = Environment()) -> SequenceResult:
        """Solve the rest state and every step in order, each from the previous one.

        A failed step is reported (``success=False``) and the following steps are not solved.
        """
        rest = self.rest_state(environment)
        results = []
        previous = rest
        if rest.success:
            for index, step in enumerate(steps, start=1):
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
