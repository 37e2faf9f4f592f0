"""Named Functions composed from a core's own Functions, so that a solved step needs one call, not four.

* ``step_outputs(x, p) -> (T_base_disk, ell, t, f)``: the disk frames (4, 4 (n+1)) [m], the rod lengths per
  rod and subsegment (n_b, n) [m], the tendon piece tensions (n_tendons, n) [N] and the rod-axial forces
  (n_b, d) [N] of :class:`tdcr_nlp.model.problem.StaticsProblem`;
* ``compliance_terms(x, p) -> (Jw, pose, J_pose)``: ``dr/dw`` of the tip wrench (n_x, 6), the tip pose
  ``[O_n; vec(Q_n)]`` (12,) and its x-Jacobian (12, n_x), for the implicit-function theorem.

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
