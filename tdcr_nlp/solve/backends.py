"""Pluggable equilibrium solvers on a :class:`~tdcr_nlp.solve.protocol.Problem` (layer 3): the PCC
:class:`~tdcr_nlp.model.problem.StaticsProblem` or the Cosserat :class:`~tdcr_nlp.model.cosserat.CosseratProblem`.

Every back-end solves ``r(x, p) = 0`` (the dimensionless residual) from a start ``x0`` and is judged the same
way: the residual is re-evaluated at the returned point, and the solve is successful only if every value is
finite and ``max|r| <= tolerance``. CasADi's ``newton`` reports success on a NaN Jacobian
(measured with CasADi 3.8), so its own flag is never trusted alone.

* :class:`NewtonSolver` - CasADi ``rootfinder('newton')``, exact Jacobian, backtracking line search.
* :class:`IpoptSolver` - IPOPT on the square system (CasADi ``rootfinder('nlpsol')``).
* :class:`LeastSquaresSolver` - Levenberg-Marquardt on ``0.5 |r|^2`` with the exact CasADi Jacobian
  (a trust-region method that also makes progress where the Jacobian is singular).
* :class:`ChordNewtonSolver` - Newton that keeps its Jacobian (inverse) across iterations and calls and
  refreshes it only when the residual stops contracting: a warm solve costs a few residual evaluations
  (through a CasADi FunctionBuffer, no per-call Python overhead).
* :class:`PseudoTransientSolver` - implicit-Euler steps of the overdamped motion with growing time steps
  (pseudo-transient continuation): it settles in a stable equilibrium, where the robot goes after a fold.
* :class:`SolverChain` - the primary method, then each fallback until one succeeds; every attempt is reported.

Back-ends build their CasADi solver objects lazily, once per problem core (kept while the core lives).
"""

from __future__ import annotations

import time
import weakref
from typing import Any
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tdcr_nlp.errors import OptionsError, interrupt_count, is_interrupt
from tdcr_nlp.model.outputs import root_constraint_jacobian_function, root_hessian_function
from tdcr_nlp.solve.engine import FunctionBuffers, jacobian_and_residual
from tdcr_nlp.solve.least_squares import LevenbergMarquardtOptions, levenberg_marquardt
from tdcr_nlp.solve.protocol import Problem
from tdcr_nlp.solve.results import Attempt, EquilibriumSolution, SolveStatus

