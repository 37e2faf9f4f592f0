"""The symbolic construction of the Cosserat-rod reference model (multiple shooting or collocation in CasADi);
the problem view, options and lock layouts are :mod:`tdcr_nlp.model.cosserat`.

Source: Rucker & Webster, "Statics and dynamics of continuum robots with general tendon routing and
external loading", IEEE T-RO 27(6), 2011, section II (the Cosserat rod) with the tendons treated as POINT
loads at the disks, i.e. the discrete-disk routing of docs/model.md section 3 (Rao et al., Front. Robot. AI
7:223, 2021), not R&W's continuous routing. The locked rods use docs/model.md section 6's ``rod_axial`` idea.
This is the high-fidelity reference the PCC model (:mod:`tdcr_nlp.model.problem`) is compared with.

Backbone (inextensible, unshearable, straight at rest, arc length ``s`` in [0, L]), between disks:

    p' = R e3,   R' = R [u]x,   n' = 0,   m' = -p' x n,          (R&W eqs. 1-4, no distributed load)

``p`` [m], ``R`` (material frame, ``R(0) = I``, third column the tangent), the internal force ``n`` [N] and
moment ``m`` [N m] that the material beyond ``s`` exerts on the material before it, **both in the base
frame** (R&W's convention). The curvature ``u`` [1/m] is in the **local** frame:

    m_loc = R^T m,   u_z = m_loc,z / (G J_tot),
    (u_x, u_y) = (m_loc,x, m_loc,y) / (E I(u)),
    I(u) = I_c + sum_k I_b / (1 - r_b (u_y cos psi_b,k - u_x sin psi_b,k))   (rod_curvature_factor=True)
    I(u) = I_tot = I_c + n_b I_b                                             (rod_curvature_factor=False)

``J_tot = J_c + n_b J_b``. With ``u = (-ky, kx, eps)`` the factor is docs/model.md section 4's
``1 / (1 - r_b (kx cos psi + ky sin psi))``: a rod at radius ``r_b`` follows a parallel curve whose curvature
(per its own arc length) is the backbone's divided by that factor's denominator, so it bends more on the
inside of the bend. It is included by default so that the Cosserat-vs-PCC comparison compares two
discretisations of one elastic law (``rod_curvature_factor=False`` gives ``K = diag(E I_tot, E I_tot, G J_tot)``).
For three rods at 120 degrees the first-order terms cancel and the bending stiffness changes by
``(r_b kappa)^2 / 2`` of the rods' share only: on the seed robot the tip moves 0.03 mm (90 degree bend) to
0.14 mm (150 degrees) when the factor is left out; for a single rod the change is first order (2.9 mm at
80 degrees). Because the factor is a scalar, ``u_b`` is parallel to ``m_b``: ``u_b = s m_b`` with
``E s I(s m_b) = 1``, solved by ``constitutive_newton_steps`` (default 3) symbolic Newton steps from
``s = 1 / (E I_tot)``; measured: two steps already agree with six to 1e-15 m at the tip, for the seed robot
at 137 degrees and for a one-rod robot.

Point loads at disk ``j`` (``s_j = j L / n``), all in the base frame (docs/model.md section 3):

* tendon ``k`` (frictionless only), holes ``h_j = p(s_j) + R(s_j) b_k``, ``a(x) = x / |x|``, tension ``tau``:
  ``f = tau a(h_{j-1} - h_j) + [j < e_k] tau a(h_{j+1} - h_j)``; pass-through ``F = f - (z_j . f) z_j``,
  terminating ``F = f``, ``z_j = R(s_j) e3``, applied at ``h_j``;
* disk weight ``m_j g`` and point wrenches at the disk centre ``p(s_j)``;
* ``rod_axial`` (docs/model.md section 6): locked rod ``k`` of portion ``(first, last)`` carries
  ``f = E A_b (ell - ell*) / ell*`` and acts on disks ``first..last`` like a frictionless tendon anchored at both
  ends (full force on engaged-lock disks, in-plane part on the others). The rod length
  ``ell = int |P'(s)| ds``, ``P(s) = p(s) + R(s) b_k``, ``|P'| = |e3 + u x b_k|``, is integrated by the same
  scheme as the rod (RK4 stages or the collocation quadrature), so it has the scheme's order.

With ``F_j``, ``M_j = sum_P (x_P - p(s_j)) x F_P + sum M_P`` the resultant on disk ``j`` about its centre:

    n(s_j+) = n(s_j-) - F_j,   m(s_j+) = m(s_j-) - M_j,     free tip: n(L+) = 0, m(L+) = 0.

Base: ``p(0) = 0``, ``R(0) = I``; ``n(0+)``, ``m(0+)`` (the base reaction) are unknowns.

Discretisation: ``N`` = ``intervals_per_subsegment`` equal intervals between disks (``M = n N`` in all,
``h = L / M``), node states ``y_k = (p, vec R (column major), n, m)`` (18) after the jump at disk nodes.

* ``rk4``: multiple shooting, one classical RK4 step per interval, ``y_k = J_k(RK4(y_{k-1}))`` (order 4).
* ``collocation``: Gauss-Legendre collocation of degree ``d`` (stage states are unknowns too; order ``2 d`` at
  the nodes, so at the disks).

``R`` is integrated as nine numbers; its loss of orthogonality is of the scheme's order, like every other
error. Unknowns are scaled (``x = y / y_scale``: positions by ``L``, forces by ``F_s = E I_tot / (L r_t)``,
``r_t`` the largest tendon radius, moments by ``M_s = E I_tot / L``) and every residual row by the same
scale, so the residual is dimensionless. With locked portions the rod lengths per subsegment and the rod
forces are lifted as extra unknowns (otherwise every disk load depends on every state of its portion and
the sparse QR fills in: 100 ms against 3 ms per factorisation at n = 16, N = 4). The system is square
(``6 + 18 M (1 + d)`` plus ``n n_b + d_p n_b`` with ``d_p`` locked portions) and solved by CasADi's ``newton``
rootfinder (full steps) with the exact sparse SX Jacobian through the package's
:class:`~tdcr_nlp.solve.backends.SolverChain` (residual re-evaluated at the returned point, success only if
finite and below tolerance). When the direct solve fails, the loads are ramped from a known equilibrium
(the straight rod, or the previous step) with a tangent predictor (``-J^-1 dr/dp``) and a Newton corrector
(full steps, then CasADi's line search).

Against the PCC model (moment balance about the proximal disk with a constant curvature per subsegment)
the Cosserat tip differs by 5.2 mm (2.2 % of L) on the seed robot's 90 degree one-tendon bend; the Cosserat
rod bends more (92.6 against 89.9 degrees) because between two holes the straight tendon's moment arm
grows by about ``kappa l^2 / 8`` while the backbone bulges away from it. The gap is second order in the disk
spacing (measured 22.9 / 5.2 / 1.3 mm for n = 8 / 16 / 32 disks at the same L): both models describe the
same discrete-disk robot and agree in the limit.

Output disk frames ``T_base_disk`` (n+1, 4, 4), base first, in the PCC model's convention: ``R(s_j)`` and
``p(s_j)``, the material frame whose x axis points at holes of angle 0.

Only the model package creates CasADi symbols.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any
from functools import lru_cache

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.kinematics import skew, unit
from tdcr_nlp.model.parameters import VectorBlocks, model_parameters, parameter_blocks
from tdcr_nlp.model.loads import in_plane
from tdcr_nlp.robot import Robot

STATE_SIZE = 18  # p (3), vec R (9), n (3), m (3)

FUNCTION_NAMES = (
    "residual",
    "residual_jacobian",
    "residual_parameter_direction",
    "tangent",
    "disk_frames",
    "states",
    "rod_lengths",
    "rod_forces",
    "disk_loads",
    "rhs",
)


# ------------------------------------------------------------------------------------ collocation
def gauss_legendre_collocation(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre collocation on [0, 1].

    Returns
    -------
    tau : (d,) collocation points in (0, 1)
    c : (d+1, d) ``c[j, r] = l_j'(tau_r)``, ``l_j`` the Lagrange basis on ``(0, tau_1..tau_d)``
    b : (d,) quadrature weights (sum 1)
    """
    nodes, weights = np.polynomial.legendre.leggauss(degree)
    tau = 0.5 * (nodes + 1.0)
    b = 0.5 * weights
    points = np.concatenate([[0.0], tau])
    c = np.zeros((degree + 1, degree))
    for j in range(degree + 1):
        basis = np.polynomial.Polynomial([1.0])
        for i in range(degree + 1):
            if i != j:
                basis = basis * np.polynomial.Polynomial([-points[i], 1.0]) / (points[j] - points[i])
        derivative = basis.deriv()
        c[j] = derivative(tau)
    return tau, c, b


