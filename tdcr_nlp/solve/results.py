"""Frozen result records of the solver layer (layer 3)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from tdcr_nlp.errors import ConvergenceError


class SolveStatus(str, Enum):
    """Machine-readable outcome of a solve."""

    CONVERGED = "converged"
    MAX_ITER = "max_iterations"
    NUMERICAL_ERROR = "numerical_error"
    NOT_CONVERGED = "not_converged"


@dataclass(frozen=True)
class Attempt:
    """One back-end call: which method, from where, and what it reached."""

    method: str
    success: bool
    iterations: int
    residual_norm: float
    solve_time_s: float
    message: str


@dataclass(frozen=True)
class EquilibriumSolution:
    """An equilibrium solve.

    Attributes
    ----------
    success : bool
        Every value finite and ``residual_norm <= tolerance``, re-evaluated at ``x``.
    status : SolveStatus
    message : str
        Human-readable reason, including the back-end's own return text.
    x : ndarray, shape (n_x,)
        Unknowns (curvatures [1/m], internal moments [N m]).
    residual_norm : float
        Max-norm of the dimensionless residual re-evaluated at ``x``.
    iterations : int
        Iterations summed over all attempts.
    solve_time_s : float
        Wall time of all attempts [s].
    method : str
        The back-end that produced ``x``.
    attempts : tuple of Attempt
    """

    success: bool
    status: SolveStatus
    message: str
    x: np.ndarray = field(repr=False)
    residual_norm: float
    iterations: int
    solve_time_s: float
    method: str
    attempts: tuple[Attempt, ...] = ()

    def raise_for_status(self) -> EquilibriumSolution:
        """Raise ``ConvergenceError`` unless ``success``; return self otherwise."""
        if not self.success:
            raise ConvergenceError(self.message)
        return self


class DiskFramesView:
    """Positions read off a result's ``disk_frames`` (n+1, 4, 4) ``T_base_disk`` [m], base first: the one place
    that says the tip is disk n's centre (every equilibrium result, PCC or Cosserat, has these properties)."""

    disk_frames: np.ndarray

    @property
    def tip_position(self) -> np.ndarray:
        """Tip (disk n centre) position [m], base frame, shape (3,)."""
        return self.disk_frames[-1, :3, 3]

    @property
    def disk_positions(self) -> np.ndarray:
        """Disk centres [m], shape (n+1, 3), base first."""
        return self.disk_frames[:, :3, 3]