METHODS = ("newton", "chord", "ipopt", "least_squares", "pseudo_transient")


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings.

    Attributes
    ----------
    method : str
        Primary method: ``newton`` (default), ``chord``, ``ipopt``, ``least_squares`` or ``pseudo_transient``.
    tolerance : float
        Max-norm of the dimensionless residual for success.
    max_iterations : int
        Per attempt.
    fallback : tuple of str
        Methods tried, in order, when the primary one fails.
    compiled : bool or "auto"
        Evaluate the runner's Functions (residual, Jacobian, outputs) through generated, compiled C (cached on
        disk); the CasADi virtual machine is used when no compiler works. ``"auto"``: compiled
        where a C compiler exists and built models are kept on disk (the command line's default), the VM
        otherwise (see :func:`tdcr_nlp.solve.compiled.resolve_compiled`).
    """

    method: str = "newton"
    tolerance: float = 1e-10
    max_iterations: int = 100
    fallback: tuple[str, ...] = ("least_squares", "ipopt")
    compiled: bool | str = False

    def __post_init__(self) -> None:
        for name in (self.method, *self.fallback):
            if name not in METHODS:
                raise OptionsError(f"solver method must be one of {METHODS}; got {name!r}")
        if self.compiled not in (True, False, "auto"):
            raise OptionsError(f"compiled must be true, false or 'auto'; got {self.compiled!r}")
        if not self.tolerance > 0:
            raise OptionsError(f"tolerance must be > 0; got {self.tolerance}")
        if self.max_iterations < 1:
            raise OptionsError(f"max_iterations must be >= 1; got {self.max_iterations}")


def residual_norm(problem: Problem, x: np.ndarray, p: np.ndarray, residual: ca.Function | None = None) -> float:
    """Max-norm of the residual at ``x`` (inf when anything is not finite): the one success measure of every
    solve, for any problem with a ``residual(x, p)`` Function (PCC and Cosserat); ``residual``: that Function
    as a back-end evaluates it (compiled or not: the same values)."""
    if not np.all(np.isfinite(x)):
        return float("inf")
    r = (problem.residual if residual is None else residual)(x, p).full().ravel()
    if not np.all(np.isfinite(r)):
        return float("inf")
    return float(np.max(np.abs(r))) if r.size else 0.0


class _Backend:
    name = "backend"
    stateful = False  # True: the object carries solver state from one call to the next (a chain gets its own)

    def __init__(self, tolerance: float = 1e-10, max_iterations: int = 100, compiled: bool | str = False):
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.compiled = compiled
        # solver objects per symbolic core, as long as it lives (a weak key: not its id(), which a collected
        # core's successor can reuse); cores themselves are bounded by the model's build cache
        self._cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._functions: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per core, as the evaluator's

    def functions(self, problem: Problem) -> tuple[ca.Function, ca.Function]:
        """``(residual, residual_jacobian)``: compiled ones when asked for and available (decided once per core:
        with ``"auto"``, looking for a library that is not there costs about 0.3 ms)."""
        from tdcr_nlp.solve.compiled import compiled_functions, resolve_compiled

        if self.compiled is False:
            return problem.residual, problem.residual_jacobian
        core = problem.core
        if core not in self._functions:
            if resolve_compiled(self.compiled):
                pair = compiled_functions(problem, build_missing=self.compiled is True)
                self._functions[core] = (pair.residual, pair.residual_jacobian)
            else:
                self._functions[core] = (problem.residual, problem.residual_jacobian)
        return self._functions[core]

    def solver_for(self, problem: Problem):
        """The back-end's solver object, built once per symbolic core (lock layouts share it: they differ
        only in parameters)."""
        core = problem.core
        if core not in self._cache:
            self._cache[core] = self._build(problem)
        return self._cache[core]

    def _build(self, problem: Problem):
        return None

    def _run(self, problem: Problem, x0: np.ndarray, p: np.ndarray) -> tuple:
        """``(x, iterations, message)`` or ``(x, iterations, message, residual_at_x)``."""
        raise NotImplementedError

    def attempt(self, problem: Problem, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, Attempt]:
        """One call of this back-end; returns the point reached and its report.

        The residual norm is that of the residual evaluated at the returned point (by the back-end's own last
        evaluation where it has one at exactly that point, otherwise evaluated here).
        """
        start = time.perf_counter()
        r_final = None
        interrupts = interrupt_count()
        try:
            out = self._run(problem, np.asarray(x0, dtype=float), np.asarray(p, dtype=float))
            x, iterations, message = out[:3]
            r_final = out[3] if len(out) > 3 else None
        except RuntimeError as error:  # CasADi evaluation errors (NaN with regularity checks and the like)
            if is_interrupt(error) or interrupt_count() != interrupts:  # a Ctrl-C CasADi turned into an error
                raise KeyboardInterrupt from None
            x, iterations, message = np.array(x0, dtype=float), 0, f"error: {error}"
        if interrupt_count() != interrupts:  # IPOPT reports a Ctrl-C as a failed solve
            raise KeyboardInterrupt
        if r_final is not None and np.all(np.isfinite(x)) and np.all(np.isfinite(r_final)):
            norm = float(np.max(np.abs(r_final), initial=0.0))
        else:
            norm = residual_norm(problem, x, p, None if self.compiled is False else self.functions(problem)[0])
        elapsed = time.perf_counter() - start
        success = bool(np.isfinite(norm) and norm <= self.tolerance)
        return x, Attempt(self.name, success, iterations, norm, elapsed, message)


class NewtonSolver(_Backend):
    """CasADi ``newton`` rootfinder with the problem's exact Jacobian and a backtracking line search."""

    name = "newton"

    def _build(self, problem: Problem):
        residual, jacobian = self.functions(problem)
        opts: dict[str, Any] = {
            "abstol": self.tolerance * 1e-2,
            "abstolStep": 1e-16,
            "max_iter": self.max_iterations,
            "error_on_fail": False,
            "line_search": True,
            "jacobian_function": jacobian,
        }
        return ca.rootfinder("newton_residual", "newton", residual, opts)

    def _run(self, problem, x0, p):
        solver = self.solver_for(problem)
        x = solver(x0, p).full().ravel()
        stats = solver.stats()
        return x, int(stats.get("iter_count", 0)), str(stats.get("return_status", "")) or "line search failed"


