"""Batched equilibrium solves: many scenes of one problem layout in one CasADi call (layer 3).

``solve_batch`` maps the Newton rootfinder over ``N`` scenes (``Function.map(N, "thread", threads)``) and
re-evaluates every scene's residual with the mapped residual Function, so each scene is judged exactly like
a single solve (finite, ``max|r| <= tolerance``). Scenes share the problem (robot, model, portion count);
their parameters (tensions, loads, lock masks, locked lengths) differ freely.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tdcr_nlp.model.problem import StaticsProblem
from tdcr_nlp.solve.backends import NewtonSolver, SolverOptions


@dataclass(frozen=True)
class BatchResult:
    """Solutions of a batch, one row per scene.

    Attributes
    ----------
    x : ndarray, shape (N, n_x)
    residual_norm : ndarray, shape (N,)
        Max-norm of each scene's residual, re-evaluated at its returned point.
    success : ndarray of bool, shape (N,)
    solve_time_s : float
        Wall time of the whole batch [s].
    """

    x: np.ndarray
    residual_norm: np.ndarray
    success: np.ndarray
    solve_time_s: float


class BatchSolver:
    """Newton over many scenes at once; mapped Functions are built once per batch size."""

    def __init__(self, options: SolverOptions | None = None, threads: int = 2):
        self.options = options or SolverOptions()
        self.threads = threads
        self._newton = NewtonSolver(self.options.tolerance, self.options.max_iterations, self.options.compiled)
        # per symbolic core (a weak key, not its id()) and batch size
        self._mapped: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def _functions(self, problem: StaticsProblem, count: int) -> tuple[ca.Function, ca.Function]:
        per_core = self._mapped.setdefault(problem.core, {})
        if count not in per_core:
            rootfinder = self._newton.solver_for(problem)
            mode = "thread" if self.threads > 1 else "serial"
            extra = (self.threads,) if self.threads > 1 else ()
            per_core[count] = (rootfinder.map(count, mode, *extra), problem.residual.map(count, mode, *extra))
        return per_core[count]

    def solve(self, problem: StaticsProblem, x0: np.ndarray, parameters: np.ndarray) -> BatchResult:
        """Solve ``N`` scenes: ``x0`` (N, n_x) starts, ``parameters`` (N, n_p)."""
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        parameters = np.atleast_2d(np.asarray(parameters, dtype=float))
        if x0.shape[0] == 1 and parameters.shape[0] > 1:
            x0 = np.repeat(x0, parameters.shape[0], axis=0)
        count = parameters.shape[0]
        solve, residual = self._functions(problem, count)
        start = time.perf_counter()
        x = solve(x0.T, parameters.T).full()
        elapsed = time.perf_counter() - start
        r = residual(x, parameters.T).full()
        finite = np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(r), axis=0)
        norms = np.where(finite, np.max(np.abs(r), axis=0, initial=0.0), np.inf)
        return BatchResult(
            x=x.T,
            residual_norm=norms,
            success=norms <= self.options.tolerance,
            solve_time_s=elapsed,
        )


def solve_batch(
    problem: StaticsProblem, x0: np.ndarray, parameters: np.ndarray, options: SolverOptions | None = None,
    threads: int = 2
) -> BatchResult:
    """Solve many scenes of one layout in one call (see :class:`BatchSolver`)."""
    return BatchSolver(options, threads).solve(problem, x0, parameters)
