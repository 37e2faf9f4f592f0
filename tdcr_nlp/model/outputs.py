"""One named Function for everything a solved step reports, composed from the core's own Functions.

``step_outputs(x, p) -> (T_base_disk, ell, t, f)``: the disk frames (4, 4 (n+1)) [m], the rod lengths per rod
and subsegment (n_b, n) [m], the tendon piece tensions (n_tendons, n) [N] and the rod-axial forces (n_b, d) [N]
of :class:`tdcr_nlp.model.problem.StaticsProblem`, in one call instead of four (the maths stays where it is
written; this only composes it). Built once per symbolic core and kept as long as the core lives.
"""

from __future__ import annotations

import weakref

import casadi as ca

_STEP_OUTPUTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()

STEP_OUTPUT_NAMES = ("T_base_disk", "ell", "t", "f")


def step_outputs_function(core) -> ca.Function:
    """``step_outputs(x, p) -> (T_base_disk, ell, t, f)`` of a :class:`~tdcr_nlp.model.problem.StaticsCore`
    (expanded to SX: one flat graph, cheap to evaluate and to compile)."""
    function = _STEP_OUTPUTS.get(core)
    if function is None:
        functions = core.functions
        x = ca.MX.sym("x", core.n_x)
        p = ca.MX.sym("p", core.layout.size)
        n_q = core.n_x - core.n_moment_components * core.n_portions
        outputs = [
            functions["disk_frames"](x),
            functions["rod_lengths"](x[:n_q]),
            functions["tendon_piece_tensions"](x, p),
            functions["rod_forces"](x, p),
        ]
        function = ca.Function("step_outputs", [x, p], outputs, ["x", "p"], list(STEP_OUTPUT_NAMES)).expand()
        _STEP_OUTPUTS[core] = function
    return function