def ipopt_rootfinder_options(tolerance: float, max_iterations: int, hessian: ca.Function | None = None,
                             jacobian: ca.Function | None = None) -> dict[str, Any]:
    """The options of :class:`IpoptSolver`'s ``ca.rootfinder(..., "nlpsol", ...)``.

    ``hessian``: the Lagrangian's Hessian Function IPOPT gets (``hess_lag``); the back-end passes
    :func:`tdcr_nlp.model.outputs.root_hessian_function`, zeros in the exact Hessian's sparsity (the same
    iterates while IPOPT needs no regularisation, without the Hessian's graph: docs/benchmarks.md, "IPOPT's
    rootfinder without the Hessian"). None: CasADi builds the exact one.

    ``jacobian``: the core's ``residual_jacobian`` ``(x, p) -> (J, r)`` (compiled or not), given to IPOPT as its
    constraint Jacobian (:func:`tdcr_nlp.model.outputs.root_constraint_jacobian_function`) and to the rootfinder
    as its own, so that neither differentiates the residual again (docs/benchmarks.md, "IPOPT's rootfinder on
    the structured Jacobian"). None: CasADi differentiates the expanded residual.

    Two more make the build cheaper (docs/benchmarks.md, "The IPOPT rootfinder expanded"):

    * ``expand``: the NLP is expanded to SX, so its constraints (and, where ``hessian`` or ``jacobian`` is None,
      the derivatives CasADi builds) are SX Functions of the residual's graph rather than MX Functions over a
      call of it: a build of 4.1 -> 1.3 s for a locked seed core before the back-end passed both, and each
      solve about 3x faster. The derivatives round differently: the same iterations and root to rounding
      (1e-13 in ``x``), not bit for bit;
    * ``no_nlp_grad`` (with ``calc_lam_p`` off, which it needs): no Function for the Lagrangian's gradient,
      which serves only the multipliers of the parameters (the same iterates, bit for bit).
    """
    return {
        "nlpsol": "ipopt",
        "error_on_fail": False,
        **({"jacobian_function": jacobian} if jacobian is not None else {}),
        "nlpsol_options": {
            **({"hess_lag": hessian} if hessian is not None else {}),
            **({"jac_g": root_constraint_jacobian_function(jacobian)} if jacobian is not None else {}),
            "ipopt.tol": tolerance * 1e-2,
            "ipopt.constr_viol_tol": tolerance * 1e-2,
            "ipopt.max_iter": max_iterations,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "expand": True,
            "no_nlp_grad": True,
            "calc_lam_p": False,
        },
    }


class IpoptSolver(_Backend):
    """IPOPT on the square system ``r(x, p) = 0`` (no objective), through CasADi's ``nlpsol`` rootfinder."""

    name = "ipopt"

    def _build(self, problem: Problem):
        _, jacobian = self.functions(problem)  # the structured Jacobian, compiled where asked for
        return ca.rootfinder("ipopt_residual", "nlpsol", problem.residual,  # needs the SX graph
                             ipopt_rootfinder_options(self.tolerance, self.max_iterations,
                                                      root_hessian_function(problem.residual), jacobian))

    def _run(self, problem, x0, p):
        solver = self.solver_for(problem)
        x = solver(x0, p).full().ravel()
        stats = solver.stats()
        inner = stats.get("nlpsol", {}) or {}
        return x, int(inner.get("iter_count", 0)), str(inner.get("return_status", stats.get("return_status", "")))


