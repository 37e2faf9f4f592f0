"""The translational tip compliance of a symbolic core and the exact gradient of its log CMI (model layer), for
the inverse problems' CMI objective (:mod:`tdcr_nlp.model.inverse_nlp`).

``C_t = -J_tip J^{-1} J_f`` [m/N] with ``J = dr/dx``, ``J_f = dr/df_tip`` and ``J_tip = dO_n/dx`` (the
implicit-function theorem; docs/model.md section 11), ``CMI = |det C_t|``. The gradient of ``log CMI`` comes from
the adjoint of ``C_t`` (docs/model.md section 11, "The CMI's gradient"), not from differentiating the linear solve.

Two forms: :func:`tip_compliance_function` holds the linear solve symbolically (an SX graph CasADi can expand and
differentiate again), while :func:`log_cmi_function` and :func:`tip_compliance_gradient_function` solve with
LAPACK's LU at evaluation time (MX, not expanded; the same values to rounding, and nothing to build but the
core's stored Functions).
"""

from __future__ import annotations

import weakref

import casadi as ca

from tdcr_nlp.model.problem import StaticsCore


def det3(m) -> ca.MX:
    """The determinant of a 3x3 ``m`` (symbolic)."""
    return (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


def log_cmi(det):
    """``phi = 0.5 log(det^2 + 1e-300)`` of ``det = det C_t``: the log CMI as the inverse NLPs' objective has it
    (finite where ``C_t`` is singular), in every form of it (symbolic)."""
    return 0.5 * ca.log(det * det + 1e-300)


def cofactors3(m):
    """The cofactor matrix of a 3x3 ``m``: ``d det(m) / d m_ij``."""
    rows = []
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        rows.append(ca.horzcat(*[m[i1, (j + 1) % 3] * m[i2, (j + 2) % 3] - m[i1, (j + 2) % 3] * m[i2, (j + 1) % 3]
                                 for j in range(3)]))
    return ca.vertcat(*rows)


_TIP_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per core while it lives (not by id())


def _tip_force_start(core: StaticsCore, n_disks: int) -> int:
    """Index in ``p`` of the tip force (the first three entries of disk ``n``'s block of ``wrenches``)."""
    return core.parameter_blocks.slices["wrenches"].start + 6 * (n_disks - 1)


def tip_compliance_function(core: StaticsCore, n_disks: int) -> ca.Function:
    """SX Function ``(x, p) -> (C_t, J, J_f, J_tip)`` of a core (cached per core).

    ``J = dr/dx``, ``J_f = dr/df_tip`` (the tip-force entries of the ``wrenches`` block), ``J_tip = dO_n/dx`` and
    the translational tip compliance ``C_t = -J_tip J^{-1} J_f`` [m/N] (a symbolic linear solve).
    """
    if core not in _TIP_CACHE:
        x = ca.SX.sym("x", core.n_x)
        p = ca.SX.sym("p", core.parameter_blocks.size)
        r = core.functions["residual"](x, p)
        start = _tip_force_start(core, n_disks)
        force = p[start : start + 3]
        pose = core.functions["tip_pose_jacobian"](x)[0]
        j_x, j_f, j_tip = ca.jacobian(r, x), ca.jacobian(r, force), ca.jacobian(pose[0:3], x)
        c_t = -ca.mtimes(j_tip, ca.solve(j_x, j_f))
        function = ca.Function("tip_compliance", [x, p], [c_t, j_x, j_f, j_tip], ["x", "p"],
                               ["C_t", "J", "J_f", "J_tip"])
        _TIP_CACHE[core] = function
    return _TIP_CACHE[core]


_TIP_GRADIENT_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per core: adjoint -> Function
_TIP_ADJOINT_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per core, like _TIP_CACHE
_LOG_CMI_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # per core, like _TIP_CACHE


def _solved_tip_compliance(core: StaticsCore, x: ca.MX, p: ca.MX) -> tuple:
    """``(J, J_tip, Y, C_t, det C_t)`` at the MX symbols ``x``, ``p`` of a core: ``J`` from the core's structured
    ``residual_jacobian``, ``Y = J^{-1} J_f`` (n_x, 3) by a LAPACK LU solve at evaluation time, ``C_t = -J_tip Y``."""
    j_x = core.functions["residual_jacobian"](x, p)[0]
    j_f = core.functions["residual_tip_wrench_jacobian"](x, p)[:, 0:3]
    j_tip = core.functions["tip_pose_jacobian"](x)[1][0:3, :]
    y_bar = ca.solve(j_x, j_f, "lapacklu")
    c_t = -ca.mtimes(j_tip, y_bar)
    return j_x, j_tip, y_bar, c_t, det3(c_t)


def log_cmi_function(core: StaticsCore) -> ca.Function:
    """MX Function ``(x, p) -> (phi, cmi)`` of a core (cached per core): ``phi = 0.5 log(det(C_t)^2 + 1e-300)``, the
    log CMI as the inverse NLPs' objective has it, and ``CMI = |det C_t|`` [m^3/N^3], with ``C_t`` from an LU
    solve at evaluation time. ``phi`` is :func:`tip_compliance_gradient_function`'s, bit for bit (the same
    operations), and :func:`tip_compliance_function`'s to rounding."""
    if core not in _LOG_CMI_CACHE:
        x, p = ca.MX.sym("x", core.n_x), ca.MX.sym("p", core.parameter_blocks.size)
        det = _solved_tip_compliance(core, x, p)[4]
        _LOG_CMI_CACHE[core] = ca.Function("log_cmi", [x, p], [log_cmi(det), ca.sqrt(det * det)], ["x", "p"],
                                           ["phi", "cmi"])
    return _LOG_CMI_CACHE[core]


def tip_compliance_adjoint_function(core: StaticsCore, n_disks: int) -> ca.Function:
    """SX Function ``tip_compliance_adjoint(x, p, Y, V, K) -> psi_xp`` (n_x + n_p,) of a core (cached per core): the
    gradient in ``(x, p)`` of ``psi = -<J_tip, K Y^T> + sum_k v_k^T J y_k - <J_f, V>`` with ``Y``, ``V`` (n_x, 3)
    and ``K`` (3, 3) held fixed (:func:`tip_compliance_gradient_function`): three forward directions of the
    residual and the tip position, then one reverse sweep; about 0.37M instructions at 16 disks, 0.6 s to build."""
    if core not in _TIP_ADJOINT_CACHE:
        n_x, n_p = core.n_x, core.parameter_blocks.size
        xs, ps = ca.SX.sym("x", n_x), ca.SX.sym("p", n_p)
        y_sym, v_sym, k_sym = ca.SX.sym("Y", n_x, 3), ca.SX.sym("V", n_x, 3), ca.SX.sym("K", 3, 3)
        r = core.functions["residual"](xs, ps)
        start = _tip_force_start(core, n_disks)
        direction = ca.SX.zeros(n_p, 3)
        for k in range(3):
            direction[start + k, k] = 1
        position = core.functions["tip_pose_jacobian"](xs)[0][0:3]
        psi = (-ca.dot(ca.jtimes(position, xs, y_sym), k_sym) + ca.dot(ca.jtimes(r, xs, y_sym), v_sym)
               - ca.dot(ca.jtimes(r, ps, direction), v_sym))
        _TIP_ADJOINT_CACHE[core] = ca.Function("tip_compliance_adjoint", [xs, ps, y_sym, v_sym, k_sym],
                                               [ca.gradient(psi, ca.vertcat(xs, ps))], ["x", "p", "Y", "V", "K"],
                                               ["psi_xp"])
    return _TIP_ADJOINT_CACHE[core]


def tip_compliance_gradient_function(core: StaticsCore, n_disks: int,
                                     adjoint: ca.Function | None = None) -> ca.Function:
    """Function ``(x, p) -> (phi, dphi/dx, dphi/dp)`` of a core: ``phi = log CMI`` as the NLP's objective term has
    it, ``0.5 log(det(C_t)^2 + 1e-300)``, and its exact gradient by the adjoint of the tip compliance
    (docs/model.md section 11).

    With ``C_t = -J_tip Y``, ``Y = J^{-1} J_f`` (as :func:`tip_compliance_function`), ``K = dphi/dC_t =
    det/(det^2 + 1e-300) cof(C_t)`` and the adjoint ``V = J^{-T} J_tip^T K`` (n_x, 3)::

        dphi = -<dJ_tip, K Y^T> + <dJ, V Y^T> - <dJ_f, V>

    so the gradient is that of ``psi`` with ``Y, V, K`` held fixed (:func:`tip_compliance_adjoint_function`, or
    ``adjoint``: a Function with its signature and values, such as the stored one's compiled twin). ``J`` comes
    from the core's structured ``residual_jacobian``, and ``Y`` and ``V`` from two LAPACK LU solves at evaluation
    time (MX, so this Function is not expanded). Differentiating :func:`tip_compliance_function`'s symbolic solve
    instead builds a gradient of about 2M instructions (docs/benchmarks.md, "The CMI's gradient by its adjoint").
    Cached per core and ``adjoint``.
    """
    per_core = _TIP_GRADIENT_CACHE.setdefault(core, {})
    slot = None if adjoint is None else hash(adjoint)
    if slot not in per_core:
        adjoint = tip_compliance_adjoint_function(core, n_disks) if adjoint is None else adjoint
        n_x, n_p = core.n_x, core.parameter_blocks.size
        x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", n_p)
        j_x, j_tip, y_bar, c_t, det = _solved_tip_compliance(core, x, p)
        phi = log_cmi(det)
        k_bar = det / (det * det + 1e-300) * cofactors3(c_t)
        v_bar = ca.solve(j_x.T, ca.mtimes(j_tip.T, k_bar), "lapacklu")
        gradient = adjoint(x, p, y_bar, v_bar, k_bar)
        per_core[slot] = ca.Function("tip_compliance_gradient", [x, p], [phi, gradient[:n_x], gradient[n_x:]],
                                     ["x", "p"], ["phi", "phi_x", "phi_p"])
    return per_core[slot]
