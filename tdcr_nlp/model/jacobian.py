"""The exact residual Jacobian of the PCC model in structured (semiseparable) form: linear symbolic size.

The dense ``ca.jacobian(r, x)`` of the PCC residual grows as ``n^2`` (every moment row depends on every
curvature). Its structure, for column ``b`` (arc ``b``, subsegment ``s(b)``) and moment row ``a`` (arc ``a``,
first disk beyond it ``d(a)``):

* perturbing ``q_b`` moves every frame beyond arc ``b`` by one rigid motion, the base-frame twist ``xi_b``
  (6 x 3); with friction it also scales the tensions of every piece beyond subsegment ``s(b)`` by one factor
  per tendon, ``lambda_b = d(log t)/dq_b`` (from the two capstan angles next to the subsegment);
* the loads on disk ``j`` depend only on the frames of disks ``j-1, j, j+1`` and its piece tensions
  (:mod:`tdcr_nlp.model.loads`): tendon and rod loads are body-attached (a rigid motion acts on their sum by
  the coadjoint map) and each tendon's load is homogeneous in its tensions (scaling them scales the load);
  gravity and point loads keep their base-frame directions;
* so ``J[a, b] = U_a V_b`` when ``s(b) < d(a)`` (rank ``6 + n_tendons``), ``J[a, b] = RW_a Z_b`` when
  ``s(b) > d(a)`` (rank 6: only the wrench beyond the arc changes), and a dense ``k x k``-arc block when
  ``s(b) = d(a)``.

Every factor is built from small local pieces differentiated by CasADi (one disk window, one arc balance,
one arc twist) plus suffix sums, so the SX Function ``residual_jacobian_factors`` has ``O(n)`` instructions.
Each local piece's outputs pass through ``ca.cse`` (the repeated subexpressions of its derivatives evaluated
once). That costs milliseconds per piece and changes no value, bit for bit. The same pass over the whole factor
Function would cost about 0.8 s per build and changes values by rounding (docs/benchmarks.md, "Common
subexpressions of the Jacobian's local pieces"). Each piece also stays one call node of the factor Function
(CasADi's ``never_inline``): it is stored and deserialised once, not once per disk or arc, and gives the same
values bit for bit (docs/benchmarks.md, "The Jacobian's local pieces as call nodes").
``residual_jacobian`` is an MX Function that calls it and forms ``J = D + M_l * (U V) + M_u * (RW Z)``
(``M_l``, ``M_u`` block-triangular 0/1 masks), plus, for ``rod_axial``, the rank-``n_b d`` term of the rod
forces, ``(dr/df) (df/dq)``; internal-moment columns and locked-length rows come from direct SX AD (they
are few). The ``n^2`` work is in the dense products of thin matrices, each formed only in the blocks its mask
keeps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca

from tdcr_nlp.model.kinematics import arc_transform, skew
from tdcr_nlp.model.loads import (ArcBalance, Geometry, LoadSpec, base_tensions, disk_loads, node_frames,
                                  subsegment_rod_lengths)
from tdcr_nlp.model.virtual_work import length_multiplier, virtual_work_row
from tdcr_nlp.robot import Robot

if TYPE_CHECKING:
    from tdcr_nlp.model.problem import ModelOptions


def local_piece_function(name: str, inputs: list, outputs: list) -> ca.Function:
    """One local piece of the structured Jacobian, its outputs' common subexpressions eliminated (``ca.cse``: the
    same values bit for bit; see the module docstring).

    The piece stays one call node in the SX graphs that call it (CasADi's ``never_inline``), so the factor
    Function and the tip pose's Jacobian store each distinct piece once instead of once per disk or arc: the same
    values bit for bit, 3.5x fewer instructions to store and deserialise (docs/benchmarks.md, "The Jacobian's
    local pieces as call nodes"). No expression that the inverse NLPs expand and differentiate again calls a
    piece: they use the residual and the tip pose, not their Jacobians."""
    return ca.Function(name, inputs, ca.cse(outputs), {"never_inline": True})


@dataclass
class JacobianSetup:
    """What the PCC builder hands over: its symbols, the actual SX of frames, tensions and loads."""

    robot: Robot
    options: ModelOptions
    arc_length: float
    q: ca.SX  # (3, n_arcs) curvatures (planar: ky = eps = 0)
    x: ca.SX
    p: ca.SX
    q_unknown: ca.SX
    m_int: ca.SX
    node_rot: list
    node_pos: list
    base_spec: LoadSpec
    disk_specs: list  # [j] for j = 1..n
    disk_tensions: list  # [j] piece-j tensions per tendon
    all_loads: list  # [j] DiskLoads
    moment_terms: list  # per arc: (mask, M_int) pairs
    youngs: ca.SX
    moment_scale: float
    suffix: list  # [m] (6,) wrench of every load on disks >= m (the residual's suffix sums)
    r: ca.SX
    n_moment_rows: int
    rod_force: ca.SX | None  # (n_b, d) for rod_axial with portions
    masks: ca.SX | None  # (n, d)
    rod_chords: int | None  # chords per arc of the rod lengths (None: the exact length)
    portion_lengths: list  # [i] (n_b,) rod lengths of portion i
    length_rows: Callable[[list], list]  # lengths -> the locked-length rows (list of SX)
    rod_forces_of: Callable[[list], ca.SX] | None  # lengths -> rod forces (n_b, d), rod_axial only
    twists: list  # [b - 1] (6, 3) base-frame twist of arc b (arc_twists), shared with the tip pose's Jacobian


def _vee_columns(d_rotation: ca.SX, rotation: ca.SX) -> ca.SX:
    """Columns ``vee(dR_i R^T)`` of a rotation's derivative (9 x m, column-major vec) -> (3, m)."""
    cols = []
    for i in range(d_rotation.shape[1]):
        s = ca.mtimes(ca.reshape(d_rotation[:, i], 3, 3), rotation.T)
        cols.append(ca.vertcat(s[2, 1], s[0, 2], s[1, 0]))
    return ca.horzcat(*cols)


class _LocalPieces:
    """Small SX Functions differentiated once per structure and called per disk / arc."""

    def __init__(self, setup: JacobianSetup):
        self.setup = setup
        self.robot = setup.robot
        self.k = setup.options.arcs_per_subsegment
        self.n_t = len(self.robot.tendons)
        self.friction = setup.base_spec.friction is not None
        self.rod_axial = setup.rod_force is not None
        self._windows: dict = {}
        self._balance: dict = {}

    def window(self, j: int) -> ca.Function:
        """Disk ``j``'s body-attached loads (tendons, rod-axial members) differentiated by its local arcs
        (subsegments ``j`` and ``j+1``), in the frame of disk ``j-1`` (wrench about ``O_{j-1}``):
        ``(q_loc, t_j, [s mu], [pf_j, pf_{j+1}, clamped]) -> (dw/dq_loc (6, 3m), [dlog/dq_loc (n_t, 3m)],
        [dw/dpf (6, 2 n_b)])``; ``log = -s mu beta_j`` the capstan factor at hole ``j`` (frame invariant)."""
        robot, setup, k = self.robot, self.setup, self.k
        tip = j == robot.n_disks
        signature = (tip, tuple((j <= t.end_disk, j < t.end_disk) for t in robot.tendons))
        if signature in self._windows:
            return self._windows[signature]
        m = k if tip else 2 * k
        q_loc = ca.SX.sym("q_loc", 3, m)
        t_in = ca.SX.sym("t", self.n_t)
        inputs = [q_loc, t_in]
        spec = LoadSpec(robot, smoothing=setup.base_spec.smoothing)
        if self.friction:
            spec.friction = ca.SX.sym("s_mu", self.n_t)
            inputs.append(spec.friction)
        pieces = None
        if self.rod_axial:
            n_b = robot.n_rods
            pieces = ca.SX.sym("pf", n_b), ca.SX.sym("pf_next", n_b)
            spec.rod_pieces = (pieces[0], None if tip else pieces[1])
            spec.clamped = ca.SX.sym("clamped")
            inputs += [pieces[0], pieces[1], spec.clamped]
        frames, _ = node_frames(ca.SX.eye(3), ca.SX(3, 1), [q_loc[:, i] for i in range(m)], setup.arc_length)
        geometry = Geometry({j - 1: frames[0], j: frames[k]} | ({} if tip else {j + 1: frames[2 * k]}))
        loads = disk_loads(spec, geometry, j, [t_in[i] for i in range(self.n_t)])
        assert loads.total is not None  # disk_loads sums every load
        q_vec = ca.vec(q_loc)
        outputs = [ca.jacobian(loads.total, q_vec)]
        if self.friction:
            logs = ca.vertcat(*[loads.log_factors.get(i, ca.SX(0)) for i in range(self.n_t)])
            outputs.append(ca.jacobian(logs, q_vec))
        if pieces is not None:
            outputs.append(ca.jacobian(loads.total, ca.vertcat(*pieces)))
        function = local_piece_function(f"disk_window_{len(self._windows)}", inputs, outputs)
        self._windows[signature] = function
        return function

    def base_window(self) -> ca.Function:
        """``(q of subsegment 1 (3, k), s mu) -> d(-s mu beta_0)/dq (n_t, 3k)``: the base hole's capstan angle."""
        robot, k = self.robot, self.k
        q_loc = ca.SX.sym("q_loc", 3, k)
        friction = ca.SX.sym("s_mu", self.n_t)
        frames, _ = node_frames(ca.SX.eye(3), ca.SX.zeros(3), [q_loc[:, i] for i in range(k)], self.setup.arc_length)
        geometry = Geometry({0: frames[0], 1: frames[k]})
        spec = LoadSpec(robot, friction=friction, smoothing=self.setup.base_spec.smoothing)
        _, logs = base_tensions(spec, geometry, [ca.SX(1.0)] * self.n_t)
        return local_piece_function("base_window", [q_loc, friction], [ca.jacobian(ca.vertcat(*logs), ca.vec(q_loc))])

    def rod_lengths(self) -> ca.Function:
        """``q of one subsegment (3, k) -> d(rod lengths)/dq (n_b, 3k)``."""
        q_loc = ca.SX.sym("q_loc", 3, self.k)
        lengths = subsegment_rod_lengths(self.robot, [q_loc[:, i] for i in range(self.k)], self.setup.arc_length,
                                         self.setup.rod_chords)
        return local_piece_function("rod_length_jacobian", [q_loc], [ca.jacobian(lengths, ca.vec(q_loc))])

    def balance(self, n_terms: int, m_size: int) -> ca.Function:
        """``(R_prev, O_prev, q_a, F, M, youngs, masks, M_int) -> (d/d rigid motion, d/d(F, M), d/dq_a)`` of the
        arc balance (3 x 6, 3 x 6, 3 x 3, unscaled)."""
        key = (n_terms, m_size)
        if key in self._balance:
            return self._balance[key]
        robot = self.robot
        r_prev, o_prev = ca.SX.sym("R_prev", 3, 3), ca.SX.sym("O_prev", 3)
        q_a, force, moment = ca.SX.sym("q", 3), ca.SX.sym("F", 3), ca.SX.sym("M", 3)
        youngs = ca.SX.sym("E")
        masks, m_vecs = ca.SX.sym("mask", n_terms), ca.SX.sym("M_int", 3, n_terms)
        motion = ca.SX.sym("xi", 6)
        rotated = r_prev + ca.mtimes(skew(motion[:3]), r_prev)
        moved = o_prev + ca.cross(motion[:3], o_prev) + motion[3:]
        rel_rotation, _ = arc_transform(q_a, self.setup.arc_length)
        balance = ArcBalance.of(robot, youngs, youngs / (2.0 * (1.0 + robot.poisson_ratio)))
        terms = [(masks[i], m_vecs[:, i]) for i in range(n_terms)]
        if self.setup.options.balance == "virtual_work":
            row = virtual_work_row(robot, self.setup.arc_length, rotated, moved, q_arc=q_a, rel_rotation=rel_rotation,
                                   force=force, moment=moment,
                                   youngs=youngs, shear=youngs / (2.0 * (1.0 + robot.poisson_ratio)),
                                   moment_terms=terms,
                                   multiplier=length_multiplier(robot, self.setup.options, self.setup.arc_length,
                                                                self.setup.rod_chords))
        else:
            row = balance.row(rotated, moved, q_a, rel_rotation, force=force, moment=moment, moment_terms=terms)
        derivative = ca.Function("d", [r_prev, o_prev, q_a, force, moment, youngs, masks, m_vecs, motion],
                                 [ca.jacobian(row, motion), ca.jacobian(row, ca.vertcat(force, moment)),
                                  ca.jacobian(row, q_a)])
        ins = [r_prev, o_prev, q_a, force, moment, youngs, masks, m_vecs]
        out = derivative(*ins, ca.DM.zeros(6))
        function = local_piece_function(f"arc_balance_derivative_{len(self._balance)}", ins, list(out))
        self._balance[key] = function
        return function


def _portion_length_jacobian(setup: JacobianSetup, pieces: _LocalPieces, cols: list) -> ca.SX:
    """d(portion rod lengths)/dq (n_b d, n_q): ``mask_{s,i} d ell_s / dq_b`` for arc ``b`` in subsegment ``s``."""
    robot, k = setup.robot, setup.options.arcs_per_subsegment
    d = len(setup.portion_lengths)
    local = pieces.rod_lengths()
    masks = setup.masks
    assert masks is not None  # rod lengths are rows only with locked portions
    columns = []
    for s in range(1, robot.n_disks + 1):
        derivative = local(setup.q[:, list(range((s - 1) * k, s * k))])  # (n_b, 3k)
        for i in range(k):
            block = derivative[:, 3 * i: 3 * i + 3][:, cols]
            columns.append(ca.vertcat(*[block * masks[s - 1, p] for p in range(d)]))
    return ca.horzcat(*columns)


def _to_base(frame: tuple, local: ca.SX) -> ca.SX:
    """Wrench columns ``(f, m about O)`` in the frame ``(R, O)`` -> base frame about the base origin."""
    rotation, origin = frame
    force = ca.mtimes(rotation, local[:3, :])
    moment = (ca.mtimes(rotation, local[3:, :])
              + ca.horzcat(*[ca.cross(origin, force[:, c]) for c in range(force.shape[1])]))
    return ca.vertcat(force, moment)


def arc_twist_function(arc_length: float) -> ca.Function:
    """``q -> (omega, dp)``: an arc's ``vee(dR R^T)`` and ``dp`` per curvature component (3 x 3 each)."""
    q = ca.SX.sym("q", 3)
    r_a, p_a = arc_transform(q, arc_length)
    omega = _vee_columns(ca.jacobian(ca.vec(r_a), q), r_a)
    return local_piece_function("arc_twist", [q], [omega, ca.jacobian(p_a, q)])


def arc_twists(q: ca.SX, node_rot: list, node_pos: list, arc_length: float) -> list:
    """Per arc ``b = 1..n_arcs`` (``q`` (3, n_arcs), arcs of ``arc_length`` [m]): the base-frame twist
    ``xi_b = (phi; u)`` (6 x 3) that a change of ``q_b`` gives everything beyond the arc: a point ``P`` there moves
    by ``phi dq x P + u dq`` and a frame turns by ``phi dq`` (``phi = R_{b-1} omega_b``,
    ``u = R_{b-1} dp_b - phi x O_b``, ``omega_b`` and ``dp_b`` from :func:`arc_twist_function`)."""
    twist = arc_twist_function(arc_length)
    twists = []
    for b in range(1, q.shape[1] + 1):
        omega, dp = twist(q[:, b - 1])
        rot_prev = node_rot[b - 1]
        phi = ca.mtimes(rot_prev, omega)
        origin = node_pos[b]
        translation = ca.mtimes(rot_prev, dp) - ca.horzcat(*[ca.cross(phi[:, c], origin) for c in range(3)])
        twists.append(ca.vertcat(phi, translation))
    return twists


def tip_pose_jacobian(twists: list, rot_tip: ca.SX, pos_tip: ca.SX, *, planar: bool) -> ca.SX:
    """``d[O_n; vec(R_n)]/dq`` (12, n_q) of the last frame ``(rot_tip, pos_tip)`` from the arc twists
    (:func:`arc_twists`): column ``(b, c)`` is ``(phi x O_n + u; vec(skew(phi) R_n))`` of twist column ``c``
    (``kx`` only when ``planar``), in the order of ``vec(q_unknown)``. About 40 instructions per column, against a
    reverse sweep through every frame per output for ``ca.jacobian``."""
    columns = []
    for xi in twists:
        for c in [0] if planar else [0, 1, 2]:
            phi = xi[:3, c]
            columns.append(ca.vertcat(ca.cross(phi, pos_tip) + xi[3:, c], ca.vec(ca.mtimes(skew(phi), rot_tip))))
    return ca.horzcat(*columns)


def _coadjoint(wrench: ca.SX) -> ca.SX:
    """d(wrench)/d(rigid motion (dphi, du)) of a body-attached wrench ``(F, M about the base origin)``: 6 x 6."""
    f, m = skew(wrench[:3]), skew(wrench[3:])
    return ca.vertcat(ca.horzcat(-f, ca.SX.zeros(3, 3)), ca.horzcat(-m, -f))


def jacobian_functions(setup: JacobianSetup) -> tuple[ca.Function, ca.Function]:
    """``(residual_jacobian_factors, residual_jacobian)`` (see the module docstring)."""
    robot, options = setup.robot, setup.options
    n, k = robot.n_disks, options.arcs_per_subsegment
    n_arcs = n * k
    n_t = len(robot.tendons)
    planar = options.planar
    rows = [1] if planar else [0, 1, 2]
    cols = [0] if planar else [0, 1, 2]
    pieces = _LocalPieces(setup)
    friction, rod_axial = pieces.friction, pieces.rod_axial
    r_dim = 6 + (n_t if friction else 0)
    n_b = robot.n_rods
    rod_force, masks = setup.rod_force, setup.masks
    n_f = n_b * rod_force.shape[1] if rod_force is not None else 0

    # ---- per arc b: the base-frame twist xi_b (6 x 3) of everything beyond the arc
    twists = setup.twists

    # ---- disk windows: local derivatives of each disk's loads, mapped to the base frame
    dw_own: list[Any] = [None] * (n + 1)  # [j] (filled for j = 1..n)
    dw_next: list[Any] = [None] * (n + 1)
    dw_dpf: list[Any] = [None] * (n + 1)
    dlog_own: dict[int, Any] = {}
    dlog_next: dict[int, Any] = {}
    for j in range(1, n + 1):
        spec = setup.disk_specs[j]
        arcs = list(range((j - 1) * k, min(j + 1, n) * k))
        args = [setup.q[:, arcs], ca.vertcat(*setup.disk_tensions[j])]
        if friction:
            args.append(spec.friction)
        if rod_axial:
            args += [spec.rod_pieces[0], spec.rod_pieces[1] if j < n else ca.SX.zeros(n_b), spec.clamped]
        out = pieces.window(j).call(args)
        frame = (setup.node_rot[(j - 1) * k], setup.node_pos[(j - 1) * k])
        local = _to_base(frame, out[0])
        own = local[:, : 3 * k]
        loads = setup.all_loads[j]
        if loads.base_force is not None:  # gravity and point forces at O_j: only the own arcs move O_j
            origin = setup.node_pos[j * k]
            moved = []
            for c in range(k):
                xi = twists[(j - 1) * k + c]
                d_origin = ca.horzcat(*[ca.cross(xi[:3, i], origin) for i in range(3)]) + xi[3:, :]
                moved.append(ca.vertcat(ca.SX.zeros(3, 3), -ca.mtimes(skew(loads.base_force), d_origin)))
            own = own + ca.horzcat(*moved)
        dw_own[j], dw_next[j] = own, local[:, 3 * k :]
        if friction:
            dlog_own[j], dlog_next[j] = out[1][:, : 3 * k], out[1][:, 3 * k :]
        if rod_axial:
            dw_dpf[j] = _to_base(frame, out[-1])
    if setup.base_spec.friction is not None:
        dlog_next[0] = pieces.base_window()(setup.q[:, list(range(k))], setup.base_spec.friction)

    # ---- suffix sums of the rigid-motion / tension-scaling / rod-force derivatives of the loads
    zero6 = ca.SX.zeros(6)
    body_suffix, tendon_suffix = [zero6] * (n + 2), [[zero6] * n_t for _ in range(n + 2)]
    fixed_force, fixed_moment = [ca.SX.zeros(3)] * (n + 2), [ca.SX.zeros(3, 3)] * (n + 2)
    rod_suffix = [ca.SX.zeros(6, n_f)] * (n + 2)
    tendon_wrench: list[Any] = [None] * (n + 1)
    for j in range(n, 0, -1):
        loads = setup.all_loads[j]
        body = zero6
        tendon_wrench[j] = [loads.tendon.get(i, zero6) for i in range(n_t)]
        for wrench in tendon_wrench[j]:
            body = body + wrench
        if loads.rods is not None:
            body = body + loads.rods
        body_suffix[j] = body_suffix[j + 1] + body
        tendon_suffix[j] = [tendon_suffix[j + 1][i] + tendon_wrench[j][i] for i in range(n_t)]
        if loads.base_force is not None:
            fixed_force[j] = fixed_force[j + 1] + loads.base_force
            fixed_moment[j] = fixed_moment[j + 1] + ca.mtimes(skew(loads.base_force), skew(setup.node_pos[j * k]))
        else:
            fixed_force[j], fixed_moment[j] = fixed_force[j + 1], fixed_moment[j + 1]
        if rod_axial:
            assert rod_force is not None and masks is not None  # rod_axial with locked portions
            blocks = []
            for i in range(rod_force.shape[1]):
                block = dw_dpf[j][:, :n_b] * masks[j - 1, i]
                if j < n:
                    block = block + dw_dpf[j][:, n_b:] * masks[j, i]
                blocks.append(block)
            rod_suffix[j] = rod_suffix[j + 1] + ca.horzcat(*blocks)

    def psi_suffix(m: int) -> ca.SX:
        """d(loads on disks >= m)/d(rigid motion, tension scaling): 6 x r_dim."""
        rigid = _coadjoint(body_suffix[m]) + ca.vertcat(
            ca.SX.zeros(3, 6), ca.horzcat(fixed_moment[m], -skew(fixed_force[m])))
        if not friction:
            return rigid
        return ca.horzcat(rigid, *tendon_suffix[m])

    psi: list[Any] = [None] + [psi_suffix(m) for m in range(1, n + 1)] + [ca.SX.zeros(6, r_dim)]

    # ---- per column arc b: twist, tension scaling, and the upper factor Z_b
    v_cols, z_cols, z_diag = [], [], []
    for b in range(1, n_arcs + 1):
        s, i = (b - 1) // k + 1, (b - 1) % k
        v_b = twists[b - 1]
        own_cols = near_cols = slice(3 * i, 3 * i + 3)  # arc b: columns in window s (own), window s - 1 (next)
        if friction:
            lam_half = dlog_next[s - 1][:, near_cols]
            lam_full = lam_half + dlog_own[s][:, own_cols]
            v_b = ca.vertcat(v_b, lam_full)
        z_b = dw_own[s][:, own_cols] + ca.mtimes(psi[s + 1], v_b)
        if friction:
            z_b = z_b + ca.mtimes(ca.horzcat(*tendon_wrench[s]), lam_half)
        previous = dw_next[s - 1][:, near_cols] if s > 1 else ca.SX.zeros(6, 3)
        z_diag.append(z_b)  # Z_b without the previous disk's term: the same-subsegment rows
        z_cols.append(z_b + previous)
        v_cols.append(v_b)

    # ---- per row arc a: the balance derivatives and the lower factor U_a
    u_rows, rw_rows, drigid, dq = [], [], [], []
    scale = 1.0 / setup.moment_scale
    for a in range(1, n_arcs + 1):
        d = (a - 1) // k + 1
        terms = setup.moment_terms[a - 1]
        m_vecs = ca.horzcat(*[t[1] for t in terms]) if terms else ca.SX(3, 0)
        masks = ca.vertcat(*[t[0] for t in terms]) if terms else ca.SX(0, 1)
        d_rigid, d_wrench, d_q = pieces.balance(len(terms), 3)(
            setup.node_rot[a - 1], setup.node_pos[a - 1], setup.q[:, a - 1], setup.suffix[d][:3],
            setup.suffix[d][3:], setup.youngs, masks, m_vecs)
        d_rigid, d_wrench, d_q = d_rigid[rows, :] * scale, d_wrench[rows, :] * scale, d_q[rows, :] * scale
        u_a = ca.mtimes(d_wrench, psi[d])
        u_a = u_a + ca.horzcat(d_rigid, ca.SX.zeros(len(rows), r_dim - 6))
        u_rows.append(u_a)
        rw_rows.append(d_wrench)
        drigid.append(d_rigid)
        dq.append(d_q[:, cols])

    # ---- the same-subsegment blocks
    diagonal = []
    for s in range(1, n + 1):
        block_rows = []
        for a in range((s - 1) * k + 1, s * k + 1):
            block_cols = []
            for b in range((s - 1) * k + 1, s * k + 1):
                entry = ca.mtimes(rw_rows[a - 1], z_diag[b - 1])
                if b < a:
                    entry = entry + ca.mtimes(drigid[a - 1], v_cols[b - 1][:6, :])
                entry = entry[:, cols]
                if a == b:
                    entry = entry + dq[a - 1]
                block_cols.append(entry)
            block_rows.append(ca.horzcat(*block_cols))
        diagonal.append(ca.vertcat(*block_rows))
    u = ca.vertcat(*u_rows)
    v = ca.horzcat(*[col[:, cols] for col in v_cols])
    rw = ca.vertcat(*rw_rows)
    z = ca.horzcat(*[col[:, cols] for col in z_cols])
    outputs = [setup.r, ca.diagcat(*diagonal), u, v, rw, z]
    names = ["r", "D", "U", "V", "RW", "Z"]
    n_moment = setup.n_moment_rows
    n_q = setup.q_unknown.numel()
    n_x = setup.x.numel()
    n_mi = n_x - n_q
    if rod_axial or n_mi:
        length_q = _portion_length_jacobian(setup, pieces, cols)  # (n_b d, n_q)
        lengths = ca.SX.sym("L", n_b, len(setup.portion_lengths))
        split = [lengths[:, i] for i in range(lengths.shape[1])]
        actual = ca.vertcat(*setup.portion_lengths)

        def by_lengths(expression: ca.SX) -> ca.SX:
            derivative = ca.jacobian(expression, ca.vec(lengths))
            return ca.mtimes(ca.substitute(derivative, ca.vec(lengths), actual), length_q)

    if rod_axial:
        rod_rows = ca.vertcat(*[ca.mtimes(rw_rows[a - 1], rod_suffix[(a - 1) // k + 1]) for a in range(1, n_arcs + 1)])
        assert setup.rod_forces_of is not None  # rod_axial
        outputs += [rod_rows, by_lengths(ca.vec(setup.rod_forces_of(split)))]
        names += ["RF", "Fq"]
    if n_mi:
        outputs += [ca.jacobian(setup.r[:n_moment], ca.vec(setup.m_int)),
                    by_lengths(ca.vertcat(*setup.length_rows(split)))]
        names += ["Jm", "Jlen"]
    factors = ca.Function("residual_jacobian_factors", [setup.x, setup.p], outputs, ["x", "p"], names)

    # ---- the MX assembly: J = D + M_l (U V) + M_u (RW Z) [+ RF Fq], the masked products formed only where the
    # masks are one: in block row i (the rows of subsegment i), U V for the columns of subsegments before it and
    # RW Z for those after it (half the multiplications of the full products, each entry summed in the same order)
    x_mx, p_mx = ca.MX.sym("x", n_x), ca.MX.sym("p", setup.p.numel())
    factor: dict[str, Any] = dict(zip(names, factors(x_mx, p_mx), strict=True))
    block_height, block_width = k * len(rows), k * len(cols)
    n_blocks = n_moment // block_height
    assert n_blocks * block_height == n_moment and n_blocks * block_width == n_q
    block_rows = []
    for i in range(n_blocks):
        height = slice(i * block_height, (i + 1) * block_height)
        parts = [ca.mtimes(factor["U"][height, :], factor["V"][:, : i * block_width])] if i else []
        parts.append(ca.MX.zeros(block_height, block_width))  # the diagonal block: D's alone
        if i + 1 < n_blocks:
            parts.append(ca.mtimes(factor["RW"][height, :], factor["Z"][:, (i + 1) * block_width:]))
        block_rows.append(ca.horzcat(*parts))
    j_qq = ca.densify(factor["D"]) + ca.vertcat(*block_rows)
    if rod_axial:
        j_qq = j_qq + ca.mtimes(factor["RF"], factor["Fq"])
    if n_mi:
        jac = ca.vertcat(ca.horzcat(j_qq, factor["Jm"]),
                         ca.horzcat(ca.densify(factor["Jlen"]), ca.MX.zeros(n_x - n_moment, n_mi)))
    else:
        jac = j_qq
    jacobian = ca.Function("residual_jacobian", [x_mx, p_mx], [jac, factor["r"]], ["x", "p"], ["J", "r"])
    return factors, jacobian



def total_instructions(function: ca.Function) -> int:
    """Instructions of ``function`` plus those of every distinct sub-Function it calls (each counted once; a
    ``map`` counts the Function it maps)."""
    seen: dict[str, int] = {}

    def walk(f: ca.Function) -> None:
        if f.name() in seen:
            return
        seen[f.name()] = 0 if f.class_name() == "Map" else f.n_instructions()
        for sub in f.find_functions():
            walk(sub)

    walk(function)
    return sum(seen.values())
