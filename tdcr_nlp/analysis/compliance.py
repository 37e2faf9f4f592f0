"""Tip compliance by the implicit-function theorem, and the compliance manipulability index (docs/model.md section 11).

At a solved step ``r(x, p) = 0`` with tensions, friction directions and locked lengths held, a tip wrench
``w = (f, l)`` (base frame, at the centre of disk n; it is the disk-n entry of the ``wrenches`` parameter)
moves the equilibrium by

    dx/dw = -(dr/dx)^{-1} dr/dw

and the tip by ``dp = (dO_n/dx) dx`` and ``[dtheta]x = dQ_n Q_n^T`` (rotation vector, base frame). The 6x6
compliance ``C = d(dp, dtheta)/dw`` has rows ``(dp [m], dtheta [rad])`` and columns ``(force [N],
moment [N m])``. ``CMI = prod(singular values of C[0:3, 0:3])`` [m/N] (Khadem et al., IROS 2018, as used by
Rao et al. 2023 section VI). Derivatives are exact (CasADi), not finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from tdcr_nlp.analysis.sequence import StepResult, step_parameters, step_problem
from tdcr_nlp.model.problem import StaticsProblem, build_statics_problem
from tdcr_nlp.solve.engine import evaluator

NEAR_SINGULAR_CONDITION = 1e12


@dataclass(frozen=True)
class ComplianceResult:
    """Tip compliance of one equilibrium.

    Attributes
    ----------
    matrix : ndarray, shape (6, 6)
        Rows (dp [m], dtheta [rad]), columns (force [N], moment [N m]), base frame.
    singular_values : ndarray, shape (3,)
        Of the translational block ``matrix[:3, :3]`` [m/N].
    cmi : float
        Product of ``singular_values`` (the ellipsoid volume measure; m/N as in docs/model.md section 11).
    jacobian_condition : float
        2-norm condition number of the equilibrium Jacobian ``dr/dx`` in scaled unknowns
        (curvatures times L, internal moments over E I_total / L); computed when first asked for.
    near_singular : bool
        ``jacobian_condition > 1e12``: the matrix then means little.
    scaled_jacobian : ndarray, shape (n_x, n_x)
        ``dr/dx`` times the unknowns' scales (what the condition number is of).
    """

    matrix: np.ndarray
    singular_values: np.ndarray
    cmi: float
    scaled_jacobian: np.ndarray = field(repr=False)

    @cached_property
    def jacobian_condition(self) -> float:
        """2-norm condition number of ``scaled_jacobian`` (inf when not finite)."""
        if not np.all(np.isfinite(self.scaled_jacobian)):
            return float("inf")
        return float(np.linalg.cond(self.scaled_jacobian))

    @property
    def near_singular(self) -> bool:
        """``jacobian_condition > 1e12`` (or not finite)."""
        condition = self.jacobian_condition
        return bool(not np.isfinite(condition) or condition > NEAR_SINGULAR_CONDITION)

    @property
    def translational(self) -> np.ndarray:
        """``C[0:3, 0:3]`` [m/N]."""
        return self.matrix[:3, :3]

    @property
    def rotational(self) -> np.ndarray:
        """``C[3:6, 3:6]`` [rad/(N m)]."""
        return self.matrix[3:, 3:]

    @property
    def coupling(self) -> np.ndarray:
        """``C[0:3, 3:6]`` [m/(N m)] (translation per moment)."""
        return self.matrix[:3, 3:]


def _vee(skew_matrix: np.ndarray) -> np.ndarray:
    return np.array([skew_matrix[2, 1] - skew_matrix[1, 2], skew_matrix[0, 2] - skew_matrix[2, 0],
                     skew_matrix[1, 0] - skew_matrix[0, 1]]) / 2.0


def _full_model_state(step: StepResult) -> tuple[StaticsProblem, np.ndarray, np.ndarray, bool]:
    """``(problem, x, p, reduced)`` of the full 3D model at ``step``; ``reduced`` when the step was solved with
    a reduced one (planar, constant curvature, no wrench terms).

    A planar solution has ``ky = eps = 0`` and ``M_int = (0, my)``; the full model's residual vanishes there
    too (symmetry), and its compliance includes the out-of-plane directions the reduction leaves out.
    """
    options = step.model
    if not options.planar and options.wrench_terms and not options.constant_curvature:
        problem = step_problem(step)
        return problem, step.x, step_parameters(problem, step), False
    reduced = step_problem(step)
    full = build_statics_problem(step.robot,
                                 replace(options, planar=False, wrench_terms=True, constant_curvature=False),
                                 step.locked)
    q, moments = reduced.split_x(step.x)
    if full.n_moment_components == 2 and options.planar:
        moments = np.column_stack([np.zeros(len(moments)), moments[:, 0]]) if len(moments) else moments
    x = np.concatenate([q.ravel(), np.asarray(moments).ravel()])
    return full, x, step_parameters(full, step), True


def compliance(step: StepResult, compiled: bool | str = False) -> ComplianceResult:
    """The exact 6x6 tip compliance of a solved step (see the module docstring).

    Steps solved with a reduced model (planar, or without wrench terms) are differentiated with the full
    model at the same state. The step's own Jacobian (its ``linearization``, the one the stability test used)
    is reused where it is the full model's, so the compliance costs one more buffered evaluation. ``compiled``:
    ``solver.compiled`` of :func:`tdcr_nlp.solve.engine.evaluator` (the same values either way; pass the runner's
    to evaluate as it did, without loading the other evaluation's Functions).
    """
    problem, x, p, reduced = _full_model_state(step)
    linearization = step.linearization
    evaluator_ = evaluator(problem, compiled)
    if reduced or linearization is None or not linearization.at(x, p):
        linearization = evaluator_.linearize(x, p)
    terms = evaluator_.compliance_terms(x, p)
    if linearization.inverse is not None:
        dx_dw = -linearization.inverse @ terms["Jw"]
    else:  # singular: what a dense solve makes of it (NaN or a LinAlgError-free least effort)
        dx_dw = np.full((problem.n_x, 6), np.nan)
    pose = terms["pose"].ravel()
    dpose_dw = terms["J_pose"] @ dx_dw
    rotation = pose[3:].reshape(3, 3, order="F")
    matrix = np.zeros((6, 6))
    matrix[:3] = dpose_dw[:3]
    for column in range(6):
        d_rotation = dpose_dw[3:, column].reshape(3, 3, order="F")
        matrix[3:, column] = _vee(d_rotation @ rotation.T)
    singular = np.linalg.svd(matrix[:3, :3], compute_uv=False) if np.all(np.isfinite(matrix)) else np.full(3, np.nan)
    return ComplianceResult(
        matrix=matrix,
        singular_values=singular,
        cmi=float(np.prod(singular)),
        scaled_jacobian=linearization.jacobian * problem.x_scale[None, :],
    )