class LeastSquaresSolver(_Backend):
    """Levenberg-Marquardt on ``0.5 |r|^2`` with the exact Jacobian and Nielsen's damping update
    (:func:`tdcr_nlp.solve.least_squares.levenberg_marquardt`), stopped at a hundredth of the tolerance."""

    name = "least_squares"

    def _build(self, problem: Problem):
        return FunctionBuffers(self.functions(problem)[1])

    def _run(self, problem, x0, p):
        buffers = self.solver_for(problem)

        def evaluate(x: np.ndarray, _step) -> tuple[np.ndarray, np.ndarray]:
            jac, r = jacobian_and_residual(buffers, x, p)
            return r, jac

        options = LevenbergMarquardtOptions(max_iterations=self.max_iterations,
                                            residual_tolerance=self.tolerance * 1e-2)
        result = levenberg_marquardt(x0, evaluate, options)
        return result.x, result.iterations, result.message


def unstable_time_step(delta: float, stiffness: np.ndarray) -> float:
    """The pseudo-time step ``delta`` kept below ``1 / (2 a)`` where the stiffness (finite) has an eigenvalue of
    real part ``-a < 0`` (:class:`PseudoTransientSolver`: the motion then leaves an unstable equilibrium)."""
    softest = float(np.min(np.linalg.eigvals(stiffness).real, initial=np.inf))
    return min(delta, 0.5 / -softest) if softest < 0.0 else delta


def implicit_euler_step(evaluate, x: np.ndarray, r: np.ndarray, jac: np.ndarray, *, norm: float, delta: float,
                        mass: np.ndarray, scale: np.ndarray, moving: np.ndarray, largest_move: float,
                        largest_time_step: float, damping_cut: float = 1.0):
    """One accepted implicit-Euler step of the overdamped motion ``V dx/dt = -r`` (:class:`PseudoTransientSolver`):
    ``(V / delta + J) dx = -damping r`` at ``x`` (n_x,) with ``r`` (n_x,), ``J = jac`` (n_x, n_x), ``norm = |r|_2``;
    a step that moves an unknown of ``moving`` by more than ``largest_move`` (scaled by ``scale``) or more than
    doubles the residual's 2-norm is retried with a quarter of the time step (and ``damping_cut`` times the
    damping), 40 times at most. ``evaluate(x) -> (point, r)`` at a trial point. Returns ``(dx, point, |r_trial|,
    next delta)`` (switched evolution relaxation, ``delta |r| / |r_trial|``, never shrinking, at most
    ``largest_time_step``), or None when the time step collapsed."""
    damping = 1.0
    for _ in range(40):
        try:
            step = -damping * np.linalg.solve(mass / delta + jac, r)
        except np.linalg.LinAlgError:
            delta *= 0.25
            continue
        if np.max(np.abs(step / scale)[moving], initial=0.0) > largest_move:
            delta *= 0.25
            continue
        point, r_trial = evaluate(x + step)
        trial_norm = float(np.linalg.norm(r_trial))
        if np.isfinite(trial_norm) and trial_norm <= 2.0 * norm:
            return step, point, trial_norm, min(delta * max(norm / max(trial_norm, 1e-300), 1.0), largest_time_step)
        delta, damping = 0.25 * delta, damping_cut * damping
    return None


