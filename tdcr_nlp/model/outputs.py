"""Named Functions composed from a core's own Functions, so that a solved step needs one call, not four.

* ``step_outputs(x, p) -> (T_base_disk, ell, t, f)``: the disk frames (4, 4 (n+1)) [m], the rod lengths per
  rod and subsegment (n_b, n) [m], the tendon piece tensions (n_tendons, n) [N] and the rod-axial forces
  (n_b, d) [N] of :class:`tdcr_nlp.model.problem.StaticsProblem`;
* ``compliance_terms(x, p) -> (Jw, pose, J_pose)``: ``dr/dw`` of the tip wrench (n_x, 6), the tip pose
  ``[O_n; vec(Q_n)]`` (12,) and its x-Jacobian (12, n_x), for the implicit-function theorem;
* ``root_hessian(x, p, lam_f, lam_g) -> triu_hess_gamma_x_x``: the Lagrangian's Hessian of the square NLP
  ``min 0 s.t. r(x, p) = 0`` that the IPOPT back-end solves, as zeros with the exact Hessian's sparsity
  (:func:`root_hessian_function` says why that is exact where it matters; built by the back-end once per core);
* ``root_constraint_jacobian(x, p) -> (g, jac_g_x)``: that NLP's constraints and their Jacobian from the core's
  structured ``residual_jacobian`` (compiled or not), in the form IPOPT's ``jac_g`` takes.

The maths stays where it is written; these only compose it. Built once per symbolic core and kept as long as
the core lives.
"""

from __future__ import annotations

import weakref

import casadi as ca

_COMPOSED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

STEP_OUTPUT_NAMES = ("T_base_disk", "ell", "t", "f")
COMPLIANCE_TERM_NAMES = ("Jw", "pose", "J_pose")


def _composed(core, name: str, build) -> ca.Function:
    per_core = _COMPOSED.setdefault(core, {})
    if name not in per_core:
        x = ca.MX.sym("x", core.n_x)
        p = ca.MX.sym("p", core.parameter_blocks.size)
        outputs, names = build(core.functions, x, p)
        per_core[name] = ca.Function(name, [x, p], outputs, ["x", "p"], list(names)).expand()
    return per_core[name]


def step_outputs_function(core) -> ca.Function:
    """``step_outputs(x, p) -> (T_base_disk, ell, t, f)`` of a :class:`~tdcr_nlp.model.problem.StaticsCore`
    (expanded to SX: one flat graph, cheap to evaluate and to compile)."""

    def build(functions, x, p):
        n_q = core.n_x - core.n_moment_components * core.n_portions - core.n_holes
        outputs = [functions["disk_frames"](x), functions["rod_lengths"](x[:n_q]),
                   functions["tendon_piece_tensions"](x, p), functions["rod_forces"](x, p)]
        return outputs, STEP_OUTPUT_NAMES

    return _composed(core, "step_outputs", build)


def compliance_terms_function(core) -> ca.Function:
    """``compliance_terms(x, p) -> (Jw, pose, J_pose)`` of a :class:`~tdcr_nlp.model.problem.StaticsCore`."""

    def build(functions, x, p):
        pose, pose_jacobian = functions["tip_pose_jacobian"](x)
        return [functions["residual_tip_wrench_jacobian"](x, p), pose, pose_jacobian], COMPLIANCE_TERM_NAMES

    return _composed(core, "compliance_terms", build)


def root_hessian_function(residual: ca.Function) -> ca.Function:
    """``root_hessian(x, p, lam_f, lam_g) -> triu_hess_gamma_x_x`` for a residual ``r(x, p)`` (an SX Function,
    n_x rows): the upper triangle of the Hessian of the Lagrangian ``lam_f 0 + lam_g' r(x, p)`` of the square
    NLP ``min 0 s.t. r(x, p) = 0``, given as zeros in the sparsity of the exact ``d2(lam_g' r)/dx2`` (found by
    sparsity propagation through the residual's gradient, without building the Hessian).

    Why zeros: with ``f = 0`` and no bounds, IPOPT's least-squares estimate of the constraint multipliers is
    ``lam_g = 0``. While the KKT matrix needs no regularisation (a nonsingular square ``dr/dx`` gives it the
    right inertia whatever the Hessian), the Newton step for ``lam_g`` is then zero too, so the exact Hessian
    ``sum_i lam_i d2 r_i/dx2`` is zero at every iterate. Zeros in the same sparsity give the same KKT matrices,
    so the same iterates bit for bit, without the Hessian's SX graph (about 700k instructions for a locked
    seed core, 0.9 s to build and most of an iteration's cost). Where IPOPT regularises the KKT matrix (a
    nearly singular ``dr/dx``) or enters its restoration phase, the multipliers are no longer zero and this is
    IPOPT with a zero Hessian in place of the exact one (docs/benchmarks.md, "IPOPT's rootfinder without the
    Hessian").
    """
    n_x, n_p = residual.size1_in(0), residual.size1_in(1)
    x, p, lam_g = ca.SX.sym("x", n_x), ca.SX.sym("p", n_p), ca.SX.sym("lam_g", n_x)
    gradient = ca.gradient(ca.dot(lam_g, residual(x, p)), x)
    pattern = ca.triu(ca.jacobian_sparsity(gradient, x))
    ins = [ca.MX.sym("x", n_x), ca.MX.sym("p", n_p), ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_x)]
    return ca.Function("root_hessian", ins, [ca.MX(ca.DM(pattern, 0.0))], ["x", "p", "lam_f", "lam_g"],
                       ["triu_hess_gamma_x_x"])


def root_constraint_jacobian_function(residual_jacobian: ca.Function) -> ca.Function:
    """``root_constraint_jacobian(x, p) -> (g, jac_g_x)``: ``r`` and ``dr/dx`` of ``residual_jacobian(x, p) ->
    (J, r)`` (the core's structured Jacobian, or its compiled twin) as ``nlpsol``'s ``jac_g`` Function, so that
    IPOPT on ``r(x, p) = 0`` needs no Jacobian graph of its own (docs/benchmarks.md, "IPOPT's rootfinder on the
    structured Jacobian")."""
    x = ca.MX.sym("x", residual_jacobian.size1_in(0))
    p = ca.MX.sym("p", residual_jacobian.size1_in(1))
    jacobian, residual = residual_jacobian(x, p)
    return ca.Function("root_constraint_jacobian", [x, p], [residual, jacobian], ["x", "p"], ["g", "jac_g_x"])
