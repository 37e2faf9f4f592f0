"""Continuous loading along a parameter path: the one predictor-corrector loop (docs/model.md sections 8-9; layer 3).

The equilibrium is followed from ``(x0, p_start)`` to ``p_end`` along ``p(l) = p_start + l (p_end - p_start)``,
``l`` from 0 to 1, in adaptive substeps ``h``: a predictor (the tangent ``dx/dl`` by the implicit-function
theorem), then a corrector at ``l + h``. A substep is accepted when the corrector converges and moves less than
``corrector_ratio`` times the predicted step plus ``absolute_move`` (the solution stays on the branch reached by
continuous loading); accepted substeps double (up to the whole path), rejected ones are halved while they are
larger than ``min_substep``. The PCC sequence runner (:func:`tdcr_nlp.analysis.continuation.continue_along`,
which adds a lenient rule at the smallest substeps and snap-through at folds through the hooks) and the Cosserat
reference (:func:`tdcr_nlp.solve.cosserat.continue_in_load`) both follow their paths with :func:`follow_path`.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Callable

import numpy as np

from tdcr_nlp.errors import OptionsError
from tdcr_nlp.solve.results import EquilibriumSolution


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
        Snap-throughs allowed along one path (where the caller handles folds).
    first_substep : float
        The first substep tried (fraction of the step).
    friction_increments : int
        Stick-slip friction only: equal increments of each path, each with its own active-set iteration
        (:mod:`tdcr_nlp.analysis.stick_slip`; docs/model.md section 3.4).
    corrector_iterations : int
        Iteration cap of the configured method in a corrector (where the chord iterations did not converge; the
        solver's own ``max_iterations`` when that is smaller): a corrector that needs more is not following the
        path, and the substep is halved (docs/model.md section 8).
    """

    corrector_ratio: float = 0.5
    min_substep: float = 1.0 / 4096
    absolute_move: float = 1e-7
    max_snaps: int = 3
    first_substep: float = 1.0
    friction_increments: int = 8
    corrector_iterations: int = 30

    def __post_init__(self) -> None:
        if self.corrector_iterations < 1:
            raise OptionsError(f"corrector_iterations must be >= 1; got {self.corrector_iterations}")


@dataclass(frozen=True)
class PathOutcome:
    """Where :func:`follow_path` ended.

    ``success``: the path reached ``l = 1`` at ``x``. Otherwise ``x`` and ``lam`` are the last accepted point
    and ``failed`` the corrector's attempt of the smallest substep. ``iterations`` and ``substeps`` count the
    loop's own correctors and accepted substeps (not what the hooks did).
    """

    success: bool
    x: np.ndarray
    lam: float
    h: float
    iterations: int
    substeps: int
    failed: EquilibriumSolution | None = None


Predict = Callable[[np.ndarray, float, float], np.ndarray]  # (x, l, h) -> x_pred
Correct = Callable[[np.ndarray, float, float], EquilibriumSolution]  # (x_pred, l, h) -> solution at l + h
Lenient = Callable[[EquilibriumSolution, float, float, float, float], bool]  # (solution, move, predicted, l, h)
Accepted = Callable[[np.ndarray, float, EquilibriumSolution], None]  # (x before, l before, solution)
Stalled = Callable[[np.ndarray, float, float, EquilibriumSolution], "tuple[np.ndarray, float, float] | None"]


def follow_path(
    x0: np.ndarray,
    *,
    predict: Predict,
    correct: Correct,
    scaled_norm: Callable[[np.ndarray], float],
    options: ContinuationOptions,
    lenient: Lenient | None = None,
    accepted: Accepted | None = None,
    stalled: Stalled | None = None,
) -> PathOutcome:
    """Follow the path from ``x0`` at ``l = 0`` to ``l = 1`` (see the module docstring).

    Hooks: ``lenient`` may accept a converged corrector the ratio rule rejects; ``accepted`` is told of each
    accepted substep before ``x`` moves on; ``stalled`` is asked, where the substep cannot be halved any more,
    for a point ``(x, l, h)`` to go on from (None: the path fails there).
    """
    x = np.asarray(x0, dtype=float)
    lam, h = 0.0, options.first_substep
    iterations, substeps = 0, 0
    while lam < 1.0:
        h = min(h, 1.0 - lam)
        x_pred = predict(x, lam, h)
        sol = correct(x_pred, lam, h)
        iterations += sol.iterations
        move = scaled_norm(sol.x - x_pred)
        predicted = scaled_norm(x_pred - x)
        on_branch = move <= options.corrector_ratio * predicted + options.absolute_move
        if sol.success and not on_branch and lenient is not None:
            on_branch = lenient(sol, move, predicted, lam, h)
        if sol.success and on_branch:
            if accepted is not None:
                accepted(x, lam, sol)
            x, lam = sol.x, lam + h
            substeps += 1
            h = min(2.0 * h, 1.0)
            continue
        if h > options.min_substep:
            h *= 0.5
            continue
        resumed = stalled(x, lam, h, sol) if stalled is not None else None
        if resumed is None:
            return PathOutcome(False, x, lam, h, iterations, substeps, sol)
        x, lam, h = resumed
    return PathOutcome(True, x, lam, h, iterations, substeps)