class PseudoTransientSolver(_Backend):
    """Pseudo-transient continuation (Kelley and Keyes, SIAM J. Numer. Anal. 35, 1998): implicit-Euler steps of
    the overdamped motion ``V dx/dt = -r(x, p)``,

        (V / delta_k + J(x_k)) dx_k = -r(x_k),

    with ``V`` the problem's ``pseudo_time_matrix`` (the moment rows drive the subsegment rotations ``u``;
    constraint rows are algebraic). Small ``delta`` follows the motion, large ``delta`` is Newton. The time step
    grows by switched evolution relaxation, ``delta_{k+1} = delta_k |r_k| / |r_{k+1}|`` (2-norms), but never
    shrinks for a growing residual (the motion away from an unstable state raises it), and it is kept below
    ``1 / (2 a)`` while the stiffness ``K = dr/du`` has an eigenvalue of real part ``-a < 0``: there
    ``I / delta + K`` stays positive, so the iteration moves away from an unstable equilibrium instead of
    converging to it, and settles in a stable one (where the robot goes after a fold). A step that moves a
    curvature by more than ``largest_move / L`` or more than doubles the residual is retried with a quarter of
    the time step (the algebraic unknowns, internal moments, are not limited: they follow the constraints). The
    start is first moved onto the locked-length constraints (:meth:`_consistent_start`). It gets five times the
    iteration budget of the other methods (the motion can be long).
    """

    name = "pseudo_transient"
    initial_time_step = 1.0  # the stiffness eigenvalues of the scaled residual are O(0.1-1)
    largest_time_step = 1e12
    largest_move = 0.5  # scaled (curvature times L) per step

    def _build(self, problem: Problem):
        return FunctionBuffers(self.functions(problem)[1])

    def _run(self, problem, x0, p):
        buffers = self.solver_for(problem)
        mass = problem.pseudo_time_matrix()
        scale = problem.x_scale
        moving = np.any(mass != 0.0, axis=0)  # the unknowns that move in pseudo-time (not the algebraic ones)
        x, jac, r = self._consistent_start(buffers, np.array(x0, dtype=float), p, mass, moving)
        norm, delta = float(np.linalg.norm(r)), self.initial_time_step
        start_norm = norm

        def evaluate(x_trial):
            jac_trial, r_trial = jacobian_and_residual(buffers, x_trial, p)
            return (jac_trial, r_trial), r_trial

        for iteration in range(1, 5 * self.max_iterations + 1):
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(jac))):
                return x, iteration - 1, "non-finite residual or Jacobian", r
            if np.max(np.abs(r), initial=0.0) <= self.tolerance * 1e-2:
                return x, iteration - 1, "converged", r
            stiffness = problem.stiffness(x, p, jac)
            if stiffness is not None:
                if not np.all(np.isfinite(stiffness)):  # a singular elimination (stick-slip holes): not decidable
                    return x, iteration - 1, "non-finite stiffness", r
                delta = unstable_time_step(delta, stiffness)
            accepted = implicit_euler_step(evaluate, x, r, jac, norm=norm, delta=delta, mass=mass, scale=scale,
                                           moving=moving, largest_move=self.largest_move,
                                           largest_time_step=self.largest_time_step)
            if accepted is None:
                return x, iteration, "time step collapsed", r
            step, (jac_trial, r_trial), norm, delta = accepted
            x, jac, r = x + step, jac_trial, r_trial
            if norm > 1e6 * max(start_norm, 1e-12):
                return x, iteration, "diverged (the motion does not settle)", r
        return x, 5 * self.max_iterations, "max_iterations", r

    @staticmethod
    def _consistent_start(buffers, x, p, mass, moving):
        """Move the start onto the algebraic constraints before the motion begins (an index-2 system started
        off them makes its multipliers grow like ``1 / delta``): minimum-norm Gauss-Newton steps on the
        constraint rows for the moving unknowns, then the algebraic unknowns by least squares on the
        dynamic rows. Returns ``(x, J, r)`` at the consistent start (``buffers``: ``residual_jacobian``'s)."""
        jac, r = jacobian_and_residual(buffers, x, p)
        dynamic_rows = np.any(mass != 0.0, axis=1)
        if np.all(moving) or not np.all(np.isfinite(r)):
            return x, jac, r
        algebraic_rows, algebraic = ~dynamic_rows, ~moving
        for _ in range(10):
            constraint = r[algebraic_rows]
            if np.max(np.abs(constraint), initial=0.0) <= 1e-12:
                break
            x[moving] -= np.linalg.pinv(jac[np.ix_(algebraic_rows, moving)]) @ constraint
            jac, r = jacobian_and_residual(buffers, x, p)
        x[algebraic] -= np.linalg.lstsq(jac[np.ix_(dynamic_rows, algebraic)], r[dynamic_rows], rcond=None)[0]
        jac, r = jacobian_and_residual(buffers, x, p)
        return x, jac, r


