"""The interface the solver layer needs of an equilibrium problem (layer 3).

Both models satisfy it structurally: :class:`tdcr_nlp.model.problem.StaticsProblem` (the PCC model) and
:class:`tdcr_nlp.model.cosserat.CosseratProblem` (the Cosserat reference). The back-ends of
:mod:`tdcr_nlp.solve.backends` use only these members, so a problem is never probed for what it offers.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np


@runtime_checkable
class Problem(Protocol):
    """An equilibrium ``r(x, p) = 0`` with named CasADi Functions.

    Attributes
    ----------
    core : object
        The symbolic core the problem is a parameter view of. Problems of one core (lock layouts of the same
        portion count) share it; solver objects are built once per core and kept while it lives (a weak key).
    n_x : int
        Number of unknowns.
    residual : casadi.Function
        ``(x, p) -> r`` (n_x,), dimensionless.
    residual_jacobian : casadi.Function
        ``(x, p) -> (dr/dx, r)``.
    x_scale : ndarray, shape (n_x,)
        Scale of each unknown: ``x / x_scale`` is dimensionless (ones where it already is).
    """

    @property
    def core(self) -> Any: ...

    @property
    def n_x(self) -> int: ...

    @property
    def x_scale(self) -> np.ndarray: ...

    residual: ca.Function
    residual_jacobian: ca.Function

    def scaled_norm(self, dx: np.ndarray) -> float:
        """Max-norm of ``dx`` in the unknowns' scales."""
        ...

    def pseudo_time_matrix(self) -> np.ndarray:
        """``V`` (n_x, n_x) of the overdamped motion ``V dx/dt = -r(x, p)`` (zero rows and columns: algebraic)."""
        ...

    def stiffness(self, x: np.ndarray, p: np.ndarray, jacobian: np.ndarray | None = None) -> np.ndarray | None:
        """The stiffness whose eigenvalues decide stability at ``(x, p)``, or None when the model has none."""
        ...
