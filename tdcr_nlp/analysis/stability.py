"""Stability of an equilibrium (docs/model.md section 10): the stiffness ``K = dr/du`` at fixed loads, ``u =
(-ky, kx, eps)`` the rotation conjugate to each subsegment's moment balance; for ``internal_moment`` projected onto
the null space of the locked-length constraints, ``Z^T K Z``. Unstable when an eigenvalue has a real part below
``-1e-9`` times the largest magnitude, decided by the cheapest exact sufficient condition that holds
(:class:`Stability`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from tdcr_nlp.model.problem import StaticsProblem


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
    def of(cls, stiffness: np.ndarray, lyapunov: np.ndarray | None = None) -> Stability:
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


def stability(
    problem: StaticsProblem, x: np.ndarray, p: np.ndarray, jacobian: np.ndarray | None = None,
    lyapunov: np.ndarray | None = None,
) -> Stability:
    """Stability of the equilibrium ``x`` at parameters ``p`` (see :class:`Stability`); ``jacobian``: the residual
    Jacobian at ``(x, p)`` when the caller has it; ``lyapunov``: an earlier state's Lyapunov matrix."""
    return Stability.of(problem.stiffness(x, p, jacobian), lyapunov)