class ChordNewtonSolver(_Backend):
    """Newton with a reused Jacobian (chord method with refresh), across iterations and across calls.

    An iteration is one residual evaluation and one matrix-vector product with the stored inverse Jacobian.
    The Jacobian is re-evaluated when a step fails to halve the residual's max-norm; a step from a fresh
    Jacobian is damped (halved up to 20 times) until the residual decreases. The stored Jacobian is per
    problem core and is kept between calls, so consecutive warm solves usually evaluate none. Stateful: every
    :class:`SolverChain` has its own (:func:`chain_backend`).
    """

    name = "chord"
    stateful = True

    def _build(self, problem: Problem):
        residual, jacobian = self.functions(problem)
        return {"residual": FunctionBuffers(residual), "jacobian": FunctionBuffers(jacobian), "inverse": None}

    def _refresh(self, state, x) -> bool:
        state["jacobian"](x)
        try:
            inverse = np.linalg.inv(state["jacobian"].dense(0))
        except np.linalg.LinAlgError:
            return False
        if not np.all(np.isfinite(inverse)):
            return False
        state["inverse"] = inverse
        return True

    def _run(self, problem, x0, p):
        state = self.solver_for(problem)
        res, jac = state["residual"], state["jacobian"]
        res.inputs[1][:] = p
        jac.inputs[1][:] = p
        target = 0.1 * self.tolerance
        x = np.array(x0, dtype=float)
        r = res(x)[0].copy()
        fresh = False
        if state["inverse"] is None:
            if not self._refresh(state, x):
                return x, 0, "singular or non-finite Jacobian", r
            fresh = True
        jacobians = int(fresh)
        for iteration in range(1, self.max_iterations + 1):
            norm = float(np.max(np.abs(r), initial=0.0))
            if not np.isfinite(norm):
                return x, iteration - 1, "non-finite residual", r
            if norm <= target:
                return x, iteration - 1, f"converged ({jacobians} Jacobians)", r
            step = -state["inverse"] @ r
            x_new = x + step
            r_new = res(x_new)[0].copy()
            new_norm = float(np.max(np.abs(r_new), initial=0.0))
            if np.isfinite(new_norm) and new_norm <= 0.5 * norm:
                x, r, fresh = x_new, r_new, False
                continue
            if not fresh:  # stale Jacobian: refresh at x and retry from there
                if not self._refresh(state, x):
                    return x, iteration, "singular or non-finite Jacobian", r
                fresh, jacobians = True, jacobians + 1
                continue
            alpha = 1.0
            for _ in range(20):  # fresh Jacobian, poor step: damp it
                alpha *= 0.5
                x_new = x + alpha * step
                r_new = res(x_new)[0].copy()
                new_norm = float(np.max(np.abs(r_new), initial=0.0))
                if np.isfinite(new_norm) and new_norm < norm:
                    break
            else:
                return x, iteration, "line search failed", r
            x, r = x_new, r_new
            if not self._refresh(state, x):
                return x, iteration, "singular or non-finite Jacobian", r
            jacobians += 1
        return x, self.max_iterations, "max_iterations", r


BACKENDS = {
    "newton": NewtonSolver,
    "chord": ChordNewtonSolver,
    "ipopt": IpoptSolver,
    "least_squares": LeastSquaresSolver,
    "pseudo_transient": PseudoTransientSolver,
}


@lru_cache(maxsize=64)
def shared_backend(name: str, tolerance: float, max_iterations: int, compiled: bool) -> _Backend:
    """One back-end object per setting, shared by every chain: solver objects are built once per core."""
    return BACKENDS[name](tolerance, max_iterations, compiled)


