"""Levenberg-Marquardt: the package's one damped Gauss-Newton loop (layer 3).

Minimises ``|r(x)|^2`` with the exact Jacobian: the step ``(J^T J + lambda diag(J^T J)) d = -J^T r``, accepted
when the gain ratio (actual over predicted decrease) is positive, with Nielsen's damping update (H. B. Nielsen,
"Damping parameter in Marquardt's method", IMM-REP-1999-05): on acceptance ``lambda *= max(1/3, 1 - (2 g - 1)^3)``,
on rejection ``lambda *= nu, nu *= 2``. Used by the ``least_squares`` solver back-end (a square equilibrium
system, stopped at a residual max-norm) and by the calibration fit (an over-determined system, stopped where
the gradient, the step or the decrease vanish).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# (x_trial, step) -> (residual (m,), Jacobian (m, n)), or None where the residual cannot be evaluated there
Evaluate = Callable[[np.ndarray, "np.ndarray | None"], "tuple[np.ndarray, np.ndarray] | None"]


@dataclass(frozen=True)
class LevenbergMarquardtOptions:
    """Stopping rules and the first damping (a rule is off when it is None).

    Attributes
    ----------
    max_iterations : int
        Trial steps at most.
    residual_tolerance : float or None
        Converged when ``max|r| <= residual_tolerance``.
    gradient_tolerance : float or None
        Converged when ``max|J^T r| <= gradient_tolerance max(1, |r|^2)``.
    step_tolerance, decrease_tolerance : float or None
        Converged after an accepted step with ``max|d| <= step_tolerance`` or a cost decrease of at most
        ``decrease_tolerance`` times the cost.
    initial_damping : float
        ``lambda_0`` relative to the largest diagonal entry of ``J^T J``.
    """

    max_iterations: int = 100
    residual_tolerance: float | None = None
    gradient_tolerance: float | None = None
    step_tolerance: float | None = None
    decrease_tolerance: float | None = None
    initial_damping: float = 1e-6


@dataclass(frozen=True)
class LevenbergMarquardtResult:
    """Where the loop stopped: ``x`` (the last accepted point), its residual, the trials made and why
    (``converged``, ``max_iterations``, ``non-finite residual or Jacobian``, ``damping exploded (no descent)``,
    ``not evaluable at the start``)."""

    x: np.ndarray
    residual: np.ndarray
    iterations: int
    message: str

    @property
    def converged(self) -> bool:
        """Whether a stopping rule was met."""
        return self.message == "converged"


def levenberg_marquardt(
    x0: np.ndarray,
    evaluate: Evaluate,
    options: LevenbergMarquardtOptions,
    *,
    rejected: Callable[[], None] | None = None,
) -> LevenbergMarquardtResult:
    """Minimise ``|r(x)|^2`` from ``x0`` (see the module docstring). ``evaluate(x, None)`` is called once at
    ``x0``, then ``evaluate(x + d, d)`` per trial step ``d``; ``rejected()`` is told of each rejected trial
    (so that an ``evaluate`` with side effects can undo them)."""
    x = np.array(x0, dtype=float)
    start = evaluate(x, None)
    if start is None:
        return LevenbergMarquardtResult(x, np.array([np.nan]), 0, "not evaluable at the start")
    r, jac = start
    damping, nu = None, 2.0
    cost = float(0.5 * r @ r)
    for iteration in range(1, options.max_iterations + 1):
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(jac)):
            return LevenbergMarquardtResult(x, r, iteration, "non-finite residual or Jacobian")
        if options.residual_tolerance is not None and np.max(np.abs(r), initial=0.0) <= options.residual_tolerance:
            return LevenbergMarquardtResult(x, r, iteration - 1, "converged")
        jtj = jac.T @ jac
        grad = jac.T @ r
        if (options.gradient_tolerance is not None
                and np.max(np.abs(grad), initial=0.0) <= options.gradient_tolerance * max(1.0, 2.0 * cost)):
            return LevenbergMarquardtResult(x, r, iteration - 1, "converged")
        if damping is None:
            damping = options.initial_damping * max(float(np.max(np.diag(jtj))), 1e-300)
        try:
            step = -np.linalg.solve(jtj + damping * np.diag(np.maximum(np.diag(jtj), 1e-12)), grad)
        except np.linalg.LinAlgError:
            damping *= 10.0
            continue
        trial = evaluate(x + step, step)
        r_trial = trial[0] if trial is not None else np.array([np.nan])
        cost_trial = float(0.5 * r_trial @ r_trial)
        predicted = -(grad @ step + 0.5 * step @ (jtj @ step))
        gain = (cost - cost_trial) / predicted if predicted > 0 else -1.0
        if trial is not None and np.isfinite(cost_trial) and gain > 0:
            decrease = cost - cost_trial
            x, r, jac, cost_before, cost = x + step, trial[0], trial[1], cost, cost_trial
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
            if ((options.step_tolerance is not None and np.max(np.abs(step)) <= options.step_tolerance)
                    or (options.decrease_tolerance is not None
                        and decrease <= options.decrease_tolerance * cost_before)):
                return LevenbergMarquardtResult(x, r, iteration, "converged")
        else:
            if rejected is not None:
                rejected()
            damping *= nu
            nu *= 2.0
            if damping > 1e30:
                return LevenbergMarquardtResult(x, r, iteration, "damping exploded (no descent)")
    return LevenbergMarquardtResult(x, r, options.max_iterations, "max_iterations")