# ------------------------------------------------------------------------------------ the problem
@dataclass(frozen=True, eq=False)
class CosseratCore:
    """The symbolic Cosserat equilibrium of one robot geometry, model setting and portion count."""

    n_x: int
    n_states: int
    force_scale: float
    n_portions: int
    parameter_blocks: VectorBlocks
    y_scale: np.ndarray
    node_s: np.ndarray
    node_offsets: np.ndarray
    stage_offsets: np.ndarray
    stage_tau: np.ndarray
    functions: dict
    build_time_s: float


def cosserat_parameter_blocks(robot: Robot, n_portions: int) -> VectorBlocks:
    n = robot.n_disks
    return parameter_blocks([
        ("tensions", len(robot.tendons)), ("gravity", 3), ("disk_masses", n), ("wrenches", 6 * n),
        ("locked_lengths", n_portions * robot.n_rods), ("portion_masks", n_portions * n), ("clamped", n + 1),
    ])


def stiffness_scales(robot: Robot) -> tuple[float, float]:
    moment_scale = robot.bending_stiffness_total / robot.length
    force_scale = moment_scale / max(t.radius for t in robot.tendons)
    return moment_scale, force_scale


@lru_cache(maxsize=32)
def build_cosserat_core(robot: Robot, model_key: tuple, n_portions: int) -> CosseratCore:
    """Build the symbolic Cosserat equilibrium (see the module docstring).

    ``robot`` should be a :func:`~tdcr_nlp.model.problem.geometry_key`; ``model_key`` is
    :attr:`CosseratOptions.model_key`.
    """
    start = time.perf_counter()
    n_sub, scheme, degree, use_factor, newton_steps = model_key
    n = robot.n_disks
    n_rods = robot.n_rods
    m_total = n * n_sub
    h = robot.length / m_total
    blocks = cosserat_parameter_blocks(robot, n_portions)
    moment_scale, force_scale = stiffness_scales(robot)
    y_scale = np.concatenate([np.full(3, robot.length), np.ones(9), np.full(3, force_scale), np.full(3, moment_scale)])
    y_scale_dm = ca.DM(y_scale)

    youngs = robot.youngs_modulus
    shear = robot.shear_modulus
    i_c = robot.backbone_second_moment
    rods = robot.rods if n_rods else None
    i_b = rods.second_moment if rods is not None else 0.0
    i_total = i_c + n_rods * i_b
    j_total = 2.0 * i_total
    rod_holes = []
    if rods is not None:
        rod_holes = [(rods.radius * math.cos(a), rods.radius * math.sin(a)) for a in rods.angles]

    # ---- right-hand side y' = f(y) and the rod-length rates, as a named Function
    y = ca.SX.sym("y", STATE_SIZE)
    rot = ca.reshape(y[3:12], 3, 3)
    force, moment = y[12:15], y[15:18]
    m_loc = ca.mtimes(rot.T, moment)
    if use_factor and n_rods:
        # u_b = s m_b with g(s) = E s (I_c + sum_k I_b / (1 - s c_k)) - 1 = 0, c_k = m_y b_x - m_x b_y
        # (1 - s c_k = 1 - r_b (u_y cos psi_k - u_x sin psi_k)); Newton from s = 1 / (E I_tot)
        s_b = 1.0 / (youngs * i_total)
        for _ in range(newton_steps):
            value: Any = youngs * s_b * i_c  # SX once the rods' terms are added
            slope: Any = youngs * i_c
            for bx, by in rod_holes:
                c = m_loc[1] * bx - m_loc[0] * by
                denominator = 1.0 - s_b * c
                value = value + youngs * s_b * i_b / denominator
                slope = slope + youngs * i_b / denominator + youngs * s_b * i_b * c / denominator**2
            s_b = s_b - (value - 1.0) / slope
        bend_compliance = s_b
    else:
        bend_compliance = 1.0 / (youngs * i_total)
    u = ca.vertcat(bend_compliance * m_loc[0], bend_compliance * m_loc[1], m_loc[2] / (shear * j_total))
    tangent = rot[:, 2]
    dy = ca.vertcat(tangent, ca.vec(ca.mtimes(rot, skew(u))), ca.SX.zeros(3), -ca.cross(tangent, force))
    rate_list = []
    for bx, by in rod_holes:
        stretch = 1.0 + u[0] * by - u[1] * bx  # (e3 + u x b)_z
        rate_list.append(ca.sqrt(stretch**2 + (u[2] * bx) ** 2 + (u[2] * by) ** 2))
    rates = ca.vertcat(*rate_list) if rate_list else ca.SX.zeros(0)
    rhs = ca.Function("cosserat_rhs", [y], [dy, rates, u], ["y"], ["dy", "rod_rates", "u"])

    # ---- unknowns
    x_parts, node_offsets, stage_offsets = [], np.zeros(m_total + 1, dtype=int), np.zeros((m_total, degree), dtype=int)
    base_reaction = ca.SX.sym("base_reaction", 6)
    x_parts.append(base_reaction)
    offset = 6
    stages_sym: list[list] = []
    nodes_sym: list[Any] = [None]  # [k] for nodes k = 1..m_total
    for k in range(1, m_total + 1):
        stage_list = []
        for r in range(degree):
            stage = ca.SX.sym(f"z_{k}_{r}", STATE_SIZE)
            stage_offsets[k - 1, r] = offset
            offset += STATE_SIZE
            x_parts.append(stage)
            stage_list.append(stage)
        stages_sym.append(stage_list)
        node = ca.SX.sym(f"y_{k}", STATE_SIZE)
        node_offsets[k] = offset
        offset += STATE_SIZE
        x_parts.append(node)
        nodes_sym.append(node)
    n_states = offset
    # lifted rod lengths per subsegment (scaled by L) and axial forces of the locked rods (scaled by F_s),
    # only with locked portions: they keep the Jacobian sparse (a portion's length depends on every state of
    # the portion; without lifting, the disk loads would give dense rows and the sparse QR dense fill-in)
    n_lengths = n_rods * n if n_portions else 0
    n_forces = n_rods * n_portions
    rod_length_sym = ca.SX.sym("rod_length", n_lengths)  # subsegment-major: (j - 1) n_b + k
    rod_force_sym = ca.SX.sym("rod_force", n_forces)  # portion-major: i n_b + k
    x = ca.vertcat(*x_parts, rod_length_sym, rod_force_sym)
    n_x = n_states + n_lengths + n_forces
    p = ca.SX.sym("p", blocks.size)

    params = model_parameters(p, blocks, robot, n_portions)
    tensions, gravity, disk_masses, wrenches = params.tensions, params.gravity, params.disk_masses, params.wrenches
    locked_lengths, masks, clamped = params.locked_lengths, params.masks, params.clamped  # masks[j-1, i]

    # SI node states (after the jump); the base is fixed
    base_state = ca.vertcat(ca.DM.zeros(3), ca.vec(ca.DM.eye(3)), base_reaction * y_scale_dm[12:])
    states = [base_state] + [nodes_sym[k] * y_scale_dm for k in range(1, m_total + 1)]
    stage_states = [[z * y_scale_dm for z in stages_sym[k - 1]] for k in range(1, m_total + 1)]

    # ---- integration over each interval: prediction of the next node (before a jump), defect rows
    defects: list[list] = []  # collocation rows per interval (scaled)
    predicted: list[Any] = [None]
    length_increments = []  # (n_b,) per interval
    if scheme == "rk4":
        for k in range(1, m_total + 1):
            y0 = states[k - 1]
            k1, g1, _ = rhs(y0)
            k2, g2, _ = rhs(y0 + 0.5 * h * k1)
            k3, g3, _ = rhs(y0 + 0.5 * h * k2)
            k4, g4, _ = rhs(y0 + h * k3)
            predicted.append(y0 + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))
            length_increments.append(h / 6.0 * (g1 + 2 * g2 + 2 * g3 + g4))
            defects.append([])
    else:
        _, c_matrix, b_weights = gauss_legendre_collocation(degree)
        for k in range(1, m_total + 1):
            points = [states[k - 1]] + stage_states[k - 1]
            derivatives, rod_rates = [], []
            for r in range(degree):
                f_r, g_r, _ = rhs(points[r + 1])
                derivatives.append(f_r)
                rod_rates.append(g_r)
            rows = []
            for r in range(degree):
                slope = sum(c_matrix[j, r] * points[j] for j in range(degree + 1))
                rows.append((slope - h * derivatives[r]) / y_scale_dm)  # scaled like the continuity rows
            defects.append(rows)
            predicted.append(states[k - 1] + h * sum(b_weights[r] * derivatives[r] for r in range(degree)))
            length_increments.append(h * sum(b_weights[r] * rod_rates[r] for r in range(degree)))

    # ---- disk frames (disk j is node j N)
    disk_pos = [states[j * n_sub][0:3] for j in range(n + 1)]
    disk_rot = [ca.reshape(states[j * n_sub][3:12], 3, 3) for j in range(n + 1)]
    disk_axis = [disk_rot[j][:, 2] for j in range(n + 1)]

    def hole(j: int, angle: float, radius: float) -> ca.SX:
        return disk_pos[j] + ca.mtimes(disk_rot[j], ca.DM([radius * math.cos(angle), radius * math.sin(angle), 0.0]))

    disk_force = [ca.SX.zeros(3) for _ in range(n + 1)]
    disk_moment = [ca.SX.zeros(3) for _ in range(n + 1)]  # about the disk centre

    def apply(j: int, f: ca.SX, point: ca.SX) -> None:
        disk_force[j] += f
        disk_moment[j] += ca.cross(point - disk_pos[j], f)

    # tendons: straight pieces between holes, frictionless
    for k, tendon in enumerate(robot.tendons):
        end = tendon.end_disk
        holes = [hole(j, tendon.angle, tendon.radius) for j in range(end + 1)]
        for j in range(1, end + 1):
            f = tensions[k] * unit(holes[j - 1] - holes[j])
            if j < end:
                f = in_plane(f + tensions[k] * unit(holes[j + 1] - holes[j]), disk_axis[j])
            apply(j, f, holes[j])
    # gravity and point wrenches at the disk centres
    for j in range(1, n + 1):
        disk_force[j] += disk_masses[j - 1] * gravity + wrenches[0:3, j - 1]
        disk_moment[j] += wrenches[3:6, j - 1]

    # rod lengths per subsegment
    if n_rods:
        rod_length = ca.horzcat(
            *[sum(length_increments[(j - 1) * n_sub + i] for i in range(n_sub)) for j in range(1, n + 1)]
        )
    else:
        rod_length = ca.SX.zeros(1, n)
    rod_force_out = ca.SX.zeros(max(n_rods, 1), max(n_portions, 1))  # f = E A (ell - ell*) / ell*
    force_rows, length_rows = [], []
    if n_portions and n_rods:
        lifted_length = ca.reshape(rod_length_sym, n_rods, n) * robot.length
        length_rows = [ca.vec(lifted_length - rod_length) / robot.length]
        rods = robot.rods
        assert rods is not None and masks is not None and locked_lengths is not None  # locked portions, rods
        area = rods.area
        for k, angle in enumerate(rods.angles):
            g = [hole(j, angle, rods.radius) for j in range(n + 1)]
            piece: list[Any] = [0] * (n + 2)
            for i in range(n_portions):
                portion_length = ca.mtimes(lifted_length[k, :], masks[:, i])
                rest = locked_lengths[k, i]
                rod_force_out[k, i] = youngs * area * (portion_length - rest) / rest
                f_rod = rod_force_sym[i * n_rods + k] * force_scale
                force_rows.append((f_rod - rod_force_out[k, i]) / force_scale)
                for j in range(1, n + 1):
                    piece[j] = piece[j] + masks[j - 1, i] * f_rod
            for j in range(1, n + 1):
                f = piece[j] * unit(g[j - 1] - g[j])
                if j < n:
                    f = f + piece[j + 1] * unit(g[j + 1] - g[j])
                f = clamped[j] * f + (1 - clamped[j]) * in_plane(f, disk_axis[j])
                apply(j, f, g[j])

    # ---- residual: defects, continuity with jumps, free tip
    rows = []
    pre_states = [states[0]]
    for k in range(1, m_total + 1):
        rows.extend(defects[k - 1])
        target = predicted[k]
        pre_states.append(target)
        if k % n_sub == 0:
            j = k // n_sub
            target = target - ca.vertcat(ca.SX.zeros(12), disk_force[j], disk_moment[j])
        rows.append((states[k] - target) / y_scale_dm)
    rows.append(states[m_total][12:18] / y_scale_dm[12:18])
    rows.extend(length_rows)
    rows.extend(force_rows)
    r = ca.vertcat(*rows)
    if r.shape[0] != n_x:
        raise ModelError(f"internal: {r.shape[0]} residual rows for {n_x} unknowns")

    functions = {}
    functions["residual"] = ca.Function("cosserat_residual", [x, p], [r], ["x", "p"], ["r"])
    jac = ca.jacobian(r, x)
    functions["residual_jacobian"] = ca.Function(
        "cosserat_residual_jacobian", [x, p], [jac, r], ["x", "p"], ["J", "r"]
    )
    dp = ca.SX.sym("dp", blocks.size)
    dr = ca.jtimes(r, p, dp)
    functions["residual_parameter_direction"] = ca.Function(
        "cosserat_residual_parameter_direction", [x, p, dp], [dr], ["x", "p", "dp"], ["dr"]
    )
    # continuation tangent dx/dl = -J^-1 dr/dp dp (sparse QR), an MX Function over the SX ones
    x_mx, p_mx, dp_mx = ca.MX.sym("x", n_x), ca.MX.sym("p", blocks.size), ca.MX.sym("dp", blocks.size)
    jac_mx = functions["residual_jacobian"](x_mx, p_mx)[0]
    dr_mx = functions["residual_parameter_direction"](x_mx, p_mx, dp_mx)
    functions["tangent"] = ca.Function(
        "cosserat_tangent", [x_mx, p_mx, dp_mx], [-ca.solve(jac_mx, dr_mx, "qr")], ["x", "p", "dp"], ["dx"]
    )
    frames = ca.horzcat(
        *[ca.vertcat(ca.horzcat(disk_rot[j], disk_pos[j]), ca.DM([[0, 0, 0, 1]])) for j in range(n + 1)]
    )
    functions["disk_frames"] = ca.Function("cosserat_disk_frames", [x], [frames], ["x"], ["T_base_disk"])
    functions["states"] = ca.Function(
        "cosserat_states", [x, p], [ca.horzcat(*states), ca.horzcat(*pre_states)], ["x", "p"], ["post", "pre"]
    )
    functions["rod_lengths"] = ca.Function("cosserat_rod_lengths", [x], [rod_length], ["x"], ["ell"])
    functions["rod_forces"] = ca.Function("cosserat_rod_forces", [x, p], [rod_force_out], ["x", "p"], ["f"])
    functions["disk_loads"] = ca.Function(
        "cosserat_disk_loads",
        [x, p],
        [ca.horzcat(*disk_force[1:]), ca.horzcat(*disk_moment[1:])],
        ["x", "p"],
        ["F", "M"],
    )
    functions["rhs"] = rhs
    stage_tau = gauss_legendre_collocation(degree)[0] if scheme == "collocation" else np.zeros(0)
    return CosseratCore(
        n_x=n_x,
        n_states=n_states,
        force_scale=force_scale,
        n_portions=n_portions,
        parameter_blocks=blocks,
        y_scale=y_scale,
        node_s=np.arange(m_total + 1) * h,
        node_offsets=node_offsets,
        stage_offsets=stage_offsets,
        stage_tau=stage_tau,
        functions=functions,
        build_time_s=time.perf_counter() - start,
    )