def chain_backend(name: str, tolerance: float, max_iterations: int, compiled: bool | str) -> _Backend:
    """The back-end a new :class:`SolverChain` calls: the shared one of its settings (:func:`shared_backend`),
    or for a stateful one (``chord``, whose stored Jacobian carries over from call to call) an object of the
    chain's own, so that what a chain returns depends only on the calls made through it, not on what other
    chains (other runners, other pieces of a study in the same worker) solved before."""
    if BACKENDS[name].stateful:
        return BACKENDS[name](tolerance, max_iterations, compiled)
    return shared_backend(name, tolerance, max_iterations, compiled)


class SolverChain:
    """The primary back-end, then each fallback in turn until one succeeds.

    ``solve`` never raises on non-convergence: the result says ``success=False`` with every attempt.
    """

    def __init__(self, options: SolverOptions | None = None):
        self.options = options or SolverOptions()
        names = [self.options.method] + [m for m in self.options.fallback if m != self.options.method]
        self.backends = [
            chain_backend(name, self.options.tolerance, self.options.max_iterations, self.options.compiled)
            for name in names
        ]
        self._capped: dict[int, _Backend] = {}  # the primary method with fewer iterations, per cap

    @property
    def tolerance(self) -> float:
        """Residual tolerance for success."""
        return self.options.tolerance

    def primary(self, max_iterations: int | None = None) -> _Backend:
        """The primary back-end; with ``max_iterations`` below the chain's, one of that cap (made once per chain
        and cap by :func:`chain_backend`, so a stateful one keeps its own state)."""
        if max_iterations is None or max_iterations >= self.options.max_iterations:
            return self.backends[0]
        if max_iterations not in self._capped:
            self._capped[max_iterations] = chain_backend(self.options.method, self.options.tolerance, max_iterations,
                                                         self.options.compiled)
        return self._capped[max_iterations]

    def solve(
        self, problem: Problem, x0: np.ndarray, p: np.ndarray, primary_only: bool = False,
        max_iterations: int | None = None,
    ) -> EquilibriumSolution:
        """Solve ``r(x, p) = 0`` from ``x0``; with ``primary_only`` no fallback is tried; ``max_iterations``: the
        primary method's iteration cap for this call where it is below the chain's (:meth:`primary`)."""
        attempts = []
        best_x, best = None, None
        backends = [self.primary(max_iterations)] + ([] if primary_only else self.backends[1:])
        for backend in backends:
            x, attempt = backend.attempt(problem, x0, p)
            attempts.append(attempt)
            if best is None or attempt.residual_norm < best.residual_norm:
                best_x, best = x, attempt
            if attempt.success:
                break
        assert best_x is not None and best is not None  # at least one back-end ran
        return _solution(best_x, best, tuple(attempts))

    def settle(self, problem: Problem, x0: np.ndarray, p: np.ndarray) -> EquilibriumSolution:
        """The equilibrium the overdamped motion from ``x0`` settles in at ``p`` (:class:`PseudoTransientSolver`
        with the chain's tolerance): where the robot goes when it snaps from ``x0``."""
        backend = shared_backend("pseudo_transient", self.options.tolerance, self.options.max_iterations,
                                 self.options.compiled)
        x, attempt = backend.attempt(problem, x0, p)
        return _solution(x, attempt, (attempt,))


def _solution(x: np.ndarray, best: Attempt, attempts: tuple[Attempt, ...]) -> EquilibriumSolution:
    if best.success:
        status, message = SolveStatus.CONVERGED, f"converged ({best.method})"
    elif not np.isfinite(best.residual_norm):
        status, message = SolveStatus.NUMERICAL_ERROR, "non-finite values at every attempt"
    else:
        status = SolveStatus.MAX_ITER if "max_iter" in best.message else SolveStatus.NOT_CONVERGED
        tried = ", ".join(f"{a.method}: {a.message} (residual {a.residual_norm:.2e})" for a in attempts)
        message = f"not converged; {tried}"
    return EquilibriumSolution(
        success=best.success,
        status=status,
        message=message,
        x=np.asarray(x, dtype=float),
        residual_norm=best.residual_norm,
        iterations=sum(a.iterations for a in attempts),
        solve_time_s=sum(a.solve_time_s for a in attempts),
        method=best.method,
        attempts=attempts,
    )
